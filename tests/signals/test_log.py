"""Signals session logs validated on read: a tampered log is refused in one line, ``file:line: field: problem``,
before any replay (issue 43, item 3); an untampered one replays (tests/signals/test_session.py)."""

import json

import numpy as np
import pytest

from birl_jax.cli import main
from birl_jax.signals.log import SignalsLogError, read_log
from birl_jax.signals.worlds import grid_next_state

EASY = "synthetic:d=2,quality=0.99-1.0"
STEPS = 8


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """A real 8-step session's log lines (header first) on gridworld:3, and one on a world file."""
    root = tmp_path_factory.mktemp("logs")
    world_file = root / "world.npz"
    np.savez(world_file, next_state=grid_next_state(3), goals=np.arange(9))
    logs = {}
    for name, task in (("grid", "gridworld:3"), ("file", str(world_file))):
        path = root / f"{name}.jsonl"
        assert main(["run", "--task", task, "--signals", EASY, "--steps", str(STEPS), "--log", str(path)]) == 0
        logs[name] = [json.loads(line) for line in path.read_text().splitlines()]
    return logs, world_file


def _set(line: int, field: str, value):
    def tamper(lines):
        lines[line - 1][field] = value
        return lines
    return tamper


def _swap(lines):
    lines[3], lines[4] = lines[4], lines[3]
    return lines


def _teleport(lines):
    """Line 4's state moved to one no action of line 3's state reaches (a 3 x 3 grid moves one cell at most)."""
    before = lines[2]["state"]
    lines[3]["state"] = int(np.argmax(np.abs(np.arange(9) % 3 - before % 3) + np.abs(np.arange(9) // 3 - before // 3)))
    return lines


TAMPERED = [
    # (what is done to the lines, the line named, the field named)
    (_set(3, "action", 9), 3, "action"),
    (_set(3, "action", -1), 3, "action"),
    (_set(3, "action", True), 3, "action"),
    (_set(4, "state", 2.0), 4, "state"),
    (_set(4, "state", 9), 4, "state"),
    (_set(5, "meaning", 2), 5, "meaning"),
    (_set(5, "target", 9), 5, "target"),
    (_set(5, "target", "4"), 5, "target"),
    (_set(6, "signal", [float("nan"), 1.0]), 6, "signal"),
    (_set(6, "signal", [1e38, 1.0]), 6, "signal"),
    (_set(6, "signal", [1.0]), 6, "signal"),
    (_set(6, "signal", ["1", 2.0]), 6, "signal"),
    (_swap, 4, "t"),
    (lambda lines: lines[:4] + lines[5:], 5, "t"),  # a step missing
    (lambda lines: lines[:5] + lines[4:], 6, "t"),  # a step repeated
    (_teleport, 4, "state"),
    (_set(1, "task", "gridworld:4"), 1, "task"),  # another world's header: its inputs name gridworld:3
    (_set(1, "inputs", {"gridworld:4": "0" * 64}), 1, "task"),
    (_set(1, "inputs", {"gridworld:3": "0" * 64}), 1, "task"),
    (_set(1, "task", "gridworld:0"), 1, "task"),
    (_set(1, "seed", -1), 1, "seed"),
    (_set(1, "seed", 1.5), 1, "seed"),
    (_set(1, "format", "nonsense"), 1, "format"),
    (_set(1, "version", 2), 1, "version"),
    (_set(1, "config", {"frame": "telepathy"}), 1, "config"),
    (lambda lines: lines[:1], 2, "step"),
    (lambda lines: [lines[1], *lines], 1, "format"),  # a step where the header should be
]


def _write(path, lines) -> None:
    path.write_text("".join(json.dumps(line) + "\n" for line in lines))


@pytest.mark.parametrize("tamper, line, field", TAMPERED, ids=[f"line{c[1]}-{c[2]}-{i}" for i, c in enumerate(TAMPERED)])
def test_a_tampered_log_is_refused_naming_its_line_and_field(tmp_path, capsys, logged, tamper, line, field):
    logs, _ = logged
    path = tmp_path / "tampered.jsonl"
    _write(path, tamper(json.loads(json.dumps(logs["grid"]))))
    with pytest.raises(SignalsLogError) as raised:
        read_log(str(path))
    assert (raised.value.line, raised.value.field) == (line, field), str(raised.value)
    assert main(["replay", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"birl-jax replay: error: {path}:{line}: {field}: "), err


def test_a_truncated_line_is_named_by_its_own_number(tmp_path, capsys, logged):
    logs, _ = logged
    path = tmp_path / "cut.jsonl"
    _write(path, logs["grid"])
    text = path.read_text()
    path.write_text(text[:-20])  # the last step cut short (a disk full, a copy interrupted)
    assert main(["replay", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"{path}:{STEPS + 1}: json: bad JSON" in err


def test_a_log_whose_world_file_changed_is_refused(tmp_path, capsys, logged):
    logs, world_file = logged
    path = tmp_path / "session.jsonl"
    _write(path, logs["file"])
    assert read_log(str(path)).world.spec == str(world_file)  # as written, it reads
    saved = dict(np.load(world_file))
    try:
        np.savez(world_file, next_state=saved["next_state"], goals=saved["goals"][::-1])
        assert main(["replay", str(path)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"{path}:1: task: the world {world_file} is not the one of the session" in err[0]
    finally:
        np.savez(world_file, **saved)
