"""What the leaderboard shows: its Markdown file and its submission page.

:mod:`.markdown` writes every table into one file (``silentfail leaderboard``); :mod:`.space` is the
Gradio page that takes submissions and shows the tables (``silentfail serve``).
"""
