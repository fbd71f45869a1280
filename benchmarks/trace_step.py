"""Where a run's step spends its time, HLO op by HLO op: a ``jax.profiler`` trace of the run's own scan.

Usage::

    XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" \
        taskset -c 0 python benchmarks/trace_step.py [--filled 200] [--steps 5] [--n-reward 1000] [--size 8] \
        [--learner '{"rejuvenation": "fixed"}'] [--top 30]

One run of the object task (profile 3, active queries) is advanced to
``--filled`` steps; then ``--steps`` steps of its scan, compiled together, are
timed and traced. Each trace event is one thunk of the compiled program (an HLO
op or fusion); its self time (less the events nested in it) is summed per op
and per the JAX operation that made it (the ``op_name`` of the compiled
program's text, its loop levels dropped), in ms per step. ``birl-jax bench``
cuts the step into the learner's stages; this says which operations inside
them cost, copies of loop-carried buffers included (they carry no op name:
they are listed under ``(no op name)`` with their shapes).
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import re
import tempfile
import time


def self_times(trace_file: str) -> tuple[collections.Counter, collections.Counter]:
    """``(microseconds of self time, number of runs)`` per op name, over every thread of a ``trace.json.gz``."""
    with gzip.open(trace_file) as f:
        events = [e for e in json.load(f)["traceEvents"] if e.get("ph") == "X"]
    by_thread = collections.defaultdict(list)
    for event in events:
        by_thread[event["pid"], event["tid"]].append(event)
    totals: collections.Counter = collections.Counter()
    counts: collections.Counter = collections.Counter()
    for thread in by_thread.values():
        thread.sort(key=lambda e: (e["ts"], -e["dur"]))
        stack: list[dict] = []
        for event in thread:
            while stack and stack[-1]["ts"] + stack[-1]["dur"] <= event["ts"]:
                stack.pop()
            name = event["name"].removeprefix("end: ")  # an asynchronous op's completion: its time is the op's
            if stack:
                totals[stack[-1]["_name"]] -= event["dur"]
            totals[name] += event["dur"]
            counts[name] += name == event["name"]
            stack.append({**event, "_name": name})
    return totals, counts


def op_names(hlo_text: str) -> tuple[dict[str, str], dict[str, str]]:
    """``(op -> the JAX operation that made it, op -> its HLO line)`` from a compiled program's text."""
    made_by, lines = {}, {}
    for match in re.finditer(r"\n\s*(?:ROOT )?%?([\w.\-]+) = ([^\n]*)", hlo_text):
        name, line = match.groups()
        lines[name] = line
        found = re.search(r'op_name="([^"]+)"', line)
        if found:
            parts = [p for p in found.group(1).split("/")[1:] if p not in ("while", "body", "cond", "closed_call")]
            made_by[name] = "/".join(parts)
    return made_by, lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--filled", type=int, default=200, help="steps taken before the traced ones")
    parser.add_argument("--steps", type=int, default=5, help="steps traced (compiled together in the scan)")
    parser.add_argument("--n-reward", type=int, default=1000)
    parser.add_argument("--size", type=int, default=8, help="the object task's side")
    parser.add_argument("--learner", default="{}", help="more LearnerConfig fields, as JSON")
    parser.add_argument("--top", type=int, default=30, help="rows of each table")
    args = parser.parse_args()

    import jax
    import jax.numpy as jnp

    from birl_jax.experiment import RunConfig, make_run_steps, run_key
    from birl_jax.learner import LearnerConfig, make_learner
    from birl_jax.tasks import object_collecting
    from birl_jax.teacher import pure_mixture

    task, capacity = object_collecting(args.size), args.filled + args.steps
    config = RunConfig(steps=capacity, learner=LearnerConfig(n_reward=args.n_reward, max_steps=capacity,
                                                             **json.loads(args.learner)))
    steps = make_run_steps(task, make_learner(task, config.learner), config)
    context, carry, _ = jax.jit(steps.start)(jax.random.key_data(run_key(0, 0)), jnp.asarray(pure_mixture(3)))

    @jax.jit
    def advance(context, carry, start, stop):
        return jax.lax.fori_loop(start, stop, lambda t, c: steps.step(context, c, t)[0], carry)

    carry = jax.block_until_ready(advance(context, carry, 0, args.filled))
    traced = advance.lower(context, carry, args.filled, capacity).compile()
    jax.block_until_ready(traced(context, carry, args.filled, capacity))  # warm
    start = time.perf_counter()
    jax.block_until_ready(traced(context, carry, args.filled, capacity))
    wall = (time.perf_counter() - start) / args.steps
    with tempfile.TemporaryDirectory() as folder:
        jax.profiler.start_trace(folder)
        jax.block_until_ready(traced(context, carry, args.filled, capacity))
        jax.profiler.stop_trace()
        totals, counts = self_times(glob.glob(f"{folder}/**/*.trace.json.gz", recursive=True)[0])
    made_by, lines = op_names(traced.as_text())
    ops = {name: us for name, us in totals.items() if name in lines}
    per_step = 1e-3 / args.steps  # microseconds in the trace -> ms per step
    by_operation: collections.Counter = collections.Counter()
    for name, us in ops.items():
        by_operation[made_by.get(name, "(no op name)")] += us
    print(f"{args.filled} filled, {args.steps} steps: {1e3 * wall:.2f} ms a step (wall), "
          f"{per_step * sum(ops.values()):.2f} ms of op self time")
    print("\n| ms a step | JAX operation |\n|---|---|")
    for name, us in by_operation.most_common(args.top):
        print(f"| {per_step * us:.3f} | {name} |")
    print("\n| ms a step | runs a step | HLO op | JAX operation |\n|---|---|---|---|")
    for name, us in collections.Counter(ops).most_common(args.top):
        print(f"| {per_step * us:.3f} | {counts[name] / args.steps:g} | `{lines[name][:110]}` | "
              f"{made_by.get(name, '(no op name)')[:120]} |")


if __name__ == "__main__":
    main()
