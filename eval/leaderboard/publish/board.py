"""The submission server's state: the ground truth, the stored entries of every track, ranked and rendered.

A :class:`Board` holds, per task, the ground truth its answer key gives and, for the success-only track,
the calibration set of its labelled training data (a release's ``<repo>_train``, ``serve --train-root``).
It takes two kinds of upload: a main-track predictions file (:meth:`Board.submit`) and a track
submission, a predictions table plus its protocol file (:meth:`Board.submit_track`, what ``silentfail
score --protocol`` scores). Each is checked with the scorer's own checks, bounded in bytes and rows,
scored against the answer key, stored in the results folder (``<name>_<task>.json``, or
``<name>_<task>_<track>.json``; written whole or not at all, never replacing a file:
:mod:`silentfail.eval.leaderboard.store`) and placed in its table's rank groups, with its paired
difference against the leader. A refused upload raises one ``ValueError`` line naming the problem, and
writes nothing.

The answer keys are read once; no message carries them or a path to them, and the uploads are named by
their file names, not by their server-side temporary paths. Stored results of every track are re-scored
against the keys when the board starts, so a results folder that was edited stops the server before the
page is served; the temporary file of a write cut short (a server killed while storing) is removed then.
"""

from __future__ import annotations

import logging
import re
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from ..main_track.rescore import load_entries, load_truths, rescore_entries
from ..main_track.scoring import bootstrap_protocol, build_result, check_bootstrap
from ..main_track.table import rank, render_markdown
from ..main_track.text import scored_on
from ..store import remove_partial_writes, write_result
from ..submission import check_predictions, read_predictions
from ..tracks.protocol import SUCCESS_ONLY, TRACK_NAMES, CalibrationSet, load_calibration, read_protocol
from ..tracks.scoring import build_track_result, check_track_predictions, read_track_predictions
from ..tracks.table import (
    TRACK_INTRODUCTIONS,
    TRACK_TITLES,
    load_track_entries,
    rank_tracks,
    render_tracks,
    rescore_track_entries,
)
from ..truth import TestSplit

logger = logging.getLogger(__name__)

# A name becomes part of a file name and a table cell: letters, digits, '.', '_', '-', up to 64.
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
# An environment variable's name, as POSIX shells accept it.
ENV_NAME_PATTERN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
PREDICTIONS_FILE = "predictions file (.csv or .parquet)"
PROTOCOL_FILE = "protocol file (.json)"
# Why a task takes no success-only submission here (its table says so, and so does a refused upload).
_NO_CALIBRATION = (
    "The success-only track takes no {task} submissions here: the server holds no labelled training data "
    "for {task}'s calibration set (serve --train-root)."
)


@dataclass(frozen=True)
class ServeConfig:
    """A submission server.

    Attributes:
        answer_keys: Answer key files from ``silentfail release``, one per task; empty when
            ``answer_keys_env`` names the keys.
        results: Directory the scored submissions of every track are stored in (created if missing).
        max_upload_bytes: Largest file accepted (a predictions or protocol file), in bytes.
        max_rows: Most rows a predictions file may have.
        n_resamples: Bootstrap resamples per metric.
        confidence: Interval confidence level.
        random_state: Bootstrap seed.
        answer_keys_env: Name of an environment variable (a Space secret) holding the answer keys' JSON,
            one key or a list of them, in place of ``answer_keys``; read when the server starts
            (:func:`~silentfail.eval.leaderboard.private_set.answer_key.answer_keys_from_env`).
        train_roots: Labelled training datasets (a release's ``<repo>_train``), at most one per task with an
            answer key, whose train splits give the success-only track's calibration sets; a task without
            one takes no success-only submission.
    """

    answer_keys: tuple[str, ...]
    results: str
    max_upload_bytes: int = 1_000_000
    max_rows: int = 10_000
    n_resamples: int = 2000
    confidence: float = 0.95
    random_state: int = 42
    answer_keys_env: str = ""
    train_roots: tuple[str, ...] = ()

    def __post_init__(self):
        """Validate values."""
        object.__setattr__(self, "answer_keys", tuple(str(k) for k in self.answer_keys))
        object.__setattr__(self, "train_roots", tuple(str(r) for r in self.train_roots))
        if bool(self.answer_keys) == bool(self.answer_keys_env):
            raise ValueError(
                f"give exactly one of answer_keys and answer_keys_env, got answer_keys={self.answer_keys!r}, "
                f"answer_keys_env={self.answer_keys_env!r}"
            )
        if not all(self.answer_keys):
            raise ValueError(f"answer_keys must name files, got {self.answer_keys!r}")
        if not all(self.train_roots):
            raise ValueError(f"train_roots must name dataset folders, got {self.train_roots!r}")
        if self.answer_keys_env and not ENV_NAME_PATTERN.fullmatch(str(self.answer_keys_env)):
            raise ValueError(
                f"answer_keys_env must be an environment variable's name, got {self.answer_keys_env!r}"
            )
        if not str(self.results):
            raise ValueError("results must be a path, got ''")
        for field_name in ("max_upload_bytes", "max_rows"):
            value = getattr(self, field_name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{field_name} must be a positive integer, got {value!r}")
        check_bootstrap(self.n_resamples, self.confidence)

    @property
    def protocol(self) -> dict:
        """The bootstrap settings, in a result's ``bootstrap`` shape."""
        return bootstrap_protocol(self.n_resamples, self.confidence, self.random_state)


def load_calibrations(train_roots, truths: dict[str, TestSplit]) -> dict[str, CalibrationSet]:
    """The success-only track's calibration set per task, from labelled training datasets.

    Raises:
        FileNotFoundError: If a dataset is missing.
        ValueError: If a dataset's task has no ground truth, two datasets are one task's, or as
            :func:`~silentfail.eval.leaderboard.tracks.protocol.load_calibration`.
    """
    calibrations: dict[str, CalibrationSet] = {}
    for root in train_roots:
        calibration = load_calibration(root)
        if calibration.task not in truths:
            raise ValueError(
                f"training data {root} is {calibration.task}'s, and no answer key is for that task"
            )
        if calibration.task in calibrations:
            raise ValueError(
                f"two training datasets for task {calibration.task!r}: "
                f"{calibrations[calibration.task].source} and {root}"
            )
        calibrations[calibration.task] = calibration
    return calibrations


def _taken(name: str, task: str, track: str) -> str:
    where = f" on the {track} track" if track else ""
    return f"name {name!r} is taken for {task}{where}; submissions are never replaced"


@contextmanager
def as_submitted(*paths: Path) -> Iterator[None]:
    """Name uploads by their file names, as the submitter knows them, in a ``ValueError`` raised inside.

    Raises:
        ValueError: The one raised inside, its server-side temporary paths replaced by file names.
    """
    try:
        yield
    except ValueError as err:
        message = str(err)
        for path in paths:
            message = message.replace(str(path), path.name)
        raise ValueError(message) from None


def placing(name: str, group: list[dict]) -> dict:
    """Where the entry ``name`` stands in its ranked table (one table's entries, as ranked).

    Returns:
        ``rank`` (its rank group), ``n_ranked``, ``n_sharing`` (other entries with that rank), ``leader``
        (the leader's name) and ``vs_leader`` (its paired difference against the leader, None when it
        leads).
    """
    mine = next(e for e in group if e["submission"] == name)
    leader = next(e for e in group if e["leader"])
    return {
        "rank": mine["rank"],
        "n_ranked": len(group),
        "n_sharing": sum(e["rank"] == mine["rank"] for e in group) - 1,
        "leader": leader["submission"],
        "vs_leader": mine["vs_leader"],
    }


class Board:
    """The server's state: per task the ground truth (and calibration set), the ranked, re-scored entries.

    Args:
        config: The server's settings.

    Raises:
        FileNotFoundError: If an answer key file or a training dataset is missing.
        ValueError: If a key is invalid, the variable of ``answer_keys_env`` is unset or not JSON, a training
            dataset is refused (:func:`load_calibrations`), or a stored result fails re-scoring.
    """

    def __init__(self, config: ServeConfig):
        self.config = config
        self._truths = load_truths(answer_keys=config.answer_keys, answer_keys_env=config.answer_keys_env)
        self._calibrations = load_calibrations(config.train_roots, self._truths)
        self.results = Path(config.results)
        self.results.mkdir(parents=True, exist_ok=True)
        for path in remove_partial_writes(self.results):
            logger.warning("removed %s, the temporary file of a write cut short", path.name)
        stored = load_entries(self.results, required=False)
        self.entries = rescore_entries(stored, self._truths, config.protocol)
        stored_tracks = load_track_entries(self.results)
        self.track_entries = rescore_track_entries(
            stored_tracks, self._truths, self._calibrations, config.protocol
        )
        self._lock = threading.Lock()
        self._comparisons: dict = {}  # per table, the paired differences computed so far (groups.py)
        self._track_comparisons: dict = {}
        self._rank_main()
        self._rank_tracks()

    @property
    def tasks(self) -> list[str]:
        """The tasks that can be submitted to on the main track."""
        return sorted(self._truths)

    def track_tasks(self, track: str) -> list[str]:
        """The tasks a track takes submissions for: success-only needs the task's calibration set."""
        return [t for t in self.tasks if track != SUCCESS_ONLY or t in self._calibrations]

    def _rank_main(self) -> None:
        self._ranked = rank(list(self.entries), self._truths, self._comparisons) if self.entries else {}
        empty = [
            f"\n## {task}\n\n{scored_on(split.test_set, split.public_dataset)}\n\nNo submissions yet.\n"
            for task, split in sorted(self._truths.items())
            if task not in self._ranked
        ]
        text = render_markdown(self._ranked) if self._ranked else "# Leaderboard: false-success detection\n"
        self._markdown = text + "".join(empty)  # rendered once per change, not once per page view

    def _rank_tracks(self) -> None:
        self._track_ranked = rank_tracks(list(self.track_entries), self._truths, self._track_comparisons)
        self._track_markdown = {track: self._render_track(track) for track in TRACK_NAMES}

    def _render_track(self, track: str) -> str:
        ranked = {key: group for key, group in self._track_ranked.items() if key[0] == track}
        text = (
            render_tracks(ranked) if ranked else f"# {TRACK_TITLES[track]}\n\n{TRACK_INTRODUCTIONS[track]}\n"
        )
        taken = self.track_tasks(track)
        empty = [
            f"\n## {TRACK_TITLES[track]}: {task}\n\n{scored_on(split.test_set, split.public_dataset)}\n\n"
            + ("No submissions yet." if task in taken else _NO_CALIBRATION.format(task=task))
            + "\n"
            for task, split in sorted(self._truths.items())
            if (track, task) not in ranked
        ]
        return text + "".join(empty)

    def markdown(self) -> str:
        """Every task's main-track table, with intervals and rank groups (an empty task says so)."""
        return self._markdown

    def track_markdown(self, track: str) -> str:
        """One track's tables, as ``silentfail leaderboard`` renders them (an empty task says so)."""
        return self._track_markdown[track]

    def submit(self, upload: str | Path | None, name: str, task: str) -> dict:
        """Check, score, store and rank one main-track upload.

        Args:
            upload: The uploaded predictions file (a server-side temporary path).
            name: The submission name.
            task: The task it is for.

        Returns:
            The stored result, with its :func:`placing` added.

        Raises:
            ValueError: If the upload, the name or the task is refused; nothing is written then.
        """
        name = self._check_name(name)
        split = self._check_task(task, self.tasks)
        path = self._uploaded(upload, PREDICTIONS_FILE)
        with as_submitted(path):
            predictions = read_predictions(path)
            self._check_rows(len(predictions), path)
            check_predictions(predictions, path, split)
        self._check_free(name, task)  # before scoring, so a taken name costs no bootstrap
        return self._store(build_result(predictions, split, name, path.name, **self.config.protocol))

    def submit_track(
        self, upload: str | Path | None, protocol: str | Path | None, name: str, task: str, track: str
    ) -> dict:
        """Check, score, store and rank one track submission: its predictions and its protocol file.

        The checks are ``silentfail score --protocol``'s: the protocol
        (:func:`~silentfail.eval.leaderboard.tracks.protocol.parse_protocol`), which must declare
        ``track``, then the table's format and its coverage of the test split (and, success-only, of the
        task's calibration set).

        Args:
            upload: The uploaded predictions table (a server-side temporary path).
            protocol: The uploaded protocol file.
            name: The submission name.
            task: The task it is for.
            track: The track it is submitted to, one of
                :data:`~silentfail.eval.leaderboard.tracks.protocol.TRACK_NAMES`.

        Returns:
            The stored track result, with its :func:`placing` in its track's table added.

        Raises:
            ValueError: If either file, the name, the task or the track is refused; nothing is written then.
        """
        if track not in TRACK_NAMES:
            raise ValueError(f"track must be one of {', '.join(TRACK_NAMES)}, got {track!r}")
        name = self._check_name(name)
        split = self._check_task(task, self.track_tasks(track), track)
        protocol_path = self._uploaded(protocol, PROTOCOL_FILE)
        path = self._uploaded(upload, PREDICTIONS_FILE)
        calibration = self._calibrations.get(task) if track == SUCCESS_ONLY else None
        with as_submitted(path, protocol_path):
            declared = read_protocol(protocol_path)
            if declared.track != track:
                raise ValueError(
                    f"{protocol_path}: the protocol is for the {declared.track} track, not {track}; "
                    "submit it on that track's tab"
                )
            frame = read_track_predictions(path, track)
            self._check_rows(len(frame), path)
            check_track_predictions(frame, path, track, split, calibration)
        self._check_free(name, task, track)
        settings = self.config.protocol
        return self._store(
            build_track_result(frame, declared, split, calibration, name, path.name, **settings)
        )

    def _check_name(self, name: str) -> str:
        name = (name or "").strip()
        if not NAME_PATTERN.fullmatch(name):
            raise ValueError(f"name must be 1-64 letters, digits, '.', '_' or '-', got {name!r}")
        return name

    def _check_task(self, task: str, allowed: list[str], track: str = "") -> TestSplit:
        if track == SUCCESS_ONLY and task in self._truths and task not in allowed:
            raise ValueError(_NO_CALIBRATION.format(task=task))
        if task not in allowed:
            raise ValueError(f"task must be one of {', '.join(allowed) or '(none)'}, got {task!r}")
        return self._truths[task]

    def _uploaded(self, upload: str | Path | None, what: str) -> Path:
        if upload is None:
            raise ValueError(f"choose a {what} to upload")
        path = Path(upload)
        if not path.is_file():
            raise ValueError(f"{path.name}: the upload is no longer on the server; upload it again")
        size = path.stat().st_size
        if size > self.config.max_upload_bytes:
            raise ValueError(f"{path.name}: {size} bytes; the limit is {self.config.max_upload_bytes}")
        return path

    def _check_rows(self, n_rows: int, path: Path) -> None:
        if n_rows > self.config.max_rows:
            raise ValueError(f"{path}: {n_rows} rows; the limit is {self.config.max_rows}")

    def _check_free(self, name: str, task: str, track: str = "") -> None:
        entries = [e for e in self.track_entries if e["track"] == track] if track else self.entries
        if any(e["task"] == task and e["submission"].lower() == name.lower() for e in entries):
            raise ValueError(_taken(name, task, track))

    def _store(self, result: dict) -> dict:
        """Write a scored result under its name (refused if taken meanwhile), then rank its table again."""
        name, task, track = result["submission"], result["task"], result.get("track", "")
        with self._lock:
            self._check_free(name, task, track)  # again: another upload may have taken it meanwhile
            out = self.results / (f"{name}_{task}_{track}.json" if track else f"{name}_{task}.json")
            try:
                write_result(result, out)
            except FileExistsError:
                raise ValueError(_taken(name, task, track)) from None
            if track:
                self.track_entries.append({**result, "path": str(out)})
                self._rank_tracks()
                group = self._track_ranked[(track, task)]
            else:
                self.entries.append({**result, "path": str(out)})
                self._rank_main()
                group = self._ranked[task]
        return {**result, **placing(name, group)}
