"""The wheel stands alone (issue 44, item 2, in part): ``pip wheel . --no-deps``, unpacked into a folder of its
own, runs the commands from a folder with no checkout beside it, the teach page and the entry point included.
Its dependencies come from this environment (a fresh one would download them: CI has no time for that)."""

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """``(the wheel, the folder it is installed into)``."""
    root = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "-q", "-w", str(root / "dist")],
                   check=True, capture_output=True, timeout=300)
    wheel = next((root / "dist").glob("birl_jax-*.whl"))
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q", "--target",
                    str(root / "site"), str(wheel)], check=True, capture_output=True, timeout=300)
    return wheel, root / "site"


def _run(site: Path, cwd: Path, *argv: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(site)}
    return subprocess.run([sys.executable, *argv], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_the_wheel_carries_the_package_its_page_and_its_entry_point(installed):
    wheel, _ = installed
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        entry_points = archive.read(next(n for n in names if n.endswith("entry_points.txt"))).decode()
    assert "birl_jax/teach/teach.html" in names and "birl_jax/signals/session.py" in names
    assert "birl-jax = birl_jax.cli:main" in entry_points
    assert not any(name.startswith(("tests/", "benchmarks/", "results/")) for name in names)


@pytest.mark.slow
def test_the_installed_wheel_runs_without_the_checkout(installed, tmp_path):
    _, site = installed
    where = _run(site, tmp_path, "-c", "import birl_jax, importlib.resources as r; print(birl_jax.__file__); "
                 "print(len(r.files('birl_jax.teach').joinpath('teach.html').read_text()))")
    assert where.returncode == 0, where.stderr
    path, page_chars = where.stdout.split()
    assert path.startswith(str(site)) and int(page_chars) > 1000  # this copy, not the checkout's
    version = _run(site, tmp_path, "-m", "birl_jax.cli", "--version")
    assert version.returncode == 0 and version.stdout.startswith("birl-jax ")
    signals = _run(site, tmp_path, "-m", "birl_jax.cli", "run", "--task", "gridworld:3", "--signals",
                   "synthetic:d=2,quality=0.99-1.0", "--steps", "5", "--log", "s.jsonl")
    assert signals.returncode == 0, signals.stderr
    replay = _run(site, tmp_path, "-m", "birl_jax.cli", "replay", "s.jsonl", "--json")
    assert replay.returncode == 0 and '"posterior"' in replay.stdout, replay.stderr
    particle = _run(site, tmp_path, "-m", "birl_jax.cli", "run", "--task", "chain", "--steps", "5")
    assert particle.returncode == 0, particle.stderr
