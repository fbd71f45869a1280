"""How well ``birl-jax fit`` recovers the teacher's epsilon and eta from simulated logs (issue 13).

    python benchmarks/fit_recovery.py [--logs 10] [--steps 300] [--object-logs 5] [--figure docs/figures/fit_epsilon.png]

Per setting, ``--logs`` simulated logs (seeds 0..logs-1), each fitted by the
exact method; printed as a Markdown table: how many estimates fall within the
tolerance of the truth, the median absolute error, and how many of the 95 %
intervals contain the truth. Then ``--object-logs`` object-task logs (4 x 4,
epsilon 0.1) fitted by the particle method, and a few chain logs fitted by both
methods. ``--figure`` draws one log's evidence against epsilon with the fit.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

from birl_jax.fit import exact_log_evidence, fit_session
from birl_jax.language import default_vocabulary
from birl_jax.learner import LearnerConfig
from birl_jax.session import simulate_session
from birl_jax.tasks import chain, object_collecting
from birl_jax.teacher import pure_mixture

# (label, task, teacher epsilon, teacher eta, params fitted, the parameter scored, tolerance, relative?)
SETTINGS = [
    ("epsilon 0.02, hard teacher, chain(5)", chain(5), 0.02, None, ("epsilon",), "epsilon", 0.03, False),
    ("epsilon 0.1, hard teacher, chain(5)", chain(5), 0.1, None, ("epsilon",), "epsilon", 0.03, False),
    ("epsilon 0.3, hard teacher, chain(5)", chain(5), 0.3, None, ("epsilon",), "epsilon", 0.03, False),
    ("eta 2, soft teacher (epsilon 0.1), chain(15)", chain(15), 0.1, 2.0, ("epsilon", "eta"), "eta", 0.25, True),
    ("eta 10, soft teacher (epsilon 0.1), chain(15)", chain(15), 0.1, 10.0, ("epsilon", "eta"), "eta", 0.25, True),
]


def simulated(task, epsilon, eta, steps, seed, unknown=2, profile=3):
    vocabulary, table = default_vocabulary(task.action_names, unknown)
    return simulate_session(task, vocabulary, table, pure_mixture(profile), steps=steps,
                            rng_key=jax.random.key(seed), epsilon=epsilon, teacher_eta=eta)


def recovery(logs: int, steps: int) -> list[dict]:
    rows = []
    if logs == 0:
        return rows
    for label, task, epsilon, eta, params, scored, tolerance, relative in SETTINGS:
        truth = {"epsilon": epsilon, "eta": eta}[scored]
        estimates, covered, start = [], 0, time.perf_counter()
        for seed in range(logs):
            report = fit_session(simulated(task, epsilon, eta, steps, seed), params=params)
            value = report.params[scored]
            estimates.append(value)
            interval = report.interval[scored]
            covered += interval is not None and interval[0] <= truth <= interval[1]
        errors = np.abs(np.asarray(estimates) - truth) / (truth if relative else 1.0)
        rows.append({"setting": label, "truth": truth, "scored": scored, "estimates": estimates,
                     "within": int(np.sum(errors <= tolerance)), "tolerance": tolerance, "relative": relative,
                     "median_error": float(np.median(errors)), "covered": int(covered), "logs": logs,
                     "seconds": round(time.perf_counter() - start, 1)})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def particle_recovery(logs: int, steps: int, both: int) -> list[dict]:
    rows = []
    task = object_collecting(size=4)
    for seed in range(logs):
        start = time.perf_counter()
        report = fit_session(simulated(task, 0.1, None, steps, seed, unknown=10), method="particles")
        rows.append({"log": f"object 4 x 4, seed {seed}", "truth": 0.1, "particles": report.epsilon,
                     "interval": report.interval["epsilon"], "exact": None,
                     "seconds": round(time.perf_counter() - start, 1)})
        print(json.dumps(rows[-1]), flush=True)
    for seed in range(both):
        session = simulated(chain(5), 0.1, None, steps, seed)
        start = time.perf_counter()
        report = fit_session(session, method="particles", config=LearnerConfig(n_reward=100))
        exact = fit_session(session)
        rows.append({"log": f"chain(5), seed {seed}", "truth": 0.1, "particles": report.epsilon,
                     "interval": report.interval["epsilon"], "exact": exact.epsilon,
                     "seconds": round(time.perf_counter() - start, 1)})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def figure(path: str, steps: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    session = simulated(chain(5), 0.1, None, steps, 0)
    report = fit_session(session)
    evidence = exact_log_evidence(session.task, session.vocabulary, session.states, session.actions,
                                  session.utterances)
    grid = np.linspace(0.01, 0.4, 200)
    values = [float(evidence(e)) for e in grid]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(grid, values, color="tab:blue", label="exact log evidence")
    low, high = report.interval["epsilon"]
    ax.axvspan(low, high, color="tab:blue", alpha=0.15, label="95 % interval (curvature)")
    ax.plot([report.epsilon], [report.log_evidence], "o", color="tab:red", label=f"fit: {report.epsilon:.3f}")
    ax.axvline(0.1, color="grey", linestyle="--", label="truth: 0.1")
    ax.set_xlabel("epsilon")
    ax.set_ylabel("log p(D | epsilon)")
    ax.set_title(f"chain(5), profile 3, {steps} steps, seed 0")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"wrote {path}")


def markdown(rows: list[dict], particle_rows: list[dict]) -> str:
    lines = []
    if rows:
        lines += ["| setting | fitted | truth | within tolerance | median error | 95 % intervals covering the truth |",
                  "|---|---|---|---|---|---|"]
    for r in rows:
        tol = f"{r['tolerance']:.0%}" if r["relative"] else f"{r['tolerance']}"
        error = f"{r['median_error']:.1%}" if r["relative"] else f"{r['median_error']:.4f}"
        lines.append(f"| {r['setting']} | {r['scored']} | {r['truth']} | {r['within']} / {r['logs']} (±{tol}) | "
                     f"{error} | {r['covered']} / {r['logs']} |")
    if particle_rows:
        lines += [""] if lines else []
        lines += ["| log | truth | particle fit [95 %] | exact fit |", "|---|---|---|---|"]
        for r in particle_rows:
            interval = "n/a" if r["interval"] is None else f"[{r['interval'][0]:.3f}, {r['interval'][1]:.3f}]"
            exact = "n/a (not enumerable)" if r["exact"] is None else f"{r['exact']:.4f}"
            lines.append(f"| {r['log']} | {r['truth']} | {r['particles']:.4f} {interval} | {exact} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=10)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--object-logs", dest="object_logs", type=int, default=5)
    parser.add_argument("--both", type=int, default=3, help="chain logs fitted by both methods")
    parser.add_argument("--figure", default=None)
    args = parser.parse_args()
    if args.figure:
        figure(args.figure, args.steps)
    rows = recovery(args.logs, args.steps)
    particle_rows = particle_recovery(args.object_logs, args.steps, args.both)
    print(markdown(rows, particle_rows))


if __name__ == "__main__":
    main()
