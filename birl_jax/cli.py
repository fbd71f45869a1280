"""The ``birl-jax`` command line.

Subcommands:

- ``solve``: solve a task for one hypothesis and print its optimal values.
- ``simulate``: write a simulated session log (with its truth).
- ``replay``: the posterior after a logged session (``--method exact``).

Every option is validated before any JAX work starts; a bad value exits with
status 2 and a message naming the option and what is allowed.
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["main"]


class UsageError(ValueError):
    """A bad command-line value; printed without a traceback."""


def _task_from_args(args):
    from birl_jax.tasks import TASK_NAMES, make_task

    if args.task not in TASK_NAMES:
        raise UsageError(f"--task: unknown task {args.task!r}; allowed: {', '.join(TASK_NAMES)}")
    spec = {"name": args.task}
    for field in ("size", "n", "n_classes"):
        value = getattr(args, field, None)
        if value is not None:
            spec[field] = value
    try:
        return make_task(spec)
    except ValueError as err:
        raise UsageError(str(err)) from None


def _cmd_solve(args) -> int:
    import jax
    import numpy as np

    from birl_jax.mdp import greedy_policy, optimal_action_mask, policy_evaluation, value_iteration

    task = _task_from_args(args)
    if args.hypothesis is not None:
        try:
            hypothesis = task.parse_label(args.hypothesis)
        except ValueError as err:
            raise UsageError(f"--hypothesis: {err}") from None
    else:
        hypothesis = jax.tree.map(lambda x: x[0], task.sample_hypotheses(jax.random.key(args.seed), 1))
    R = task.reward(hypothesis)
    Q, residual = value_iteration(task.mdp, R, max_iters=args.max_iters, tol=args.tol)
    V = np.asarray(Q.max(-1))
    mask = np.asarray(optimal_action_mask(Q))
    V_greedy = np.asarray(policy_evaluation(task.mdp, R, greedy_policy(Q)))
    print(f"task {task!r}: {task.num_states} states, {task.num_actions} actions")
    print(f"hypothesis: {task.label(hypothesis)}")
    print(f"Bellman residual: {float(residual):.2e}")
    print(f"optimal values: min {V.min():.4f}  mean {V.mean():.4f}  max {V.max():.4f}")
    print(f"greedy policy, evaluated exactly: mean value {V_greedy.mean():.4f} "
          f"(value iteration's error {np.abs(V - V_greedy).max():.1e})")
    print(f"states with tied optimal actions: {int((mask.sum(-1) > 1).sum())}")
    best = np.argsort(-V)[: args.top]
    print(f"top {len(best)} states:")
    for s in best:
        parts = " ".join(f"{k}={v}" for k, v in task.decode_state(int(s)).items())
        actions = ",".join(n for n, m in zip(task.action_names, mask[s]) if m)
        print(f"  state {int(s):5d} ({parts}): V={V[s]:.4f} optimal={actions}")
    return 0


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text}")
    return value


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="birl-jax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    solve = sub.add_parser("solve", help="solve a task for one hypothesis, print its optimal values")
    solve.add_argument("--task", default="object_collecting")
    solve.add_argument("--size", type=_positive_int, default=None, help="grid side (grid, object task)")
    solve.add_argument("--n", type=_positive_int, default=None, help="chain length")
    solve.add_argument("--n-classes", dest="n_classes", type=_positive_int, default=None)
    solve.add_argument("--hypothesis", default=None, help="a hypothesis label; default: drawn from the prior")
    solve.add_argument("--seed", type=_non_negative_int, default=0)
    solve.add_argument("--max-iters", dest="max_iters", type=_positive_int, default=2000)
    solve.add_argument("--tol", type=float, default=1e-4)
    solve.add_argument("--top", type=_non_negative_int, default=5)
    solve.set_defaults(handler=_cmd_solve)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.handler(args)
    except UsageError as err:
        print(f"birl-jax {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

