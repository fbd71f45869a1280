# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Reproducing Figures 2 and 3 of Lopes, Cederborg and Oudeyer (2011)
#
# A learner watches a teacher react to its actions on the object-collecting task and
# estimates, at once, the task (which objects to collect), the teacher's feedback
# protocol (one of the 8 profiles of Table I) and what the teacher's ten unknown
# words mean, under 10 % perceptual noise. This notebook runs a sweep over
# teachers and query strategies, then draws the paper's two figures from it.
#
# The size is set by the environment variable `BIRL_NOTEBOOK_SIZE`:
# `tiny` (what CI runs: seconds, numbers meaningless), `small` (the default:
# a 4x4 object task, minutes on a laptop) or `full` (the paper's 8x8 task,
# 1000 reward particles, 100 runs, 300 steps: a GPU job, see `docs/results.md`).
# This file is paired with `reproduce_paper.ipynb` by jupytext: edit either and
# run `jupytext --sync notebooks/reproduce_paper.py`.

# %%
import os
import tempfile

from IPython.display import Image, Markdown, display

from birl_jax.experiment import RunConfig
from birl_jax.learner import LearnerConfig
from birl_jax.plotting import figure_series, plot_figure
from birl_jax.report import markdown_table, summarize
from birl_jax.sweep import run_sweep
from birl_jax.tasks import object_collecting

SIZES = {
    # task side, unknown words, reward particles, runs per condition, steps, profiles
    "tiny": dict(size=2, n_unknown=2, n_reward=20, runs=2, steps=6, profiles=[3]),
    "small": dict(size=4, n_unknown=10, n_reward=200, runs=16, steps=150, profiles=[3, 5]),
    "full": dict(size=8, n_unknown=10, n_reward=1000, runs=100, steps=300, profiles=list(range(1, 9))),
}
size_name = os.environ.get("BIRL_NOTEBOOK_SIZE", "small")
if size_name not in SIZES:
    raise ValueError(f"BIRL_NOTEBOOK_SIZE must be one of {', '.join(SIZES)}, got {size_name!r}")
size = SIZES[size_name]
out = os.environ.get("BIRL_NOTEBOOK_OUT") or tempfile.mkdtemp(prefix="birl_sweep_")
print(f"size {size_name}: {size}; sweep folder {out}")

# %% [markdown]
# ## The sweep
#
# Every profile in `profiles` is simulated as a pure teacher, once with active
# queries (the learner asks about the state where its posterior disagrees most,
# by mutual information) and once with random queries. Run `r` of every
# condition draws the same true task, so the two strategies are compared on
# the same tasks. The sweep writes one file per finished chunk of runs: if
# this cell is interrupted, running it again with `resume=True` redoes only
# what is missing.

# %%
task = object_collecting(size=size["size"])
config = RunConfig(learner=LearnerConfig(n_reward=size["n_reward"], n_unknown=size["n_unknown"]),
                   steps=size["steps"])
metrics, conditions = run_sweep(task, config, size["profiles"], ["active", "random"], runs=size["runs"],
                                seed=0, out=out, resume=True)
print({name: value.shape for name, value in metrics.items()})

# %% [markdown]
# ## Figure 2: one teacher, active queries
#
# Three panels over interaction steps, the mean over runs with a band of one
# standard deviation:
#
# - **policy loss**: how much value the learner's greedy policy (under its
#   posterior-mean reward) loses against the true optimal policy, averaged
#   over states. Zero means the task is solved.
# - **weight of the true profile**: the posterior probability of the
#   teacher's real feedback protocol among the 8 of Table I. It starts at 1/8.
# - **correctly assigned symbols**: how many of the unknown words have their
#   true meaning as the posterior's most probable one. A teacher of profile 3
#   names the correct action and says "wrong" after wrong ones, so most words
#   can be learned; profile 5 speaks only after wrong actions, so few can.

# %%
profile = size["profiles"][0]
figure2 = os.path.join(out, "figure2.png")
plot_figure(figure_series(metrics, conditions, figure=2, profile=profile, strategy="active"), figure2,
            title=f"Figure 2: profile {profile}, active, {size['runs']} runs")
display(Image(figure2))

# %% [markdown]
# ## Figure 3: active against random queries
#
# The same panels for both strategies of one teacher, on the same axes. The
# paper's claim is that active queries shorten learning: the active curves of
# policy loss should fall sooner, and the true profile and the symbols should be
# found sooner.

# %%
figure3 = os.path.join(out, "figure3.png")
plot_figure(figure_series(metrics, conditions, figure=3, profile=profile), figure3,
            title=f"Figure 3: profile {profile}, active vs random, {size['runs']} runs")
display(Image(figure3))

# %% [markdown]
# ## The numbers behind the curves
#
# The fraction of runs that solved the task (policy loss below 0.01) and the
# weight of the true profile, at a few steps. `birl-jax summary DIR` prints
# the same tables for a sweep run from the command line.

# %%
steps = sorted({size["steps"] // 4, size["steps"] // 2, size["steps"]})
rows = summarize(metrics, conditions, steps)
display(Markdown(markdown_table(rows, "solved") + "\n\n" + markdown_table(rows, "true_profile_weight")))
