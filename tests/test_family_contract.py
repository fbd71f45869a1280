"""What every learner family promises through the commands, checked on each built-in family at a tiny size.

A run alone gives the numbers it gives in a sweep; a sweep killed with SIGKILL and resumed writes the bytes
of one that was not; two sweeps over adjacent run ranges merge into the one over both; ``summary --json``
and ``plot`` read any family's sweep; and a family that logs its sessions replays a logged run to the state
the run ended in. (The coin family of ``test_families.py`` runs the same path for a third family.)
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from birl_jax import families
from birl_jax.cli import main
from tests.conftest import kill_after_first_chunk

FAMILIES = {
    "particle": ["--task", "chain", "--profiles", "3", "--strategies", "active", "--steps", "12", "--n-reward",
                 "16", "--reward-moves", "2", "--n-tables", "8", "--n-unknown", "2", "--batch-runs", "1"],
    "signals": ["--task", "gridworld:3", "--signals", "synthetic:d=2,quality=0.9-1.0", "--steps", "30",
                "--planners", "greedy,signal-uncertainty", "--planner-samples", "4"],
}
COMMON = ["--seed", "4", "--chunk-runs", "1"]


def _metrics(folder: str) -> dict[str, np.ndarray]:
    with np.load(os.path.join(folder, "metrics.npz")) as data:
        return dict(data)


def _same(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def _kill_after_first_chunk(args: list[str], out: str) -> None:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    kill_after_first_chunk(subprocess.Popen([sys.executable, "-m", "birl_jax.cli", *args, "--out", out], env=env,
                                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True), out)


@pytest.mark.parametrize("kind", sorted(FAMILIES))
def test_every_family_keeps_the_sweep_contract(kind, tmp_path, capsys):
    args = ["sweep", *FAMILIES[kind], *COMMON]
    whole, killed, first, rest, merged, alone = (str(tmp_path / n) for n in
                                                 ("whole", "killed", "first", "rest", "merged", "alone"))
    assert main([*args, "--runs", "4", "--out", whole]) == 0
    assert families.family_of(whole).kind == kind
    reference = _metrics(whole)
    assert sorted(reference) == sorted(families.family_named(kind).metric_names)

    # alone = in a batch: run 3 by itself
    assert main([*args, "--runs", "1", "--first-run", "3", "--out", alone]) == 0
    _same({k: v[:, 3:] for k, v in reference.items()}, _metrics(alone))

    # kill -9 then --resume: the same bytes
    _kill_after_first_chunk([*args, "--runs", "4"], killed)
    assert not os.path.exists(os.path.join(killed, "metrics.npz"))
    assert main([*args, "--runs", "4", "--out", killed, "--resume"]) == 0
    assert open(os.path.join(killed, "metrics.npz"), "rb").read() == open(os.path.join(whole, "metrics.npz"),
                                                                           "rb").read()

    # merge of adjacent run ranges = the sweep over both
    assert main([*args, "--runs", "2", "--out", first]) == 0
    assert main([*args, "--runs", "2", "--first-run", "2", "--out", rest]) == 0
    assert main(["merge", rest, first, "--out", merged]) == 0
    _same(reference, _metrics(merged))

    capsys.readouterr()
    assert main(["summary", merged, "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["conditions"]
    assert len(rows) == next(iter(reference.values())).shape[0] and all(row["runs"] == 4 for row in rows)
    assert main(["plot", merged, "--out", str(tmp_path / "sweep.png")]) == 0
    assert os.path.getsize(tmp_path / "sweep.png") > 1000


def test_a_logged_signal_session_replays_to_its_run(tmp_path, capsys):
    """``run --log`` then ``replay``: the replayed learner ends with the run's tasks and decoder accuracy."""
    log = str(tmp_path / "session.jsonl")
    run = ["run", "--task", "gridworld:3", "--signals", "synthetic:d=2,quality=0.9-1.0", "--steps", "30",
           "--seed", "4", "--print-every", "30"]
    assert main([*run, "--log", log]) == 0
    last = capsys.readouterr().out.splitlines()
    final = next(line for line in last if line.strip().startswith("30 ")).split()
    assert families.family_of(log) is families.SIGNALS
    assert main(["replay", log, "--json"]) == 0
    replayed = json.loads(capsys.readouterr().out)
    assert (replayed["tasks_right"], replayed["tasks_wrong"]) == (int(final[1]), int(final[2]))
    assert f"{replayed['decoder_accuracy']:.3f}" == final[3]
