"""Sweeps give the same bits as a pinned reference commit: refactors must not move a number.

What is compared: each case below is a ``birl-jax sweep`` command line covering
one path of the learner (scheme, coupling, mixture prior, scoring); every array
of its ``metrics.npz`` must equal, bit for bit, the one the code of
``REFERENCE_COMMIT`` wrote for the same command line on a machine with the same
fingerprint (JAX's version and the CPU XLA compiles for: bits differ between
them, never within one). Both sides are compiled as a user's sweep is, with
XLA's default optimisations (``DEFAULT_COMPILATION``; the rest of the suite
compiles without most of them, tests/conftest.py).

Where the fixtures live: ``tests/data/bit_identity/<fingerprint id>/``, one
folder per machine fingerprint, each with its ``platform.json`` (the
fingerprint and the commit that wrote it) and one ``NAME.npz`` per case.

On a machine with no fixture of its own (or one written by another commit),
the test records one first, from ``REFERENCE_COMMIT``'s code checked out in a
temporary git worktree, then compares; where git or that commit is not at
hand (a shallow clone, an archive) it fails with the command that records it.
It never skips. To record by hand (the same thing)::

    python tests/test_bit_identity.py record

``prepare`` records it only where it is not current, under the tests' lock: .ci/run starts it in the
background during the install, so that no test worker waits for it.

When a change moves the numbers on purpose (other arithmetic, not another
model), commit it, set ``REFERENCE_COMMIT`` to that commit, delete the
fingerprint folders and record again; say why in the commit message (the
fixtures' history is git's).
"""

import fcntl
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile

import numpy as np
import pytest

REFERENCE_COMMIT = "78b5324cfec8c4f3e9eec7bd9f79185f77aff2f7"
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA = os.path.join(ROOT, "tests", "data", "bit_identity")
# One run per group: the programs compile faster than vmapped pairs (about 5 s a case, recorded and compared);
# that a run in a batch gives the numbers of the run alone is tests/learner/test_against_exact.py's.
COMMON = ["--seed", "0", "--batch-runs", "1", "--chunk-runs", "4"]
CASES = {
    # The 4 x 4 object task, 2 profiles x 4 runs x 60 steps of active queries (pure prior, history scheme,
    # profile-table pairs, collapsed scoring: the default learner). Random queries are object3_map's: a second
    # strategy here doubled the case's compilation, recorded and compared (25 s each, cold).
    "object4_pairs": ["--task", "object_collecting", "--size", "4", "--profiles", "3,5", "--strategies",
                      "active", "--runs", "4", "--steps", "60", "--n-reward", "50"],
    # The joint coupling on a chain task (tables enumerated).
    "chain_joint": ["--task", "chain", "--n-unknown", "2", "--coupling", "joint", "--profiles", "3,5",
                    "--strategies", "active", "--runs", "4", "--steps", "40", "--n-reward", "40"],
    # Separate filters: the Dirichlet prior with mean plug-ins, then pure profiles with MAP plug-ins.
    "object3_dirichlet": ["--task", "object_collecting", "--size", "3", "--n-classes", "2", "--mixture-prior",
                          "dirichlet", "--n-mixture", "24", "--n-tables", "24", "--n-unknown", "3", "--profiles",
                          "5", "--strategies", "active", "--runs", "4", "--steps", "25", "--n-reward", "30"],
    "object3_map": ["--task", "object_collecting", "--size", "3", "--n-classes", "2", "--coupling", "map",
                    "--n-tables", "24", "--n-unknown", "3", "--profiles", "2", "--strategies", "random",
                    "--runs", "4", "--steps", "25", "--n-reward", "30"],
    # The paper's Table II scheme, with Dirichlet mixtures (jittered after resampling) and with pure ones.
    "object3_table2": ["--task", "object_collecting", "--size", "3", "--n-classes", "2", "--scheme", "table2",
                       "--mixture-prior", "dirichlet", "--n-mixture", "24", "--n-tables", "24", "--n-unknown",
                       "3", "--profiles", "3", "--strategies", "active", "--runs", "4", "--steps", "25",
                       "--n-reward", "30"],
    "chain_table2_pure": ["--task", "chain", "--scheme", "table2", "--n-tables", "24", "--n-unknown", "2",
                          "--profiles", "6", "--strategies", "random", "--runs", "4", "--steps", "30",
                          "--n-reward", "30", "--reward-moves", "0"],
}


def platform_fingerprint() -> dict:
    """What the bits depend on besides the code: JAX's version and the CPU XLA compiles for."""
    import jax
    import jaxlib

    flags = ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    flags = line.split(":", 1)[1]
                    break
    except OSError:
        pass
    simd = sorted(f for f in flags.split() if f.startswith(("avx", "fma", "sse4", "amx")))
    return {"jax": jax.__version__, "jaxlib": jaxlib.__version__, "machine": platform.machine(),
            "simd": hashlib.sha256(" ".join(simd).encode()).hexdigest()[:16]}


def fingerprint_id(fingerprint: dict) -> str:
    """The fixture folder's name: a short hash of the fingerprint."""
    return hashlib.sha256(json.dumps(fingerprint, sort_keys=True).encode()).hexdigest()[:12]


# The bits a user gets: XLA's default optimisations, which tests/conftest.py turns off for the rest of the suite.
DEFAULT_COMPILATION = {"JAX_DISABLE_MOST_OPTIMIZATIONS": "0"}


def _metrics(out: str) -> dict[str, np.ndarray]:
    with np.load(os.path.join(out, "metrics.npz")) as data:
        return dict(data)


def _sweep(name: str, out: str) -> dict[str, np.ndarray]:
    """Case ``name``'s metrics, swept in this process (the recorder's, run with ``DEFAULT_COMPILATION``)."""
    from birl_jax.cli import main

    assert main(["sweep", *CASES[name], *COMMON, "--out", out]) == 0
    return _metrics(out)


def _sweep_compiled_by_default(name: str, out: str) -> dict[str, np.ndarray]:
    """Case ``name``'s metrics from a ``birl-jax sweep`` process with ``DEFAULT_COMPILATION``."""
    done = subprocess.run([sys.executable, "-m", "birl_jax.cli", "sweep", *CASES[name], *COMMON, "--out", out],
                          env={**os.environ, **DEFAULT_COMPILATION}, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    return _metrics(out)


def _fixture_is_current(folder: str, fingerprint: dict) -> bool:
    try:
        with open(os.path.join(folder, "platform.json")) as f:
            recorded = json.load(f)
    except (OSError, ValueError):
        return False
    return (recorded.get("fingerprint") == fingerprint and recorded.get("commit") == REFERENCE_COMMIT
            and all(os.path.exists(os.path.join(folder, f"{name}.npz")) for name in CASES))


class RecordError(RuntimeError):
    """The reference commit's fixture could not be recorded here (the message says how to)."""


def _record_from_reference(folder: str) -> None:
    """Check out ``REFERENCE_COMMIT`` in a temporary worktree and run this file's recorder on its code."""
    git = shutil.which("git")
    if git is None or subprocess.run([git, "-C", ROOT, "cat-file", "-e", f"{REFERENCE_COMMIT}^{{commit}}"],
                                     capture_output=True).returncode != 0:
        raise RecordError(f"no bit-identity fixture for this machine ({folder}) and the reference commit "
                    f"{REFERENCE_COMMIT[:10]} is not in this clone's history: fetch it (git fetch --unshallow) and "
                    f"rerun, or record by hand from that commit: python tests/test_bit_identity.py record")
    with tempfile.TemporaryDirectory() as tmp:
        tree = os.path.join(tmp, "reference")
        subprocess.run([git, "-C", ROOT, "worktree", "add", "--detach", tree, REFERENCE_COMMIT], check=True,
                       capture_output=True)
        try:
            env = {**os.environ, "PYTHONPATH": tree, "JAX_NUM_CPU_DEVICES": "1", **DEFAULT_COMPILATION}
            done = subprocess.run([sys.executable, os.path.abspath(__file__), "record", "--here", "--out", folder,
                                   "--commit", REFERENCE_COMMIT], cwd=tree, env=env, capture_output=True, text=True)
        finally:
            subprocess.run([git, "-C", ROOT, "worktree", "remove", "--force", tree], capture_output=True)
        if done.returncode != 0:
            raise RecordError(f"recording the bit-identity fixture from {REFERENCE_COMMIT[:10]} failed:\n{done.stderr[-3000:]}")
        if f"({tree}" not in done.stdout:  # the recorder imported another birl_jax than the reference's
            raise RecordError(f"the recorder did not run the reference commit's code:\n{done.stdout[-3000:]}")


def current_fixture() -> str:
    """This machine's fixture folder, recorded from the reference commit first if it has none (RecordError if it
    cannot be). One process records (an xdist worker, or ``prepare`` started early by .ci/run), the others wait."""
    fingerprint = platform_fingerprint()
    folder = os.path.join(DATA, fingerprint_id(fingerprint))
    os.makedirs(DATA, exist_ok=True)
    with open(os.path.join(DATA, ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not _fixture_is_current(folder, fingerprint):
            _record_from_reference(folder)
    return folder


@pytest.fixture(scope="module")
def fixture_folder() -> str:
    """This machine's fixture folder (``current_fixture``)."""
    try:
        return current_fixture()
    except RecordError as err:
        pytest.fail(str(err))


@pytest.mark.parametrize("name", sorted(CASES))
def test_sweep_is_bit_identical_to_the_reference_commit(name, tmp_path, fixture_folder, record_property):
    """Every metric array equals the reference commit's, and every one is finite at every step."""
    got = _sweep_compiled_by_default(name, str(tmp_path / name))
    for metric, values in got.items():
        assert np.all(np.isfinite(values)), f"{name}: {metric}"
    with np.load(os.path.join(fixture_folder, f"{name}.npz")) as expected:
        assert sorted(expected.files) == sorted(got)
        for metric in expected.files:
            np.testing.assert_array_equal(got[metric], expected[metric], err_msg=f"{name}: {metric}")
        record_property("bit_identity_arrays", len(expected.files))


def _record(argv: list[str]) -> None:
    """``record [--here] [--out FOLDER] [--commit SHA] [NAME ...]``: write this machine's fixture folder."""
    here = "--here" in argv
    argv = [a for a in argv if a != "--here"]
    options = {}
    for flag in ("--out", "--commit"):
        if flag in argv:
            i = argv.index(flag)
            options[flag] = argv[i + 1]
            del argv[i:i + 2]
    if not here:  # the reference commit's code, in a worktree, through the test's own recorder
        fingerprint = platform_fingerprint()
        folder = options.get("--out") or os.path.join(DATA, fingerprint_id(fingerprint))
        if os.path.exists(folder):
            shutil.rmtree(folder)
        try:
            _record_from_reference(folder)
        except RecordError as err:
            sys.exit(str(err))
        print(f"recorded {folder} from {REFERENCE_COMMIT[:10]}")
        return
    fingerprint = platform_fingerprint()
    folder = options.get("--out") or os.path.join(DATA, fingerprint_id(fingerprint))
    os.makedirs(folder, exist_ok=True)
    import birl_jax

    for name in argv or sorted(CASES):
        with tempfile.TemporaryDirectory() as tmp:
            metrics = _sweep(name, os.path.join(tmp, name))
        np.savez_compressed(os.path.join(folder, f"{name}.npz"), **metrics)
        print(f"recorded {name} ({birl_jax.__file__}): {', '.join(f'{k}{list(v.shape)}' for k, v in metrics.items())}")
    commit = options.get("--commit") or "working tree"
    with open(os.path.join(folder, "platform.json"), "w") as f:
        json.dump({"fingerprint": fingerprint, "commit": commit}, f, indent=1)


USAGE = ("usage: python tests/test_bit_identity.py record [--here] [--out FOLDER] [--commit SHA] [NAME ...]\n"
         "       python tests/test_bit_identity.py prepare  (record this machine's fixture unless it is current)")

if __name__ == "__main__":
    # The tests' settings (tests/conftest.py), their compilation cache above all: the recorder's programs are the
    # comparisons' (the same HLO), so a comparison after a recording loads them (7 s a case, not 15-39 s).
    import conftest  # noqa: F401

    os.environ.update(DEFAULT_COMPILATION)
    if sys.argv[1:2] == ["record"]:
        _record(sys.argv[2:])
    elif sys.argv[1:] == ["prepare"]:
        try:
            print(f"bit-identity fixture: {current_fixture()}")
        except RecordError as err:
            sys.exit(str(err))
    else:
        sys.exit(USAGE)
