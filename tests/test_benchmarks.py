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
