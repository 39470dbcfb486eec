"""What a public test dataset may hold, and the check that none of its files reveals a label.

:func:`check_public_test` states what "nothing reveals the labels" means for the files of a release's
test part (:mod:`.release` runs it on what it wrote, with the build's seed and the source's path as
secrets to look for): allowlists of features, per-episode columns, files and build-record keys, and a
search of every file's bytes for the secrets (:func:`find_secrets`). Each check is a function of its
own, raising ``ValueError`` that names the leak.
"""

from __future__ import annotations

import json
from pathlib import Path

from silentfail import contract

from ...data import schema

# Build-record config keys not copied into a public dataset: the seed (rerunning the build with it
# recomputes every label), and machine-local settings.
PRIVATE_CONFIG_KEYS = ("seed", "root", "ray_address", "backend", "workers", "pin_workers")
# Columns and file names that must not appear anywhere in a public test dataset.
LABEL_WORDS = ("gt_success", "failure_mode", "gt_criteria_met", "outcome_", "attempt")
# The only features a public test dataset may carry: what a detector is meant to see (joints, camera,
# the robot's own flag and LeRobot's outcome columns, which hold that flag) and LeRobot's bookkeeping.
# An allowlist, so that a privileged column a future build adds (an object pose, an outcome) stops a
# release instead of being published.
PUBLIC_FEATURES = (
    contract.STATE_KEY,
    contract.VELOCITY_KEY,
    contract.EFFORT_KEY,
    contract.ACTION_KEY,
    contract.IMAGE_KEY,
    contract.ROBOT_FLAG_KEY,
    contract.NEXT_DONE_KEY,
    contract.NEXT_SUCCESS_KEY,
    "timestamp",
    contract.FRAME_INDEX_KEY,
    contract.EPISODE_INDEX_KEY,
    "index",
    "task_index",
)
# LeRobot's per-episode bookkeeping in meta/episodes: where an episode's rows and video lie and how long
# it is. Every other per-episode column must be ``stats/<public feature>/<statistic>``.
EPISODE_RECORD_COLUMNS = (
    "episode_index",
    "tasks",
    "length",
    "data/chunk_index",
    "data/file_index",
    "dataset_from_index",
    "dataset_to_index",
    "meta/episodes/chunk_index",
    "meta/episodes/file_index",
)
VIDEO_RECORD_FIELDS = ("chunk_index", "file_index", "from_timestamp", "to_timestamp")
# Keys a public build record may hold, at its top level.
PUBLIC_RECORD_KEYS = (contract.CONFIG_KEY, "release", contract.LABELS_KEY, contract.CRITERIA_KEY)
# File names (prefixes of the path under the dataset root) LeRobot writes whatever the labels, and the
# two whole files silentfail adds.
PUBLIC_FILE_PREFIXES = (
    "data/",
    "videos/",
    "meta/episodes/",
    "meta/info.json",
    "meta/stats.json",
    "meta/tasks.parquet",
)
PUBLIC_EXTRA_FILES = ("README.md", contract.BUILD_RECORD_FILE)
# Secrets shorter than this are not searched for in a release's bytes: short strings turn up by chance in
# compressed video (a path such as "/d" would). A seed at or above ``source.MIN_SECRET_SEED`` has 19
# digits.
MIN_SECRET_CHARS = 12
_SEARCH_CHUNK_BYTES = 1 << 24


def find_secrets(root: str | Path, secrets) -> list[tuple[str, str]]:
    """Every file under ``root`` whose name or bytes hold one of ``secrets``.

    Args:
        root: Folder to search, every file under it.
        secrets: Strings to look for, as UTF-8 bytes; those shorter than :data:`MIN_SECRET_CHARS` are
            skipped (they turn up by chance in compressed bytes).

    Returns:
        ``(relative file name, secret)`` per hit.
    """
    root = Path(root)
    needles = [str(s).encode() for s in secrets if len(str(s)) >= MIN_SECRET_CHARS]
    hits = []
    if not needles:
        return hits
    overlap = max(len(n) for n in needles) - 1
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        name = path.relative_to(root).as_posix()
        found = {n for n in needles if n in name.encode()}
        with path.open("rb") as f:
            tail = b""
            while chunk := f.read(_SEARCH_CHUNK_BYTES):
                window = tail + chunk
                found.update(n for n in needles if n in window)
                tail = window[-overlap:] if overlap else b""
        hits += [(name, n.decode()) for n in sorted(found)]
    return hits


def check_public_test(root: str | Path, secrets=()) -> None:
    """Check that a public test dataset's files carry no label, directly or through a summary.

    The checks: ``gt_success`` is not a feature, not a data column, not in ``meta/stats.json`` and has
    no per-episode statistics in ``meta/episodes``; no attempts table; no file or column name carries a
    label word (:data:`LABEL_WORDS`); every file name is one LeRobot or silentfail writes whatever the
    labels; every feature is on :data:`PUBLIC_FEATURES` and every data column is a feature; every
    per-episode column is LeRobot's bookkeeping (:data:`EPISODE_RECORD_COLUMNS`, the video's place) or a
    statistic of a public feature, so that it summarises what a detector sees anyway; the build record
    holds no private setting (:data:`PRIVATE_CONFIG_KEYS`); ``next.success`` is ``next.done`` and
    ``robot_flag`` on every frame (LeRobot's success column holds the robot's own flag, not the ground
    truth); no file's name or bytes hold one of ``secrets``.

    Args:
        root: The public test dataset.
        secrets: Strings that must appear in no file (the build's seed, its root), see
            :func:`find_secrets`.

    Raises:
        ValueError: Naming the first leak found.
    """
    root = Path(root)
    features = schema.read_info(root)["features"]
    if contract.GT_SUCCESS_KEY in features:
        raise ValueError(f"{root}: {contract.GT_SUCCESS_KEY} is still a feature in {contract.INFO_FILE}")
    if (root / contract.ATTEMPTS_FILE).exists():
        raise ValueError(f"{root}: {contract.ATTEMPTS_FILE} (labels per attempt) is present")
    columns = _parquet_columns(root)
    files = [p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()]
    _check_label_words(root, columns, files)
    _check_files(root, files)
    _check_features(root, features, columns[contract.DATA_GLOB])
    _check_episode_columns(features, columns[contract.EPISODES_GLOB])
    _check_build_record(root / contract.BUILD_RECORD_FILE)
    _check_next_success(root, features)
    hits = find_secrets(root, secrets)
    if hits:
        raise ValueError(f"{root}: {hits[0][0]} holds a secret of the build (its seed or its root)")


def _parquet_columns(root: Path) -> dict[str, dict[Path, list[str]]]:
    """The column names of every per-episode and data file, by glob and then by file."""
    import pyarrow.parquet as pq

    return {
        pattern: {path: pq.read_schema(path).names for path in sorted(root.glob(pattern))}
        for pattern in (contract.EPISODES_GLOB, contract.DATA_GLOB)
    }


def _check_label_words(root: Path, columns: dict, files: list[str]) -> None:
    """No statistic, column or file is named for a label (:data:`LABEL_WORDS`)."""
    stats = json.loads((root / "meta" / "stats.json").read_text())
    names = {f"stats.json:{k}" for k in stats}
    for by_file in columns.values():
        for path, names_ in by_file.items():
            names.update(f"{path.name}:{c}" for c in names_)
    for name in sorted(names) + files:
        if any(word in name for word in LABEL_WORDS):
            raise ValueError(f"{root}: {name!r} names a label")


def _check_files(root: Path, files: list[str]) -> None:
    """Every file is one LeRobot or silentfail writes whatever the labels."""
    extra = [f for f in files if not f.startswith(PUBLIC_FILE_PREFIXES) and f not in PUBLIC_EXTRA_FILES]
    if extra:
        raise ValueError(f"{root}: unexpected file(s) {', '.join(sorted(extra))}")


def _check_features(root: Path, features: dict, data_columns: dict[Path, list[str]]) -> None:
    """Every feature is on :data:`PUBLIC_FEATURES`, and every data column is a feature."""
    private = sorted(set(features) - set(PUBLIC_FEATURES))
    if private:
        raise ValueError(f"{root / contract.INFO_FILE}: feature(s) {', '.join(private)} are not public")
    for path, names in data_columns.items():
        unlisted = sorted(set(names) - set(features))
        if unlisted:
            raise ValueError(f"{path}: column(s) {', '.join(unlisted)} are not features")


def _check_episode_columns(features: dict, episode_columns: dict[Path, list[str]]) -> None:
    """Every per-episode column is LeRobot's bookkeeping or a statistic of a public feature."""
    for path, names in episode_columns.items():
        other = [c for c in names if not _episode_column_is_public(c, features)]
        if other:
            raise ValueError(f"{path}: per-episode column(s) {', '.join(other)} summarise no public feature")


def _episode_column_is_public(column: str, features: dict) -> bool:
    """Whether a meta/episodes column is LeRobot's bookkeeping or a statistic of a public feature."""
    parts = column.split("/")
    if column in EPISODE_RECORD_COLUMNS:
        return True
    if parts[0] == "videos":
        return (
            len(parts) == 3
            and features.get(parts[1], {}).get("dtype") == "video"
            and (parts[2] in VIDEO_RECORD_FIELDS)
        )
    return parts[0] == "stats" and len(parts) == 3 and parts[1] in features


def _check_build_record(record_path: Path) -> None:
    """The build record, where there is one, holds only public keys and no private setting."""
    if not record_path.exists():
        return
    record = json.loads(record_path.read_text())
    kept = sorted(set(record) - set(PUBLIC_RECORD_KEYS)) + sorted(
        set(record.get(contract.CONFIG_KEY, {})) & set(PRIVATE_CONFIG_KEYS)
    )
    if kept:
        raise ValueError(f"{record_path}: holds private key(s) {', '.join(kept)}")


def _check_next_success(root: Path, features: dict) -> None:
    """LeRobot's ``next.success`` is ``next.done`` and ``robot_flag`` on every frame, not the ground truth."""
    keys = [contract.ROBOT_FLAG_KEY, "next.done", "next.success"]
    if not all(k in features for k in keys):
        return
    for path in sorted(root.glob(contract.DATA_GLOB)):
        frame = schema.read_parquet(path, keys).astype(bool)
        derived = frame["next.done"] & frame[contract.ROBOT_FLAG_KEY]
        if not frame["next.success"].equals(derived):
            raise ValueError(f"{path}: next.success is not next.done and robot_flag on every frame")
