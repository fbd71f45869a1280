"""Session logs: round trips, and one clear error per kind of malformed log."""

import json

import jax
import pytest

from birl_jax.language import default_vocabulary
from birl_jax.session import Session, SessionLogError, read_session, simulate_session, write_session
from birl_jax.tasks import chain, object_collecting
from birl_jax.teacher import pure_mixture


def _header(**overrides):
    task = chain(5)
    vocab, _ = default_vocabulary(task.action_names, 2)
    header = {
        "format": "birl-session/1",
        "task": {"name": "chain", "n": 5},
        "vocabulary": [{"utterance": u, "meaning": m} for u, m in vocab.pairs()],
        "epsilon": 0.1,
        "eta": None,
    }
    header.update(overrides)
    return header


def _write(tmp_path, header, steps, name="log.jsonl"):
    path = tmp_path / name
    lines = [header if isinstance(header, str) else json.dumps(header)]
    lines += [s if isinstance(s, str) else json.dumps(s) for s in steps]
    path.write_text("\n".join(lines) + "\n")
    return path


GOOD_STEP = {"state": 2, "action": "left", "utterance": "ba"}


def test_simulated_round_trip(tmp_path):
    for task in (chain(5), object_collecting(size=3, n_classes=2)):
        vocab, table = default_vocabulary(task.action_names, 3)
        session = simulate_session(task, vocab, table, pure_mixture(5), steps=25, rng_key=jax.random.key(0))
        path = tmp_path / f"{task.name}.jsonl"
        write_session(path, session)
        again = read_session(path)
        assert again == session
        assert again.truth["profile"] == 5 and again.num_steps == 25
        write_session(tmp_path / "again.jsonl", again)
        assert (tmp_path / "again.jsonl").read_text() == path.read_text()


def test_reads_hand_written_log(tmp_path):
    path = _write(tmp_path, _header(truth={"hypothesis": "3", "profile": 3, "meanings": {"ba": "left"}}),
                  [GOOD_STEP, {"state": 0, "action": "right", "utterance": ""}, ""])
    session = read_session(path)
    assert isinstance(session, Session)
    assert session.states.tolist() == [2, 0] and session.actions.tolist() == [0, 1]
    assert session.utterances.tolist() == [session.vocabulary.index("ba"), session.vocabulary.index("")]
    assert session.eta is None
    header = _header()
    del header["eta"]
    assert read_session(_write(tmp_path, header, [], "no_eta.jsonl")).eta is None


@pytest.mark.parametrize(
    "header, steps, line, field, message",
    [
        (_header(task={"name": "maze"}), [], 1, "task", "unknown task name 'maze'"),
        (_header(task={"name": "chain", "n": 5, "depth": 2}), [], 1, "task", "unknown parameter"),
        (_header(format="birl-session/9"), [], 1, "format", "birl-session/1"),
        (_header(epsilon=1.5), [], 1, "epsilon", "in \\[0, 1\\]"),
        (_header(eta=-1), [], 1, "eta", "null"),
        (_header(vocabulary=[{"utterance": "ok", "meaning": "GREAT"}]), [], 1, "vocabulary", "'GREAT'"),
        (_header(vocabulary=[{"utterance": 3, "meaning": None}]), [], 1, "vocabulary\\[0\\].utterance", "string"),
        (_header(truth={"profile": 9}), [], 1, "truth.profile", "1..8"),
        (_header(truth={"hypothesis": "x"}), [], 1, "truth.hypothesis", "goal state"),
        (_header(truth={"meanings": {"ok": "left"}}), [], 1, "truth.meanings.ok", "unknown utterance"),
        ("{not json", [], 1, "json", "bad JSON"),
        ("[1, 2]", [], 1, "header", "JSON object"),
        (_header(), [GOOD_STEP, {"state": 5, "action": "left", "utterance": "ba"}], 3, "state", "out of range \\[0, 5\\)"),
        (_header(), [{"state": "2", "action": "left", "utterance": "ba"}], 2, "state", "integer"),
        (_header(), [{"state": 1, "action": "jump", "utterance": "ba"}], 2, "action", "unknown action 'jump'; allowed: left, right, stay"),
        (_header(), [{"state": 1, "action": "left", "utterance": "hello"}], 2, "utterance", "unknown utterance 'hello'"),
        (_header(), [{"state": 1, "action": "left"}], 2, "utterance", "missing"),
        (_header(), [GOOD_STEP, "{\"state\": 1,"], 3, "json", "bad JSON"),
    ],
)
def test_malformed_logs_name_file_line_and_field(tmp_path, header, steps, line, field, message):
    path = _write(tmp_path, header, steps)
    with pytest.raises(SessionLogError, match=message) as info:
        read_session(path)
    assert info.value.line == line
    assert info.value.field.replace("\\", "") == field.replace("\\", "")
    assert str(info.value).startswith(f"{path}:{line}: ")


def test_empty_and_missing_files(tmp_path):
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    with pytest.raises(SessionLogError, match="empty"):
        read_session(empty)
    with pytest.raises(SessionLogError, match="file"):
        read_session(tmp_path / "missing.jsonl")


def test_logs_that_are_not_utf8_or_nested_too_deep_are_named(tmp_path):
    from birl_jax.session import SessionLogError, read_session

    binary = tmp_path / "binary.jsonl"
    binary.write_bytes(b'{"a": 1}\n\xff\xfe')
    with pytest.raises(SessionLogError, match=r"binary.jsonl:2: file: not UTF-8"):
        read_session(binary)
    deep = tmp_path / "deep.jsonl"
    deep.write_text("[" * 100_000 + "]" * 100_000 + "\n")
    with pytest.raises(SessionLogError, match=r"deep.jsonl:1: json: JSON nested too deep"):
        read_session(deep)
