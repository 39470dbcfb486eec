"""The leaderboard: submissions scored against withheld labels, ranked in rank groups, published.

At this level, what every part shares: the ground truth a submission is scored against
(:mod:`.truth`), the predictions file format and its checks (:mod:`.submission`) and result files
written whole (:mod:`.store`). Then, by role: the main track's scoring, re-scoring, rank groups and
table (:mod:`.main_track`); the success-only and early-detection tracks (:mod:`.tracks`); the private
test set's releases and answer keys (:mod:`.private_set`); and what the leaderboard shows, its Markdown
file and its submission page (:mod:`.publish`).
"""
