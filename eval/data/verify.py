r"""Check a silentfail dataset end to end (``silentfail verify``), one line per problem, naming the file.

Usage examples::

    silentfail verify --root datasets/transfer
    silentfail verify --root datasets/transfer --root datasets/insertion

    # files, schema, labels and frame counts, without decoding every video frame
    silentfail verify --root datasets/transfer --no-decode

It checks the LeRobot v3 layout and schema; that every data and video file is present and readable;
that every episode has exactly 400 rows and 400 decodable video frames; that ``robot_flag`` is true and
``gt_success`` constant within each episode; that the labels agree with ``meta/attempts.parquet`` and
with the build record's ``gt_criteria``; that the splits are valid and disjoint; and that the stats are
there. It exits 0 only if all of that holds.

Its cheap part, :func:`preflight` (files present and readable, the schema, no build running on the
root), is what ``eval``, ``card``, ``filter``, ``score``, ``push`` and the leaderboard run before they read
anything else: it stops at the first problem with one line. The files are read here directly
(pyarrow, PyAV), never through a loader that would fetch a missing file from the Hub.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from silentfail import contract
from silentfail.contract import EPISODE_FRAMES, WORK_DIR

from . import schema

TASKS_FILE = "meta/tasks.parquet"
STATS_FILE = "meta/stats.json"
# Columns every data file must hold, beyond the features: LeRobot's bookkeeping.
INDEX_COLUMNS = (contract.EPISODE_INDEX_KEY, contract.FRAME_INDEX_KEY, "index", "timestamp", "task_index")
REQUIRED_FEATURES = (*contract.JOINT_KEYS, contract.IMAGE_KEY, *contract.LABEL_KEYS)
_STAT_FIELDS = ("min", "max", "mean", "std", "count")
# Lines printed per kind of problem in one file before the rest are counted in one line.
MAX_LINES_PER_CHECK = 10


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a dataset.

    Attributes:
        path: The file (or directory) at fault.
        message: What is wrong, in one line.
        kind: ``"bad"`` (present but wrong), ``"missing"`` (absent) or ``"busy"`` (a build holds the
            root); :func:`preflight` raises ValueError, FileNotFoundError or FileExistsError for them.
    """

    path: Path
    message: str
    kind: str = "bad"

    def __str__(self) -> str:
        """``<file>: <message>``, or the message alone when it already opens with the file (schema's)."""
        return self.message if self.message.startswith(str(self.path)) else f"{self.path}: {self.message}"


@contextlib.contextmanager
def offline() -> Iterator[None]:
    """Hugging Face Hub offline mode for the block: a local root is opened without any Hub request.

    ``huggingface_hub`` checks its offline flag on every request, so a loader that would fetch a missing
    file fails at once instead of trying the network.
    """
    from huggingface_hub import constants

    previous = constants.HF_HUB_OFFLINE
    constants.HF_HUB_OFFLINE = True
    try:
        yield
    finally:
        constants.HF_HUB_OFFLINE = previous


# --- a build on the root ------------------------------------------------------------------------------


def _build_problem(root: Path) -> Problem | None:
    body = contract.lock_holder(root)
    if body is not None:
        return Problem(
            root,
            f"a running build holds this root (pid {body.get('pid')}, started {body.get('started', '?')}); "
            "wait for it to finish",
            kind="busy",
        )
    if (root / WORK_DIR).is_dir():
        return Problem(
            root / WORK_DIR,
            "an unfinished build is here; rerun its `silentfail build` command to finish it",
            kind="busy",
        )
    return None


# --- the cheap part: files present and readable, schema ------------------------------------------------


@dataclass
class _Layout:
    """What the cheap checks read, for the full ones."""

    info: dict
    episodes: object  # DataFrame of meta/episodes (no stats columns)
    data_files: list[Path]
    video_files: dict[Path, list[int]]  # each video file and the episodes (rows of ``episodes``) in it
    record: schema.BuildRecord | None
    attempts: object | None  # DataFrame


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def _read_info(root: Path, out: list[Problem], splits: tuple[str, ...] = contract.SPLITS) -> dict | None:
    try:
        info = schema.read_info(root)
    except FileNotFoundError as err:
        out.append(Problem(root / contract.INFO_FILE, _first_line(err), kind="missing"))
        return None
    except ValueError as err:
        out.append(Problem(root / contract.INFO_FILE, _first_line(err)))
        return None
    path = root / contract.INFO_FILE
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3."):
        out.append(Problem(path, f"codebase_version must be LeRobot v3.x, got {version!r}"))
    fps = info.get("fps")
    if not isinstance(fps, int) or isinstance(fps, bool) or fps <= 0:
        out.append(Problem(path, f"fps must be a positive integer, got {fps!r}"))
    for key in ("data_path", "video_path"):
        if not isinstance(info.get(key), str):
            out.append(Problem(path, f"{key} must be a path template, got {info.get(key)!r}"))
    try:
        schema.require_features(info, (*REQUIRED_FEATURES, *INDEX_COLUMNS), root)
        if (info["features"][contract.IMAGE_KEY] or {}).get("dtype") != "video":
            raise ValueError(f"{path}: {contract.IMAGE_KEY} must have dtype 'video'")
        schema.joint_names(info, root)
    except ValueError as err:
        out.append(Problem(path, _first_line(err)))
    try:
        schema.read_splits(info, root, required=splits)
    except ValueError as err:
        out.append(Problem(path, _first_line(err)))
    return info if not out else None


def _read_episodes(root: Path, info: dict, out: list[Problem]):
    import pandas as pd
    import pyarrow.parquet as pq

    files = sorted(root.glob(contract.EPISODES_GLOB))
    if not files:
        out.append(Problem(root / "meta" / "episodes", "holds no episode metadata files", kind="missing"))
        return None
    needed = [
        contract.EPISODE_INDEX_KEY,
        "length",
        "data/chunk_index",
        "data/file_index",
        "dataset_from_index",
        "dataset_to_index",
        *(f"videos/{contract.IMAGE_KEY}/{c}" for c in ("chunk_index", "file_index", "from_timestamp")),
        f"videos/{contract.IMAGE_KEY}/to_timestamp",
    ]
    tables = []
    for path in files:
        try:
            names = pq.read_schema(path).names
        except Exception as err:  # pyarrow raises several types for a damaged file
            out.append(Problem(path, f"cannot be read as parquet ({_first_line(err)})"))
            continue
        absent = [c for c in needed if c not in names]
        if absent:
            out.append(Problem(path, f"lacks the column(s) {', '.join(absent)}"))
            continue
        try:
            tables.append(schema.read_parquet(path, needed))
        except Exception as err:
            out.append(Problem(path, f"cannot be read as parquet ({_first_line(err)})"))
    if out:
        return None
    episodes = pd.concat(tables, ignore_index=True).sort_values(contract.EPISODE_INDEX_KEY)
    n = int(info["total_episodes"])
    if episodes[contract.EPISODE_INDEX_KEY].tolist() != list(range(n)):
        out.append(
            Problem(
                root / "meta" / "episodes",
                f"lists episodes {_span(episodes[contract.EPISODE_INDEX_KEY])}, but {contract.INFO_FILE} "
                f"gives total_episodes {n}",
            )
        )
        return None
    return episodes.reset_index(drop=True)


def _span(values) -> str:
    values = sorted(int(v) for v in values)
    return f"{values[0]}..{values[-1]} ({len(values)})" if values else "none"


def _files(root: Path, template: str, episodes, prefix: str, **fields) -> dict[Path, list[int]]:
    """Each file a column pair ``<prefix>/chunk_index``, ``<prefix>/file_index`` names, with its rows."""
    files: dict[Path, list[int]] = {}
    pairs = zip(episodes[f"{prefix}/chunk_index"], episodes[f"{prefix}/file_index"], strict=True)
    for row, (chunk, file) in enumerate(pairs):
        path = root / template.format(chunk_index=int(chunk), file_index=int(file), **fields)
        files.setdefault(path, []).append(row)
    return dict(sorted(files.items()))


def _check_data_files(root: Path, info: dict, files: list[Path], out: list[Problem]) -> None:
    import pyarrow.parquet as pq

    columns = [k for k, spec in info["features"].items() if (spec or {}).get("dtype") != "video"]
    n_rows = 0
    for path in files:
        if not path.is_file():
            out.append(Problem(path, "is missing (listed in meta/episodes)", kind="missing"))
            continue
        try:
            meta = pq.ParquetFile(path).metadata
            names = meta.schema.to_arrow_schema().names
        except Exception as err:
            out.append(Problem(path, f"cannot be read as parquet, truncated or damaged ({_first_line(err)})"))
            continue
        absent = [c for c in columns if c not in names]
        if absent:
            out.append(Problem(path, f"lacks the column(s) {', '.join(absent)}"))
        n_rows += meta.num_rows
    total = info.get("total_frames")
    if not out and isinstance(total, int) and n_rows != total:
        out.append(
            Problem(root / contract.INFO_FILE, f"total_frames is {total}, the data files hold {n_rows} rows")
        )


def _mp4_cut_short(path: Path) -> str | None:
    """Why ``path`` is shorter than its own MP4 boxes say, or None if its top-level boxes fit the file.

    Reads only the 8- or 16-byte header of each top-level box. A copy or download that stopped early
    ends inside a box; with the index (``moov``) at the front, FFmpeg would still open such a file.
    """
    size, offset = path.stat().st_size, 0
    with open(path, "rb") as f:
        while offset < size:
            f.seek(offset)
            header = f.read(16)
            if len(header) < 8:
                return f"is truncated: {size - offset} stray bytes at its end"
            length, kind = int.from_bytes(header[:4], "big"), header[4:8].decode("latin-1")
            if length == 1 and len(header) == 16:  # a 64-bit size follows the type
                length = int.from_bytes(header[8:16], "big")
            elif length == 0:  # the box runs to the end of the file
                return None
            if length < 8:
                return f"is not an MP4 file (box of {length} bytes at byte {offset})"
            if offset + length > size:
                return f"is truncated: its {kind!r} box ends at byte {offset + length}, the file at {size}"
            offset += length
    return None


def _check_video_files(files: list[Path], out: list[Problem]) -> None:
    import av

    for path in files:
        if not path.is_file():
            out.append(Problem(path, "is missing (listed in meta/episodes)", kind="missing"))
            continue
        reason = _mp4_cut_short(path)
        if reason is not None:
            out.append(Problem(path, reason))
            continue
        try:
            with av.open(str(path)) as container:
                if not container.streams.video:
                    out.append(Problem(path, "holds no video stream"))
        except Exception as err:  # PyAV raises per FFmpeg error code
            out.append(Problem(path, f"cannot be opened as video ({_first_line(err)})"))


def _check_meta_files(root: Path, info: dict, out: list[Problem]) -> None:
    import pyarrow.parquet as pq

    tasks = root / TASKS_FILE
    if not tasks.is_file():
        out.append(Problem(tasks, "is missing", kind="missing"))
    else:
        try:
            pq.read_table(tasks)
        except Exception as err:
            out.append(Problem(tasks, f"cannot be read as parquet ({_first_line(err)})"))
    stats_path = root / STATS_FILE
    if not stats_path.is_file():
        out.append(Problem(stats_path, "is missing: the dataset has no stats", kind="missing"))
        return
    try:
        stats = json.loads(stats_path.read_text())
    except (ValueError, OSError) as err:
        out.append(Problem(stats_path, f"is not valid JSON ({_first_line(err)})"))
        return
    if not isinstance(stats, dict):
        out.append(Problem(stats_path, "must hold a JSON object"))
        return
    for key in info["features"]:
        entry = stats.get(key)
        absent = [f for f in _STAT_FIELDS if not isinstance(entry, dict) or f not in entry]
        if absent:
            out.append(Problem(stats_path, f"has no {'/'.join(absent)} for {key}"))


def _read_builder_files(root: Path, out: list[Problem]):
    return (
        _read_or_report(schema.read_build_record, root, contract.BUILD_RECORD_FILE, out),
        _read_or_report(schema.read_attempts, root, contract.ATTEMPTS_FILE, out),
    )


def _read_or_report(reader, root: Path, name: str, out: list[Problem]):
    """``reader(root)``, or None with the problem recorded against ``root / name``."""
    try:
        return reader(root)
    except FileNotFoundError as err:
        out.append(Problem(root / name, _first_line(err), kind="missing"))
    except ValueError as err:
        out.append(Problem(root / name, _first_line(err)))
    return None


def _cheap(
    root: Path, stop_early: bool, splits: tuple[str, ...] = contract.SPLITS
) -> tuple[list[Problem], _Layout | None]:
    """The cheap checks in order; with ``stop_early`` they end at the first check that found a problem."""
    out: list[Problem] = []
    if not root.is_dir():
        what = "does not exist" if not root.exists() else "is not a directory"
        return [Problem(root, f"{what}: no dataset root here", kind="missing")], None
    problem = _build_problem(root)
    if problem is not None:
        return [problem], None
    info = _read_info(root, out, splits)
    if info is None:
        return out, None
    episodes = _read_episodes(root, info, out)
    if episodes is None:
        return out, None
    data_files = list(_files(root, info["data_path"], episodes, "data"))
    video_key = f"videos/{contract.IMAGE_KEY}"
    video_files = _files(root, info["video_path"], episodes, video_key, video_key=contract.IMAGE_KEY)
    for check in (
        lambda: _check_data_files(root, info, data_files, out),
        lambda: _check_video_files(list(video_files), out),
        lambda: _check_meta_files(root, info, out),
    ):
        check()
        if out and stop_early:
            return out, None
    record, attempts = _read_builder_files(root, out)
    return out, _Layout(info, episodes, data_files, video_files, record, attempts)


def preflight(root: str | Path, splits: tuple[str, ...] = contract.SPLITS) -> None:
    """The cheap part of :func:`verify`: stop at the first problem, before a command reads anything else.

    Checks that no build runs on the root, ``meta/info.json`` (JSON, LeRobot v3, the columns eval needs,
    the splits), the episode metadata, that every data file and video file it lists is present and
    readable (parquet footers and schemas, video headers; no frame is decoded), the tasks, the stats,
    the build record and the attempts table. On a 500-episode 480x640 dataset it took 0.2 s (1.8 s
    with the first import of pyarrow and PyAV) on a 2-core machine.

    Raises:
        FileNotFoundError: If a file is missing (the message names it).
        FileExistsError: If a running or unfinished build holds the root.
        ValueError: If a file is unreadable or not as a silentfail dataset has it (the message names it).
    """
    root = Path(root).expanduser()
    problems, _ = _cheap(root, stop_early=True, splits=splits)
    if problems:
        error = {"missing": FileNotFoundError, "busy": FileExistsError}.get(problems[0].kind, ValueError)
        raise error(str(problems[0]))


# --- the full checks -------------------------------------------------------------------------------------


class _Lines:
    """Collects problems, at most MAX_LINES_PER_CHECK per (file, kind), then one line with the count."""

    def __init__(self, out: list[Problem]):
        self.out, self.counts = out, {}

    def add(self, path: Path, kind: str, message: str) -> None:
        n = self.counts[(path, kind)] = self.counts.get((path, kind), 0) + 1
        if n <= MAX_LINES_PER_CHECK:
            self.out.append(Problem(path, message))

    def close(self) -> None:
        for (path, kind), n in self.counts.items():
            if n > MAX_LINES_PER_CHECK:
                self.out.append(Problem(path, f"... and {n - MAX_LINES_PER_CHECK} more: {kind}"))


def _bools(column):
    """(N,) bool array of a label column, stored by LeRobot as a length-1 list per row or as a scalar."""
    import numpy as np
    import pyarrow as pa

    column = column.combine_chunks()
    if pa.types.is_list(column.type) or pa.types.is_fixed_size_list(column.type):
        column = column.flatten()
    return np.asarray(column.to_numpy(zero_copy_only=False), dtype=bool)


def _check_frames(root: Path, layout: _Layout, lines: _Lines):
    """Rows per episode, frame order, labels; returns each episode's gt_success as read from the data."""
    import numpy as np
    import pyarrow.parquet as pq

    columns = [contract.EPISODE_INDEX_KEY, contract.FRAME_INDEX_KEY, *contract.LABEL_KEYS]
    per_episode: dict[int, bool] = {}
    for path in layout.data_files:
        try:
            table = pq.read_table(path, columns=columns)
        except Exception as err:
            lines.add(path, "unreadable", f"cannot be read as parquet ({_first_line(err)})")
            continue
        ep = table.column(contract.EPISODE_INDEX_KEY).to_numpy()
        frame = table.column(contract.FRAME_INDEX_KEY).to_numpy()
        labels = {k: _bools(table.column(k)) for k in contract.LABEL_KEYS}
        for e in np.unique(ep):
            rows = np.flatnonzero(ep == e)
            if len(rows) != EPISODE_FRAMES:
                lines.add(path, "rows", f"episode {int(e)} has {len(rows)} rows, expected {EPISODE_FRAMES}")
            elif not np.array_equal(np.sort(frame[rows]), np.arange(EPISODE_FRAMES)):
                lines.add(
                    path,
                    "frame_index",
                    f"episode {int(e)} does not number its frames 0..{EPISODE_FRAMES - 1}",
                )
            if not labels[contract.ROBOT_FLAG_KEY][rows].all():
                n_false = int((~labels[contract.ROBOT_FLAG_KEY][rows]).sum())
                lines.add(path, "robot_flag", f"episode {int(e)} has robot_flag false on {n_false} frames")
            gt = labels[contract.GT_SUCCESS_KEY][rows]
            if gt.min() != gt.max():
                lines.add(path, "gt_success", f"episode {int(e)} changes gt_success within the episode")
            per_episode.setdefault(int(e), bool(gt[0]))
    expected = set(range(int(layout.info["total_episodes"])))
    absent = sorted(expected - set(per_episode))
    if absent and not any(p.message.startswith("cannot be read") for p in lines.out):
        lines.add(root / "data", "absent", f"holds no rows of episode(s) {absent[:10]}")
    return per_episode


def _check_videos(layout: _Layout, fps: int, decode: bool, lines: _Lines) -> None:
    """Decodable frames per episode: every episode's time range in its file holds EPISODE_FRAMES frames."""
    import av
    import numpy as np

    key = f"videos/{contract.IMAGE_KEY}"
    for path, rows in layout.video_files.items():
        spans = layout.episodes.iloc[rows]
        times = []
        try:
            with av.open(str(path)) as container:
                stream = container.streams.video[0]
                if decode:
                    stream.thread_type = "AUTO"
                    times = [float(f.time) for f in container.decode(stream)]
                else:
                    times = [float(p.pts * p.time_base) for p in container.demux(stream) if p.pts is not None]
        except Exception as err:
            lines.add(path, "decode", f"cannot be decoded after {len(times)} frames ({_first_line(err)})")
            continue
        times = np.sort(np.asarray(times))
        half = 0.5 / fps
        bounds = zip(
            spans[contract.EPISODE_INDEX_KEY],
            spans[f"{key}/from_timestamp"],
            spans[f"{key}/to_timestamp"],
            strict=True,
        )
        for e, start, stop in bounds:
            n = int(((times >= start - half) & (times < stop - half)).sum())
            if n != EPISODE_FRAMES:
                what = "decodable frames" if decode else "video frames"
                lines.add(path, "frames", f"episode {int(e)} has {n} {what}, expected {EPISODE_FRAMES}")


def _check_labels(root: Path, layout: _Layout, per_episode: dict[int, bool], lines: _Lines) -> None:
    """The data's labels against the attempts table, and the attempts' labels against gt_criteria."""
    import numpy as np

    from .criteria import check_criteria, labels_from_criteria

    attempts, path = layout.attempts, root / contract.ATTEMPTS_FILE
    kept = attempts[attempts["kept"].astype(bool)]
    n = int(layout.info["total_episodes"])
    if sorted(kept[contract.EPISODE_INDEX_KEY].astype(int)) != list(range(n)):
        lines.add(
            path,
            "kept",
            f"kept attempts give episodes {_span(kept[contract.EPISODE_INDEX_KEY])}, the dataset has {n}",
        )
    if not kept[contract.ROBOT_FLAG_KEY].astype(bool).all():
        lines.add(path, "kept", "lists a kept attempt whose robot_flag is false")
    dropped = attempts[~attempts["kept"].astype(bool)]
    if (dropped[contract.EPISODE_INDEX_KEY].astype(int) != -1).any():
        lines.add(path, "kept", "gives an episode index to an attempt that was not kept")
    for e, gt in zip(
        kept[contract.EPISODE_INDEX_KEY].astype(int), kept[contract.GT_SUCCESS_KEY].astype(bool), strict=True
    ):
        if e in per_episode and per_episode[e] != gt:
            lines.add(
                path, "labels", f"episode {e}: gt_success is {gt} here and {per_episode[e]} in the data"
            )
    record = layout.record
    if record is None or record.criteria is None:
        return
    try:
        criteria = check_criteria(record.criteria, attempts.columns)
    except ValueError as err:
        lines.add(record.path, "criteria", _first_line(err))
        return
    flagged = attempts[attempts[contract.ROBOT_FLAG_KEY].astype(bool)]
    derived = labels_from_criteria(flagged, criteria)
    stored = flagged[contract.GT_SUCCESS_KEY].to_numpy(dtype=bool)
    for i in np.flatnonzero(derived != stored):
        attempt = int(flagged["attempt_index"].iloc[i]) if "attempt_index" in flagged else int(i)
        lines.add(
            path,
            "criteria",
            f"attempt {attempt}: gt_criteria of {contract.BUILD_RECORD_FILE} give gt_success "
            f"{bool(derived[i])}, the table has {bool(stored[i])}",
        )


def verify(root: str | Path, decode: bool = True) -> list[Problem]:
    """Check a dataset end to end (see the module docstring); an empty list means it is sound.

    Args:
        root: Dataset root directory.
        decode: Decode every video frame; False counts the frames from the container's packets.

    Returns:
        Every problem found, one per line, each naming its file.
    """
    root = Path(root).expanduser()
    problems, layout = _cheap(root, stop_early=False)
    if layout is None or any(p.path in {*layout.data_files, *layout.video_files} for p in problems):
        return problems  # the frame checks would only repeat that a file cannot be read
    lines = _Lines(problems)
    per_episode = _check_frames(root, layout, lines)
    _check_videos(layout, int(layout.info["fps"]), decode, lines)
    if layout.attempts is not None:
        _check_labels(root, layout, per_episode, lines)
    lines.close()
    return problems
