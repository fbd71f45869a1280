"""The commands that read a sweep (summary, plot, merge, rerun, diagnose) on both families' folders: each works,
or says in one line that it does not apply; a folder whose files come from two sweeps or families, a damaged
metrics table and a file that is no ``.npz`` are named (issue 43, item 8)."""

import json
import shutil

import numpy as np
import pytest

from birl_jax.cli import main
from birl_jax.paths import read_npz

EASY = "synthetic:d=2,quality=0.99-1.0"


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    """A finished signals sweep and a finished particle sweep, one condition x 2 runs each."""
    root = tmp_path_factory.mktemp("sweeps")
    assert main(["sweep", "--task", "gridworld:3", "--signals", EASY, "--runs", "2", "--steps", "10",
                 "--out", str(root / "signals")]) == 0
    assert main(["sweep", "--task", "chain", "--profiles", "1", "--strategies", "active", "--runs", "2",
                 "--steps", "10", "--out", str(root / "particle")]) == 0
    return root


def _one_line_error(capsys, argv, status: int = 2) -> str:
    capsys.readouterr()
    assert main(argv) == status
    err = [line for line in capsys.readouterr().err.strip().splitlines() if line.strip()]
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


@pytest.mark.parametrize("command", ["rerun", "diagnose"])
def test_particle_only_commands_say_so_on_a_signals_sweep(sweeps, capsys, command):
    extra = ["--runs", "0:0"] if command == "rerun" else []
    line = _one_line_error(capsys, [command, str(sweeps / "signals"), *extra])
    assert f"{sweeps / 'signals'} is a signals sweep; {command} applies to particle sweeps only" in line


def test_a_signals_run_comes_back_from_its_sweep_command_as_the_rerun_message_says(sweeps, tmp_path):
    assert main(["sweep", "--task", "gridworld:3", "--signals", EASY, "--runs", "1", "--first-run", "1",
                 "--steps", "10", "--out", str(tmp_path / "one")]) == 0
    whole, one = np.load(sweeps / "signals" / "metrics.npz"), np.load(tmp_path / "one" / "metrics.npz")
    for name in whole.files:
        np.testing.assert_array_equal(one[name], whole[name][:, 1:2])


@pytest.mark.parametrize("borrowed, named", [
    ("conditions.json", "conditions.json's condition 0 has no calibration, likelihood"),
    ("metrics.npz", "metrics.npz holds heard_distinguishable_symbols"),
    ("config.json", "not a particle sweep's metrics"),
])
@pytest.mark.parametrize("command", ["summary", "plot"])
def test_a_folder_mixing_two_families_files_is_named(sweeps, tmp_path, capsys, borrowed, named, command):
    mixed = tmp_path / "mixed"
    shutil.copytree(sweeps / "signals", mixed)
    shutil.copy(sweeps / "particle" / borrowed, mixed / borrowed)
    extra = ["--out", str(tmp_path / "mixed.png")] if command == "plot" else []
    line = _one_line_error(capsys, [command, str(mixed), *extra])
    assert named in line and "the files disagree" in line
    assert not (tmp_path / "mixed.png").exists()


def test_sweeps_of_two_families_do_not_merge(sweeps, tmp_path, capsys):
    line = _one_line_error(capsys, ["merge", str(sweeps / "signals"), str(sweeps / "particle"), "--out",
                                    str(tmp_path / "merged")])
    assert "is a particle sweep" in line and "only sweeps of one family merge" in line
    assert not (tmp_path / "merged").exists()


@pytest.mark.parametrize("name, damage, named", [
    ("tasks_wrong", lambda v: v - 56, "tasks_wrong[0, 0, 0] is -56.0, outside its bounds 0..inf"),
    ("decoder_accuracy", lambda v: np.full_like(v, 3.5), "decoder_accuracy[0, 0, 0] is 3.5"),
    ("confident", lambda v: v.astype(np.float64) * np.nan, "confident[0, 0, 0] is nan"),
    ("tasks_right", lambda v: v[:, :, :5], "share one [conditions, runs, steps + 1] shape"),
    ("labels_right", lambda v: v + 0j, "labels_right must hold real numbers, got complex64"),
])
def test_a_damaged_metrics_table_is_named_not_tabulated(sweeps, tmp_path, capsys, name, damage, named):
    folder = tmp_path / "damaged"
    shutil.copytree(sweeps / "signals", folder)
    metrics = dict(np.load(folder / "metrics.npz"))
    metrics[name] = damage(metrics[name])
    np.savez(folder / "metrics.npz", **metrics)
    for argv in (["summary", str(folder)], ["plot", str(folder), "--out", str(tmp_path / "d.png")]):
        assert named in _one_line_error(capsys, argv)


def test_a_particle_condition_count_that_disagrees_is_said_in_plain_words(sweeps, tmp_path, capsys):
    folder = tmp_path / "two"
    shutil.copytree(sweeps / "particle", folder)
    conditions = json.loads((folder / "conditions.json").read_text())
    (folder / "conditions.json").write_text(json.dumps(conditions * 2))
    assert "conditions.json lists 2 conditions but metrics.npz holds 1" in _one_line_error(capsys,
                                                                                          ["summary", str(folder)])
    (folder / "conditions.json").write_text(json.dumps([]))
    assert "lists 0 conditions" in _one_line_error(capsys, ["summary", str(folder)])


def test_read_npz_names_what_a_file_is_instead(tmp_path):
    (tmp_path / "text.npz").write_text("hello\n")
    with pytest.raises(ValueError, match="not a NumPy .npz file"):
        read_npz(str(tmp_path / "text.npz"))
    np.savez(tmp_path / "objects.npz", X=np.asarray([object()], dtype=object), Y=np.arange(3))
    with pytest.raises(ValueError, match="its array X holds Python objects, which are never loaded"):
        read_npz(str(tmp_path / "objects.npz"))
    np.savez(tmp_path / "good.npz", X=np.eye(2), Y=np.arange(3))
    (tmp_path / "cut.npz").write_bytes((tmp_path / "good.npz").read_bytes()[:200])
    with pytest.raises(ValueError, match="damaged or truncated"):
        read_npz(str(tmp_path / "cut.npz"))
    good = read_npz(str(tmp_path / "good.npz"))
    assert sorted(good) == ["X", "Y"] and np.array_equal(good["X"], np.eye(2))
