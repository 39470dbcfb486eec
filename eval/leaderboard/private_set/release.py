"""``silentfail release``: what a maintainer publishes for a leaderboard, and the answer key kept back.

Two modes. From one labelled silentfail dataset, a **split release** (the default) writes:

* ``OUT/<name>_train`` (``<name>`` from the repo id, e.g. ``aloha_transfer_train``): the ``train``
  split's episodes with their labels, a LeRobot dataset of its own;
* ``OUT/<name>_test``: the ``test`` split's episodes without ``gt_success`` and without anything that
  reveals it, a second LeRobot dataset (loadable by ``LeRobotDataset`` and ``datasets.load_dataset``)
  whose card says that its labels are withheld and how to submit;
* the answer key (outside ``OUT``): the test episodes' indices in the test part, their labels, failure
  modes and the fingerprint, read by ``silentfail score``/``leaderboard``/``serve --answer-key``.

A **test-set release** (``test_set=True``) publishes every episode of a build as one label-free test
set, ``OUT/<name>_private_test``, with no train part, and writes its answer key. It is the
leaderboard's private test set: built with a public dataset's settings from a seed that is never
published, so nobody can rebuild it to recompute its labels (a split of a published build withholds
nothing: its seed and labelled copy are public). It refuses a seed small enough to be found by trying
every one (:data:`MIN_SECRET_SEED`) and, given ``regime_of``, a build whose settings or label
definitions differ from that public dataset's, or that shares its seed. ``eval/leaderboard/OPERATING.md``
is the operator's procedure.

The datasets are cut with LeRobot's own tools (``split_dataset``, ``remove_feature``). Two things
those tools leave behind are removed here, since each would reveal the labels: ``remove_feature``
copies ``meta/episodes`` as it was, with the removed column's per-episode statistics
(``stats/gt_success/mean`` is the label), and ``split_dataset`` marks every part ``train``. The
builder's ``meta/attempts.parquet`` (labels, outcomes, perturbation draws and attempt indices) is not
copied into a test dataset, and the build record keeps the task, the settings and the label
definitions but not the seed, with which the build could be rerun and its labels recomputed.

:func:`check_public_test` states what "nothing reveals the labels" means for the files, and
``release`` runs it on what it wrote, with the seed and the source's path as secrets to look for.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from silentfail import contract

from ...data import schema
from ..truth import make_split
from .answer_key import write_answer_key

logger = logging.getLogger(__name__)

# Build-record config keys not copied into a public dataset: the seed (rerunning the build with it
# recomputes every label), and machine-local settings.
PRIVATE_CONFIG_KEYS = ("seed", "root", "ray_address", "backend", "workers", "pin_workers")
# Config keys a private test set may differ in from the public dataset whose settings it shares: besides
# the private ones, its size and its name. Every other key (task, perturbations, plan pose, flag
# strictness, image size, codec) decides what the episodes look like, and must match.
SIZE_CONFIG_KEYS = ("n_episodes", "max_attempts", "repo_id")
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
# Smallest seed a private test set may be built from. A smaller one could be found by trying each: one
# attempt's setup draw costs microseconds, and the first episode's start pose is visible in its first
# frame, so 2**32 seeds take hours on one core. ``secrets.randbits(128)`` is above it except with
# probability 2**-65.
MIN_SECRET_SEED = 2**63
# Secrets shorter than this are not searched for in a release's bytes: short strings turn up by chance in
# compressed video (a path such as "/d" would). A seed at or above MIN_SECRET_SEED has 19 digits.
MIN_SECRET_CHARS = 12
# The Hub's size buckets by frame count (upper bound exclusive), as its dataset cards spell them.
SIZE_BUCKETS = ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K"), (1_000_000, "100K<n<1M"))
_SEARCH_CHUNK_BYTES = 1 << 24

_TEST_CARD = """{front}
# {title}: test split, labels withheld

The **test** episodes of `{source}` for the false-success detection leaderboard. Every episode was
flagged a success by the robot (`robot_flag`); some of them really failed. **Their ground truth
(`gt_success`) is withheld**: it is not in this dataset, in its per-episode statistics or in any of
its files. The labelled training episodes are `{train}`.
{how_to_submit}"""

_PRIVATE_TEST_CARD = """{front}
# {title}: private test set, labels withheld

The **private test set** of the false-success detection leaderboard: {n_episodes} episodes built with
the same settings as `{train}` (task, perturbations, robot check, camera) from a seed that is not
published, so they cannot be rebuilt and their labels cannot be recomputed. Every episode was flagged a
success by the robot (`robot_flag`); some of them really failed. **Their ground truth (`gt_success`)
is withheld**: it is not in this dataset, in its per-episode statistics or in any of its files. The
test split of `{train}` is for development and self-scoring (`silentfail score --root`); the
leaderboard ranks on this set.
{how_to_submit}"""

_HOW_TO_SUBMIT = """
- **Episodes:** {n_episodes} ({n_frames} frames at {fps} fps), indices 0..{last}
- **Columns:** {columns}

## How to submit

1. Train a detector on `{train}` (its `gt_success` column is the label; a false success is
   `robot_flag` and not `gt_success`).
2. Predict every episode here: one CSV row per `episode_index` with `score`, your probability that the
   episode is a false success (optionally `predicted_label`, 1 = false success, and `task` =
   `{task}`). The format is in `eval/leaderboard/SUBMITTING.md` of the silentfail repository.
3. Upload the file on the leaderboard's page (`silentfail serve`); it is checked, scored against the
   withheld labels and ranked. Each submission name is taken once.

```python
from datasets import load_dataset
from lerobot.datasets.lerobot_dataset import LeRobotDataset

frames = load_dataset("{repo_id}", split="train")  # every frame, no labels
episodes = LeRobotDataset("{repo_id}")  # or root="path/to/this/folder"
```
"""

_TRAIN_CARD = """{front}
# {title}: training split

The **train** episodes of `{source}`, with their labels (`robot_flag`, `gt_success`), for the
false-success detection leaderboard. The test episodes, whose labels are withheld, are `{test}`;
see its card for how to submit.

- **Episodes:** {n_episodes} ({n_frames} frames at {fps} fps)
- **Columns:** {columns}

A false success is an episode with `robot_flag` set and `gt_success` false.
"""


@dataclass(frozen=True)
class ReleaseConfig:
    """A release job.

    Attributes:
        root: Labelled silentfail dataset: with ``train`` and ``test`` splits for a split release, or
            built from a secret seed for a test-set release.
        out: Folder to create, holding the public parts; it must not exist.
        answer_key: Answer-key JSON to create; it must not exist and must lie outside ``out``.
        repo_id: Public repo id prefix; the parts are ``<repo_id>_train`` and ``<repo_id>_test``, or
            ``<repo_id>_private_test`` for a test set. Empty uses the build's repo id.
        test_set: Publish every episode of ``root`` as one label-free test set, with no train part,
            instead of cutting its splits.
        regime_of: Only with ``test_set``: the labelled public dataset whose settings the test set must
            share (every build setting but the seed, the size and the machine's) and whose seed it must
            not share. Its repo id is named in the card as the training data. Empty: not checked, and
            the card names the build's own repo id.
    """

    root: str
    out: str
    answer_key: str
    repo_id: str = ""
    test_set: bool = False
    regime_of: str = ""

    def __post_init__(self):
        """Validate values."""
        for field_name in ("root", "out", "answer_key"):
            if not str(getattr(self, field_name)):
                raise ValueError(f"{field_name} must be a path, got ''")
        out, key = Path(self.out).absolute(), Path(self.answer_key).absolute()
        if out == key or out in key.parents:
            raise ValueError(f"answer_key must lie outside out (which is published), got {self.answer_key!r}")
        if Path(self.root).absolute() in (out, *out.parents):
            raise ValueError(f"out must lie outside the source dataset, got {self.out!r}")
        if not isinstance(self.test_set, bool):
            raise ValueError(f"test_set must be true or false, got {self.test_set!r}")
        if self.regime_of and not self.test_set:
            raise ValueError(f"regime_of is for a test-set release, got {self.regime_of!r} without test_set")
        if self.regime_of and Path(self.regime_of).absolute() == Path(self.root).absolute():
            raise ValueError(f"regime_of must be another dataset than root, got {self.regime_of!r}")


def _public_record(record: schema.BuildRecord, part: str, release: dict) -> dict:
    config = {k: v for k, v in record.config.items() if k not in PRIVATE_CONFIG_KEYS}
    labels = "withheld" if part == "test" else "included"
    public = {contract.CONFIG_KEY: config, "release": {"part": part, **release, "labels": labels}}
    if record.labels is not None:
        public[contract.LABELS_KEY] = record.labels
    if record.criteria is not None:
        public[contract.CRITERIA_KEY] = record.criteria
    return public


def check_regime(record: schema.BuildRecord, public: schema.BuildRecord) -> None:
    """Check that a private test set's build shares a public dataset's settings but not its seed.

    Args:
        record: The private build's record.
        public: The public dataset's record.

    Raises:
        ValueError: If a setting (other than :data:`PRIVATE_CONFIG_KEYS` and :data:`SIZE_CONFIG_KEYS`)
            or a label definition differs, or the two seeds are equal.
    """
    ignored = (*PRIVATE_CONFIG_KEYS, *SIZE_CONFIG_KEYS)
    mine, theirs = ({k: v for k, v in r.config.items() if k not in ignored} for r in (record, public))
    differ = sorted(k for k in mine.keys() | theirs.keys() if mine.get(k) != theirs.get(k))
    if record.labels != public.labels:
        differ.append(contract.LABELS_KEY)
    if record.criteria != public.criteria:
        differ.append(contract.CRITERIA_KEY)
    if differ:
        raise ValueError(
            f"{record.path} and {public.path} differ in {', '.join(differ)}: a private test set must be "
            "built with the public dataset's settings"
        )
    if record.config.get("seed") == public.config.get("seed"):
        raise ValueError(f"{record.path} has the seed of {public.path}: its episodes are public")


def _check_secret_seed(record: schema.BuildRecord) -> int:
    seed = record.config.get("seed")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < MIN_SECRET_SEED:
        raise ValueError(
            f"{record.path}: a private test set's seed must be an integer >= 2**63 (draw one with "
            f"secrets.randbits(128); a smaller one can be found by trying each), got {seed!r}"
        )
    return seed


def _front_matter(title: str, n_frames: int) -> str:
    from huggingface_hub import DatasetCardData

    size = next((label for bound, label in SIZE_BUCKETS if n_frames < bound), "1M<n<10M")
    data = DatasetCardData(
        license="apache-2.0",
        task_categories=["robotics"],
        tags=["LeRobot", "aloha", "simulation", "failure-detection", "false-success"],
        size_categories=[size],
        pretty_name=title,
        configs=[{"config_name": "default", "data_files": contract.DATA_GLOB}],
    )
    return f"---\n{data.to_yaml()}\n---\n"


def _set_splits(dataset, name: str) -> None:
    """Name the one split of a part (LeRobot's split tool calls every part ``train``)."""
    from lerobot.datasets.io_utils import write_info

    dataset.meta.info.splits = {name: f"0:{dataset.meta.total_episodes}"}
    write_info(dataset.meta.info, dataset.root)


def _drop_episode_stats(root: Path, feature: str) -> None:
    """Remove a dropped feature's per-episode statistics that ``remove_feature`` copied along."""
    import pyarrow.parquet as pq

    for path in sorted(root.glob(contract.EPISODES_GLOB)):
        table = pq.read_table(path)
        stale = [c for c in table.column_names if c.startswith(f"stats/{feature}/")]
        if stale:
            pq.write_table(table.drop_columns(stale), path, compression="snappy")


def _write_card(root: Path, template: str, **fields) -> None:
    from lerobot.datasets.io_utils import load_info

    info = load_info(root)
    columns = ", ".join(f"`{k}`" for k in info.features)
    title = f"Silent manipulation failures: ALOHA {fields['task']}"
    text = template.replace("{how_to_submit}", _HOW_TO_SUBMIT).format(
        front=_front_matter(title, info.total_frames),
        title=title,
        n_episodes=info.total_episodes,
        n_frames=info.total_frames,
        fps=info.fps,
        last=info.total_episodes - 1,
        columns=columns,
        **fields,
    )
    (root / "README.md").write_text(text)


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
    import pyarrow.parquet as pq

    root = Path(root)
    info = schema.read_info(root)
    features = info["features"]
    if contract.GT_SUCCESS_KEY in features:
        raise ValueError(f"{root}: {contract.GT_SUCCESS_KEY} is still a feature in {contract.INFO_FILE}")
    if (root / contract.ATTEMPTS_FILE).exists():
        raise ValueError(f"{root}: {contract.ATTEMPTS_FILE} (labels per attempt) is present")
    stats = json.loads((root / "meta" / "stats.json").read_text())
    names = {f"stats.json:{k}" for k in stats}
    columns = {pattern: {} for pattern in (contract.EPISODES_GLOB, contract.DATA_GLOB)}
    for pattern in columns:
        for path in sorted(root.glob(pattern)):
            columns[pattern][path] = pq.read_schema(path).names
            names.update(f"{path.name}:{c}" for c in columns[pattern][path])
    files = [p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()]
    for name in sorted(names) + files:
        if any(word in name for word in LABEL_WORDS):
            raise ValueError(f"{root}: {name!r} names a label")
    allowed = (
        "data/",
        "videos/",
        "meta/episodes/",
        "meta/info.json",
        "meta/stats.json",
        "meta/tasks.parquet",
    )
    extra = [
        f for f in files if not f.startswith(allowed) and f not in ("README.md", contract.BUILD_RECORD_FILE)
    ]
    if extra:
        raise ValueError(f"{root}: unexpected file(s) {', '.join(sorted(extra))}")
    private = sorted(set(features) - set(PUBLIC_FEATURES))
    if private:
        raise ValueError(f"{root / contract.INFO_FILE}: feature(s) {', '.join(private)} are not public")
    for path, names_ in columns[contract.DATA_GLOB].items():
        unlisted = sorted(set(names_) - set(features))
        if unlisted:
            raise ValueError(f"{path}: column(s) {', '.join(unlisted)} are not features")
    for path, names_ in columns[contract.EPISODES_GLOB].items():
        other = [c for c in names_ if not _episode_column_is_public(c, features)]
        if other:
            raise ValueError(f"{path}: per-episode column(s) {', '.join(other)} summarise no public feature")
    record_path = root / contract.BUILD_RECORD_FILE
    if record_path.exists():
        record = json.loads(record_path.read_text())
        kept = sorted(set(record) - set(PUBLIC_RECORD_KEYS)) + sorted(
            set(record.get(contract.CONFIG_KEY, {})) & set(PRIVATE_CONFIG_KEYS)
        )
        if kept:
            raise ValueError(f"{record_path}: holds private key(s) {', '.join(kept)}")
    keys = [contract.ROBOT_FLAG_KEY, "next.done", "next.success"]
    if all(k in features for k in keys):
        for path in sorted(root.glob(contract.DATA_GLOB)):
            frame = schema.read_parquet(path, keys).astype(bool)
            derived = frame["next.done"] & frame[contract.ROBOT_FLAG_KEY]
            if not frame["next.success"].equals(derived):
                raise ValueError(f"{path}: next.success is not next.done and robot_flag on every frame")
    hits = find_secrets(root, secrets)
    if hits:
        raise ValueError(f"{root}: {hits[0][0]} holds a secret of the build (its seed or its root)")


def _read_source(config: ReleaseConfig):
    """The source's record, labels and kept attempts, and the test (and train) episode ids, checked."""
    root = Path(config.root)
    record = schema.read_build_record(root)
    info = schema.read_info(root)
    labels = schema.read_episode_labels(root)
    attempts = schema.read_attempts(root)
    if config.test_set:
        _check_secret_seed(record)
        if config.regime_of:
            check_regime(record, schema.read_build_record(config.regime_of))
        train_ids, test_ids = [], list(range(info["total_episodes"]))
    else:
        splits = schema.read_splits(info, root)
        train_ids = list(splits[contract.TRAIN_SPLIT])
        test_ids = list(splits[contract.TEST_SPLIT])
    kept = attempts[attempts["kept"].astype(bool)].set_index(contract.EPISODE_INDEX_KEY)
    absent = sorted(set(train_ids + test_ids) - set(labels.index))
    if absent:
        raise ValueError(f"{root}: episode(s) {absent[:5]} have no data rows")
    no_attempt = sorted(set(test_ids) - set(kept.index))
    if no_attempt:
        raise ValueError(
            f"{root / contract.ATTEMPTS_FILE}: no kept attempt for test episode(s) {no_attempt[:5]}"
        )
    return record, labels, attempts, kept, train_ids, test_ids


def release(config: ReleaseConfig) -> dict[str, str]:
    """Write the public dataset(s) and the private answer key (module docstring).

    Everything is checked before anything is written; the parts are assembled in a hidden folder
    beside ``out`` and moved into place at the end, so a failed release leaves no half-written ``out``.

    Returns:
        ``{"train": path, "test": path, "answer_key": path}``; no ``"train"`` for a test-set release.

    Raises:
        FileExistsError: If ``out``, the staging folder or the answer key exists.
        FileNotFoundError: If the source dataset or one of its files is missing.
        ValueError: If the source lacks a split, a label or the attempts table, a test set's seed is
            too small or its settings differ from ``regime_of``'s, or a leak check fails.
    """
    from lerobot.datasets.dataset_tools import remove_feature, split_dataset
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, out, key = Path(config.root), Path(config.out), Path(config.answer_key)
    staging = out.parent / f".{out.name}.partial"
    for path in (out, key, staging):
        if path.exists():
            raise FileExistsError(f"{path} already exists; choose another path")
    record, labels, attempts, kept, train_ids, test_ids = _read_source(config)
    prefix = config.repo_id or record.repo_id
    if config.test_set:
        names = {"test": f"{prefix}_private_test"}
        trained_on = (
            schema.read_build_record(config.regime_of).repo_id if config.regime_of else record.repo_id
        )
        provenance = {"set": "private", "same_settings_as": trained_on}
    else:
        names = {"train": f"{prefix}_train", "test": f"{prefix}_test"}
        trained_on, provenance = names["train"], {"set": "split", "source": record.repo_id}
    # Each part's folder is named after its repo id: ``load_dataset`` caches a local folder under its
    # name, so two parts both called "test" would share (and serve each other's) cached frames.
    dirs = {part: staging / name.split("/")[-1] for part, name in names.items()}
    seed = record.config.get("seed")
    secrets = [str(root.absolute())]
    if isinstance(seed, int) and seed >= MIN_SECRET_SEED:
        secrets.append(str(seed))

    source = LeRobotDataset(record.repo_id, root=root)
    staging.mkdir(parents=True)
    try:
        if config.test_set:
            test_part = source
        else:
            parts = split_dataset(
                source, {"train": train_ids, "test": test_ids}, output_dir=staging / "labelled"
            )
            test_part = parts["test"]
        public_test = remove_feature(
            test_part, [contract.GT_SUCCESS_KEY], output_dir=dirs["test"], repo_id=names["test"]
        )
        _set_splits(public_test, contract.TEST_SPLIT)
        _drop_episode_stats(public_test.root, contract.GT_SUCCESS_KEY)
        record_path = Path(public_test.root) / contract.BUILD_RECORD_FILE
        record_path.write_text(json.dumps(_public_record(record, "test", provenance), indent=2) + "\n")
        fields = {"task": record.task, "source": record.repo_id, "train": trained_on, "test": names["test"]}
        if not config.test_set:
            _release_train(parts["train"], dirs["train"], names["train"], record, attempts, train_ids)
            shutil.rmtree(staging / "labelled")  # the labelled copy of the test split
            _write_card(dirs["train"], _TRAIN_CARD, **fields)
        template = _PRIVATE_TEST_CARD if config.test_set else _TEST_CARD
        _write_card(dirs["test"], template, repo_id=names["test"], **fields)
        check_public_test(dirs["test"], secrets)
        test_labels = labels.loc[test_ids]
        split = make_split(
            key,
            record.task,
            np.arange(len(test_ids)),
            test_labels[contract.ROBOT_FLAG_KEY],
            test_labels[contract.GT_SUCCESS_KEY],
            len(test_ids),
        )
        modes = [str(kept.loc[i, "failure_mode"]) for i in test_ids]
        write_answer_key(key, split, test_ids, modes, names["test"], test_set=provenance["set"])
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    try:
        os.replace(staging, out)
    except OSError:
        key.unlink()
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return {**{part: str(out / d.name) for part, d in dirs.items()}, "answer_key": str(key)}


def _release_train(part, folder: Path, repo_id: str, record, attempts, train_ids: list[int]) -> None:
    """Move a split release's labelled train part into place, with its record and its attempts' rows."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    shutil.move(str(part.root), folder)
    train = LeRobotDataset(repo_id, root=folder)
    _set_splits(train, contract.TRAIN_SPLIT)
    provenance = {"set": "split", "source": record.repo_id}
    (folder / contract.BUILD_RECORD_FILE).write_text(
        json.dumps(_public_record(record, "train", provenance), indent=2) + "\n"
    )
    # The training part keeps its attempts' rows, indexed as in the training dataset.
    rows = attempts[attempts[contract.EPISODE_INDEX_KEY].isin(train_ids) & attempts["kept"].astype(bool)]
    new_index = rows[contract.EPISODE_INDEX_KEY].map({old: new for new, old in enumerate(train_ids)})
    rows.assign(**{contract.EPISODE_INDEX_KEY: new_index}).to_parquet(
        folder / contract.ATTEMPTS_FILE, index=False
    )
