"""Signal sessions: the dispatcher, batches, calibration, targets and label propagation, signal sets; and the
run / sweep / summary / plot commands on world tasks (in-process, tiny sizes)."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birl_jax.cli import main
from birl_jax.runner import run_batch
from birl_jax.signals import datasets, decoder
from birl_jax.signals.session import SIGNAL_METRICS, SignalsConfig, _power_term, make_signals_run
from birl_jax.signals.sweep import signals_runner
from birl_jax.signals.worlds import gridworld

EASY = "synthetic:d=2,quality=0.99-1.0"


@pytest.fixture(scope="module")
def easy():
    return datasets.load_signals(EASY, 2)


def test_synthetic_sets_have_the_asked_quality():
    # 0.5-0.55: below what the classes' covariances alone give, so their covariances are drawn together
    for quality, meanings in (((0.9, 1.0), 2), ((0.7, 0.8), 2), ((0.9, 1.0), 4), ((0.5, 0.55), 2), ((0.5, 0.55), 4)):
        spec = f"synthetic:d=2,quality={quality[0]}-{quality[1]},n=60,seed=1"
        data = datasets.load_signals(spec, meanings)
        assert data.signals.shape == (60 * meanings, 2)
        assert quality[0] <= datasets.cross_validated_accuracy(data, meanings) <= quality[1]


def test_a_quality_range_replaces_the_spec_s_own():
    assert datasets.with_quality("synthetic:d=3,n=50", "0.5-0.55") == "synthetic:d=3,quality=0.5-0.55,n=50,seed=0"
    with pytest.raises(datasets.SignalsError, match="quality must be a range"):
        datasets.with_quality("synthetic:d=2", "0.6-0.5")


def test_a_quality_sweep_has_one_condition_per_range_and_plots_the_curve(tmp_path, capsys):
    out = tmp_path / "quality"
    args = ["sweep", "--task", "gridworld:3", "--signals", "synthetic:d=2,n=40", "--qualities", "0.5-0.55,0.9-1.0",
            "--calibrations", "0,10", "--planners", "epsilon-greedy", "--runs", "2", "--steps", "20", "--out",
            str(out)]
    assert main(args) == 0
    conditions = json.loads((out / "conditions.json").read_text())
    assert [(c["signals"], c["calibration"]) for c in conditions] == [
        ("synthetic:d=2,quality=0.5-0.55,n=40,seed=0", 0), ("synthetic:d=2,quality=0.5-0.55,n=40,seed=0", 10),
        ("synthetic:d=2,quality=0.9-1,n=40,seed=0", 0), ("synthetic:d=2,quality=0.9-1,n=40,seed=0", 10)]
    capsys.readouterr()
    assert main(["summary", str(out)]) == 0 and "quality 0.5-0.55: epsilon-greedy" in capsys.readouterr().out
    assert main(["plot", str(out), "--out", str(tmp_path / "curve.png")]) == 0
    assert (tmp_path / "curve.png").stat().st_size > 1000
    recorded = tmp_path / "recorded.npz"
    np.savez(recorded, X=np.random.default_rng(0).normal(size=(20, 2)), Y=np.repeat([1, 2], 10))
    assert main([*args[:4], str(recorded), *args[5:-1], str(tmp_path / "file")]) == 2  # a recording has no quality
    assert "--qualities: needs --signals synthetic" in capsys.readouterr().err
    assert main(["sweep", "--task", "gridworld:3", "--signals", "synthetic:d=2", "--qualities", "0.7-0.6",
                 "--runs", "1", "--steps", "5", "--out", str(tmp_path / "bad")]) == 2
    assert "--qualities" in capsys.readouterr().err


@pytest.mark.parametrize("arrays, message", [
    ({"X": np.zeros((20, 2)), "Y": np.repeat([1, 3], 10)}, "labels \\[1, 3\\] do not fit the frame's 2 meanings"),
    ({"X": np.zeros((20, 2)), "Y": np.repeat([1, 2], 9)}, "X must be \\[n, d\\] and Y \\[n\\]"),
    ({"X": np.full((20, 2), np.nan), "Y": np.repeat([1, 2], 10)}, "NaN"),
    ({"X": np.full((20, 2), 1e38), "Y": np.repeat([1, 2], 10)}, "within \\+-1e\\+12 .* X\\[0, 0\\] is 1e\\+38"),
    ({"X": np.zeros((20, 2)) + 1j, "Y": np.repeat([1, 2], 10)}, "X must hold real numbers, got complex128"),
    ({"X": np.zeros((20, 2), bool), "Y": np.repeat([1, 2], 10)}, "X must hold real numbers, got bool"),
    ({"X": np.full((20, 2), "1"), "Y": np.repeat([1, 2], 10)}, "X must hold real numbers"),
    ({"X": np.zeros((20, 0)), "Y": np.repeat([1, 2], 10)}, "at least one feature"),
    ({"X": np.zeros((20, 2)), "Y": np.repeat([1.0, 1.5], 10)}, "Y must hold integer labels 1..2, got float64"),
    ({"X": np.zeros((20, 2)), "Y": np.repeat(["1", "2"], 10)}, "Y must hold integer labels"),
    ({"X": np.zeros((6, 2)), "Y": np.asarray([1, 1, 1, 1, 1, 2])}, "too few signals"),
    ({"X": np.zeros((20, 2))}, "no Y array"),
])
def test_bad_signal_files_are_refused_in_one_line(tmp_path, capsys, arrays, message):
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(datasets.SignalsError, match=message):
        datasets.load_signals(str(path), 2)
    assert main(["run", "--task", "gridworld:3", "--signals", str(path), "--steps", "5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--signals" in err[0]


def test_signals_are_drawn_without_replacement_then_cycled():
    rng = np.random.default_rng(0)
    data = datasets.check_signals(rng.normal(size=(10, 2)), np.repeat([1, 2], 5), 2, "five each")
    config = SignalsConfig(signals="x", steps=40, planner="random", confidence=1.0)
    _, (_, _, rows), info = jax.jit(make_signals_run(gridworld(3), data, config))(
        jax.random.key_data(jax.random.key(3)))
    rows, meanings = np.asarray(rows), np.asarray(info["meanings"])
    assert np.all(data.meanings[rows] == meanings)
    for c in range(2):
        sent = rows[meanings == c]
        for start in range(0, len(sent) - 4, 5):  # each block of 5 is a permutation of the class, the same one
            assert sorted(sent[start:start + 5]) == sorted(np.flatnonzero(data.meanings == c))
            assert np.all(sent[start:start + 5] == sent[:5])


@pytest.mark.parametrize("labels", ["prior", "sampled"])
def test_a_run_is_the_same_alone_and_in_a_batch(easy, labels):
    config = SignalsConfig(signals=EASY, steps=30, batch_runs=2, labels=labels, label_particles=4)
    runner = signals_runner(gridworld(3), easy, config)
    alone = run_batch(runner, 5, [3])
    batch = run_batch(runner, 5, np.arange(6))
    for name in SIGNAL_METRICS:
        np.testing.assert_array_equal(alone.metrics[name][0], batch.metrics[name][3])
    np.testing.assert_array_equal(alone.log[2][0], batch.log[2][3])


@pytest.mark.parametrize("labels", ["prior", "sampled"])
def test_targets_are_reached_and_labels_propagated(easy, labels):
    config = SignalsConfig(signals=EASY, steps=150, labels=labels, label_particles=4)
    metrics, _, info = jax.jit(make_signals_run(gridworld(3), easy, config))(jax.random.key_data(jax.random.key(0)))
    right, wrong = np.asarray(metrics["tasks_right"]), np.asarray(metrics["tasks_wrong"])
    reached = np.asarray(info["reached"])
    assert right[-1] >= 3 and wrong[-1] == 0  # separable signals: many tasks, none wrong
    assert np.all(np.diff(right) == (reached == 1)) and np.all(np.diff(wrong) == (reached == -1))
    targets = np.asarray(info["target"])
    after = np.flatnonzero(reached)[:-1] + 1
    assert np.all(targets[after] != targets[after - 1])  # a new target after each task
    assert np.asarray(metrics["confident"])[np.flatnonzero(reached) + 1].all()


def test_the_calibration_decoder_is_fixed(easy):
    config = SignalsConfig(signals=EASY, steps=60, calibration=20)
    metrics, (states, _, rows), info = jax.jit(make_signals_run(gridworld(3), easy, config))(
        jax.random.key_data(jax.random.key(1)))
    assert np.all(np.asarray(rows)[:20] == -1) and np.all(np.asarray(rows)[20:] >= 0)
    assert np.all(np.asarray(metrics["tasks_right"])[:21] == 0)
    assert np.asarray(metrics["tasks_right"])[-1] >= 1  # a good fixed decoder still teaches


def test_power_term_by_hand():
    stats = decoder.fit_stats(jnp.asarray([[1.0, 0.0], [0.0, 1.0], [2.0, 2.0]]),
                              jnp.asarray([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]]))
    stats = decoder.Stats(*(x[None] for x in stats))
    assert float(_power_term(stats)[0]) == pytest.approx(np.log(8.0 / 1.0), rel=1e-5)
    with pytest.raises(ValueError, match="--frame feedback"):
        SignalsConfig(signals=EASY, frame="guidance", power_prior=True)


def test_config_errors_name_the_field():
    for fields, message in (({"frame": "speech"}, "frame must be one of feedback, guidance"),
                            ({"calibration": 500, "steps": 500}, "calibration must be an integer in 0..499"),
                            ({"likelihood": "exact"}, "likelihood must be one of matching, simple, model")):
        with pytest.raises(ValueError, match=message):
            SignalsConfig(signals=EASY, **fields)


def test_run_and_sweep_commands(tmp_path, capsys):
    # 30 steps, as the sweep below and the logged session: the same length shares programs (persistent cache)
    assert main(["run", "--task", "gridworld:3", "--signals", EASY, "--steps", "30", "--print-every", "15",
                 "--plot", str(tmp_path / "run.png")]) == 0
    out = capsys.readouterr().out
    assert [int(line.split()[0]) for line in out.splitlines() if line.strip()[:1].isdigit()] == [0, 15, 30]
    assert (tmp_path / "run.png").stat().st_size > 1000
    assert main(["run", "--task", "gridworld:3", "--signals", EASY, "--strategy", "active"]) == 2
    assert "--strategy: a world task's robot is driven by --planner" in capsys.readouterr().err
    assert main(["run", "--task", "gridworld:3", "--signals", EASY, "--planner", "teleport"]) == 2
    assert "planner must be one of random, greedy, epsilon-greedy" in capsys.readouterr().err

    out = tmp_path / "runs" / "sweep"  # the folders made, as mkdir -p would
    args = ["sweep", "--task", "gridworld:3", "--signals", EASY, "--runs", "3", "--steps", "30", "--chunk-runs", "2",
            "--likelihoods", "matching,simple", "--out", str(out)]
    assert main(args) == 0
    metrics = np.load(out / "metrics.npz")
    for name in ("tasks_right", "tasks_wrong", "decoder_accuracy"):
        assert metrics[name].shape == (2, 3, 31)
    conditions = json.loads((out / "conditions.json").read_text())
    assert [(c["planner"], c["calibration"], c["likelihood"]) for c in conditions] == \
        [("signal-and-goal", 0, "matching"), ("signal-and-goal", 0, "simple")]  # the default planner
    first = {name: metrics[name] for name in metrics.files}
    for chunk in (out / "chunks").glob("*_r000002-000003.npz"):  # killed before its last run range, resumed
        chunk.unlink()
    (out / "metrics.npz").unlink()
    capsys.readouterr()
    assert main(["summary", str(out), "--json"]) == 0  # a sweep still running: its runs complete in every condition
    captured = capsys.readouterr()
    assert "still running: 2 of 3 runs" in captured.err
    assert [row["runs"] for row in json.loads(captured.out)["conditions"]] == [2, 2]
    assert main(args) == 2 and "--resume" in capsys.readouterr().err
    assert main([*args, "--resume"]) == 0
    resumed = np.load(out / "metrics.npz")
    for name, value in first.items():
        np.testing.assert_array_equal(resumed[name], value)
    capsys.readouterr()
    assert main(["summary", str(out), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["conditions"]
    assert len(rows) == 2 and set(rows[0]) >= {"first_target", "tasks_right", "tasks_wrong", "wrong_total"}
    assert rows[0]["first_target"]["right"] <= rows[0]["first_target"]["reached"] <= 3
    assert main(["summary", str(out)]) == 0 and "first target" in capsys.readouterr().out
    assert main(["plot", str(out), "--out", str(tmp_path / "figures" / "sweep.png")]) == 0
    assert (tmp_path / "figures" / "sweep.png").stat().st_size > 1000


def test_a_logged_session_replays_to_the_run_s_posterior(tmp_path, capsys, easy):
    log = tmp_path / "logs" / "today" / "session.jsonl"  # its folders made, as mkdir -p would
    run = ["run", "--task", "gridworld:3", "--signals", EASY, "--steps", "30", "--log", str(log)]
    assert main(run) == 0
    written = log.read_text()
    assert main(run) == 2  # never overwritten
    assert f"--log: {log} exists; a session log is never overwritten" in capsys.readouterr().err
    assert log.read_text() == written
    lines = log.read_text().splitlines()
    assert json.loads(lines[0])["format"] == "birl_jax.signals.session" and len(lines) == 31
    step = json.loads(lines[5])
    assert len(step["signal"]) == 2 and {"state", "action", "meaning", "target"} <= set(step)
    capsys.readouterr()
    assert main(["replay", str(log), "--json"]) == 0
    replayed = json.loads(capsys.readouterr().out)
    run = run_batch(signals_runner(gridworld(3), easy, SignalsConfig(signals=EASY, steps=30)), 0, [0])
    np.testing.assert_array_equal(np.asarray(replayed["log_lik"], np.float32), run.info["final_log_lik"][0])
    assert replayed["tasks_right"] == run.metrics["tasks_right"][0, -1]
    assert abs(sum(replayed["posterior"]) - 1) < 1e-5
    assert main(["run", "--task", "chain", "--steps", "5", "--log", str(log)]) == 2
    assert "--log: only a world task" in capsys.readouterr().err


def test_resume_refuses_a_signal_file_changed_on_disk(tmp_path, capsys, easy):
    """The sweep stores its inputs' content digests: a resume with the same file goes on, one after the file at
    the same path changed is refused in one line naming it (its runs would mix two datasets)."""
    recorded = tmp_path / "recorded.npz"
    np.savez(recorded, X=easy.signals, Y=easy.meanings + 1)
    out = tmp_path / "sweep"
    args = ["sweep", "--task", "gridworld:3", "--signals", str(recorded), "--runs", "2", "--steps", "20",
            "--out", str(out)]
    assert main(args) == 0
    inputs = json.loads((out / "config.json").read_text())["inputs"]
    assert sorted(inputs) == sorted(["gridworld:3", str(recorded)]) and all(len(d) == 64 for d in inputs.values())
    assert main([*args, "--resume"]) == 0
    capsys.readouterr()
    np.savez(recorded, X=easy.signals[::-1], Y=easy.meanings[::-1] + 1)  # another recording, the same path
    assert main([*args, "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--resume: {recorded} changed since the sweep in {out} began" in err[0], err


def _truncated(chunk) -> None:
    chunk.write_bytes(chunk.read_bytes()[:100])  # a disk full, a copy cut short


def _with_objects(chunk) -> None:
    arrays = dict(np.load(chunk))
    arrays["tasks_right"] = np.asarray([object(), 1], dtype=object)  # np.savez pickles it: never loaded
    np.savez(chunk, **arrays)


@pytest.mark.parametrize("damage", [_truncated, _with_objects])
def test_a_damaged_chunk_is_set_aside_and_redone(tmp_path, capsys, damage):
    out = tmp_path / "sweep"
    args = ["sweep", "--task", "gridworld:3", "--signals", EASY, "--runs", "4", "--steps", "20", "--chunk-runs", "2",
            "--out", str(out)]
    assert main(args) == 0
    first = dict(np.load(out / "metrics.npz"))
    chunk = sorted((out / "chunks").glob("*.npz"))[0]
    damage(chunk)
    (out / "metrics.npz").write_bytes(b"PK not a zip")
    capsys.readouterr()
    assert main(["summary", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "damaged" in err[0]
    assert main([*args, "--resume"]) == 0
    assert "is damaged" in capsys.readouterr().err
    assert (out / "chunks" / f"{chunk.name}.damaged").exists()  # kept, not deleted
    for name, value in np.load(out / "metrics.npz").items():
        np.testing.assert_array_equal(value, first[name])


def test_merge_never_overwrites_and_disagreeing_files_are_named(tmp_path, capsys):
    base = ["sweep", "--task", "gridworld:3", "--signals", EASY, "--runs", "2", "--steps", "10"]
    assert main([*base, "--out", str(tmp_path / "a")]) == 0
    assert main([*base, "--first-run", "2", "--out", str(tmp_path / "b")]) == 0
    capsys.readouterr()
    assert main(["merge", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "a")]) == 2
    assert "is one of the sweeps merged" in capsys.readouterr().err
    assert main(["merge", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "b")]) == 2
    assert main(["merge", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "ab")]) == 0
    assert main([*base, "--runs", "4", "--out", str(tmp_path / "whole")]) == 0
    for name, value in np.load(tmp_path / "whole" / "metrics.npz").items():  # a merge is the sweep over both ranges
        np.testing.assert_array_equal(np.load(tmp_path / "ab" / "metrics.npz")[name], value)
    conditions = tmp_path / "a" / "conditions.json"
    conditions.write_text(json.dumps(json.loads(conditions.read_text()) * 2))
    capsys.readouterr()
    assert main(["summary", str(tmp_path / "a")]) == 2
    assert "conditions.json lists 2 conditions but metrics.npz holds 1" in capsys.readouterr().err


def test_a_posterior_that_is_not_a_probability_is_refused_naming_the_signals():
    from types import SimpleNamespace

    from birl_jax.cli.options import UsageError
    from birl_jax.cli.signals import check_outputs

    good = SimpleNamespace(info={"final_log_lik": np.zeros((1, 4))}, metrics={"target_posterior": np.full((1, 3), .25)})
    check_outputs(good, "x.npz")
    for info, posterior in ((np.asarray([[0.0, np.nan, 0, 0]]), np.full((1, 3), .25)),
                            (np.zeros((1, 4)), np.asarray([[0.25, np.nan, 0.25]])),
                            (np.zeros((1, 4)), np.asarray([[0.25, 1.5, 0.25]]))):
        with pytest.raises(UsageError, match="--signals: x.npz: the session's posterior is not a probability"):
            check_outputs(SimpleNamespace(info={"final_log_lik": info}, metrics={"target_posterior": posterior}),
                          "x.npz")
