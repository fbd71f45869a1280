"""A person teaches the learner: ``birl-jax teach`` in a web page or in the terminal.

``engine.TeachSession`` is the session (the learner stepping once per answer, every
step logged before the learner updates, resumable); ``web`` serves it as one page and
a JSON API, ``terminal`` as plain text on stdin and stdout.
"""

from birl_jax.teach.engine import AnswerError, StaleAnswer, TeachOptions, TeachSession, teach_vocabulary

__all__ = ["AnswerError", "StaleAnswer", "TeachOptions", "TeachSession", "teach_vocabulary"]
