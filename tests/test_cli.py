"""The birl-jax command line, run in-process."""

import json

import numpy as np
import pytest

from birl_jax.cli import main
from birl_jax.cli.options import counted
from birl_jax.exact import exact_posterior
from birl_jax.session import read_session


def test_simulate_then_replay_json(tmp_path, capsys):
    log = tmp_path / "s.jsonl"
    assert main(["simulate", "--task", "chain", "--profile", "3", "--unknown", "2", "--steps", "40",
                 "--seed", "0", "--out", str(log)]) == 0
    capsys.readouterr()
    assert main(["replay", str(log), "--method", "exact", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result) == {"task", "profiles", "meanings", "log_evidence"}
    assert set(result["task"]) == {"0", "1", "2", "3", "4"}
    assert len(result["profiles"]) == 8
    assert set(result["meanings"]) == {"ba", "ko"}
    assert set(result["meanings"]["ba"]) == {"left", "right", "stay", "CORRECT", "WRONG", "NONE"}
    np.testing.assert_allclose(sum(result["task"].values()), 1.0)
    np.testing.assert_allclose(sum(result["profiles"]), 1.0)
    session = read_session(log)
    post = exact_posterior(session.task, session.vocabulary, session.states, session.actions,
                           session.utterances, session.epsilon, session.eta)
    assert result["log_evidence"] == pytest.approx(post.log_evidence, rel=1e-12)
    assert result["profiles"][2] > 0.9  # the truth is profile 3
    # A session whose float64 sums round to 1.000000000000001: every probability written is in [0, 1]
    assert main(["simulate", "--task", "chain", "--steps", "60", "--seed", "1", "--epsilon", "0.01",
                 "--out", str(tmp_path / "sure.jsonl")]) == 0
    capsys.readouterr()
    assert main(["replay", str(tmp_path / "sure.jsonl"), "--json"]) == 0
    sure = json.loads(capsys.readouterr().out)
    probabilities = [*sure["task"].values(), *sure["profiles"],
                     *(p for row in sure["meanings"].values() for p in row.values())]
    assert max(probabilities) == 1.0 and min(probabilities) >= 0.0


def test_replay_text_and_simulate_options(tmp_path, capsys):
    log = tmp_path / "g.jsonl"
    assert main(["simulate", "--task", "grid", "--size", "3", "--mixture", "1,0,1,0,0,0,0,2", "--unknown", "1",
                 "--steps", "10", "--eta", "3", "--out", str(log)]) == 0
    session = read_session(log)
    assert session.eta == 3.0 and session.truth["mixture"] == [0.25, 0, 0.25, 0, 0, 0, 0, 0.5]
    assert main(["replay", str(log)]) == 0
    out = capsys.readouterr().out
    assert "log evidence" in out and "profiles:" in out


def test_solve(capsys):
    assert main(["solve", "--task", "chain", "--hypothesis", "2", "--top", "1"]) == 0
    out = capsys.readouterr().out
    assert "hypothesis: 2" in out and "state     2" in out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["solve", "--task", "maze"], "--task: unknown task 'maze'; allowed: chain, grid, object_collecting"),
        (["solve", "--task", "chain", "--hypothesis", "9"], "--hypothesis"),
        (["simulate", "--mixture", "1,2", "--out", "x"], "--mixture"),
        (["simulate", "--profile", "1", "--mixture", "1,0,0,0,0,0,0,0", "--out", "x"], "exclusive"),
        (["simulate", "--epsilon", "2", "--out", "x"], "--epsilon"),
        (["simulate", "--eta", "0", "--out", "x"], "--eta"),
        (["replay", "missing.jsonl"], "missing.jsonl:0: file"),
        (["replay", "missing.jsonl", "--method", "magic"], "--method: unknown method 'magic'"),
    ],
)
def test_bad_values_exit_2_with_a_message(argv, message, capsys):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_argparse_errors_exit_2(capsys):
    with pytest.raises(SystemExit) as info:
        main(["simulate", "--profile", "9", "--out", "x"])
    assert info.value.code == 2
    assert "--profile" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["run", "--task", "chain", "--seed", "-1"],
                                  ["run", "--task", "chain", "--seed", "4294967296"],
                                  ["sweep", "--task", "chain", "--seed", "4294967296", "--out", "unused"],
                                  ["simulate", "--task", "chain", "--seed", "4294967296", "--out", "unused"]])
def test_seeds_outside_32_bits_are_refused(argv, capsys):
    """JAX keys hold 32 bits of a seed: seed 2**32 would replay seed 0's numbers."""
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert "--seed: must be an integer in 0..4294967295" in capsys.readouterr().err


def test_a_toml_seed_of_the_wrong_type_is_named(tmp_path, capsys):
    config = tmp_path / "run.toml"
    config.write_text("seed = 1.5\n")
    assert main(["run", "--task", "chain", "--config", str(config)]) == 2
    assert "--seed: must be an integer in 0..4294967295, got 1.5" in capsys.readouterr().err


def test_counts_name_their_noun_in_the_singular_once():
    assert [counted(n, "condition") for n in (0, 1, 2)] == ["0 conditions", "1 condition", "2 conditions"]


def test_output_paths_are_checked_before_any_work(tmp_path, capsys):
    """A path whose folders ``mkdir -p`` would make is accepted (and nothing is made before the work); a file in
    the way is refused, named."""
    folder, a_file = tmp_path / "a_folder", tmp_path / "a_file"
    folder.mkdir()
    a_file.write_text("")
    for argv, message in ((["run", "--task", "chain", "--plot", str(folder)], "is a folder"),
                          (["run", "--task", "chain", "--plot", str(a_file / "run.png")],
                           f"{a_file} is a file, so the folder {a_file} cannot be made"),
                          (["run", "--task", "chain", "--plot", str(tmp_path / "run")], "must end in .png"),
                          (["sweep", "--task", "chain", "--out", __file__], "is a file, not a folder"),
                          (["sweep", "--task", "chain", "--out", str(a_file / "deeper" / "sweep")],
                           f"{a_file} is a file, so the folder"),
                          (["plot", str(tmp_path), "--out", str(folder)], "is a folder")):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], err
    # accepted, then refused later for another reason: the missing folders were not made
    assert main(["run", "--task", "chain", "--plot", str(tmp_path / "new" / "run.png"), "--steps", "0"]) == 2
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize("argv", [["solve", "--task", "chain", "--tol", "nan"],
                                  ["simulate", "--task", "chain", "--teacher-eta", "inf", "--out", "unused.jsonl"],
                                  ["run", "--task", "chain", "--action-temperature", "inf"]])
def test_non_finite_floats_are_refused_before_any_work(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2 and "must be a finite number" in capsys.readouterr().err


def test_non_finite_toml_values_and_mixtures_are_named(tmp_path, capsys):
    config = tmp_path / "run.toml"
    config.write_text("action_temperature = nan\n")
    assert main(["run", "--task", "chain", "--config", str(config)]) == 2
    assert "action_temperature must be a finite number" in capsys.readouterr().err
    assert main(["simulate", "--task", "chain", "--mixture", "inf,1,1,1,1,1,1,1", "--out", str(tmp_path / "s")]) == 2
    assert "8 finite non-negative" in capsys.readouterr().err


def test_an_unexpected_error_is_one_line_and_debug_shows_it(tmp_path, capsys, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("something deep\nwith a second line")

    monkeypatch.setattr("birl_jax.session.write_session", broken)
    argv = ["simulate", "--task", "chain", "--steps", "3", "--out", str(tmp_path / "s.jsonl")]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "RuntimeError: something deep" in err[0] and "--debug" in err[0]
    with pytest.raises(RuntimeError, match="something deep"):
        main(["--debug", *argv])


def test_a_reader_that_leaves_early_ends_the_command_quietly():
    import subprocess
    import sys
    from pathlib import Path

    walking = Path(__file__).resolve().parents[1] / "results" / "walking"  # a committed sweep: a long summary
    process = subprocess.Popen([sys.executable, "-m", "birl_jax.cli", "summary", str(walking), "--steps", "50,100,300"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    process.stdout.close()  # the reader gone before the first line is written (as `| head -0` would be)
    err = process.stderr.read().decode()
    assert process.wait(timeout=120) == 141 and err == ""


def test_version_is_the_one_version(capsys):
    """``birl-jax --version``, ``birl_jax.__version__`` and the installed package's metadata agree, and the
    changelog names the version."""
    import importlib.metadata
    from pathlib import Path

    import birl_jax

    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0
    assert capsys.readouterr().out.strip() == f"birl-jax {birl_jax.__version__}"
    assert importlib.metadata.version("birl_jax") == birl_jax.__version__
    changelog = (Path(__file__).resolve().parents[1] / "CHANGELOG.md").read_text()
    assert f"## {birl_jax.__version__}" in changelog
