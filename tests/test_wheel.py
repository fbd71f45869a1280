"""The wheel stands alone (issue 44, item 2): ``pip wheel . --no-deps``, installed where no checkout is beside
it, carries the package, its teach page and its entry point, and runs ``run``, ``sweep``, ``replay`` and
``teach`` (the page served) on synthetic data.

In CI the wheel is installed into a fresh virtual environment with the dependencies its metadata declares,
resolved by pip from the registry (.ci/run builds it and names its interpreter in ``BIRL_JAX_WHEEL_PYTHON``,
the wheel in ``BIRL_JAX_WHEEL``):
a dependency missing from ``pyproject.toml`` fails there. Elsewhere the test builds the wheel itself and
installs it into a folder of its own, the dependencies coming from this environment (a fresh one would
download them).
"""

import os
import subprocess
import sys
import urllib.request
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FRESH = "BIRL_JAX_WHEEL_PYTHON"  # a fresh environment's interpreter, the wheel installed in it (.ci/run)


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """``(the wheel, the interpreter that has it, the environment its processes run in)``."""
    root = tmp_path_factory.mktemp("wheel")
    if os.environ.get(FRESH):
        wheel = Path(os.environ.get("BIRL_JAX_WHEEL", ""))
        assert wheel.is_file(), f"{FRESH} is set: BIRL_JAX_WHEEL must name the wheel installed there, got {wheel}"
        return wheel, os.environ[FRESH], {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "-q", "-w", str(root / "dist")],
                   check=True, capture_output=True, timeout=300)
    wheel = next((root / "dist").glob("birl_jax-*.whl"))
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q", "--target",
                    str(root / "site"), str(wheel)], check=True, capture_output=True, timeout=300)
    return wheel, sys.executable, {**os.environ, "PYTHONPATH": str(root / "site")}


def _run(installed, cwd: Path, *argv: str) -> subprocess.CompletedProcess:
    _, python, env = installed
    return subprocess.run([python, *argv], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_the_wheel_carries_the_package_its_page_and_its_entry_point(installed):
    wheel = installed[0]
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        entry_points = archive.read(next(n for n in names if n.endswith("entry_points.txt"))).decode()
        metadata = archive.read(next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
    assert "birl_jax/teach/teach.html" in names and "birl_jax/signals/session.py" in names
    assert "birl-jax = birl_jax.cli:main" in entry_points
    assert not any(name.startswith(("tests/", "benchmarks/", "results/", "docs/")) for name in names)
    from birl_jax import __version__

    assert f"\nVersion: {__version__}\n" in metadata  # the one version number


@pytest.mark.slow
def test_the_installed_wheel_runs_without_the_checkout(installed, tmp_path):
    where = _run(installed, tmp_path, "-c", "import birl_jax, importlib.resources as r; print(birl_jax.__file__); "
                 "print(len(r.files('birl_jax.teach').joinpath('teach.html').read_text()))")
    assert where.returncode == 0, where.stderr
    path, page_chars = where.stdout.split()
    assert not path.startswith(str(ROOT)) and int(page_chars) > 1000  # the wheel's copy, not the checkout's
    version = _run(installed, tmp_path, "-m", "birl_jax.cli", "--version")
    assert version.returncode == 0 and version.stdout.startswith("birl-jax "), version.stderr
    signals = _run(installed, tmp_path, "-m", "birl_jax.cli", "run", "--task", "gridworld:3", "--signals",
                   "synthetic:d=2,quality=0.99-1.0", "--steps", "5", "--log", "s.jsonl")
    assert signals.returncode == 0, signals.stderr
    replay = _run(installed, tmp_path, "-m", "birl_jax.cli", "replay", "s.jsonl", "--json")
    assert replay.returncode == 0 and '"posterior"' in replay.stdout, replay.stderr
    particle = _run(installed, tmp_path, "-m", "birl_jax.cli", "run", "--task", "chain", "--steps", "5")
    assert particle.returncode == 0, particle.stderr
    sweep = _run(installed, tmp_path, "-m", "birl_jax.cli", "sweep", "--task", "gridworld:3", "--signals",
                 "synthetic:d=2", "--runs", "2", "--steps", "5", "--out", "sweep")
    assert sweep.returncode == 0 and (tmp_path / "sweep" / "metrics.npz").exists(), sweep.stderr


@pytest.mark.slow
def test_the_installed_wheel_serves_the_teach_page(installed, tmp_path):
    from teach_helpers import SMALL, start_server, wait_ready

    _, python, env = installed
    process, base, token = start_server([*SMALL, "--log", "t.jsonl"], tmp_path, python, env)
    try:
        with urllib.request.urlopen(f"{base}/?token={token}", timeout=60) as page:
            assert page.status == 200 and "<html" in page.read().decode().lower()
        wait_ready(base, token)  # the learner compiles in the background; the page polls until it is ready
    finally:
        process.kill()
        process.wait(timeout=30)
