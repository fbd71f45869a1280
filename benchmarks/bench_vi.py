"""Batched value iteration on the object task: backups per second against baselines.

Usage: ``python benchmarks/bench_vi.py [--iters 100] [--repeats 5] [--quick]``

Prints one table: compile time and steady-state run time (median of repeats,
every timed call ending in ``block_until_ready``) of ``value_iteration`` at
several batch sizes, beside, measured in the same run,

- a ``vmap`` of single-particle value iteration (the layout not chosen),
- a plain NumPy per-particle loop (fancy indexing over successor lists),
- the machine's read bandwidth (a large reduction), from which the fraction
  of the memory roof is computed with ``bytes = 4 * B * S * (A + 2)`` per
  iteration (rewards read, values read once and written once).
"""

from __future__ import annotations

import argparse
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax import __version__, object_collecting, value_iteration
from birl_jax.bench import median_time


def read_bandwidth(repeats: int) -> float:
    """Bytes per second of a jitted float32 sum over 512 MiB (the best of NumPy and XLA)."""
    data = jnp.ones((128 * 1024 * 1024,), jnp.float32)
    total = jax.jit(jnp.sum)
    jax.block_until_ready(total(data))
    xla = data.nbytes / median_time(lambda: total(data), repeats)
    host = np.ones(64 * 1024 * 1024, np.float64)
    numpy = host.nbytes / median_time(lambda: host.sum(), repeats)
    return max(xla, numpy)


def numpy_loop_rate(task, R: np.ndarray, iters: int) -> float:
    """Backups per second of a per-particle NumPy loop over ``R[P, S, A]``."""
    next_state = np.asarray(task.mdp.next_state)
    next_prob = np.asarray(task.mdp.next_prob)
    gamma = float(task.mdp.gamma)
    start = time.perf_counter()
    for rewards in R:
        V = np.zeros(task.num_states, np.float32)
        for _ in range(iters):
            Q = rewards + gamma * np.sum(next_prob * V[next_state], axis=-1)
            V = Q.max(axis=1)
    elapsed = time.perf_counter() - start
    return R.shape[0] * iters * task.num_states * task.num_actions / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iters", type=int, default=100, help="backups per solve")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--numpy-particles", type=int, default=20,
                        help="particles in the NumPy loop (its rate does not depend on the count)")
    parser.add_argument("--quick", action="store_true", help="small sizes, for a smoke test")
    args = parser.parse_args()

    task = object_collecting()
    S, A = task.num_states, task.num_actions
    sizes = [("100", (100,)), ("1000", (1000,)), ("2000", (2000,)), ("8 runs x 1000", (8, 1000)),
             ("8 runs x 1000, lax.map over runs", (8, 1000))]
    if args.quick:
        sizes = [("10", (10,)), ("2 runs x 10", (2, 10)), ("2 runs x 10, lax.map over runs", (2, 10))]
    print(f"birl_jax {__version__}, jax {jax.__version__}, device {jax.devices()[0].device_kind}, "
          f"{platform.processor() or platform.machine()}, {jax.local_device_count()} device(s)")
    bandwidth = read_bandwidth(args.repeats)
    print(f"read bandwidth: {bandwidth / 1e9:.1f} GB/s; iterations per solve: {args.iters}")

    hyps = task.sample_hypotheses(jax.random.key(0), max(int(np.prod(shape)) for _, shape in sizes))
    all_rewards = task.reward(hyps)
    np_rate = numpy_loop_rate(task, np.asarray(all_rewards[: args.numpy_particles]), args.iters)

    def solve(R):
        return value_iteration(task.mdp, R, max_iters=args.iters)[0]

    def solve_single(R):
        return value_iteration(task.mdp, R, max_iters=args.iters)[0]

    batched = jax.jit(solve)
    run_by_run = jax.jit(lambda R: jax.lax.map(solve, R))
    per_particle = jax.jit(jax.vmap(solve_single))
    rows = []
    for name, shape in sizes:
        n = int(np.prod(shape))
        R = all_rewards[:n].reshape(shape + (S, A))
        program = run_by_run if "lax.map" in name else batched
        start = time.perf_counter()
        jax.block_until_ready(program(R))
        compile_s = time.perf_counter() - start
        run_s = median_time(lambda p=program, r=R: p(r), args.repeats)
        backups = n * args.iters * S * A
        rate = backups / run_s
        bytes_moved = 4 * n * S * (A + 2) * args.iters
        vmap_rate = None
        if len(shape) == 1:
            flat = R.reshape((n, S, A))
            jax.block_until_ready(per_particle(flat))
            vmap_rate = backups / median_time(lambda f=flat: per_particle(f), args.repeats)
        rows.append((name, compile_s, run_s, rate, vmap_rate, rate / np_rate, bytes_moved / run_s / bandwidth))

    print()
    print("| particles | compile s | run s | backups/s | vmap-of-single backups/s | x NumPy loop | of memory roof |")
    print("|---|---|---|---|---|---|---|")
    for name, compile_s, run_s, rate, vmap_rate, speedup, roof in rows:
        vmap_text = f"{vmap_rate / 1e9:.2f} G" if vmap_rate else "-"
        print(f"| {name} | {compile_s:.2f} | {run_s:.4f} | {rate / 1e9:.2f} G | {vmap_text} | "
              f"{speedup:.0f}x | {100 * roof:.0f} % |")
    print(f"\nNumPy per-particle loop: {np_rate / 1e6:.1f} M backups/s "
          f"({args.numpy_particles} particles x {args.iters} iterations)")


if __name__ == "__main__":
    main()
