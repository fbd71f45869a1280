"""How the reward slots are scored, and what it costs: one learner step per ``reward_scoring``.

Usage: ``python benchmarks/bench_scoring.py [--n-reward 1000] [--max-steps 300] [--filled 150] [--repeats 5]``

One learner step on the object task (8 x 8, 10 unknown words, the default
``history`` scheme and ``mean`` coupling), jitted, with a history of
``--filled`` steps: compile time and steady-state time apart (median of
``--repeats``, ``block_until_ready``), for each scoring, and as a ratio
against ``marginal`` measured in the same run.
"""

from __future__ import annotations

import argparse
import functools
import time

import jax
from bench_learner import filled_state
from timing import median_time

from birl_jax import __version__, object_collecting
from birl_jax.learner import LearnerConfig, make_learner


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-reward", type=int, default=1000)
    parser.add_argument("--max-steps", type=int, default=300)
    parser.add_argument("--filled", type=int, default=150, help="history steps already seen")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--scorings", default="marginal,collapsed")
    args = parser.parse_args()
    task = object_collecting()
    print(f"birl_jax {__version__}, jax {jax.__version__}, {jax.devices()[0].device_kind}; object task 8 x 8, "
          f"{args.n_reward} reward particles, history {args.filled}/{args.max_steps}")
    print("| reward_scoring | compile (s) | step (ms) | step / marginal |")
    print("|---|---|---|---|")
    base = None
    for scoring in args.scorings.split(","):
        learner = make_learner(task, LearnerConfig(n_reward=args.n_reward, max_steps=args.max_steps,
                                                   reward_scoring=scoring))
        state = filled_state(learner, task, jax.random.key(0), args.filled, args.max_steps)
        step = jax.jit(learner.step)
        inputs = (jax.random.key(1), state, 5, 2, 7)  # key, state, query state, action, utterance
        start = time.perf_counter()
        compiled = step.lower(*inputs).compile()
        compile_s = time.perf_counter() - start
        seconds = median_time(functools.partial(compiled, *inputs), repeats=args.repeats)
        base = seconds if base is None else base
        print(f"| {scoring} | {compile_s:.1f} | {seconds * 1e3:.1f} | {seconds / base:.2f} |", flush=True)


if __name__ == "__main__":
    main()
