"""Time per step as the history fills, inside a run's own scan (the slot caches written in place).

Usage::

    python benchmarks/bench_history.py [--filled 10,150,295] [--stretch 5] [--repeats 5] [--n-reward 1000]
        [--reward-scoring auto|collapsed|marginal|plugin] [--prior-proposals F] [--table-moves N]

One full-size run (the 8 x 8 object task, active queries, metrics every step,
profile 3) is advanced to each ``--filled`` count; then ``--stretch`` more
steps of the run's scan are timed (compiled once, warmed up, median of
``--repeats``, each ending in ``block_until_ready``) and divided by the
stretch. Unlike the piece-by-piece profile of ``birl-jax bench``, which jits
the step alone and so copies the state it writes, this is the cost of a
step as a run pays it. It measures the issue's bound: the time at the
largest filled count over the time at the smallest.
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp

from birl_jax.experiment import RunConfig, make_run_steps, run_key
from birl_jax.learner import LearnerConfig, make_learner
from birl_jax.tasks import object_collecting
from birl_jax.teacher import pure_mixture


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--filled", default="10,150,295")
    parser.add_argument("--stretch", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--n-reward", type=int, default=1000)
    parser.add_argument("--reward-scoring", default="auto", help="auto (collapsed), collapsed, marginal or plugin")
    parser.add_argument("--prior-proposals", type=float, default=None, help="default: LearnerConfig's")
    parser.add_argument("--table-moves", type=int, default=None, help="default: LearnerConfig's")
    args = parser.parse_args()
    filled = sorted(int(x) for x in args.filled.split(","))
    capacity = filled[-1] + args.stretch
    task = object_collecting()
    chosen = {name: value for name, value in (("prior_proposals", args.prior_proposals),
                                              ("table_moves", args.table_moves)) if value is not None}
    learner = LearnerConfig(n_reward=args.n_reward, max_steps=capacity, reward_scoring=args.reward_scoring, **chosen)
    config = RunConfig(learner=learner, steps=capacity)
    steps = make_run_steps(task, make_learner(task, config.learner), config)
    context, carry, _ = jax.jit(steps.start)(jax.random.key_data(run_key(0, 0)), jnp.asarray(pure_mixture(3)))

    @jax.jit
    def advance(context, carry, times):
        return jax.lax.scan(lambda c, t: (steps.step(context, c, t)[0], None), carry, times)[0]

    done, per_step = 0, {}
    for count in filled:
        carry = jax.block_until_ready(advance(context, carry, jnp.arange(done, count)))
        done = count
        stretch = jnp.arange(count, count + args.stretch)
        jax.block_until_ready(advance(context, carry, stretch))  # compile (once per stretch length) and warm up
        seconds = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            jax.block_until_ready(advance(context, carry, stretch))
            seconds.append(time.perf_counter() - start)
        per_step[count] = statistics.median(seconds) / args.stretch
        print(f"filled {count}: {1e3 * per_step[count]:.1f} ms per step", flush=True)
    print(f"ratio {filled[-1]} / {filled[0]} filled: {per_step[filled[-1]] / per_step[filled[0]]:.2f}")


if __name__ == "__main__":
    main()
