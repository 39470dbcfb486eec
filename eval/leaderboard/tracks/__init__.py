"""The success-only and early-detection tracks, beside the main one (docs/tracks.md).

Their rules and protocol (:mod:`.protocol`), their formats and scoring (:mod:`.scoring`), and their
tables (:mod:`.table`); the harness that runs their baselines is :mod:`silentfail.eval.tracks`.
"""
