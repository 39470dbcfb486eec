"""The dataset card: every number gathered from the dataset (and an eval results.json), then rendered.

Sources, all inside the dataset root: ``meta/info.json`` (schema, fps, split), ``meta/episodes/``
(episode lengths), ``meta/silentfail_build.json`` (build config and label thresholds) and
``meta/attempts.parquet`` (every attempt, kept or not: the composition table). The template is
``dataset_card/template.md``, loaded with ``importlib.resources``.
"""

from __future__ import annotations

import importlib.resources
import json
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

# Columns the card reads from the frames (checked in meta/info.json) and from the attempts table.
REQUIRED_FEATURES = ("observation.state", "action", "robot_flag", "gt_success")
ATTEMPT_COLUMNS = ("kept", "episode_index", "robot_flag", "gt_success", "failure_mode")
# Metrics in the baseline table (keys of eval's results.json), in this order when present: key, header.
RESULT_METRICS = (
    ("fs_recall", "FS recall"),
    ("ts_recall", "TS recall"),
    ("accuracy", "Accuracy"),
    ("macro_f1", "Macro F1"),
    ("balanced_accuracy", "Balanced acc."),
    ("auroc", "AUROC"),
    ("precision_at_95_recall", "Precision @ 95% FS recall"),
)
# Label thresholds by name prefix: which label they belong to.
LABEL_GROUPS = (("FLAG_", "robot_flag"), ("GT_", "gt_success"), ("TABLE_", "gt_success"))
# Threshold name suffix -> unit shown on the card; a name without one is a normalized gripper opening.
UNITS = (("_RAD", "rad"), ("_DEG", "deg"), ("_M", "m"), ("_S", "s"))
# A threshold whose name holds one of these belongs to that task only (builder naming: GT_INSERT_*).
TASK_TOKENS = {"transfer": "_TRANSFER_", "insertion": "_INSERT_"}


@dataclass(frozen=True)
class CardConfig:
    """A card job.

    Attributes:
        root: Dataset root directory.
        results: Eval results.json whose baselines the card shows; empty for none.
        repo_id: Hub repo id the loading snippets use; empty takes the build's repo_id.
        out: Card path; empty writes ``<root>/README.md``.
    """

    root: str
    results: str = ""
    repo_id: str = ""
    out: str = ""

    def __post_init__(self):
        """Validate values."""
        if not str(self.root):
            raise ValueError("root must be a dataset directory, got ''")
        if self.repo_id and self.repo_id.count("/") != 1:
            raise ValueError(f"repo_id must look like USER/NAME, got {self.repo_id!r}")


def _read_json(path: Path, what: str) -> dict:
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found at {path}")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not valid JSON: {err}") from err


def _split_ranges(splits: dict) -> list[dict]:
    out = []
    for name, span in splits.items():
        start, end = (int(part) for part in str(span).split(":"))
        out.append({"name": name, "span": span, "start": start, "end": end, "n": end - start})
    return out


def _unit(name: str) -> str:
    return next((unit for suffix, unit in UNITS if name.endswith(suffix)), "")


def _labels(record: dict, task: str) -> list[dict] | None:
    """The build's label thresholds that apply to ``task``, or None if the build stored none."""
    labels = record.get("labels")
    if not isinstance(labels, dict):
        return None
    others = [token for name, token in TASK_TOKENS.items() if name != task]
    rows = []
    for name, value in sorted(labels.items()):
        if any(token in f"_{name}" for token in others):
            continue
        label = next((lab for prefix, lab in LABEL_GROUPS if name.startswith(prefix)), "other")
        rows.append({"name": name, "value": value, "unit": _unit(name), "label": label})
    return rows


def _composition(attempts: pd.DataFrame, splits: list[dict]) -> dict:
    """Table I from the attempts table: every attempt, what was kept, and how each split divides."""
    kept = attempts[attempts["kept"]]
    fs = int((~kept["gt_success"]).sum())
    dropped = attempts[~attempts["kept"]]
    by_split = []
    for split in splits:
        rows = kept[(kept["episode_index"] >= split["start"]) & (kept["episode_index"] < split["end"])]
        n_fs = int((~rows["gt_success"]).sum())
        by_split.append({**split, "n_ts": len(rows) - n_fs, "n_fs": n_fs})
    return {
        "n_attempts": len(attempts),
        "n_flagged": int(attempts["robot_flag"].sum()),
        "n_kept": len(kept),
        "n_ts": len(kept) - fs,
        "n_fs": fs,
        "fs_rate_pct": 100.0 * fs / len(kept) if len(kept) else float("nan"),
        "n_unflagged": len(dropped),
        "n_unflagged_success": int(dropped["gt_success"].sum()),
        "modes_kept": kept["failure_mode"].value_counts().sort_index().to_dict(),
        "modes_all": attempts["failure_mode"].value_counts().sort_index().to_dict(),
        "by_split": by_split,
    }


def _observed_ranges(attempts: pd.DataFrame) -> list[dict]:
    """The perturbations actually drawn, over every attempt (what the configured ranges produced)."""
    rows = []

    def add(name, values, unit):
        values = values.dropna()
        if len(values):
            rows.append({"name": name, "low": float(values.min()), "high": float(values.max()), "unit": unit})

    for axis in ("x", "y"):
        if {f"object_{axis}_m", f"nominal_{axis}_m"} <= set(attempts.columns):
            offset = 100 * (attempts[f"object_{axis}_m"] - attempts[f"nominal_{axis}_m"])
            add(f"object {axis} offset from nominal", offset, "cm")
    if "object_yaw_rad" in attempts:
        add("object yaw", attempts["object_yaw_rad"].map(math.degrees), "deg")
    if "object_friction" in attempts:
        add("object friction", attempts["object_friction"], "")
    if "slip_velocity_m_s" in attempts and (attempts["slip_velocity_m_s"] != 0).any():
        add("slip pulse speed", attempts["slip_velocity_m_s"], "m/s")
    return rows


def _metric_cell(value) -> str | None:
    """A metric as ``point [low, high]`` from a number or a {point, ci_low, ci_high}-like dict."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        return f"{value:.3f}" if math.isfinite(value) else None
    if not isinstance(value, dict):
        return None
    point = next(
        (value[k] for k in ("point", "value", "mean") if isinstance(value.get(k), int | float)), None
    )
    if point is None:
        return None
    low, high = value.get("ci_low", value.get("low")), value.get("ci_high", value.get("high"))
    if isinstance(low, int | float) and isinstance(high, int | float):
        return f"{point:.3f} [{low:.3f}, {high:.3f}]"
    return f"{point:.3f}"


def _find_aggregated(node) -> list[dict]:
    """Every dict holding an ``aggregated`` metrics dict, at any depth, in file order."""
    if isinstance(node, dict):
        if isinstance(node.get("aggregated"), dict):
            return [node]
        return [e for child in node.values() for e in _find_aggregated(child)]
    if isinstance(node, list):
        return [e for child in node for e in _find_aggregated(child)]
    return []


def _results(path: Path, root: Path, task: str) -> dict:
    """Baseline rows for this dataset from an eval results.json, read defensively.

    Entries are eval's ``per_task`` records (task, dataset, detector, noise, aggregated). When the
    file covers several datasets of this task (seeds, slip), only this root's are shown if the file
    names it; the first noise level gives the main table, and every level the noise ladder.
    """
    results = _read_json(path, "results file")
    entries = [e for e in _find_aggregated(results) if e.get("task", results.get("task")) == task]
    datasets = [d for d in results.get("datasets") or [] if isinstance(d, dict)]
    mine = {d.get("name") for d in datasets if d.get("root") and Path(d["root"]).resolve() == root.resolve()}
    if mine:
        entries = [e for e in entries if e.get("dataset") in mine]
    levels = [lv.get("name") for lv in results.get("noise_levels") or [] if isinstance(lv, dict)]
    levels = levels or list(dict.fromkeys(e.get("noise") for e in entries))
    first = levels[0] if levels else None
    several = len({e.get("dataset") for e in entries}) > 1

    def label(e):
        name = str(e.get("detector", "detector"))
        return f"{name} ({e.get('dataset')})" if several else name

    base = [e for e in entries if e.get("noise", first) == first]
    rows = [
        {"detector": label(e), "cells": {k: _metric_cell(e["aggregated"].get(k)) for k, _ in RESULT_METRICS}}
        for e in base
    ]
    columns = [(key, header) for key, header in RESULT_METRICS if any(r["cells"][key] for r in rows)]
    ladder = []
    if len(levels) > 1:
        for e in base:
            at = {x.get("noise"): x["aggregated"] for x in entries if label(x) == label(e)}
            cells = [_metric_cell(at.get(level, {}).get("fs_recall")) or "n/a" for level in levels]
            ladder.append({"detector": label(e), "cells": cells})
    n_test = next((e["aggregated"]["n_test"] for e in base if e["aggregated"].get("n_test")), None)
    return {
        "path": path.name,
        "rows": rows,
        "columns": columns,
        "n_test": n_test,
        "noise": first,
        "levels": levels,
        "ladder": ladder,
    }


def gather(root: str | Path, results: str | Path | None = None, repo_id: str = "") -> dict:
    """Collect every value the card shows.

    Args:
        root: Dataset root.
        results: Optional eval results.json.
        repo_id: Repo id for the loading snippets; empty takes the build's.

    Returns:
        The template's context.

    Raises:
        FileNotFoundError: If a required metadata file is missing.
        ValueError: If a required column is missing or the attempts table does not match the data.
    """
    root = Path(root)
    info = _read_json(root / "meta" / "info.json", "LeRobot dataset metadata")
    features = info.get("features", {})
    missing = [key for key in REQUIRED_FEATURES if key not in features]
    if missing:
        raise ValueError(f"dataset at {root} lacks column(s) {', '.join(missing)} in meta/info.json")
    record = _read_json(root / "meta" / "silentfail_build.json", "build record")
    build = record.get("config", record)
    task = build.get("task")
    if not task:
        raise ValueError(f"{root / 'meta' / 'silentfail_build.json'} names no task")
    splits = _split_ranges(info.get("splits", {}))
    episode_files = sorted(root.glob("meta/episodes/*/*.parquet"))
    if not episode_files:
        raise FileNotFoundError(f"dataset at {root} has no meta/episodes/*/*.parquet")
    episodes = pd.concat(pd.read_parquet(p, columns=["length"]) for p in episode_files)
    lengths = sorted(set(episodes["length"].astype(int)))
    attempts_path = root / "meta" / "attempts.parquet"
    composition, observed = None, []
    if attempts_path.is_file():
        attempts = pd.read_parquet(attempts_path)
        absent = [c for c in ATTEMPT_COLUMNS if c not in attempts.columns]
        if absent:
            raise ValueError(f"{attempts_path} lacks column(s) {', '.join(absent)}")
        composition = _composition(attempts, splits)
        observed = _observed_ranges(attempts)
        if composition["n_kept"] != info["total_episodes"]:
            raise ValueError(
                f"{attempts_path} marks {composition['n_kept']} attempts kept, but the dataset holds "
                f"{info['total_episodes']} episodes"
            )
    videos = [
        {
            "key": key,
            **{k.split(".")[-1]: v for k, v in (spec.get("info") or {}).items() if k.startswith("video.")},
        }
        for key, spec in features.items()
        if spec.get("dtype") == "video"
    ]
    return {
        "repo_id": repo_id or build.get("repo_id") or f"silentfail/aloha_{task}",
        "task": task,
        "info": info,
        "features": [
            {
                "key": key,
                "dtype": spec["dtype"],
                "shape": tuple(spec.get("shape") or ()),
                "names": spec.get("names"),
            }
            for key, spec in features.items()
        ],
        "videos": videos,
        "episode_lengths": lengths,
        "episode_s": [n / info["fps"] for n in lengths],
        "build": build,
        "perturbation": build.get("perturbation") or {},
        "observed": observed,
        "labels": _labels(record, task),
        "composition": composition,
        "splits": splits,
        "split": {s["name"]: s for s in splits},
        "results": _results(Path(results), root, task) if results else None,
    }


def render_card(context: dict) -> str:
    """Render the card template with :func:`gather`'s context."""
    import jinja2

    template = (importlib.resources.files("dataset_card") / "template.md").read_text()
    env = jinja2.Environment(trim_blocks=True, lstrip_blocks=True, undefined=jinja2.StrictUndefined)
    return env.from_string(template).render(**context)


def write_card(config: CardConfig) -> Path:
    """Gather, render and write the card; the file is replaced whole, never half-written.

    Returns:
        The card's path.

    Raises:
        FileNotFoundError, ValueError: As :func:`gather`.
    """
    text = render_card(gather(config.root, config.results or None, config.repo_id))
    out = Path(config.out) if config.out else Path(config.root) / "README.md"
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(tmp, 0o644)  # mkstemp makes the file private; a card is for reading
    os.replace(tmp, out)
    return out
