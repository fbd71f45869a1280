"""One step of signal sessions: R runs x H hypotheses x d-dimensional signals, compile and steady state apart.

Usage: ``python benchmarks/bench_signals.py [--runs 20] [--size 25] [--dim 34] [--steps 10] [--repeats 3]``

Times the runner's program (``vmap`` over runs of a ``lax.scan`` over ``--steps`` session steps on the
``size x size`` gridworld, one hypothesis per state) and reports the compile time and the steady-state
time per step (median of ``--repeats`` calls, each ending in ``block_until_ready``, divided by the steps).
The baseline, measured in the same run: the same program with the decoders' Cholesky factor and
triangular solve done by LAPACK (``jnp.linalg.cholesky``, ``solve_triangular``), which the library does
not use because the batched LAPACK call deadlocks on several CPU devices (``decoder.cholesky``).
The signals are ``../shared/data/grizou/s4.npz`` where ``--dim 34`` and the file is there, else Gaussian.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from unittest import mock

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax import __version__
from birl_jax.bench import median_time
from birl_jax.experiment import run_key
from birl_jax.signals import datasets, decoder
from birl_jax.signals.session import SignalsConfig, make_signals_run
from birl_jax.signals.worlds import gridworld

EEG = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "grizou", "s4.npz")


def _signals(dim: int) -> datasets.SignalSet:
    if dim == 34 and os.path.exists(EEG):
        return datasets.load_signals(EEG, 2)
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(size=(500, dim)), rng.normal(size=(500, dim)) + 0.5])
    return datasets.check_signals(x, np.repeat([1, 2], 500), 2, f"gaussian d={dim}")


def _lapack_cholesky(matrices):
    return jnp.linalg.cholesky(matrices)


def _lapack_solve(factor, values):
    factor = jnp.broadcast_to(factor, jnp.broadcast_shapes(factor.shape[:-2], values.shape[:-2]) + factor.shape[-2:])
    values = jnp.broadcast_to(values, factor.shape[:-2] + values.shape[-2:])
    return jax.scipy.linalg.solve_triangular(factor, values, lower=True)


def time_program(world, data, config, runs: int, repeats: int) -> tuple[float, float]:
    """``(compile seconds, steady seconds per step)`` of ``runs`` sessions of ``config.steps`` steps."""
    program = jax.jit(jax.vmap(make_signals_run(world, data, config)))
    keys = jax.vmap(lambda r: jax.random.key_data(run_key(0, r)))(jnp.arange(runs))
    mixtures = jnp.zeros((runs, 8))
    start = time.perf_counter()
    compiled = program.lower(keys, mixtures).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(keys, mixtures))
    return compile_s, median_time(lambda: compiled(keys, mixtures), repeats) / config.steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--size", type=int, default=25, help="gridworld side: size**2 hypotheses")
    parser.add_argument("--dim", type=int, default=34, help="signal dimensions")
    parser.add_argument("--steps", type=int, default=10, help="steps per timed program")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    world, data = gridworld(args.size), _signals(args.dim)
    # the decoders' cost: the epsilon-greedy planner and the frame's fractional labels (the numbers of
    # docs/performance.md; the default planner adds its own, benchmarks/bench_planners.py)
    config = SignalsConfig(signals=data.spec, steps=args.steps, init_steps=0, planner="epsilon-greedy",
                           labels="prior", learner_alpha=0.1)
    rows = [("plain-XLA Cholesky (the library)", *time_program(world, data, config, args.runs, args.repeats))]
    if jax.device_count() == 1:
        with mock.patch.object(decoder, "cholesky", _lapack_cholesky), \
                mock.patch.object(decoder, "forward_solve", _lapack_solve):
            rows.append(("LAPACK Cholesky (baseline)", *time_program(world, data, config, args.runs, args.repeats)))
    print(f"birl_jax {__version__}, jax {jax.__version__}, {jax.devices()[0]} x {jax.device_count()}, "
          f"{platform.machine()}: {args.runs} runs x {world.num_hypotheses} hypotheses x {data.dim}-D signals "
          f"({data.spec}), {args.steps} steps per program, median of {args.repeats}")
    print("| decoder factor | compile s | ms per step (all runs) | ms per run-step | vs baseline |")
    print("|---|---|---|---|---|")
    base = rows[-1][2]
    for name, compile_s, per_step in rows:
        print(f"| {name} | {compile_s:.1f} | {1e3 * per_step:.1f} | {1e3 * per_step / args.runs:.2f} | "
              f"{per_step / base:.2f} |")


if __name__ == "__main__":
    main()
