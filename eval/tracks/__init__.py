"""The harness of the leaderboard's two extra tracks (docs/tracks.md): it runs their baselines itself.

:mod:`.success_only` fits one-class detectors on the train split's true successes alone and scores
the calibration set and the test split; :mod:`.early_detection` fits detectors on prefixes of the
episodes and scores the test split at every prefix; :mod:`.run` writes both as track submissions,
scores them with the leaderboard's scorer and renders their tables (``silentfail tracks``).
"""
