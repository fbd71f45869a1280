"""Sweeps that survive: chunk files, kill and resume, devices, processes, merge."""

import dataclasses
import json
import os
import socket
import subprocess
import sys

import jax
import numpy as np
import pytest

from birl_jax.cli import main
from birl_jax.experiment import RunConfig
from birl_jax.learner import LearnerConfig, StepInfo
from birl_jax.metrics import METRIC_NAMES
from birl_jax.sweep import LOG_NAMES, differing_fields, read_diagnostics, sweep_identity
from birl_jax.tasks import chain
from tests.conftest import kill_after_first_chunk, wait_for_first_chunk

TINY = ["--n-reward", "20", "--reward-moves", "4", "--n-tables", "16", "--n-unknown", "2"]
SWEEP = ["sweep", "--task", "chain", "--profiles", "3", "--strategies", "active,random", "--steps", "40",
         "--seed", "1", "--batch-runs", "2", *TINY]


def _subprocess(args, env_extra=None, **kwargs):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env.update(env_extra or {})
    if "XLA_FLAGS" in env:  # the test's own device count, not conftest's one device
        env.pop("JAX_NUM_CPU_DEVICES", None)
    return subprocess.Popen([sys.executable, "-m", "birl_jax.cli", *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, **kwargs)


def _assert_same_metrics(a_dir, b_dir, conditions=slice(None)):
    a, b = np.load(os.path.join(a_dir, "metrics.npz")), np.load(os.path.join(b_dir, "metrics.npz"))
    assert sorted(a.files) == sorted(b.files) == sorted(METRIC_NAMES)
    for name in METRIC_NAMES:
        np.testing.assert_array_equal(a[name][conditions], b[name], err_msg=name)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One uninterrupted sweep over runs 0..3, on one device, in this process."""
    out = str(tmp_path_factory.mktemp("reference") / "sweep")
    assert main([*SWEEP, "--runs", "4", "--chunk-runs", "2", "--out", out]) == 0
    return out


def test_sweep_writes_chunks_then_the_contract_files(reference):
    chunks = sorted(os.listdir(os.path.join(reference, "chunks")))
    assert chunks == [f"c{c:03d}_r{lo:06d}-{lo + 2:06d}.npz" for c in range(2) for lo in (0, 2)]
    metrics = np.load(os.path.join(reference, "metrics.npz"))
    with np.load(os.path.join(reference, "chunks", "c001_r000002-000004.npz")) as chunk:
        np.testing.assert_array_equal(chunk["run_indices"], [2, 3])
        for name in METRIC_NAMES:
            np.testing.assert_array_equal(chunk[name], metrics[name][1, 2:4])
    config = json.loads(open(os.path.join(reference, "config.json")).read())
    assert config["chunk_runs"] == 2 and config["first_run"] == 0 and config["run_config"]["batch_runs"] == 2
    assert config["resumed"] is False and config["wall_time_s"] > 0
    assert not [name for name in os.listdir(reference) if ".tmp" in name]


def test_chunks_keep_the_logs_and_step_diagnostics(reference):
    """So a run's lock-in can be studied without a rerun: one array per StepInfo field and log part."""
    diagnostics = read_diagnostics(reference)
    finals = ["info_final_profile", "info_final_table", "info_final_task_goal"]  # the run's final belief
    assert sorted(diagnostics) == sorted([*LOG_NAMES, *(f"info_{name}" for name in StepInfo._fields), *finals])
    for name, value in diagnostics.items():
        if name not in finals:
            assert value.shape == (2, 4, 40), name
    assert diagnostics["info_final_table"].shape == (2, 4, 2) and diagnostics["info_final_task_goal"].shape == (2, 4)
    assert np.all((diagnostics["info_final_profile"] >= 1) & (diagnostics["info_final_profile"] <= 8))
    assert not diagnostics["info_impossible"].any()  # epsilon 0.1: every utterance is possible
    assert diagnostics["info_resampled_reward"].dtype == bool
    assert np.all(np.isfinite(diagnostics["info_log_predictive"])) and np.all(diagnostics["info_log_predictive"] < 0)
    assert np.all((diagnostics["info_ess_reward"] >= 1) & (diagnostics["info_ess_reward"] <= 20 + 1e-3))
    for rate in ("accept_reward", "accept_mixture", "accept_tables"):
        assert np.all((diagnostics[f"info_{rate}"] >= 0) & (diagnostics[f"info_{rate}"] <= 1)), rate
    assert np.all((diagnostics["log_states"] >= 0) & (diagnostics["log_states"] < 5))
    with np.load(os.path.join(reference, "chunks", "c001_r000002-000004.npz")) as chunk:
        np.testing.assert_array_equal(chunk["info_ess_reward"], diagnostics["info_ess_reward"][1, 2:4])
    # the same numbers as the runner gives directly
    config = RunConfig(learner=LearnerConfig(n_reward=20, reward_moves=4, n_tables=16, n_unknown=2), steps=40,
                       strategy="random", batch_runs=2)
    from birl_jax.runner import make_runner, run_batch

    _, log, info = run_batch(make_runner(chain(5), config), 1, [2, 3], np.eye(8, dtype=np.float32)[2])
    np.testing.assert_array_equal(info["ess_reward"], diagnostics["info_ess_reward"][1, 2:4])
    np.testing.assert_array_equal(log[1], diagnostics["log_actions"][1, 2:4])


def test_killed_sweep_resumes_to_the_same_metrics(reference, tmp_path, capsys):
    out = str(tmp_path / "killed")
    # Eight chunks of one run (chunking never changes a number); the second needs the random-query
    # program, so a kill right after the first chunk file lands mid-way.
    kill_after_first_chunk(_subprocess([*SWEEP, "--runs", "4", "--chunk-runs", "1", "--out", out]), out)
    chunks = os.path.join(out, "chunks")
    left = [n for n in os.listdir(chunks) if n.endswith(".npz")]
    assert 1 <= len(left) < 8 and not os.path.exists(os.path.join(out, "metrics.npz"))
    with open(os.path.join(chunks, "c001_r000003-000004.npz.tmp999"), "wb") as f:
        f.write(b"half a file")  # what a kill during a write leaves
    assert main([*SWEEP, "--runs", "4", "--chunk-runs", "1", "--out", out]) == 2  # no --resume: refused
    assert "was held by a sweep that did not end (pid" in capsys.readouterr().err  # the dead one's lock, taken
    assert main([*SWEEP, "--runs", "4", "--out", out, "--resume"]) == 0
    assert "did not end" not in capsys.readouterr().err  # released by the refused one
    _assert_same_metrics(reference, out)
    assert not [n for n in os.listdir(chunks) if ".tmp" in n]
    assert json.loads(open(os.path.join(out, "config.json")).read())["resumed"] is True


def test_a_second_writer_is_refused_while_a_sweep_writes(reference, tmp_path, capsys):
    """Two sweeps on one folder at once: the second is refused in one line naming the first's process, and the
    first's results are whole."""
    out = str(tmp_path / "busy")
    first = _subprocess([*SWEEP, "--runs", "4", "--chunk-runs", "1", "--out", out])
    wait_for_first_chunk(first, out)
    assert main([*SWEEP, "--runs", "4", "--chunk-runs", "1", "--out", out, "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"is being written by another sweep (pid {first.pid} on " in err[0], err
    assert first.wait(timeout=300) == 0, first.stdout.read()
    _assert_same_metrics(reference, out)


def test_resume_refuses_another_config_naming_the_fields(reference, tmp_path, capsys):
    out = str(tmp_path / "other")
    assert main([*SWEEP, "--runs", "4", "--chunk-runs", "2", "--out", out, "--resume"]) == 0  # fresh: starts
    capsys.readouterr()
    assert main([*SWEEP, "--runs", "4", "--out", out, "--resume", "--n-reward", "24", "--seed", "2"]) == 2
    err = capsys.readouterr().err
    assert "run_config.learner.n_reward: 20 there, 24 here" in err and "seed: 1 there, 2 here" in err
    assert main([*SWEEP, "--runs", "4", "--out", out, "--resume", "--chunk-runs", "4"]) == 2
    assert "chunk_runs: 2 there, 4 here" in capsys.readouterr().err
    assert main([*SWEEP, "--runs", "4", "--out", out, "--resume"]) == 0  # complete: only reassembles
    _assert_same_metrics(reference, out)


def test_two_devices_give_the_metrics_of_one(reference, tmp_path):
    out = str(tmp_path / "two_devices")
    process = _subprocess([*SWEEP, "--strategies", "active", "--runs", "4", "--chunk-runs", "4", "--out", out],
                          env_extra={"XLA_FLAGS": "--xla_force_host_platform_device_count=2"})
    output, _ = process.communicate(timeout=600)
    assert process.returncode == 0, output
    config = json.loads(open(os.path.join(out, "config.json")).read())
    assert config["devices"] == 2 and config["processes"] == 1
    _assert_same_metrics(reference, out, conditions=slice(0, 1))  # condition 0: active queries


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def test_two_processes_joined_by_jax_distributed(reference, tmp_path):
    out = str(tmp_path / "two_processes")
    address = f"localhost:{_free_port()}"
    processes = [_subprocess([*SWEEP, "--strategies", "active", "--runs", "4", "--chunk-runs", "4", "--out", out,
                              "--coordinator", address,
                              "--num-processes", "2", "--process-id", str(i)]) for i in range(2)]
    outputs = [p.communicate(timeout=600)[0] for p in processes]
    assert [p.returncode for p in processes] == [0, 0], outputs
    chunks = sorted(os.listdir(os.path.join(out, "chunks")))
    # each process wrote the runs its device computed
    assert chunks == ["c000_r000000-000002.npz", "c000_r000002-000004.npz"]
    config = json.loads(open(os.path.join(out, "config.json")).read())
    assert config["devices"] == 2 and config["processes"] == 2
    _assert_same_metrics(reference, out, conditions=slice(0, 1))


def _copy_as(source, target, **changes):
    """A finished sweep folder whose config.json differs from ``source``'s by ``changes`` (no work)."""
    import shutil

    shutil.copytree(source, target)
    path = os.path.join(target, "config.json")
    config = json.loads(open(path).read())
    config.update(changes)
    with open(path, "w") as f:
        json.dump(config, f)
    return target


def test_merge_of_disjoint_run_ranges_equals_one_sweep(reference, tmp_path, capsys):
    first, second, merged = (str(tmp_path / name) for name in ("first", "second", "merged"))
    active = [*SWEEP, "--strategies", "active", "--chunk-runs", "2"]  # the reference's program: no compilation
    assert main([*active, "--runs", "1", "--out", first]) == 0
    assert main([*active, "--runs", "3", "--first-run", "1", "--out", second]) == 0
    capsys.readouterr()
    assert main(["merge", second, first, "--out", merged]) == 0
    assert f"wrote {merged}/metrics.npz (1 condition x 4 runs 0..3 x 41 steps)" in capsys.readouterr().out
    _assert_same_metrics(reference, merged, conditions=slice(0, 1))  # condition 0: profile 3, active
    config = json.loads(open(os.path.join(merged, "config.json")).read())
    assert (config["first_run"], config["runs"]) == (0, 4) and config["merged_from"] == [first, second]
    assert json.loads(open(os.path.join(merged, "conditions.json")).read()) == [{"profile": 3, "strategy": "active",
                                                                               "known": []}]
    capsys.readouterr()
    for changes, message in [({"first_run": 0}, "run ranges overlap: "),
                             ({"first_run": 2}, "run ranges leave a gap: "),
                             ({"seed": 7}, "seed: 1 there, 7 here"),
                             ({"run_config": {**config["run_config"], "batch_runs": 1}},
                              "run_config.batch_runs: 2 there, 1 here")]:
        other = _copy_as(second, str(tmp_path / f"other{len(os.listdir(tmp_path))}"), **changes)
        assert main(["merge", first, other, "--out", str(tmp_path / "never")]) == 2
        assert message in capsys.readouterr().err
    assert main(["merge", first, str(tmp_path / "nothing"), "--out", str(tmp_path / "never")]) == 2
    assert "not a finished sweep" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "never")


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--first-run", "-1"], "--first-run: must be an integer >= 0"),
        (["--chunk-runs", "0"], "--chunk-runs: must be an integer >= 1"),
        (["--batch-runs", "0"], "--batch-runs must be an integer >= 1"),
        (["--profiles", "3,3"], "--profiles: each value at most once"),
        (["--coordinator", "localhost:1"], "--coordinator, --num-processes and --process-id: give all three"),
    ],
)
def test_bad_sweep_options_are_named_before_any_work(extra, message, tmp_path, capsys):
    out = tmp_path / "x"
    assert main([*SWEEP, "--runs", "2", "--out", str(out), *extra]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_differing_fields_paths():
    a = {"seed": 0, "run_config": {"learner": {"n_reward": 5, "eta": 1.0}}, "x": [1, 2]}
    b = {"seed": 0, "run_config": {"learner": {"n_reward": 6, "eta": 1.0}}, "x": [1, 3], "y": 1}
    assert differing_fields(a, b) == ["run_config.learner.n_reward", "x", "y"]
    assert differing_fields(a, a) == []
    assert sweep_identity({"seed": 1, "wall_time_s": 3.0, "chunk_runs": 8, "devices": 2}) == {"seed": 1}


def test_a_stored_run_config_reads_back():
    """``config_from_description`` inverts ``describe``, through JSON as config.json stores it: with a vocabulary
    of its own, a known table and ``known``, and with the defaults."""
    from birl_jax.experiment import config_from_description, describe
    from birl_jax.language import Vocabulary

    task = chain(5)
    vocabulary = Vocabulary.from_pairs([("left", "left"), ("right", "right"), ("stay", "stay"), ("ok", "CORRECT"),
                                        ("error", "WRONG"), ("", "NONE"), ("ba", None)], task.action_names)
    custom = RunConfig(learner=LearnerConfig(n_reward=30, vocabulary=vocabulary, known_table=(3,)), steps=12,
                       strategy="random", known=("words",), batch_runs=2)
    for config in (custom, RunConfig()):
        stored = json.loads(json.dumps(describe(config)))
        assert config_from_description(task, stored) == config
        assert describe(config_from_description(task, stored)) == stored
    # a config.json written before LearnerConfig.warm_start was removed (always false) reads back, and compares
    # equal for --resume and merge; a true one is refused, named
    from birl_jax.sweep import SweepError, sweep_identity

    older = {**stored, "learner": {**stored["learner"], "warm_start": False}}
    assert config_from_description(task, older) == RunConfig()
    assert sweep_identity({"run_config": older}) == sweep_identity({"run_config": stored})
    with pytest.raises(SweepError, match="warm_start true"):
        sweep_identity({"run_config": {**stored, "learner": {**stored["learner"], "warm_start": True}}})
    # one written before the rejuvenation fields reads back as the learner that wrote it (every move at every
    # step), not as today's default, and so differs from today's default for --resume and merge
    before = {key: value for key, value in stored["learner"].items() if not key.startswith("rejuvenation")}
    old_learner = config_from_description(task, {**stored, "learner": before}).learner
    assert (old_learner.rejuvenation, old_learner.rejuvenation_warmup) == ("fixed", 0)
    assert sweep_identity({"run_config": {**stored, "learner": before}}) != sweep_identity({"run_config": stored})
    fixed = json.loads(json.dumps(describe(RunConfig(learner=LearnerConfig(rejuvenation="fixed",
                                                                            rejuvenation_warmup=0)))))
    assert sweep_identity({"run_config": {**stored, "learner": before}}) == sweep_identity({"run_config": fixed})


def test_rerun_reproduces_then_varies_a_sweep(reference, capsys):
    """birl-jax rerun: chosen runs rerun as they were come back bit-identical (exit 0); with a learner field
    changed they run under it; a field that is not one is refused, naming the allowed ones."""
    assert main(["rerun", reference, "--runs", "1:1,3", "0:2"]) == 0
    out = capsys.readouterr().out
    assert out.count("bit-identical to the sweep") == 2 and "learner changes: none" in out
    # two runs per program, as the reference's chunks: the changed learner's is the one program compiled here
    assert main(["rerun", reference, "--runs", "1:2-3", "--set", "prior_proposals=0.5", "--json"]) == 0
    records = json.loads(capsys.readouterr().out)
    assert records["set"] == {"prior_proposals": 0.5} and [r["run"] for r in records["records"]] == [2, 3]
    assert main(["rerun", reference, "--runs", "1:1", "--set", "n_particles=3"]) == 2
    assert "n_particles not a learner field; allowed:" in capsys.readouterr().err
    assert main(["rerun", reference, "--runs", "1:1", "--set", "prior_proposals=2"]) == 2
    assert "--set: LearnerConfig.prior_proposals must be in [0, 1], got 2" in capsys.readouterr().err
    assert main(["rerun", reference, "--runs", "1:9"]) == 2
    assert "runs [9] are not in 0..3" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["rerun", reference, "--runs", "1:x"])
    assert "is not C:R,R,..." in capsys.readouterr().err


def test_another_learner_family_runs_through_the_same_sweep_resume_and_summary(tmp_path, capsys):
    """The runner's interface (birl_jax.runner docstring): any pure ``one_run(key_data, mixture) -> (metrics,
    log, info)`` goes through ``run_sweep``, its chunks, ``--resume`` and ``summary`` unchanged."""
    import jax.numpy as jnp

    from birl_jax.metrics import METRIC_NAMES
    from birl_jax.runner import runner_of
    from birl_jax.sweep import run_sweep

    steps = 6

    def one_run(key_data, mixture):  # a 'learner' whose policy loss halves each step, from a per-run start
        start = 1.0 + jax.random.uniform(jax.random.wrap_key_data(key_data))
        loss = start * 0.5 ** jnp.arange(steps + 1, dtype=jnp.float32)
        metrics = {name: loss if name == "policy_loss" else jnp.full(steps + 1, mixture[2]) for name in METRIC_NAMES}
        return metrics, tuple(jnp.zeros(steps, jnp.int32) for _ in range(3)), {}

    def make_runners(task, config, strategies):
        return {s: runner_of(one_run, dataclasses.replace(config, strategy=s), batch_runs=2) for s in strategies}

    config = RunConfig(learner=LearnerConfig(n_reward=4, n_tables=4, n_unknown=1), steps=steps, batch_runs=2)
    out = str(tmp_path / "family")
    metrics, conditions = run_sweep(chain(5), config, [3], ["random"], runs=4, seed=0, out=out, chunk_runs=2,
                                    make_runners=make_runners)
    assert metrics["policy_loss"].shape == (1, 4, steps + 1) and np.all(metrics["true_profile_weight"] == 1.0)
    np.testing.assert_allclose(metrics["policy_loss"][0, :, 1], metrics["policy_loss"][0, :, 0] / 2)
    os.remove(os.path.join(out, "chunks", sorted(os.listdir(os.path.join(out, "chunks")))[0]))
    again, _ = run_sweep(chain(5), config, [3], ["random"], runs=4, seed=0, out=out, resume=True,
                         make_runners=make_runners)
    np.testing.assert_array_equal(again["policy_loss"], metrics["policy_loss"])
    assert main(["summary", out, "--json"]) == 0
    row = json.loads(capsys.readouterr().out)["conditions"][0]
    assert row["runs"] == 4 and row["solved"]["6"] == 0.0


def test_a_running_sweep_reads_and_summarises_as_its_complete_runs(reference, tmp_path, capsys):
    """sweep.read_partial: before metrics.npz is assembled, the runs with a chunk file in every condition, equal
    to the finished sweep's rows; summary says it is summarising a running sweep."""
    import shutil

    from birl_jax.sweep import read_partial

    running = str(tmp_path / "running")
    shutil.copytree(reference, running)
    for name in ("metrics.npz", "conditions.json"):
        os.remove(os.path.join(running, name))
    os.remove(os.path.join(running, "chunks", "c001_r000002-000004.npz"))  # condition 1 lacks runs 2 and 3
    metrics, conditions, _, runs = read_partial(running)
    finished, stored, _, all_runs = read_partial(reference)
    assert list(runs) == [0, 1] and list(all_runs) == [0, 1, 2, 3] and conditions == stored
    for name in METRIC_NAMES:
        np.testing.assert_array_equal(metrics[name], finished[name][:, :2], err_msg=name)
    assert main(["summary", running, "--json"]) == 0
    captured = capsys.readouterr()
    assert "still running: 2 of 4 runs complete" in captured.err
    assert json.loads(captured.out)["conditions"][0]["runs"] == 2
    for name in os.listdir(os.path.join(running, "chunks")):
        os.remove(os.path.join(running, "chunks", name))
    assert main(["summary", running]) == 2
    assert "no run complete in every condition yet" in capsys.readouterr().err




def test_a_sweep_written_before_sweeps_named_their_kind_resumes(reference, tmp_path):
    """A particle sweep's config.json from before ``kind`` and ``conditions`` were written reads as the particle
    family's and resumes to the same metrics (``sweep_identity`` fills both in)."""
    import shutil

    old = str(tmp_path / "old")
    shutil.copytree(reference, old)
    path = os.path.join(old, "config.json")
    config = json.loads(open(path).read())
    assert config["kind"] == "particle" and config["conditions"][1] == {"profile": 3, "strategy": "random",
                                                                          "known": []}
    del config["kind"], config["conditions"]
    with open(path, "w") as f:
        json.dump(config, f)
    os.remove(os.path.join(old, "metrics.npz"))
    os.remove(os.path.join(old, "chunks", "c001_r000002-000004.npz"))
    from birl_jax.families import PARTICLE, family_of

    assert family_of(old) is PARTICLE
    assert main([*SWEEP, "--runs", "4", "--out", old, "--resume"]) == 0
    _assert_same_metrics(reference, old)
