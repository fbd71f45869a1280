"""What a planner adds to a signal session's step: R runs on the size x size grid, compile and steady state apart.

Usage: ``python benchmarks/bench_planners.py [--runs 10] [--size 25] [--steps 20] [--repeats 3]``

For each planner, the runner's program (``vmap`` over runs of a ``lax.scan`` over ``--steps`` steps, all of
them planned: ``init_steps`` 0, 2-D synthetic signals of quality 0.9-1.0, the thesis's setting otherwise) is
compiled once and called ``--repeats`` times (each ending in ``block_until_ready``); the steady state is the
median call divided by the steps and runs. The baseline is ``epsilon-greedy`` (no bonus), measured in the same
run; each planner's ratio to it is printed. Then the bonus planners' two pieces alone on one run's state:
the signal bonus over every hypothesis, state, action and sampled signal, and value iteration on it.
"""

from __future__ import annotations

import argparse
import platform

import jax
import jax.numpy as jnp
from bench_signals import time_program  # the same directory: the benchmarks run as scripts

from birl_jax import __version__
from birl_jax.bench import median_time
from birl_jax.mdp import q_iteration
from birl_jax.signals import datasets, planners
from birl_jax.signals.session import SignalsConfig
from birl_jax.signals.worlds import GAMMA, gridworld


def time_planner(world, data, config, runs: int, repeats: int) -> tuple[float, float]:
    """``(compile seconds, steady milliseconds per run-step)`` (``bench_signals.time_program``'s timing)."""
    compile_s, step_s = time_program(world, data, config, runs, repeats)
    return compile_s, 1e3 * step_s / runs


def time_pieces(world, repeats: int, samples: int = 20) -> tuple[float, float]:
    """Milliseconds of the signal bonus and of value iteration on it, one run's state (random posterior)."""
    key = jax.random.key(0)
    tables = planners.plan_tables("feedback", world.optimal, 0.01, None)
    probs = jax.nn.softmax(3.0 * jax.random.normal(key, (world.num_hypotheses,)))
    predicted = jax.nn.softmax(jax.random.normal(key, (samples, world.num_hypotheses, 2)), -1)
    mask = jnp.ones(samples)
    bonus = jax.jit(lambda p, q: planners.signal_uncertainty(tables, p, q, mask))
    plan = jax.jit(lambda b: q_iteration(b.reshape(world.next_state.shape), jnp.asarray(world.next_state),
                                                  GAMMA))
    values = jax.block_until_ready(bonus(probs, predicted))
    jax.block_until_ready(plan(values))
    return (1e3 * median_time(lambda: bonus(probs, predicted), repeats),
            1e3 * median_time(lambda: plan(values), repeats))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--size", type=int, default=25, help="gridworld side: size**2 hypotheses and states")
    parser.add_argument("--steps", type=int, default=20, help="steps per timed program")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    world = gridworld(args.size)
    data = datasets.load_signals("synthetic:d=2,quality=0.9-1.0", 2)
    print(f"birl_jax {__version__}, jax {jax.__version__}, {jax.device_count()} x {jax.devices()[0].platform}, "
          f"{platform.processor() or platform.machine()}; {args.size} x {args.size} grid ({world.num_hypotheses} "
          f"hypotheses), {args.runs} runs x {args.steps} steps")
    base = None
    print("| planner | compile s | ms per run-step | x epsilon-greedy |\n|---|---|---|---|")
    for planner in ("epsilon-greedy", *planners.BONUS_PLANNERS):
        config = SignalsConfig(signals=data.spec, planner=planner, steps=args.steps, init_steps=0,
                               learner_alpha=0.01, likelihood="simple")
        compile_s, step_ms = time_planner(world, data, config, args.runs, args.repeats)
        base = step_ms if base is None else base
        print(f"| {planner} | {compile_s:.1f} | {step_ms:.2f} | {step_ms / base:.1f} |")
    bonus_ms, plan_ms = time_pieces(world, args.repeats)
    print(f"\none run's pieces: the signal bonus ({world.num_hypotheses} hypotheses x {world.num_states * 5} "
          f"state-actions x 20 signals) {bonus_ms:.2f} ms, value iteration on it {plan_ms:.2f} ms")


if __name__ == "__main__":
    main()
