"""Bad input from outside, table-driven through the real command line: each probe exits 2 with one line on stderr
that names the problem (the option, or file:line:field), and no traceback (issue 27's probes, and more)."""

import json

import numpy as np
import pytest

from birl_jax.cli import main

EASY = "synthetic:d=2,quality=0.99-1.0"


def _files(root):
    """The damaged or hostile files the probes read, written once per test."""
    (root / "latin1.jsonl").write_bytes(b'{"format": "birl-session/1", "task": "caf\xe9"}\n')
    (root / "deep.jsonl").write_text("[" * 100_000 + "]" * 100_000 + "\n")
    (root / "folder").mkdir()
    (root / "a_file").write_text("not a folder\n")
    sweep = root / "sweep"
    sweep.mkdir()
    (sweep / "config.json").write_text(json.dumps({"runs": 1}))
    (sweep / "metrics.npz").write_bytes(b"PK\x03\x04 truncated")
    (sweep / "conditions.json").write_text("[]")
    (root / "seed.toml").write_text("seed = 1.5\n")
    (root / "profile.toml").write_text('profile = "three"\n')
    (root / "nan.toml").write_text("action_temperature = nan\n")
    np.savez(root / "bad_signals.npz", X=np.full((20, 2), np.nan), Y=np.repeat([1, 2], 10))


PROBES = [
    # numbers: range, finiteness, type
    (["run", "--task", "chain", "--seed", "-1"], "--seed"),
    (["run", "--task", "chain", "--seed", "4294967296"], "--seed"),
    (["run", "--task", "chain", "--steps", "0"], "--steps"),
    (["solve", "--task", "chain", "--tol", "nan"], "--tol"),
    (["simulate", "--task", "chain", "--teacher-eta", "inf", "--out", "{tmp}/s.jsonl"], "--teacher-eta"),
    (["simulate", "--task", "chain", "--mixture", "nan,1,1,1,1,1,1,1", "--out", "{tmp}/s.jsonl"], "--mixture"),
    (["run", "--task", "chain", "--action-temperature", "inf"], "--action-temperature"),
    (["run", "--task", "chain", "--profile", "9"], "--profile"),
    (["run", "--task", "object_collecting", "--n-reward", "100000000", "--steps", "10"], "GiB"),
    (["sweep", "--task", "object_collecting", "--n-reward", "100000000", "--out", "{tmp}/new"], "GiB"),
    (["teach", "--ui", "terminal", "--n-reward", "100000000", "--log", "{tmp}/huge.jsonl"], "--max-steps"),
    (["run", "--task", "chain", "--config", "{tmp}/seed.toml"], "--seed"),
    (["run", "--task", "chain", "--config", "{tmp}/profile.toml"], "profile"),
    (["run", "--task", "chain", "--config", "{tmp}/nan.toml"], "action_temperature"),
    # choices
    (["run", "--task", "chain", "--strategy", "psychic"], "--strategy"),
    (["run", "--task", "chain", "--query", "teleports"], "--query"),
    (["sweep", "--task", "chain", "--strategies", "active,active", "--out", "{tmp}/new"], "--strategies"),
    (["run", "--task", "gridworld:0", "--signals", EASY], "--task"),
    (["run", "--task", "gridworld:3", "--signals", EASY, "--planner", "teleport"], "planner"),
    (["run", "--task", "gridworld:3", "--signals", EASY, "--strategy", "active"], "--strategy"),
    (["sweep", "--task", "gridworld:3", "--signals", EASY, "--planners", "greedy:0.5", "--out", "{tmp}/new"],
     "--planners"),
    (["run", "--task", "gridworld:3"], "--signals"),
    (["run", "--task", "gridworld:3", "--signals", "{tmp}/bad_signals.npz"], "--signals"),
    # output paths, before any work
    (["run", "--task", "chain", "--plot", "{tmp}/folder"], "--plot"),
    (["run", "--task", "chain", "--plot", "{tmp}/a_file/run.png"], "--plot"),  # a missing folder is made, a file in the way is not
    (["sweep", "--task", "chain", "--out", "{tmp}/a_file"], "--out"),
    (["plot", "{tmp}/sweep", "--out", "{tmp}/folder"], "--out"),
    # files that are not what they claim
    (["replay", "{tmp}/missing.jsonl"], "missing.jsonl"),
    (["replay", "{tmp}/latin1.jsonl"], "latin1.jsonl"),
    (["replay", "{tmp}/deep.jsonl"], "deep.jsonl"),
    (["summary", "{tmp}/sweep"], "metrics.npz"),
    (["summary", "{tmp}/nowhere"], "nowhere"),
    # the teach command's own checks
    (["teach", "--ui", "voice"], "--ui"),
    (["teach", "--port", "70000"], "--port"),
]


@pytest.mark.parametrize("argv, names", PROBES, ids=lambda value: " ".join(value) if isinstance(value, list) else "")
def test_each_probe_is_one_line_naming_the_problem(tmp_path, capsys, argv, names):
    _files(tmp_path)
    argv = [part.replace("{tmp}", str(tmp_path)) for part in argv]
    try:
        status = main(argv)
    except SystemExit as exit_info:  # argparse's own refusals
        status = exit_info.code
    err = capsys.readouterr().err
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert status == 2, err
    assert "Traceback" not in err
    assert names in lines[-1], err
    assert len([line for line in lines if not line.startswith("usage:")]) == 1, err
    written = {path.name for path in tmp_path.glob("*.jsonl")} - {"latin1.jsonl", "deep.jsonl"}
    assert not written, f"a refused command wrote {written}"
