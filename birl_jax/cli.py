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
import json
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


def _parse_mixture(text: str):
    import numpy as np

    try:
        weights = np.asarray([float(w) for w in text.split(",")])
    except ValueError:
        raise UsageError(f"--mixture: expected 8 comma-separated weights, got {text!r}") from None
    if weights.shape != (8,) or np.any(weights < 0) or weights.sum() <= 0:
        raise UsageError(f"--mixture: expected 8 non-negative comma-separated weights, got {text!r}")
    return weights / weights.sum()


def _cmd_simulate(args) -> int:
    import jax

    from birl_jax.language import default_vocabulary
    from birl_jax.session import simulate_session, write_session
    from birl_jax.teacher import pure_mixture

    task = _task_from_args(args)
    if args.mixture is not None and args.profile is not None:
        raise UsageError("--profile and --mixture are exclusive: give one")
    if args.mixture is not None:
        mixture = _parse_mixture(args.mixture)
    else:
        mixture = pure_mixture(3 if args.profile is None else args.profile)
    if not 0.0 <= args.epsilon <= 1.0:
        raise UsageError(f"--epsilon: must be in [0, 1], got {args.epsilon}")
    if args.eta is not None and not args.eta > 0:
        raise UsageError(f"--eta: must be > 0 (omit it for the hard model), got {args.eta}")
    hypothesis = None
    if args.hypothesis is not None:
        try:
            hypothesis = task.parse_label(args.hypothesis)
        except ValueError as err:
            raise UsageError(f"--hypothesis: {err}") from None
    vocabulary, true_table = default_vocabulary(task.action_names, args.unknown)
    session = simulate_session(
        task, vocabulary, true_table, mixture, steps=args.steps, rng_key=jax.random.key(args.seed),
        epsilon=args.epsilon, eta=args.eta, hypothesis=hypothesis,
    )
    write_session(args.out, session)
    print(f"wrote {args.out}: {session.num_steps} steps on {task!r}, truth {session.truth}")
    return 0


def _print_posterior(result: dict, session) -> None:
    truth = session.truth or {}
    ranked = sorted(result["task"].items(), key=lambda kv: -kv[1])
    print(f"log evidence: {result['log_evidence']:.4f}  ({session.num_steps} steps)")
    print("task (top 5):" + (f"  truth {truth['hypothesis']}" if "hypothesis" in truth else ""))
    for label, p in ranked[:5]:
        print(f"  {label:>30s}  {p:.4f}")
    true_profile = truth.get("profile")
    print("profiles:" + (f"  truth {true_profile}" if true_profile else ""))
    print("  " + "  ".join(f"{k + 1}:{p:.3f}" for k, p in enumerate(result["profiles"])))
    print("meanings:")
    for word, dist in result["meanings"].items():
        best = max(dist, key=dist.get)
        true = truth.get("meanings", {}).get(word)
        print(f"  {word!r:>8s} -> {best} ({dist[best]:.3f})" + (f"  truth {true}" if true else ""))


def _cmd_replay(args) -> int:
    from birl_jax.exact import exact_posterior
    from birl_jax.session import SessionLogError, read_session

    if args.method != "exact":
        raise UsageError(f"--method: unknown method {args.method!r}; allowed: exact")
    try:
        session = read_session(args.log)
    except SessionLogError as err:
        raise UsageError(str(err)) from None
    try:
        posterior = exact_posterior(
            session.task, session.vocabulary, session.states, session.actions, session.utterances,
            session.epsilon, session.eta,
        )
    except ValueError as err:
        raise UsageError(str(err)) from None
    result = posterior.as_dict(session.vocabulary)
    if args.json:
        print(json.dumps(result))
    else:
        _print_posterior(result, session)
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

    simulate = sub.add_parser("simulate", help="write a simulated session log with its truth")
    simulate.add_argument("--task", default="chain")
    simulate.add_argument("--size", type=_positive_int, default=None, help="grid side (grid, object task)")
    simulate.add_argument("--n", type=_positive_int, default=None, help="chain length")
    simulate.add_argument("--n-classes", dest="n_classes", type=_positive_int, default=None)
    simulate.add_argument("--profile", type=int, choices=range(1, 9), default=None,
                          help="a pure teacher of this Table I profile (default 3)")
    simulate.add_argument("--mixture", default=None, help="8 comma-separated profile weights")
    simulate.add_argument("--unknown", type=_non_negative_int, default=2, help="number of unknown words")
    simulate.add_argument("--steps", type=_non_negative_int, default=40)
    simulate.add_argument("--epsilon", type=float, default=0.1, help="perceptual noise in [0, 1]")
    simulate.add_argument("--eta", type=float, default=None,
                          help="the learner's Boltzmann rationality written in the header (default: hard model)")
    simulate.add_argument("--hypothesis", default=None, help="the true hypothesis label (default: drawn)")
    simulate.add_argument("--seed", type=_non_negative_int, default=0)
    simulate.add_argument("--out", required=True, help="the session log to write (JSON Lines)")
    simulate.set_defaults(handler=_cmd_simulate)

    replay = sub.add_parser("replay", help="the posterior after a logged session")
    replay.add_argument("log", help="a session log (JSON Lines)")
    replay.add_argument("--method", default="exact", help="exact (enumeration)")
    replay.add_argument("--json", action="store_true", help="print one JSON object")
    replay.set_defaults(handler=_cmd_replay)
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

