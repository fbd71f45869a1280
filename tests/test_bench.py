"""``birl-jax bench``: its JSON contract on a tiny task (timings are measured, never asserted)."""

import json
import math

import jax
import jax.numpy as jnp
import pytest

from birl_jax.bench import PIECES, WHOLE, median_seconds
from birl_jax.cli import main

# tests/test_cli_learning.py's chain learner (the joint coupling) and length: its run program is this one's
TINY = ["--task", "chain", "--n-reward", "20", "--reward-moves", "4", "--n-tables", "16", "--n-unknown", "2",
        "--steps", "10", "--runs", "1", "--repeats", "1"]


def test_bench_json_has_the_contract_keys(capsys):
    """One bench on a tiny chain: the keys, every stage of the kernel timed, their sum beside the whole step."""
    assert main(["bench", *TINY, "--filled", "6", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    for key in ("seed_steps_per_s", "compile_s", "vi_backups_per_s", "roof_fraction", "roof_bytes_per_s"):
        assert isinstance(result[key], float) and result[key] > 0, key
    # the roof is the bandwidth of value iteration's own bytes (roof_fraction's formula divided by it)
    task_bytes = 4 * (3 + 2) / 3  # chain: 3 actions
    assert result["roof_fraction"] == pytest.approx(result["vi_backups_per_s"] * task_bytes / result["roof_bytes_per_s"])
    assert sorted(result["pieces"]) == sorted([*PIECES, "pieces_sum"])
    assert all(math.isfinite(seconds) for seconds in result["pieces"].values())  # differences: noise can be < 0
    assert result["pieces"][WHOLE] > 0
    assert sorted(result["pieces_by_history"]) == ["6"]
    pieces = result["pieces"]
    assert abs(pieces["pieces_sum"] - sum(v for k, v in pieces.items() if k not in ("pieces_sum", WHOLE))) < 1e-12


def test_bench_refuses_bad_values(capsys):
    assert main(["bench", "--task", "chain", "--steps", "5"]) == 2
    assert "--steps: must be an integer >= 10" in capsys.readouterr().err
    assert main(["bench", "--task", "chain", "--runs", "0"]) == 2
    assert "--runs: must be an integer >= 1" in capsys.readouterr().err
    assert main(["bench", "--task", "chain", "--filled", "0,4"]) == 2
    assert "--filled: each count must be an integer >= 1" in capsys.readouterr().err


def test_cpu_devices_is_refused_once_jax_has_started_with_another_count(capsys, monkeypatch):
    jax.devices()  # started, with one CPU device (tests/conftest.py)
    monkeypatch.delenv("JAX_NUM_CPU_DEVICES")
    assert main(["bench", *TINY, "--cpu-devices", "3"]) == 2
    assert "--cpu-devices: JAX has already started in this process with 1 CPU devices" in capsys.readouterr().err


def test_median_seconds_compiles_a_jitted_program_itself():
    """A program already jitted (a sweep's) is lowered as it is, not inside another jit, so that its compilation
    is the one a sweep makes (and a cached one serves it); a plain function is jitted."""
    class Program:  # a jitted program that counts how often it is lowered
        def __init__(self):
            self.jitted, self.lowered = jax.jit(lambda x: x * 2.0), 0

        def lower(self, *args):
            self.lowered += 1
            return self.jitted.lower(*args)

        def __call__(self, *args):
            raise AssertionError("timed through its own compiled program, not called")

    program, x = Program(), jnp.arange(4.0)
    compile_s, seconds = median_seconds(program, x, repeats=2)
    assert program.lowered == 1 and compile_s > 0 and seconds > 0
    assert median_seconds(lambda y: y + 1.0, x, repeats=2)[1] > 0


def test_bench_of_the_signals_family(capsys):
    """``bench --family signals``: a signals sweep's program timed, and its step piece by piece."""
    from birl_jax.bench import SIGNALS_PIECES, SIGNALS_TEACHER, SIGNALS_WHOLE

    assert main(["bench", "--family", "signals", "--task", "gridworld:3", "--runs", "1", "--steps", "40",
                 "--repeats", "1", "--filled", "12", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["family"] == "signals" and result["task"] == "gridworld:3"
    assert result["signals"] == "synthetic:d=2,quality=0.9-1.0"  # the family's default where --signals is not given
    for key in ("seed_steps_per_s", "compile_s"):
        assert isinstance(result[key], float) and result[key] > 0, key
    assert sorted(result["pieces_by_history"]) == ["12"] and list(result["pieces"]) == list(SIGNALS_PIECES)
    pieces = result["pieces"]
    assert all(math.isfinite(ms) and ms >= 0 for ms in pieces.values()) and pieces[SIGNALS_WHOLE] > 0
    others = sum(ms for name, ms in pieces.items() if name not in (SIGNALS_TEACHER, SIGNALS_WHOLE))
    assert pieces[SIGNALS_TEACHER] == pytest.approx(max(pieces[SIGNALS_WHOLE] - others, 0.0))


def test_bench_family_is_checked(capsys):
    assert main(["bench", "--family", "nope"]) == 2
    assert "--family: 'nope' is not allowed; allowed: particle, signals" in capsys.readouterr().err
    assert main(["bench", "--family", "signals", "--task", "chain"]) == 2
    assert "--family signals: --task chain is the particle learner's task" in capsys.readouterr().err
    assert main(["bench", "--task", "gridworld:3", "--n-reward", "30"]) == 2
    assert "--n-reward: an option of the particle learner" in capsys.readouterr().err
