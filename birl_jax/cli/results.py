"""``summary``, ``plot``, ``diagnose`` and ``merge``: what a finished sweep's folder shows."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math

from birl_jax.cli.options import (
    Command,
    UsageError,
    non_negative_int,
    output_file,
    parse_list,
    resolve,
    sweep_written,
)
from birl_jax.progress import working

__all__ = ["plot_particle", "register", "summary_particle"]


def _read(folder: str):
    from birl_jax.sweep import SweepError, read_sweep

    try:
        metrics, conditions, _ = read_sweep(folder, with_config=False)
    except SweepError as err:
        raise UsageError(f"DIR: {err}") from None
    return metrics, conditions


def _read_running(folder: str):
    """A sweep's metrics and conditions, finished or still running (its complete runs, said on stderr)."""
    import os
    import sys

    from birl_jax.sweep import SweepError, read_partial

    try:
        metrics, conditions, config, runs = read_partial(folder)
    except SweepError as err:
        raise UsageError(f"DIR: {err}") from None
    if not os.path.exists(os.path.join(folder, "metrics.npz")):
        if runs.size == 0:
            raise UsageError(f"DIR: {folder} is a sweep with no run complete in every condition yet")
        print(f"birl-jax summary: {folder} is still running: {runs.size} of {config['runs']} runs complete in "
              "every condition, summarised", file=sys.stderr)
    return metrics, conditions


def _finite(value):
    """``value`` with NaN and infinite floats as None, dict keys as strings (for ``json.dumps(allow_nan=False)``)."""
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _summary_rows(args, metrics, conditions):
    """``(rows, comparison or None, strategies)`` of ``summary``'s flags."""
    from birl_jax.report import compare_strategies, default_summary_steps, summarize

    last = next(iter(metrics.values())).shape[2] - 1
    steps = default_summary_steps(last) if args.steps is None else parse_list(args.steps, "steps", int)
    strategies = None if args.compare is None else tuple(parse_list(args.compare, "compare", str))
    try:
        rows = summarize(metrics, conditions, steps)
    except ValueError as err:
        raise UsageError(f"--steps: {err}") from None
    try:
        comparison = None if strategies is None else compare_strategies(metrics, conditions, strategies)
    except ValueError as err:
        raise UsageError(str(err)) from None
    return rows, comparison, strategies


def _cmd_summary(args) -> int:
    """``birl-jax summary DIR``: the sweep read (finished or running), then its family's tables."""
    if args.compare is not None and len(parse_list(args.compare, "compare", str)) != 2:
        raise UsageError("--compare: two comma-separated strategies (e.g. active,random; a signal sweep: planners, "
                         f"e.g. signal-and-goal,greedy), got {args.compare!r}")
    family = _family(args.dir)
    return _after_progress(f"summary: reading {args.dir} and computing its intervals",
                           lambda: family.commands().summary(args, *_read_running(args.dir)))


def _after_progress(what: str, work) -> int:
    """``work()``'s status, its standard output printed at once after ``working(what)``'s progress line (so
    that a ticking line and the tables do not interleave on a terminal)."""
    said = io.StringIO()
    with working(what), contextlib.redirect_stdout(said):
        status = work()
    print(said.getvalue(), end="")
    return status


def _family(folder: str):
    """The family of a sweep folder (``families.family_of_sweep``), its errors named ``DIR``."""
    from birl_jax.families import FamilyError, family_of_sweep

    try:
        return family_of_sweep(folder)
    except FamilyError as err:
        raise UsageError(f"DIR: {err}") from None


def summary_particle(args, metrics: dict, conditions: list[dict]) -> int:
    """``summary`` of a particle sweep: each metric at the chosen steps, solved fractions, ``--compare``."""
    from birl_jax.report import SUMMARY_METRICS, comparison_table, markdown_table

    rows, comparison, strategies = _summary_rows(args, metrics, conditions)
    from birl_jax.sweep import impossible_steps

    if args.json:
        document = {"conditions": [{**row, "steps_to_solve": list(row["steps_to_solve"])} for row in rows],
                    "impossible_steps": impossible_steps(args.dir)}
        if comparison is not None:
            document["comparison"] = {"strategies": list(strategies), "rows": comparison}
        print(json.dumps(_finite(document), allow_nan=False))
        return 0
    titles = {"solved": "solved (policy loss < 0.01), fraction of runs [95 % Wilson interval]",
              "steps_to_solve": "steps to solve (the loss stays < 0.01 from then on)"}
    for metric in ("solved", "steps_to_solve", *[name for name in SUMMARY_METRICS if name in metrics]):
        title = titles.get(metric, f"{metric}, mean ± std")
        print(f"{title}\n\n{markdown_table(rows, metric)}\n")
    if comparison is not None:
        print(f"paired comparison of the steps to solve, {strategies[0]} - {strategies[1]} (run r of each condition "
              f"has the same true task; a run never solved counts as {metrics['policy_loss'].shape[2]}): median "
              f"difference with a 95 % percentile-bootstrap interval (10,000 resamples), Wilcoxon signed-rank "
              f"p-value\n\n{comparison_table(comparison, strategies)}\n")
    from birl_jax.cli.learning import print_impossible

    print_impossible(args.dir)
    return 0


def _print_diagnosis(records: list, counts: dict, picked: bool) -> None:
    print(f"{len(records)} {'picked' if picked else 'unsolved'} run(s): {counts['inference failure']} inference "
          f"failure(s) (the truth scores higher), {counts['ambiguous']} ambiguous (the belief scores at least as high)")
    if not records:
        return
    print()
    _print_table(("condition", "profile", "strategy", "run", "loss", "truth (task, profile)", "log-lik",
                  "belief (task, profile)", "log-lik", "verdict"),
                 [(r["condition"], r["profile"], r["strategy"], r["run"], f"{r['policy_loss']:.3f}",
                   f"{r['truth']['task']}, {r['truth']['profile']}", f"{r['truth']['log_lik']:.1f}",
                   f"{r['belief']['task']}, {r['belief']['profile']}", f"{r['belief']['log_lik']:.1f}", r["verdict"])
                  for r in records])


def _print_table(headings, rows) -> None:
    """A Markdown table."""
    print("| " + " | ".join(headings) + " |\n|" + "---|" * len(headings))
    for cells in rows:
        print("| " + " | ".join(map(str, cells)) + " |")


def _family_command(args, name: str) -> int:
    """``birl-jax rerun|diagnose DIR``: the sweep's family's ``name`` command; a family without one is told in one
    line, naming the families that have it."""
    from birl_jax.families import all_families

    family = _family(args.dir)
    command = getattr(family.commands(), name)
    if command is None:
        having = [f.kind for f in all_families() if getattr(f.commands(), name) is not None]
        hint = (f" (run R of a {family.kind} sweep comes back the same from its sweep command with --first-run R "
                "--runs 1)" if name == "rerun" else "")
        raise UsageError(f"DIR: {args.dir} is a {family.kind} sweep; {name} applies to {' and '.join(having)} "
                         f"sweeps only{hint}")
    return command(args)


def diagnose_particle(args) -> int:
    from birl_jax.diagnose import diagnose_sweep
    from birl_jax.sweep import SweepError

    try:
        with working(f"diagnosing {args.dir}: each unsolved run's truth and belief scored on its whole session"):
            records = diagnose_sweep(args.dir, run=args.run, condition=args.condition)
    except SweepError as err:
        raise UsageError(f"DIR: {err}") from None
    except ValueError as err:
        raise UsageError(str(err)) from None
    counts = {verdict: sum(r["verdict"] == verdict for r in records) for verdict in ("inference failure", "ambiguous")}
    if args.json:
        print(json.dumps({"runs": records, "counts": counts}, allow_nan=False))
        return 0
    _print_diagnosis(records, counts, args.run is not None or args.condition is not None)
    return 0


def _cmd_merge(args) -> int:
    from birl_jax.sweep import SweepError, merge_sweeps

    try:
        metrics, conditions, config = merge_sweeps(args.dirs, args.out)
    except SweepError as err:
        raise UsageError(str(err)) from None
    print(sweep_written(args.out, next(iter(metrics.values())).shape, config.get("first_run", 0)))
    return 0


_SPREADS = {"clip": "mean ± std, clipped to the metric's range", "std": "mean ± std", "sem": "mean ± s.e.m.",
            "iqr": "median and interquartile range"}


def _n_unknown(folder: str):
    """The symbol counts' upper bound, where the sweep recorded it."""
    try:
        with open(f"{folder}/config.json") as f:
            return json.load(f)["run_config"]["learner"]["n_unknown"]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _cmd_plot(args) -> int:
    """``birl-jax plot DIR``: the flags and the output checked, the sweep read, then its family's figure."""
    from birl_jax.plotting import BANDS, SYMBOL_PANELS

    for flag, value, allowed in (("--band", args.band, BANDS), ("--symbols", args.symbols, tuple(SYMBOL_PANELS))):
        if value not in allowed:
            raise UsageError(f"{flag}: {value!r} is not allowed; allowed: {', '.join(allowed)}")
    output_file("--out", args.out, ".png")
    family = _family(args.dir)
    return _after_progress(f"plot: reading {args.dir} and drawing {args.out}",
                           lambda: family.commands().plot(args, *_read(args.dir)))


def plot_particle(args, metrics: dict, conditions: list[dict]) -> int:
    """``plot`` of a particle sweep: the paper's Figure 2 or 3 for one profile."""
    from birl_jax.plotting import figure_series, plot_figure

    profile = conditions[0]["profile"] if args.profile is None else args.profile
    try:
        series = figure_series(metrics, conditions, figure=args.figure, profile=profile, strategy=args.strategy,
                               band_kind=args.band, symbols=args.symbols, n_unknown=_n_unknown(args.dir))
    except ValueError as err:
        raise UsageError(str(err)) from None
    runs = next(iter(metrics.values())).shape[1]
    shown = ", ".join(series) if args.figure == 3 else next(iter(series))
    plot_figure(series, args.out, symbols=args.symbols,
                title=f"Figure {args.figure}: profile {profile}, {shown}, {runs} runs ({_SPREADS[args.band]})")
    print(f"wrote {args.out}")
    return 0


def _resolved(handler):
    """``handler`` called with every option's value resolved (``options.resolve``: its one default, or the flag)."""
    def with_defaults(args) -> int:
        return handler(argparse.Namespace(**{**vars(args), **resolve(args)}))

    return with_defaults


def _register_plot(sub) -> None:
    plot = Command(sub, "plot", "the paper's Figure 2 (one condition) or 3 (active vs random) of a sweep",
                   _resolved(_cmd_plot))
    plot.parser.add_argument("dir", help="a sweep's output folder")
    plot.add("--out", required=True, in_file=False, help="the PNG to write")
    plot.add("--figure", type=int, choices=(2, 3), default=3, in_file=False,
             help="2: one condition's three panels; 3: active against random")
    plot.add("--profile", type=int, in_file=False, default_text="the sweep's first", help="the profile shown")
    plot.add("--conditions", in_file=False, default_text="all",
             help="a signal sweep's conditions shown, comma-separated indices")
    plot.add("--strategy", in_file=False, default_text="the sweep's first", help="Figure 2's strategy")
    plot.add("--band", default="clip", in_file=False,
             help="the spread over runs: clip (mean ± std clipped to the metric's range), std (unclipped), "
                  "sem (± the standard error of the mean) or iqr (median and quartiles)")
    plot.add("--symbols", default="all", in_file=False,
             help="the symbols panel: all (correctly assigned symbols, the paper's), heard "
                  "(heard_symbols_correct against heard_symbols) or distinguishable (the same over "
                  "the words whose meaning the true task lets a learner tell apart)")


def _register_summary(sub) -> None:
    summary = Command(sub, "summary", "Markdown tables of a sweep's metrics (mean ± std) at chosen steps",
                      _resolved(_cmd_summary))
    summary.parser.add_argument("dir", help="a sweep's output folder, finished or still running (its complete runs)")
    summary.add("--steps", in_file=False, default_text="50, 100 and 200 where the sweep has them (a signal sweep: "
                "100 to 500), and its last step", help="comma-separated steps")
    summary.add("--compare", in_file=False,
                help="two strategies, e.g. active,random: paired comparison of their steps to solve "
                     "(median difference, 95 %% bootstrap interval, Wilcoxon p), per profile and pooled; "
                     "a signal sweep: two planners (e.g. signal-and-goal,greedy, epsilon-greedy:0.5), their "
                     "steps to the first target")
    summary.flag("--json", help="print one JSON object: conditions (and comparison with --compare)")


def _register_diagnose(sub) -> None:
    diagnose = Command(sub, "diagnose", "unsolved runs of a sweep: lock-in (the truth scores higher than the "
                                        "learner's final belief) or genuinely ambiguous",
                       _resolved(lambda args: _family_command(args, "diagnose")))
    diagnose.parser.add_argument("dir", help="a finished sweep's folder")
    diagnose.add("--run", type=non_negative_int, in_file=False, default_text="every unsolved run",
                 help="only this run, solved or not")
    diagnose.add("--condition", type=non_negative_int, in_file=False, default_text="every condition",
                 help="only this condition: its index in conditions.json, from 0, solved or not")
    diagnose.flag("--json", help="print one JSON object: runs and counts")


def _picked(text: str) -> tuple[int, list[int]]:
    condition, _, runs = text.partition(":")
    try:
        picked = []
        for part in runs.split(","):
            lo, dash, hi = part.partition("-")
            picked += list(range(int(lo), int(hi) + 1)) if dash else [int(part)]
        return int(condition), picked
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not C:R,R,... (integers, or ranges A-B)") from None


def _setting(text: str) -> tuple[str, object]:
    name, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"{text!r} is not field=value")
    try:
        return name, json.loads(value)
    except ValueError:
        return name, value


def _print_reruns(records: list, settings: dict) -> None:
    print(f"learner changes: {settings or 'none'}")
    _print_table(("condition", "profile", "strategy", "run", "loss: stored / rerun", "steps to solve: stored / rerun",
                  "profile weight: stored / rerun"),
                 [(r["condition"], r["profile"], r["strategy"], r["run"],
                   f"{r['stored']['policy_loss']:.3f} / {r['rerun']['policy_loss']:.3f}",
                   f"{r['stored']['steps_to_solve']} / {r['rerun']['steps_to_solve']}",
                   f"{r['stored']['true_profile_weight']:.3f} / {r['rerun']['true_profile_weight']:.3f}")
                  for r in records])


def rerun_particle(args) -> int:
    from birl_jax.rerun import rerun_sweep_runs
    from birl_jax.sweep import SweepError

    settings, records, identical = dict(args.set), [], True
    try:
        for rerun in rerun_sweep_runs(args.dir, args.runs, settings):
            records += rerun.records
            identical &= rerun.identical
            if not args.json:
                first = rerun.records[0]
                print(f"condition {rerun.condition} (profile {first['profile']}, {first['strategy']}): "
                      f"{len(rerun.records)} runs in {rerun.seconds:.0f} s"
                      + ("; bit-identical to the sweep" if rerun.identical else "")
                      + ("" if rerun.identical or settings else "; DIFFERS from the sweep"))
    except SweepError as err:
        raise UsageError(str(err)) from None
    if args.json:
        print(json.dumps({"set": settings, "records": records, "identical": identical}, allow_nan=False))
    else:
        _print_reruns(records, settings)
    return 1 if not settings and not identical else 0


def _register_rerun(sub) -> None:
    rerun = Command(sub, "rerun", "rerun chosen runs of a finished sweep, as they were (bit-identical, else "
                                  "exit 1) or with learner fields changed, and compare",
                    _resolved(lambda args: _family_command(args, "rerun")))
    rerun.parser.add_argument("dir", help="a finished sweep's folder")
    rerun.add("--runs", type=_picked, nargs="+", required=True, in_file=False,
              help="C:R,R,... a condition (its index in conditions.json) and its runs, A-B a range with "
                   "both ends; give several")
    rerun.add("--set", type=_setting, nargs="*", default=[], in_file=False, default_text="none, the sweep's own "
              "learner", help="field=value: a LearnerConfig field changed, the value read as JSON, else as a string")
    rerun.flag("--json", help="print one JSON object: set, records, identical")


def register(sub) -> None:
    _register_summary(sub)
    _register_plot(sub)
    _register_diagnose(sub)
    _register_rerun(sub)
    merge = Command(sub, "merge", "combine sweeps over disjoint run ranges (their configs must agree)",
                    _resolved(_cmd_merge))
    merge.parser.add_argument("dirs", nargs="+", help="finished sweep folders")
    merge.add("--out", required=True, in_file=False, help="the merged sweep's folder")
