"""``silentfail leaderboard``: every result in a folder re-scored, ranked and written as one Markdown file.

The main track's results become its tables (:mod:`silentfail.eval.leaderboard.main_track.table`), the
tracks' results the tracks' tables after them (:mod:`silentfail.eval.leaderboard.tracks.table`); a
folder of track results alone gives the tracks' tables alone. ``eval/leaderboard/LEADERBOARD.md`` and
``eval/leaderboard/TRACKS.md`` are made so. Every result is re-scored against the ground truth the job
names first, and the file is written whole or not at all.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ...data.decision import read_decision
from ..main_track.rescore import load_entries, load_truths, recover_truths, rescore_entries
from ..main_track.scoring import bootstrap_protocol, check_bootstrap
from ..main_track.table import rank, render_markdown
from ..store import write_atomic
from ..tracks.protocol import SUCCESS_ONLY, load_calibration
from ..tracks.table import load_track_entries, rank_tracks, render_tracks, rescore_track_entries


def parse_known_fingerprint(text: str) -> tuple[str, str]:
    """Split ``TASK=FINGERPRINT`` (the leaderboard's ``--truth-from-entries``).

    Raises:
        ValueError: If it is not shaped so.
    """
    task, sep, known = str(text).partition("=")
    if not sep or not task.strip() or not known.strip():
        raise ValueError(f"truth_from_entries must be TASK=FINGERPRINT, got {text!r}")
    return task.strip(), known.strip()


@dataclass(frozen=True)
class LeaderboardConfig:
    """A leaderboard job.

    Attributes:
        results: Directory of result JSON files written by ``silentfail score``.
        out: Markdown file to write (replaced if it exists: it is derived from ``results``).
        roots: Labelled dataset roots whose test splits are the ground truth, one per task.
        answer_keys: Answer keys from ``silentfail release``, one per task (with ``roots``, at most one
            source per task).
        truth_from_entries: ``TASK=FINGERPRINT`` items: that task's ground truth is rebuilt from its
            entries' per-episode labels, which must all agree, and accepted only if it has that
            fingerprint (the one a table made from the dataset printed; at least 12 hex digits).
        n_resamples: Bootstrap resamples every entry must have been scored with.
        confidence: Interval confidence level every entry must have been scored with.
        random_state: Bootstrap seed every entry must have been scored with.
        train_roots: Labelled training datasets (a release's ``<repo>_train``) of tasks scored with an
            answer key, whose calibration sets the success-only results are checked against (a
            root's own train split serves its task).
    """

    results: str
    out: str
    roots: tuple[str, ...] = ()
    answer_keys: tuple[str, ...] = ()
    truth_from_entries: tuple[str, ...] = ()
    n_resamples: int = 2000
    confidence: float = 0.95
    random_state: int = 42
    train_roots: tuple[str, ...] = ()

    def __post_init__(self):
        """Validate values."""
        for field_name in ("results", "out"):
            if not str(getattr(self, field_name)):
                raise ValueError(f"{field_name} must be a path, got ''")
        for field_name in ("roots", "answer_keys", "truth_from_entries", "train_roots"):
            object.__setattr__(self, field_name, tuple(str(v) for v in getattr(self, field_name)))
        if not self.roots and not self.answer_keys and not self.truth_from_entries:
            raise ValueError("roots, answer_keys or truth_from_entries must name the ground truth, got none")
        for item in self.truth_from_entries:
            parse_known_fingerprint(item)
        check_bootstrap(self.n_resamples, self.confidence)

    @property
    def protocol(self) -> dict:
        """The bootstrap settings, in a result's ``bootstrap`` shape."""
        return bootstrap_protocol(self.n_resamples, self.confidence, self.random_state)


def write_leaderboard(config: LeaderboardConfig) -> Path:
    """Read, re-score, rank and render every result in ``config.results`` into ``config.out``.

    Every entry is re-scored against the ground truth of ``config`` (its roots, answer keys and
    truths rebuilt from the entries) first; the file is then written whole (through a temporary file,
    :func:`~silentfail.eval.leaderboard.store.write_atomic`), never half-replaced.

    Returns:
        The path written.

    Raises:
        FileNotFoundError: If the results directory is missing.
        ValueError: As :func:`load_entries`, :func:`recover_truths`, :func:`rescore_entries` and
            :func:`rank`, or if two sources give one task's ground truth.
    """
    truths = load_truths(config.roots, config.answer_keys)
    track_entries = load_track_entries(config.results)
    # A folder of track results alone is a leaderboard too (the tracks' tables without the main one's).
    entries = load_entries(config.results, required=not track_entries)
    known = dict(parse_known_fingerprint(item) for item in config.truth_from_entries)
    for task, split in recover_truths(entries + track_entries, known, config.results).items():
        if task in truths:
            raise ValueError(f"two ground truths for task {task!r}: {truths[task].source} and the entries'")
        truths[task] = split
    text = render_markdown(rank(rescore_entries(entries, truths, config.protocol), truths)) if entries else ""
    if track_entries:
        text += ("\n" if text else "") + _render_track_tables(track_entries, truths, config)
    return write_atomic(config.out, text, replace=True)


def _render_track_tables(entries: list[dict], truths: dict, config: LeaderboardConfig) -> str:
    """The tracks' tables of ``entries``, re-scored against ``truths``.

    The calibration sets come from the roots' and training roots' train splits, read only when a
    success-only result needs one; where each failure is decided, from the roots.
    """
    calibrations = {}
    if any(e["track"] == SUCCESS_ONLY for e in entries):
        for root in (*config.roots, *config.train_roots):
            calibration = load_calibration(root)
            calibrations[calibration.task] = calibration
    decisions = {}
    for root in config.roots:
        decision = read_decision(root)
        if decision:
            decisions[decision["task"]] = decision
    rescored = rescore_track_entries(entries, truths, calibrations, config.protocol)
    return render_tracks(rank_tracks(rescored, truths), decisions)
