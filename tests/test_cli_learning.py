"""birl-jax run, sweep and replay --method particles, in-process at tiny sizes."""

import json
import shutil
import zipfile

import numpy as np
import pytest

from birl_jax.cli import main
from birl_jax.metrics import METRIC_NAMES

TINY = ["--n-reward", "20", "--reward-moves", "4", "--n-tables", "16", "--n-unknown", "2"]
# The chain runs below share this length: a run's program is compiled for its number of steps, and runs of one
# length (and strategy) share one program, compiled once for the whole suite (the persistent cache); the bench's
# test (tests/test_bench.py) times this one too.
STEPS = ["--steps", "10"]


def test_run_prints_metrics_and_writes_a_plot(tmp_path, capsys):
    plot = tmp_path / "run.png"
    # the notebook's tiny run (tests/test_notebook.py): the two share their program
    assert main(["run", "--task", "object_collecting", "--size", "2", "--profile", "3", "--steps", "6",
                 "--print-every", "3", "--plot", str(plot), "--n-reward", "20", "--n-unknown", "2"]) == 0
    out = capsys.readouterr().out
    lines = [line.split() for line in out.splitlines() if line.strip()[:1].isdigit()]
    assert [int(line[0]) for line in lines] == [0, 3, 6]
    assert plot.exists() and plot.stat().st_size > 1000
    assert "impossible steps" not in out


def test_run_says_how_many_steps_no_particle_explained(capsys, monkeypatch):
    import birl_jax.runner

    real = birl_jax.runner.run_batch

    def two_impossible(*args, **kwargs):  # two steps that no particle could explain
        result = real(*args, **kwargs)
        result.info["impossible"][0, :2] = True
        return result

    monkeypatch.setattr(birl_jax.runner, "run_batch", two_impossible)
    assert main(["run", "--task", "chain", *STEPS, "--print-every", "10", *TINY]) == 0
    line = [line for line in capsys.readouterr().out.splitlines() if line.startswith("impossible steps:")]
    assert len(line) == 1 and "2 of 10: no particle could explain them" in line[0] and "dropped" in line[0]


def test_sweep_writes_the_contract_files(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["sweep", "--task", "chain", "--profiles", "1,3", "--strategies", "active,random", "--runs", "3",
                 *STEPS, "--seed", "0", "--chunk-runs", "2", "--out", str(out), *TINY]) == 0
    metrics = np.load(out / "metrics.npz")
    assert sorted(metrics.files) == sorted(METRIC_NAMES)
    with zipfile.ZipFile(out / "metrics.npz") as archive:  # deflated: the full experiment's file is committed
        assert {info.compress_type for info in archive.infolist()} == {zipfile.ZIP_DEFLATED}
    for name in METRIC_NAMES:
        assert metrics[name].shape == (4, 3, 11)
        assert np.all(np.isfinite(metrics[name]))
    conditions = json.loads((out / "conditions.json").read_text())
    assert [(c["profile"], c["strategy"]) for c in conditions] == [(1, "active"), (1, "random"), (3, "active"), (3, "random")]
    config = json.loads((out / "config.json").read_text())
    assert config["seed"] == 0 and config["runs"] == 3 and "jax" in config["versions"] and config["device"]
    assert config["run_config"]["learner"]["n_reward"] == 20
    # What "auto" resolved to is part of the identity (a resume never mixes two scorings' chunks).
    assert set(config["resolved"]) == {"coupling", "reward_scoring"}
    assert config["resolved"]["reward_scoring"] in ("collapsed", "marginal", "plugin", "joint")
    capsys.readouterr()
    # Impossible steps, counted from the chunks by summary (none here; two once a chunk says so)
    assert main(["summary", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["impossible_steps"] == 0
    chunk = sorted((out / "chunks").glob("*.npz"))[0]
    with np.load(chunk) as arrays:
        arrays = dict(arrays)
    arrays["info_impossible"][0, :2] = True
    np.savez(chunk, **arrays)
    assert main(["summary", str(out)]) == 0
    assert "impossible steps: 2 in all" in capsys.readouterr().out
    assert main(["summary", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["impossible_steps"] == 2
    shutil.rmtree(out / "chunks")  # metrics.npz alone (a copied sweep): the count is unknown
    assert main(["summary", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["impossible_steps"] is None


def test_sweep_is_a_pure_function_of_config_and_seed(tmp_path):
    args = ["sweep", "--task", "chain", "--profiles", "3", "--strategies", "random", "--runs", "2", *STEPS,
            *TINY]
    assert main([*args, "--out", str(tmp_path / "a"), "--chunk-runs", "1"]) == 0
    assert main([*args, "--out", str(tmp_path / "b"), "--chunk-runs", "2"]) == 0
    a, b = np.load(tmp_path / "a" / "metrics.npz"), np.load(tmp_path / "b" / "metrics.npz")
    for name in METRIC_NAMES:
        np.testing.assert_array_equal(a[name], b[name])  # bit for bit: chunking never changes a number


def test_config_file_and_flag_override(tmp_path):
    config = tmp_path / "sweep.toml"
    config.write_text('profiles = [2]\nstrategies = "random"\nruns = 2\nsteps = 10\nn_reward = 20\nreward_moves = 4\n'
                      'n_tables = 16\nn_unknown = 2\n')  # TINY and STEPS: the program of the other chain sweeps
    out = tmp_path / "out"
    assert main(["sweep", "--task", "chain", "--config", str(config), "--runs", "1", "--out", str(out)]) == 0
    resolved = json.loads((out / "config.json").read_text())
    assert resolved["runs"] == 1 and resolved["profiles"] == [2]
    assert resolved["run_config"]["learner"]["n_reward"] == 20 and resolved["run_config"]["steps"] == 10


def test_replay_particles_json(tmp_path, capsys):
    log = tmp_path / "s.jsonl"
    assert main(["simulate", "--task", "chain", "--profile", "3", "--unknown", "1", "--steps", "15", "--out", str(log)]) == 0
    capsys.readouterr()
    assert main(["replay", str(log), "--method", "particles", "--n-reward", "50", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result) == {"task", "profiles", "meanings", "log_evidence"}
    assert set(result["task"]) <= {"0", "1", "2", "3", "4"} and all(p > 0 for p in result["task"].values())
    np.testing.assert_allclose(sum(result["task"].values()), 1.0, rtol=1e-5)
    np.testing.assert_allclose(sum(result["profiles"]), 1.0, rtol=1e-5)
    assert main(["replay", str(log), "--method", "particles", "--n-reward", "50", "--json", "--all-tasks"]) == 0
    every = json.loads(capsys.readouterr().out)["task"]  # the tasks without weight too, at 0
    assert set(every) == {"0", "1", "2", "3", "4"} and {k: p for k, p in every.items() if p > 0} == result["task"]
    assert main(["replay", str(log), "--method", "particles", "--n-reward", "20", "--mixture-prior", "dirichlet",
                 "--n-mixture", "16", "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["profiles"]) == 8


@pytest.mark.parametrize(
    "argv, message",
    [
        (["run", "--profile", "9"], "--profile: must be in 1..8"),
        (["run", "--strategy", "smart"], "--strategy: 'smart' is not allowed; allowed: active, random"),
        (["run", "--steps", "0"], "--steps: must be an integer >= 1"),
        (["run", "--scheme", "magic"], "--scheme must be one of history, table2, got 'magic'"),
        (["run", "--resampling", "magic"], "--resampling must be one of multinomial, systematic, stratified, residual"),
        (["run", "--task", "maze"], "--task: unknown task 'maze'"),
        (["sweep", "--profiles", "0,3", "--out", "x"], "--profiles: 0 is not allowed"),
        (["sweep", "--strategies", "active,psychic", "--out", "x"], "--strategies: 'psychic' is not allowed"),
        (["sweep", "--runs", "0", "--out", "x"], "--runs: must be an integer >= 1"),
        (["sweep", "--profiles", "3"], "--out: the output folder is required"),
        (["sweep", "--epsilon", "2", "--out", "x"], "--epsilon must be in [0, 1]"),
        (["replay", "x.jsonl", "--method", "particles", "--n-reward", "0"], "--n-reward must be an integer >= 1"),
    ],
)
def test_bad_options_are_named_before_any_work(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_bad_config_file(tmp_path, capsys):
    config = tmp_path / "bad.toml"
    config.write_text("n_rewards = 3\n")
    assert main(["sweep", "--config", str(config), "--out", str(tmp_path / "o")]) == 2
    assert "unknown option(s) n_rewards" in capsys.readouterr().err


def test_query_plan_walks_and_compares_paired(tmp_path, capsys):
    out = tmp_path / "walking"
    assert main(["sweep", "--task", "chain", "--profiles", "3", "--strategies", "active,random", "--query", "plan",
                 "--runs", "3", *STEPS, "--out", str(out), *TINY]) == 0
    conditions = json.loads((out / "conditions.json").read_text())
    assert [c["strategy"] for c in conditions] == ["plan", "walk"]
    capsys.readouterr()
    assert main(["summary", str(out), "--compare", "plan,walk", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["comparison"]["rows"]
    assert rows[-1]["profile"] == "pooled" and rows[-1]["pairs"] == 3
    assert main(["run", "--task", "chain", "--query", "teleports", "--steps", "3", *TINY]) == 2
    assert "--query: 'teleports' is not allowed; allowed: teleport, plan" in capsys.readouterr().err


def test_a_sweep_that_failed_before_its_first_chunk_does_not_block_the_retry(tmp_path, capsys):
    out = tmp_path / "failed"
    (out / "chunks").mkdir(parents=True)
    (out / "config.json").write_text(json.dumps({"runs": 99}))  # what a crash while compiling leaves
    assert main(["sweep", "--task", "chain", "--profiles", "3", "--strategies", "random", "--runs", "1",
                 *STEPS, "--out", str(out), *TINY]) == 0
    assert "no chunk yet (a start that failed): starting afresh" in capsys.readouterr().err
    assert json.loads((out / "config.json").read_text())["runs"] == 1
    assert main(["sweep", "--task", "chain", "--profiles", "3", "--strategies", "random", "--runs", "1",
                 *STEPS, "--out", str(out), *TINY]) == 2  # now it holds results: refused without --resume
    assert "--resume" in capsys.readouterr().err
