"""Teaching signals nobody labelled (Grizou, Lopes, Oudeyer 2013-2014): worlds with enumerated task
hypotheses, interaction frames, one Gaussian decoder per hypothesis, recorded and synthetic teachers.

Modules: ``worlds`` (gridworlds, pick-and-place, worlds from arrays), ``frames`` (feedback, guidance),
``decoder`` (stacked NIW statistics, Student-t predictives), ``datasets`` (signal sets, synthetic data,
10-fold accuracy), ``session`` (one run: ``make_signals_run``), ``sweep`` (chunked sweeps, ``summary``).
"""
