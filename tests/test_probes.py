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
    np.savez(root / "huge_signals.npz", X=np.full((20, 2), 1e38), Y=np.repeat([1, 2], 10))
    np.savez(root / "complex_signals.npz", X=np.zeros((20, 2)) + 1j, Y=np.repeat([1, 2], 10))
    (root / "text.npz").write_text("X,Y\n1,2\n")
    line = np.asarray([[0, 1], [0, 2], [1, 2]])
    np.savez(root / "twin_goals.npz", next_state=line, goals=[2, 2])
    np.savez(root / "text_rewards.npz", next_state=line, rewards=np.asarray([["a", "b", "c"], ["c", "b", "a"]]))
    header = {"format": "birl_jax.signals.session", "version": 1, "task": "gridworld:3", "signals": EASY, "seed": 0,
              "run": 0, "config": {"signals": EASY}}
    step = {"t": 0, "state": 4, "action": 9, "signal": [0.5, 0.5], "meaning": 0, "target": 1}
    (root / "tampered.jsonl").write_text(json.dumps(header) + "\n" + json.dumps(step) + "\n")
    (root / "other.jsonl").write_text(json.dumps({**header, "format": "birl-signals/9"}) + "\n")
    (root / "existing.jsonl").write_text("a teaching log\n")
    signals_sweep = root / "signals_sweep"
    signals_sweep.mkdir()
    (signals_sweep / "config.json").write_text(json.dumps({"kind": "signals", "runs": 1}))
    (signals_sweep / "conditions.json").write_text(json.dumps([{"profile": 1, "strategy": "active"}]))
    np.savez(signals_sweep / "metrics.npz", **{name: np.zeros((1, 1, 3)) for name in (
        "tasks_right", "tasks_wrong", "decoder_accuracy", "labels_right", "target_posterior", "confident")})
    damaged = root / "damaged_sweep"
    damaged.mkdir()
    (damaged / "config.json").write_text(json.dumps({"kind": "signals", "runs": 1}))
    (damaged / "conditions.json").write_text(json.dumps([{"planner": "greedy", "calibration": 0,
                                                          "likelihood": "matching"}]))
    np.savez(damaged / "metrics.npz", **{name: np.full((1, 1, 3), -56.0 if name == "tasks_wrong" else 0.0) for name in (
        "tasks_right", "tasks_wrong", "decoder_accuracy", "labels_right", "target_posterior", "confident")})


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
    # issue 43: signal and world files, memory, signals logs, the sweep readers on both families, no overwriting
    (["run", "--task", "gridworld:3", "--signals", "{tmp}/huge_signals.npz"], "--signals"),
    (["run", "--task", "gridworld:3", "--signals", "{tmp}/complex_signals.npz"], "--signals"),
    (["run", "--task", "gridworld:3", "--signals", "{tmp}/text.npz"], "not a NumPy .npz file"),
    (["run", "--task", "{tmp}/twin_goals.npz", "--signals", EASY], "hypotheses 0 and 1 want the same actions"),
    (["run", "--task", "{tmp}/text_rewards.npz", "--signals", EASY], "rewards"),
    (["run", "--task", "gridworld:400", "--signals", EASY], "GiB"),
    (["sweep", "--task", "gridworld:400", "--signals", EASY, "--out", "{tmp}/new"], "GiB"),
    (["run", "--task", "gridworld:3", "--signals", "synthetic:d=2,n=10000000000"], "GiB"),
    (["replay", "{tmp}/tampered.jsonl"], "tampered.jsonl:2: action"),
    (["replay", "{tmp}/other.jsonl"], "other.jsonl:1: format"),
    (["run", "--task", "gridworld:3", "--signals", EASY, "--log", "{tmp}/existing.jsonl"], "--log"),
    (["rerun", "{tmp}/signals_sweep", "--runs", "0:0"], "rerun applies to particle sweeps only"),
    (["diagnose", "{tmp}/signals_sweep"], "diagnose applies to particle sweeps only"),
    (["summary", "{tmp}/signals_sweep"], "the files disagree"),
    (["plot", "{tmp}/signals_sweep", "--out", "{tmp}/p.png"], "the files disagree"),
    (["summary", "{tmp}/damaged_sweep"], "tasks_wrong"),
    (["merge", "{tmp}/damaged_sweep", "{tmp}/sweep", "--out", "{tmp}/merged"], "metrics.npz"),
    (["run", "--task", "gridworld:3", "--signals", EASY, "--n-reward", "10"], "--n-reward"),
    (["run", "--task", "object_collecting", "--signals", EASY], "--signals"),
    # the teach command's own checks
    (["teach", "--ui", "voice"], "--ui"),
    (["teach", "--port", "70000"], "--port"),
]


@pytest.mark.parametrize("argv, names", PROBES, ids=lambda value: " ".join(value) if isinstance(value, list) else "")
def test_each_probe_is_one_line_naming_the_problem(tmp_path, capsys, argv, names):
    _files(tmp_path)
    before = {path: path.stat().st_mtime_ns for path in tmp_path.rglob("*")}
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
    after = {path: path.stat().st_mtime_ns for path in tmp_path.rglob("*")}
    changed = sorted(str(path.relative_to(tmp_path)) for path in after if before.get(path) != after[path])
    assert not changed, f"a refused command wrote {changed}"
