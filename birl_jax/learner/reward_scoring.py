"""How the reward slots are scored, chosen once: a NamedTuple of functions the kernel and the prior call.

``make_reward_scoring(spec, coupling)`` reads ``spec.reward_scoring`` (resolved by
``config.resolve``) once; the kernel (``history.build_kernel``) and the prior
(``prior.init_state``) call what it returns and never test the name again.

- ``collapsed`` (the default learner): each slot caches its collapsed terms
  (``birl_jax.learner.collapsed``); a step adds the newest step's terms to the
  cache and scores every slot from it; proposals get their terms on the whole
  history, written into the cache when they are kept.
- every other scoring (``marginal``, ``plugin``, ``joint``): nothing is cached;
  ``coupling.score_rewards`` scores the slots on the whole history.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax

from birl_jax.learner import collapsed
from birl_jax.learner.config import LearnerSpec
from birl_jax.learner.coupling import Coupling
from birl_jax.learner.moves import step_features
from birl_jax.learner.state import Features, History, LearnerState, RewardFilter
from birl_jax.particles import normalize

__all__ = ["RewardScoring", "collapsed_scores", "make_reward_scoring"]


class RewardScoring(NamedTuple):
    """The reward slots' scoring.

    ``empty_terms() -> terms or None``: the slots' cache at the start (None: no cache).
    ``step_scores(rewards, before, newest, history) -> (rewards, scores[N] or None)``: at a step, the
    slots' scores from their cache (None: the caller scores them on the whole history).
    ``for_proposals(state, history, mixture) -> (terms or None, score)``: how ``moves.move_rewards``
    scores proposals: ``score(terms(features))`` with a cache, else ``score(features)``.
    """

    empty_terms: Callable
    step_scores: Callable
    for_proposals: Callable


def collapsed_scores(spec: LearnerSpec, rewards: RewardFilter, before: LearnerState, newest: Features,
                     history: History) -> tuple[RewardFilter, jax.Array]:
    """The collapsed scoring's step: every slot's cached terms with the newest step added, and its scores ``[N]``.

    ``rewards`` already holds the newest step's features (``record_features``);
    ``before`` is the state before the step, whose last step the append
    overwrote if the history was full. That step's features are computed again
    from the slots' Q (the row the cache held): read from the cache, the old row
    made XLA copy the whole features cache before the append's in-place write,
    and again at the end of the step (four copies of 1-9 MB a step).
    """
    last = before.history.states.shape[0] - 1
    replaced = step_features(spec, before.rewards.q_values, before.history.states[last],
                             before.history.actions[last])
    terms = collapsed.add_step(spec.vocabulary, spec.epsilon, rewards.terms, newest, history,
                               before.history, replaced)
    return rewards._replace(terms=terms), collapsed.scores(terms, normalize(before.profile_log_prior))


def _collapsed(spec: LearnerSpec) -> RewardScoring:
    config = spec.config

    def for_proposals(state: LearnerState, history: History, mixture):
        del mixture  # the collapsed terms sum the profiles out
        terms = functools.partial(collapsed.history_terms, spec.vocabulary, spec.epsilon, history=history,
                                  block=config.history_block)
        return terms, functools.partial(collapsed.scores, profile_log_prior=normalize(state.profile_log_prior))

    return RewardScoring(lambda: collapsed.empty_terms(spec.vocabulary, spec.num_slots),
                         functools.partial(collapsed_scores, spec), for_proposals)


def _uncached(coupling: Coupling) -> RewardScoring:
    def for_proposals(state: LearnerState, history: History, mixture):
        return None, functools.partial(coupling.score_rewards, history=history, mixture=mixture,
                                       profile_emission=state.profile_emission,
                                       profile_log_prior=state.profile_log_prior)

    return RewardScoring(lambda: None, lambda rewards, before, newest, history: (rewards, None), for_proposals)


def make_reward_scoring(spec: LearnerSpec, coupling: Coupling) -> RewardScoring:
    """The scoring ``spec.reward_scoring`` names (the one place that reads the name)."""
    return _collapsed(spec) if spec.reward_scoring == "collapsed" else _uncached(coupling)
