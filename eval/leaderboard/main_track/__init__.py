"""The main track: a detector trained on labelled false successes judges the finished episode.

Scoring a submission (:mod:`.scoring`), re-scoring stored results (:mod:`.rescore`), rank groups
(:mod:`.groups`, the rule every track ranks by) and the table (:mod:`.table`, worded by :mod:`.text`).
"""
