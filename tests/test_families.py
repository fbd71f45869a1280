"""The learner families' registry and lookup, and a third family that runs through every command.

The coin family below is a whole learner family in about 80 lines: a Beta-Bernoulli learner that estimates a coin's
bias from its flips, one condition per prior strength (its run input, a pytree other than the particle
learner's mixture). Registered, it runs through ``sweep``, ``--resume``, ``merge``, ``summary``, ``plot``,
``run --log`` and ``replay`` with no change anywhere else: what the one ``Family`` interface promises.
"""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birl_jax import families
from birl_jax.cli import main
from birl_jax.cli.options import UsageError, integer
from birl_jax.families import Commands, Family, FamilyError, family_of, family_of_log, family_of_sweep
from birl_jax.runner import run_batch, runner_of
from birl_jax.sweep import ConditionWork, run_conditions

COIN_FORMAT = "test.coin/1"
PRIORS = (1.0, 10.0)


def _bias(spec: str) -> float:
    try:
        bias = float(spec.removeprefix("coin:"))
    except ValueError:
        raise UsageError(f"--task: coin:P needs a number P, got {spec!r}") from None
    if not 0.0 < bias < 1.0:
        raise UsageError(f"--task: coin:P needs P in (0, 1), got {spec!r}")
    return bias


def _estimates(flips, prior):
    """The posterior mean of the bias after each flip ``[T + 1]`` (a Beta(prior/2, prior/2) prior)."""
    seen = jnp.arange(flips.shape[0] + 1, dtype=jnp.float32)
    heads = jnp.concatenate([jnp.zeros(1), jnp.cumsum(flips.astype(jnp.float32))])
    return (0.5 * prior + heads) / (prior + seen)


def _coin_runner(bias: float, steps: int):
    def one_run(key_data, prior):
        flips = jax.random.bernoulli(jax.random.wrap_key_data(key_data), bias, (steps,)).astype(jnp.int32)
        estimate = _estimates(flips, prior)
        return {"estimate": estimate, "error": jnp.abs(estimate - bias)}, (flips,), {"heads": jnp.cumsum(flips)}

    return runner_of(one_run, {"bias": bias, "steps": steps}, batch_runs=2)


def _coin_run(args, options):
    bias, steps = _bias(options["task"]), integer(options, "steps")
    result = run_batch(_coin_runner(bias, steps), options["seed"], [0], jnp.float32(PRIORS[0]))
    print(json.dumps({"estimate": float(result.metrics["estimate"][0, -1])}))
    if args.log:
        with open(args.log, "w") as f:
            f.write(json.dumps({"format": COIN_FORMAT, "task": options["task"], "prior": PRIORS[0]}) + "\n")
            f.writelines(json.dumps({"t": t, "flip": int(flip)}) + "\n" for t, flip in enumerate(result.log[0][0]))
    return 0


def _coin_sweep(args, options):
    bias, runs, steps = _bias(options["task"]), integer(options, "runs"), integer(options, "steps")
    runner = _coin_runner(bias, steps)
    conditions = [{"prior": prior} for prior in PRIORS]
    identity = {"task": options["task"], "conditions": conditions, "first_run": options["first_run"],
                "runs": runs, "steps": steps, "seed": options["seed"]}
    chunk = None if options.get("chunk_runs") is None else integer(options, "chunk_runs")
    work = [ConditionWork(runner, jnp.float32(c["prior"])) for c in conditions]
    run_conditions(options["out"], COIN, identity, work, chunk_runs=chunk, resume=args.resume)
    return 0


def _coin_summary(args, metrics, conditions):
    rows = [{**c, "runs": int(metrics["error"].shape[1]), "final_error": float(metrics["error"][i, :, -1].mean())}
            for i, c in enumerate(conditions)]
    print(json.dumps({"conditions": rows}))
    return 0


def _coin_plot(args, metrics, conditions):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axis = plt.subplots()
    for i, condition in enumerate(conditions):
        axis.plot(metrics["estimate"][i].mean(0), label=f"prior {condition['prior']}")
    fig.savefig(args.out)
    plt.close(fig)
    return 0


def _coin_replay(args):
    with open(args.log) as f:
        header, *steps = (json.loads(line) for line in f)
    flips = jnp.asarray([step["flip"] for step in steps], jnp.int32)
    print(json.dumps({"estimate": float(_estimates(flips, jnp.float32(header["prior"]))[-1])}))
    return 0


COIN = Family(kind="coin", owns_task=lambda spec: spec.startswith("coin:"), log_format=COIN_FORMAT,
              metric_names=("estimate", "error"), log_names=("log_flips",),
              commands=lambda: Commands(_coin_run, _coin_sweep, _coin_summary, _coin_plot, _coin_replay))


@pytest.fixture
def coin():
    families.register(COIN)
    yield COIN
    families.unregister(COIN.kind)


def _last_json(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_a_third_family_runs_through_every_command(coin, tmp_path, capsys):
    common = ["--task", "coin:0.7", "--steps", "20", "--seed", "3", "--chunk-runs", "2"]
    first, second, merged, whole = (str(tmp_path / name) for name in ("first", "second", "merged", "whole"))
    assert main(["sweep", *common, "--runs", "6", "--out", first]) == 0
    assert family_of(first) is coin and family_of_sweep(first) is coin
    with np.load(os.path.join(first, "metrics.npz")) as f:
        metrics = dict(f)
    assert sorted(metrics) == ["error", "estimate"] and metrics["estimate"].shape == (2, 6, 21)
    assert not np.array_equal(metrics["estimate"][0], metrics["estimate"][1])  # the priors differ
    with np.load(os.path.join(first, "chunks", "c001_r000002-000004.npz")) as chunk:
        assert chunk["log_flips"].shape == (2, 20) and chunk["info_heads"].shape == (2, 20)

    # A run alone gives its numbers in the sweep; a lost chunk is redone on --resume, the same bytes.
    alone = run_batch(_coin_runner(0.7, 20), 3, [4], jnp.float32(PRIORS[1]))
    np.testing.assert_array_equal(alone.metrics["estimate"][0], metrics["estimate"][1, 4])
    before = open(os.path.join(first, "metrics.npz"), "rb").read()
    os.remove(os.path.join(first, "chunks", "c000_r000002-000004.npz"))
    os.remove(os.path.join(first, "metrics.npz"))
    assert main(["sweep", *common, "--runs", "6", "--out", first]) == 2  # refused without --resume
    assert "--resume" in capsys.readouterr().err
    assert main(["sweep", *common, "--runs", "6", "--out", first, "--resume"]) == 0
    assert open(os.path.join(first, "metrics.npz"), "rb").read() == before
    assert main(["sweep", *common, "--runs", "6", "--out", first, "--resume", "--seed", "4"]) == 2
    assert "seed" in capsys.readouterr().err

    # Merged with the next runs, it equals one sweep over all of them.
    assert main(["sweep", *common, "--runs", "4", "--first-run", "6", "--out", second]) == 0
    assert main(["merge", first, second, "--out", merged]) == 0
    assert main(["sweep", *common, "--runs", "10", "--out", whole]) == 0
    with np.load(os.path.join(merged, "metrics.npz")) as a, np.load(os.path.join(whole, "metrics.npz")) as b:
        for name in ("estimate", "error"):
            np.testing.assert_array_equal(a[name], b[name])
    capsys.readouterr()

    assert main(["summary", merged, "--json"]) == 0
    rows = _last_json(capsys)["conditions"]
    assert [row["prior"] for row in rows] == list(PRIORS) and rows[0]["runs"] == 10
    assert main(["plot", merged, "--out", str(tmp_path / "coin.png")]) == 0
    assert os.path.getsize(tmp_path / "coin.png") > 1000

    # run --log, then replay: the replayed learner ends where the run ended.
    log = str(tmp_path / "coin.jsonl")
    assert main(["run", "--task", "coin:0.7", "--steps", "20", "--seed", "3", "--log", log]) == 0
    ran = _last_json(capsys)
    assert family_of_log(log) is coin and family_of(log) is coin
    assert main(["replay", log, "--json"]) == 0
    assert _last_json(capsys) == ran


def test_a_family_s_errors_reach_the_user_named(coin, tmp_path, capsys):
    assert main(["sweep", "--task", "coin:2", "--out", str(tmp_path / "x")]) == 2
    assert "coin:P needs P in (0, 1)" in capsys.readouterr().err


def test_the_lookup_reads_what_each_family_writes(tmp_path):
    assert family_of("object_collecting") is families.PARTICLE and family_of("chain") is families.PARTICLE
    assert family_of("gridworld:5") is families.SIGNALS and family_of("pick_and_place") is families.SIGNALS
    assert family_of("gridworld:5,pick_and_place") is families.SIGNALS
    assert family_of(None) is families.PARTICLE  # the default task
    for kind, family in (("signals", families.SIGNALS), ("particle", families.PARTICLE)):
        folder = tmp_path / kind
        folder.mkdir()
        (folder / "config.json").write_text(json.dumps({"kind": kind}))
        assert family_of(str(folder)) is family
    old = tmp_path / "old"  # a particle sweep written before sweeps named their kind
    old.mkdir()
    (old / "config.json").write_text(json.dumps({"profiles": [3], "strategies": ["active"]}))
    assert family_of(str(old)) is families.PARTICLE
    bare = tmp_path / "bare"  # metrics.npz alone: the family whose metrics it holds
    bare.mkdir()
    np.savez(bare / "metrics.npz", **{name: np.zeros((1, 1, 2)) for name in families.SIGNALS.metric_names})
    assert family_of(str(bare)) is families.SIGNALS
    for family in (families.PARTICLE, families.SIGNALS):
        log = tmp_path / f"{family.kind}.jsonl"
        log.write_text(json.dumps({"format": family.log_format}) + "\n")
        assert family_of(str(log)) is family
    garbage = tmp_path / "garbage.jsonl"
    garbage.write_bytes(b"\x00\xff not json\n")
    assert family_of_log(str(garbage)) is families.PARTICLE  # whose reader names what is wrong with it
    unknown = tmp_path / "unknown"
    unknown.mkdir()
    (unknown / "config.json").write_text(json.dumps({"kind": "nonesuch"}))
    with pytest.raises(FamilyError, match="'nonesuch' is not a learner family; known: particle, signals"):
        family_of(str(unknown))


def test_registering_refuses_a_taken_kind_or_log_format(coin):
    with pytest.raises(FamilyError, match="kind"):
        families.register(coin)
    with pytest.raises(FamilyError, match="log_format"):
        families.register(coin._replace(kind="coin2"))
    with pytest.raises(FamilyError, match="built in"):
        families.unregister("signals")
    assert family_of("coin:0.5") is coin


def test_an_unknown_sweep_kind_is_a_usage_error(tmp_path, capsys):
    folder = tmp_path / "sweep"
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps({"kind": "nonesuch"}))
    assert main(["summary", str(folder)]) == 2
    assert "DIR:" in capsys.readouterr().err


def test_a_sweep_frees_each_program_after_its_last_chunk(tmp_path):
    """Once no pending chunk needs a runner, its compiled code is freed (a sweep of 40 signal conditions ran out
    of LLVM's code memory); conditions sharing a runner keep it until the last of them."""
    shared, alone = _coin_runner(0.3, 5), _coin_runner(0.7, 5)
    conditions = [{"prior": 1.0}, {"prior": 10.0}, {"prior": 1.0, "bias": 0.7}]
    identity = {"task": "coin:0.3", "conditions": conditions, "first_run": 0, "runs": 4, "steps": 5, "seed": 0}
    sizes = []
    work = [ConditionWork(shared, jnp.float32(1.0)), ConditionWork(shared, jnp.float32(10.0)),
            ConditionWork(alone, jnp.float32(1.0))]
    out = str(tmp_path / "sweep")
    run_conditions(out, COIN, identity, work, chunk_runs=2,
                   progress=lambda done, total: sizes.append((shared.program._cache_size(), alone.program._cache_size())))
    # progress after each chunk, in order: (c0, 0-2) (c1, 0-2) (c2, 0-2) (c0, 2-4) (c1, 2-4) (c2, 2-4)
    assert sizes[4][0] > 0 and sizes[4][1] > 0  # c0 is done, but c1 still needs the shared program
    assert sizes[5][0] == 0 and sizes[5][1] > 0  # c1 done: the shared one freed; c2 has its last chunk to go
    assert sizes[6] == (0, 0)
