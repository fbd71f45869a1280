"""The benchmark scripts still run (a smoke test; timings are not asserted)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_bench_vi_quick_runs():
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_vi.py"), "--quick", "--repeats", "1",
                          "--iters", "5"], capture_output=True, text=True, timeout=600, check=True).stdout
    assert "| particles |" in out and "NumPy per-particle loop" in out


@pytest.mark.slow
def test_bench_learner_small_runs():
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_learner.py"), "--runs", "1",
                          "--n-reward", "20", "--max-steps", "10", "--filled", "3", "--repeats", "1",
                          "--numpy-steps", "1"], capture_output=True, text=True, timeout=600, check=True).stdout
    assert "| runs |" in out and "NumPy loop" in out


@pytest.mark.slow
def test_bench_signals_small_runs():
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_signals.py"), "--runs", "2", "--size", "3",
                          "--dim", "3", "--steps", "3", "--repeats", "1"], capture_output=True, text=True, timeout=600,
                         check=True).stdout
    assert "| decoder factor |" in out and "LAPACK Cholesky (baseline)" in out


@pytest.mark.slow
def test_bench_planners_small_runs():
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_planners.py"), "--runs", "2", "--size",
                          "3", "--steps", "3", "--repeats", "1"], capture_output=True, text=True, timeout=600,
                         check=True).stdout
    assert "| signal-and-goal |" in out and "value iteration on it" in out


def test_signals_identity_records_then_names_what_moved(tmp_path, monkeypatch, capsys):
    """``benchmarks/signals_identity.py``: a recording compares equal on the same tree, and an array changed in
    it is named (exit 1). One configuration here; the script runs eight."""
    import importlib.util

    import numpy as np

    spec = importlib.util.spec_from_file_location("signals_identity", ROOT / "benchmarks" / "signals_identity.py")
    check = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(check)
    monkeypatch.setattr(check, "CASES", {"greedy_model": {"planner": "greedy", "likelihood": "model"}})
    path = str(tmp_path / "ref.npz")
    assert check.main(["record", path]) == 0
    assert check.main(["compare", path]) == 0
    assert capsys.readouterr().out.splitlines()[-1].endswith("arrays equal")
    with np.load(path) as stored:
        changed = dict(stored)
    changed["greedy_model/metrics/tasks_right"] = changed["greedy_model/metrics/tasks_right"] + 1
    np.savez(path, **changed)
    assert check.main(["compare", path]) == 1
    assert "moved: greedy_model/metrics/tasks_right" in capsys.readouterr().out
    assert check.main(["bogus"]) == 2


def test_readme_blocks_finds_every_command_and_skips_only_the_ones_that_wait():
    """benchmarks/readme_blocks.py's parse of the README: the install first, the test command and the lines that
    wait for a person (or a cluster) skipped, the python blocks joined, nothing else skipped."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import readme_blocks
    finally:
        sys.path.pop(0)
    todo = readme_blocks.commands((ROOT / "README.md").read_text(), with_tests=False)
    assert todo[0][0].startswith('pip install -e ".[dev,plot]" && birl-jax run') and todo[0][1] is None
    skipped = [command for command, why in todo if why]
    assert len(skipped) == 4 and any("pytest" in c for c in skipped) and any(c.startswith("srun") for c in skipped)
    assert sum("birl-jax teach" in c for c in skipped) == 2
    assert todo[-1][0].startswith("python - <<'EOF'") and "run_batch" in todo[-1][0]
    assert any("--out runs/sweep" in c for c, why in todo if why is None)


def test_learning_200_counts_the_runs_solved_at_the_last_step(tmp_path):
    """``benchmarks/learning_200.py``'s count: a run is solved when its last policy loss is below 0.01."""
    import importlib.util
    import json

    import numpy as np

    spec = importlib.util.spec_from_file_location("learning_200", ROOT / "benchmarks" / "learning_200.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    loss = np.ones((2, 3, 5))
    loss[0, :2, -1] = 0.005  # two of the first condition's runs end solved ...
    loss[1, 0, 2] = 0.0  # ... one of the second's was solved mid-run only
    np.savez(tmp_path / "metrics.npz", policy_loss=loss)
    (tmp_path / "conditions.json").write_text(json.dumps([{"profile": 3, "strategy": "active"},
                                                          {"profile": 3, "strategy": "random"}]))
    assert module.solved_counts(str(tmp_path)) == {"3-active": 2, "3-random": 0}
