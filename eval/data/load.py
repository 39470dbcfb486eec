"""Read a silentfail dataset through LeRobot into observable episodes and scorer-only labels.

The split between what a detector may see and what only the scorer sees is made here, once:
:class:`Episode` holds the observable channels (joint state, velocity, effort, action, the final
camera frame) and nothing else; :class:`TaskData` adds the labels, the split and the builder's
attempts table, which the harness never hands to a detector.

Frame data are read column-wise from the LeRobot dataset's Arrow table (``hf_dataset``), never through
``__getitem__``, which would decode a video frame per row. Of the video only each episode's final frame
is decoded, by seeking to it in the mp4 file and time range that LeRobot's episode metadata give.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from silentfail.contract import (
    ATTEMPTS_FILE,
    EPISODE_INDEX_KEY,
    FRAME_INDEX_KEY,
    GT_SUCCESS_KEY,
    IMAGE_KEY,
    INFO_FILE,
    JOINT_KEYS,
    ROBOT_FLAG_KEY,
    TEST_SPLIT,
    TRAIN_SPLIT,
)

from .schema import (
    joint_names,
    read_attempts,
    read_build_record,
    read_info,
    read_splits,
    require_features,
)
from .verify import offline, preflight

logger = logging.getLogger(__name__)

REQUIRED_KEYS = (*JOINT_KEYS, IMAGE_KEY, GT_SUCCESS_KEY, ROBOT_FLAG_KEY)
_REPO_ID = re.compile(r"^[A-Za-z0-9][\w.-]*/[\w.-]+$")


@dataclass(frozen=True, slots=True, eq=False)
class Episode:
    """The observable record of one episode: everything a detector may use, and nothing else.

    Arrays are private, read-only copies, so no view leads back to the dataset's tables.

    Attributes:
        episode_index: The episode's index in the dataset.
        state: (T, 14) joint positions (rad; grippers normalized 0 closed .. 1 open).
        velocity: (T, 14) joint velocities (rad/s).
        effort: (T, 14) joint efforts.
        action: (T, 14) commanded joint positions.
        final_frame: (H, W, 3) uint8 RGB top-camera image at the last step, the episode's one image
            (an image field added here must join ``silentfail.eval.measure.noise.IMAGE_FIELDS``, so the
            image rungs degrade it).
        joint_names: 14 names in ALOHA order, from ``meta/info.json``.
        fps: Control and recording rate (Hz).
    """

    episode_index: int
    state: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    action: np.ndarray
    final_frame: np.ndarray
    joint_names: tuple[str, ...]
    fps: int

    @property
    def arm_indices(self) -> tuple[int, ...]:
        """Positions of the arm joints (every joint but the grippers) in the 14-vector."""
        return tuple(i for i, name in enumerate(self.joint_names) if not name.endswith("gripper"))


@dataclass(frozen=True, eq=False)
class TaskData:
    """One dataset as the scorer sees it.

    Attributes:
        root: Dataset root directory.
        task: Task name from the build config (``"transfer"`` or ``"insertion"``).
        build: The builder's stored config (``meta/silentfail_build.json``).
        episodes: Observable episodes, ordered by episode index.
        y: (n_episodes,) int labels, 1 for a false success (``gt_success`` False), 0 for a true one.
        robot_flag: (n_episodes,) bool robot flags of the kept episodes.
        train: Positions in ``episodes`` of the stored train split.
        test: Positions in ``episodes`` of the stored test split.
        attempts: The builder's attempts table (every attempt, kept or not), a DataFrame.
        criteria: The build's ``gt_criteria`` (checked against ``attempts``), or None for a dataset
            built before the outcome columns existed.
    """

    root: str
    task: str
    build: dict
    episodes: tuple[Episode, ...]
    y: np.ndarray
    robot_flag: np.ndarray
    train: np.ndarray
    test: np.ndarray
    attempts: object
    criteria: list[dict] | None = None

    @property
    def slip(self) -> bool:
        """True if the dataset was built with the slip perturbation."""
        return bool((self.build.get("perturbation") or {}).get("slip", False))

    @property
    def seed(self) -> int | None:
        """The build's base seed, if recorded."""
        return self.build.get("seed")


def _column(table, key: str, width: int | None) -> np.ndarray:
    """A column of the Arrow table as a numpy array: (N, width) for vector features, (N,) otherwise."""
    import pyarrow as pa

    col = table.column(key).combine_chunks()
    if pa.types.is_fixed_size_list(col.type) or pa.types.is_list(col.type):
        values = col.flatten().to_numpy(zero_copy_only=False)
        return values.reshape(len(col), -1) if width is None else values.reshape(len(col), width)
    return col.to_numpy(zero_copy_only=False)


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.flags.writeable = False
    return a


DECODERS = ("pyav", "opencv")


def decode_final_frames(
    path: Path, timestamps_s: list[float], fps: int, decoder: str = "pyav"
) -> list[np.ndarray]:
    """Decode single frames of one video file at the given timestamps, never the whole video.

    Each frame is reached by a seek to the keyframe before it; LeRobot's encoders use a 2-frame GOP,
    so PyAV then decodes at most two frames. OpenCV's FFmpeg seek instead lands 16 frames early and
    decodes forward (``cap_ffmpeg_impl.hpp``): the same pixels, but at 480x640 it took 10-18 ms a
    frame here against PyAV's 2.4 ms, the difference between meeting the 30 s budget for two
    500-episode datasets and missing it. OpenCV's bundled FFmpeg also has no AV1 decoder (LeRobot's
    default codec). So PyAV is the default and OpenCV remains selectable.

    Args:
        path: The mp4 file.
        timestamps_s: Ascending timestamps (s) within the file, one per wanted frame.
        fps: Frame rate of the file (Hz).
        decoder: ``"pyav"`` or ``"opencv"``.

    Returns:
        One (H, W, 3) uint8 RGB frame per timestamp, in order.

    Raises:
        ValueError: On an unknown decoder, or a frame that cannot be decoded.
    """
    if decoder == "pyav":
        return _decode_pyav(path, timestamps_s, fps)
    if decoder == "opencv":
        return _decode_opencv(path, timestamps_s, fps)
    raise ValueError(f"decoder must be one of {DECODERS}, got {decoder!r}")


def _decode_opencv(path: Path, timestamps_s: list[float], fps: int) -> list[np.ndarray]:
    import cv2

    cap = cv2.VideoCapture(str(path))
    frames = []
    try:
        for ts in timestamps_s:
            ok = cap.isOpened() and cap.set(cv2.CAP_PROP_POS_FRAMES, round(ts * fps))
            ok, bgr = cap.read() if ok else (False, None)
            if not ok:
                raise ValueError(f"OpenCV cannot decode the frame at {ts:.3f} s of {path}")
            frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    finally:
        cap.release()
    return frames


def _decode_pyav(path: Path, timestamps_s: list[float], fps: int) -> list[np.ndarray]:
    import av

    frames = []
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        for ts in timestamps_s:
            container.seek(int(ts / stream.time_base), stream=stream, backward=True)
            frame = next((f for f in container.decode(stream) if f.time >= ts - 0.5 / fps), None)
            if frame is None:
                raise ValueError(f"cannot decode the frame at {ts:.3f} s of {path}")
            frames.append(frame.to_ndarray(format="rgb24"))
    return frames


def _final_frames(
    meta, root: Path, episode_indices: list[int], decoder: str, frame: int | None = None
) -> dict[int, np.ndarray]:
    """Each episode's final top-camera frame (or frame ``frame``), located through LeRobot's metadata."""
    table = (
        meta.episodes.select_columns(["episode_index", "length", f"videos/{IMAGE_KEY}/from_timestamp"])
        .to_pandas()
        .set_index("episode_index")
    )
    fps = int(meta.fps)
    by_file: dict[Path, list[tuple[int, float]]] = {}
    for ep in episode_indices:
        if ep not in table.index:
            raise ValueError(f"episode {ep} is not in the dataset at {root}")
        length = int(table.loc[ep, "length"])
        if frame is not None and not 0 <= frame < length:
            raise ValueError(f"frame must be in [0, {length}) for episode {ep} of {root}, got {frame}")
        index = length - 1 if frame is None else frame
        ts = float(table.loc[ep, f"videos/{IMAGE_KEY}/from_timestamp"]) + index / fps
        by_file.setdefault(root / meta.get_video_file_path(ep, IMAGE_KEY), []).append((ep, ts))
    frames = {}
    for path, items in by_file.items():
        items.sort(key=lambda item: item[1])
        decoded = decode_final_frames(path, [ts for _, ts in items], fps, decoder)
        frames.update(zip([ep for ep, _ in items], decoded, strict=True))
    return frames


def final_frames(
    root: str | Path, episode_indices: list[int], decoder: str = "pyav", frame: int | None = None
) -> dict[int, np.ndarray]:
    """Decode the final top-camera frame of a few episodes of a local dataset, at full resolution.

    Reads LeRobot's metadata only (no frame table), then seeks in the video as :func:`load_task` does.

    Args:
        root: Dataset root directory.
        episode_indices: Episodes to decode.
        decoder: ``"pyav"`` or ``"opencv"`` (see :func:`decode_final_frames`).
        frame: Decode this frame of each episode (0-based) instead of its last.

    Returns:
        ``{episode_index: (H, W, 3) uint8 RGB frame}``.

    Raises:
        FileNotFoundError: If ``root`` has no LeRobot metadata.
        ValueError: On an unknown decoder, an episode not in the dataset or a frame that cannot be decoded.
    """
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    if decoder not in DECODERS:
        raise ValueError(f"decoder must be one of {DECODERS}, got {decoder!r}")
    root = Path(root).expanduser()
    read_info(root)  # a clear error for a directory that is no dataset
    with offline():
        meta = LeRobotDatasetMetadata(f"local/{root.name}", root=root)
    return _final_frames(meta, root, [int(e) for e in episode_indices], decoder, frame)


def check_layout(root: Path, info: dict):
    """Check that a dataset has what eval reads, before any frame data is loaded.

    Args:
        root: Dataset root.
        info: Its ``meta/info.json`` contents (``features``, ``total_episodes`` and ``splits`` are read).

    Returns:
        ``(joint_names, build_record, splits)``: the joint names, the
        :class:`silentfail.eval.data.schema.BuildRecord` and ``{split: range of episode indices}``.

    Raises:
        FileNotFoundError: If the builder's attempts table or build record is missing.
        ValueError: If a needed column, the joint names or the train/test split is missing or malformed.
    """
    require_features(info, REQUIRED_KEYS, root)
    record = read_build_record(root)
    if not (root / ATTEMPTS_FILE).is_file():
        raise FileNotFoundError(f"{root / ATTEMPTS_FILE} not found: the silentfail builder writes it")
    return list(joint_names(info, root)), record, read_splits(info, root)


def _open(source: str):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(source).expanduser()
    if root.is_dir():
        preflight(root)  # one line naming the first missing or unreadable file, before lerobot reads any
        _, record, _ = check_layout(root, read_info(root))
        with offline():  # a local root never sends lerobot to the Hub for a file it lacks
            return LeRobotDataset(record.config.get("repo_id") or f"local/{root.name}", root=root)
    if _REPO_ID.match(source):
        return LeRobotDataset(source)  # a Hub repo id: LeRobot downloads it
    raise FileNotFoundError(f"dataset root {source!r} is neither a directory nor a Hub repo id")


def load_task(source: str, decoder: str = "pyav") -> TaskData:
    """Load one silentfail dataset through ``LeRobotDataset``.

    Args:
        source: A dataset root directory, or a Hub repo id.
        decoder: Video decoder of the final frames, ``"pyav"`` or ``"opencv"`` (see
            :func:`decode_final_frames`).

    Returns:
        The dataset's observable episodes, labels, split and attempts table.

    Raises:
        FileNotFoundError: If the root, its LeRobot metadata or the builder's files are missing.
        ValueError: If a needed column, the split, the episode layout or the build's ``gt_criteria``
            is not as eval expects.
    """
    from .criteria import check_criteria

    if decoder not in DECODERS:
        raise ValueError(f"decoder must be one of {DECODERS}, got {decoder!r}")
    ds = _open(source)
    root = Path(ds.root)
    info = {
        "features": ds.meta.features,
        "splits": ds.meta.info.splits,
        "total_episodes": ds.meta.total_episodes,
    }
    names, record, splits = check_layout(root, info)

    table = ds.hf_dataset.data
    ep_col, frame_col = _column(table, EPISODE_INDEX_KEY, None), _column(table, FRAME_INDEX_KEY, None)
    order = np.lexsort((frame_col, ep_col))
    arrays = {k: _column(table, k, len(names))[order] for k in JOINT_KEYS}
    gt = _column(table, GT_SUCCESS_KEY, None).reshape(len(order), -1)[order, 0]
    flag = _column(table, ROBOT_FLAG_KEY, None).reshape(len(order), -1)[order, 0]
    ep_sorted = ep_col[order]
    ep_ids, starts, counts = np.unique(ep_sorted, return_index=True, return_counts=True)
    if len(set(counts.tolist())) != 1 or counts[0] < 2:
        raise ValueError(f"episodes of {root} must all have the same length >= 2, got {sorted(set(counts))}")

    fps = int(ds.meta.fps)
    frames = _final_frames(ds.meta, root, ep_ids.tolist(), decoder)

    episodes = tuple(
        Episode(
            episode_index=int(ep),
            **{k.split(".")[-1]: _frozen(arrays[k][s : s + c]) for k in JOINT_KEYS},
            final_frame=_frozen(frames[int(ep)]),
            joint_names=tuple(names),
            fps=fps,
        )
        for ep, s, c in zip(ep_ids, starts, counts, strict=True)
    )
    last = starts + counts - 1
    train, test = (np.flatnonzero(np.isin(ep_ids, splits[s])) for s in (TRAIN_SPLIT, TEST_SPLIT))
    if len(train) == 0 or len(test) == 0:
        raise ValueError(
            f"splits of {root / INFO_FILE} must each hold an episode, got {ds.meta.info.splits!r}"
        )
    attempts = read_attempts(root, columns=())
    criteria = record.criteria
    if criteria is not None:
        try:
            criteria = check_criteria(criteria, attempts.columns)
        except ValueError as err:
            raise ValueError(f"{record.path}: {err}") from err
    logger.info("loaded %s: %d episodes, %d train, %d test", root, len(episodes), len(train), len(test))
    return TaskData(
        root=str(root),
        task=record.task,
        build=record.config,
        episodes=episodes,
        y=(~gt[last].astype(bool)).astype(int),
        robot_flag=flag[last].astype(bool),
        train=train,
        test=test,
        attempts=attempts,
        criteria=criteria,
    )


def load_tasks(roots) -> list[TaskData]:
    """:func:`load_task` of each root, in threads (arrow reads and video decoding release the GIL).

    Args:
        roots: Dataset roots or Hub repo ids.

    Returns:
        One :class:`TaskData` per root, in order.
    """
    from concurrent.futures import ThreadPoolExecutor

    from tqdm import tqdm

    # tqdm's thread_map (which `datasets` uses) creates tqdm's class lock if it is missing and
    # deletes it when done, so a second thread's bar can find it gone (AttributeError: 'tqdm' object
    # has no attribute '_lock'); a lock that exists before the threads start is left in place.
    tqdm.get_lock()
    with ThreadPoolExecutor(max(1, min(len(roots), os.cpu_count() or 1))) as pool:
        return list(pool.map(load_task, roots))
