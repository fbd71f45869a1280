"""Is a wrong final belief the sampler's fault or the data's? Whole-session log-likelihoods of given beliefs.

A run that ends unsolved either *locked in* (an inference failure: the truth
explains the session better than what the learner settled on, so a better
sampler would have found it) or met a session that is *genuinely ambiguous*
(the learner's belief explains it at least as well as the truth). The test is
the learner's own model (docs/model.md section 5): ``session_log_likelihood`` of
a (task, profile, meaning table) over every logged step, the Q of the task
solved as the learner solves its proposals (``vi_iters`` backups from zero).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax.language import Vocabulary
from birl_jax.likelihood import observation_log_likelihood
from birl_jax.mdp import DEFAULT_TIE_TOL, value_iteration

__all__ = ["diagnose_sweep", "session_log_likelihood"]


def session_log_likelihood(task, vocabulary: Vocabulary, states, actions, utterances, hypothesis, mixture, table,
                           epsilon: float, eta: float | None = None, *, vi_iters: int = 80,
                           tie_tol: float = DEFAULT_TIE_TOL) -> float:
    """``sum_t log p(g_t | x_t, a_t, R, M, m)`` of one belief over a whole session (float64 sum).

    Args:
      hypothesis: one (unbatched) task hypothesis; mixture: ``[8]`` (one-hot for a pure profile);
      table: ``[n_unknown]`` meaning indices of the unknown words.
      states: ``[T]`` the logged states; actions: ``[T]`` their actions; utterances: ``[T]`` their words.
    """
    hypotheses = jax.tree.map(lambda x: jnp.asarray(x)[None], hypothesis)
    q, _ = value_iteration(task.mdp, task.reward(hypotheses), max_iters=vi_iters)
    states, actions, utterances = (np.asarray(a, np.int64).reshape(-1) for a in (states, actions, utterances))
    if states.size == 0:
        return 0.0
    log_lik = jax.vmap(lambda x, a, g: observation_log_likelihood(
        vocabulary, q[0, x], a, g, jnp.asarray(mixture, jnp.float32), jnp.asarray(table, jnp.int32), epsilon, eta,
        tie_tol))(jnp.asarray(states), jnp.asarray(actions), jnp.asarray(utterances))
    return float(np.sum(np.asarray(log_lik, np.float64)))


def _learner_model(config: dict, task):
    """``(vocabulary, epsilon, eta, vi_iters, tie_tol)`` of a sweep's learner, from its ``config.json``."""
    from birl_jax.language import default_vocabulary

    learner = config["run_config"]["learner"]
    pairs = learner.get("vocabulary")
    if pairs is None:
        vocabulary = default_vocabulary(task.action_names, learner["n_unknown"])[0]
    else:
        vocabulary = Vocabulary.from_pairs([tuple(p) for p in pairs], task.action_names)
    return vocabulary, learner["epsilon"], learner["eta"], learner["vi_iters"], learner["tie_tol"]


def diagnose_sweep(folder: str, run: int | None = None, condition: int | None = None,
                   solved_below: float = 0.01) -> list[dict]:
    """For each unsolved run of a sweep (or the runs picked by ``run`` and ``condition``): the whole-session
    log-likelihood of the truth against that of the learner's final belief, and the verdict.

    Returns one record per run: ``condition``, ``profile``, ``strategy``, ``run``, ``policy_loss`` (last step),
    ``truth`` and ``belief`` (each ``{"task": label, "profile": 1..8, "table": [...], "log_lik": float}``), and
    ``verdict``: ``"ambiguous"`` where the belief scores at least as high as the truth (the data cannot tell
    them apart, or favour the belief), ``"inference failure"`` where the truth scores higher (a sampler that
    found it would have been right).

    Raises:
      SweepError: not a finished sweep, or one whose chunks lack the final beliefs (an older version).
      ValueError: ``run`` or ``condition`` out of range.
    """
    from birl_jax.experiment import run_key, true_hypothesis
    from birl_jax.sweep import SweepError, read_diagnostics, read_sweep
    from birl_jax.tasks import make_task

    metrics, conditions, config = read_sweep(folder)
    diagnostics = read_diagnostics(folder)
    if "info_final_profile" not in diagnostics:
        raise SweepError(f"{folder}: its chunks hold no final beliefs (written by an older version); rerun it")
    task = make_task(config["task"])
    vocabulary, epsilon, eta, vi_iters, tie_tol = _learner_model(config, task)
    first, runs = config["first_run"], config["runs"]
    if run is not None and not first <= run < first + runs:
        raise ValueError(f"--run must be in {first}..{first + runs - 1}, got {run}")
    if condition is not None and not 0 <= condition < len(conditions):
        raise ValueError(f"--condition must be in 0..{len(conditions) - 1} (the order of conditions.json), "
                         f"got {condition}")
    model = (vocabulary, epsilon, eta, vi_iters, tie_tol)
    loss = metrics["policy_loss"][:, :, -1]
    picked = (run is not None) or (condition is not None)
    records = []
    for c, cond in enumerate(conditions):
        for i in range(runs):
            r = first + i
            if (condition is not None and c != condition) or (run is not None and r != run):
                continue
            if not picked and loss[c, i] < solved_below:
                continue
            entries = _truth_and_belief(task, model, diagnostics, (c, i), cond["profile"],
                                        true_hypothesis(task, run_key(config["seed"], r)))
            verdict = "ambiguous" if entries["belief"]["log_lik"] >= entries["truth"]["log_lik"] else \
                "inference failure"
            records.append({"condition": c, "profile": cond["profile"], "strategy": cond["strategy"], "run": r,
                            "policy_loss": float(loss[c, i]), **entries, "verdict": verdict})
    return records


def _truth_and_belief(task, model: tuple, diagnostics: dict, index: tuple[int, int], true_profile: int,
                      truth_task) -> dict[str, dict]:
    """The whole-session log-likelihood of the truth and of the learner's final belief for one run
    (``index``: its condition and row), each with its task label, profile and table."""
    from birl_jax.experiment import true_meaning_table

    vocabulary, epsilon, eta, vi_iters, tie_tol = model
    log = [diagnostics[name][index] for name in ("log_states", "log_actions", "log_utterances")]
    fields = [key[len("info_final_task_"):] for key in diagnostics if key.startswith("info_final_task_")]
    belief_task = type(truth_task)(**{f: diagnostics[f"info_final_task_{f}"][index] for f in fields})
    entries = {}
    for name, hypothesis, profile, table in (
            ("truth", truth_task, true_profile, true_meaning_table(vocabulary)),
            ("belief", belief_task, int(diagnostics["info_final_profile"][index]),
             diagnostics["info_final_table"][index])):
        log_lik = session_log_likelihood(task, vocabulary, *log, hypothesis, np.eye(8)[profile - 1], table,
                                         epsilon, eta, vi_iters=vi_iters, tie_tol=tie_tol)
        entries[name] = {"task": task.label(hypothesis), "profile": int(profile),
                         "table": [int(f) for f in np.asarray(table)], "log_lik": log_lik}
    return entries
