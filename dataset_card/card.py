"""The dataset card: every number gathered from the dataset (and eval results.json files), then rendered.

Sources, all inside the dataset root: ``meta/info.json`` (schema, fps, split), ``meta/episodes/``
(episode lengths), ``meta/silentfail_build.json`` (build config, flag mode and label thresholds) and
``meta/attempts.parquet`` (every attempt, kept or not: the composition table, and with the build's
``gt_criteria`` the outcome summary of :mod:`silentfail.eval.measure.outcomes`). Baselines come from an
eval results.json, and the learned baselines (the plug-in detectors of
``eval/detectors/learned.py``) from a second one, both read by
:func:`silentfail.eval.report.results.read_results`. The template is ``dataset_card/template.md``,
loaded with ``importlib.resources``.

Besides ``README.md`` the card writes its images into ``assets/`` beside it and links them
relatively: the outcome figure (:func:`silentfail.eval.report.figures.fig_outcomes`) and the final top-camera
frame of one true success and one false success per failure mode, decoded from the dataset's video at full
resolution (:func:`silentfail.eval.data.load.final_frames`). Not ``images/``: lerobot's ``push_to_hub`` leaves
that folder out (it is the recorder's scratch space), so the Hub card would lose them.
"""

from __future__ import annotations

import importlib.resources
import json
import math
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from silentfail import contract
from silentfail.eval.data import schema
from silentfail.eval.data.criteria import CRITERIA_KEY, check_criteria
from silentfail.eval.data.verify import preflight
from silentfail.eval.measure.outcomes import example_episodes, outcome_summary
from silentfail.eval.report.results import read_results

from .baselines import learned_rows, result_rows
from .metadata import ATTEMPTS_CONFIG, REPOSITORY_URL, front_matter, links
from .vocabulary import APPEARANCE_RANGES, MODE_DESCRIPTIONS, OUTCOME_DESCRIPTIONS, label_rows

# Columns the card reads from the frames (checked in meta/info.json) and from the attempts table.
REQUIRED_FEATURES = ("observation.state", "action", "robot_flag", "gt_success")
ATTEMPT_COLUMNS = contract.ATTEMPT_COLUMNS
# The card's images, relative to the card: written by write_card, linked by the template.
ASSETS_DIR = "assets"
OUTCOME_FIGURE = f"{ASSETS_DIR}/outcomes.png"
# A repository URL the card can link into: http(s), no trailing slash.
_URL = re.compile(r"^https?://\S+[^/\s]$")


@dataclass(frozen=True)
class CardConfig:
    """A card job.

    Attributes:
        root: Dataset root directory.
        results: Eval results.json whose baselines the card shows; empty for none.
        repo_id: Hub repo id the loading snippets use; empty takes the build's repo_id.
        out: Card path; empty writes ``<root>/README.md``.
        learned: A second eval results.json, of a run with plug-in detectors (the learned baselines),
            whose plug-ins the card shows; empty for none.
        repository: The project's repository URL: the card's homepage, and the base of its leaderboard
            and documentation links.
    """

    root: str
    results: str = ""
    repo_id: str = ""
    out: str = ""
    learned: str = ""
    repository: str = REPOSITORY_URL

    def __post_init__(self):
        """Validate values."""
        if not str(self.root):
            raise ValueError("root must be a dataset directory, got ''")
        if self.repo_id and self.repo_id.count("/") != 1:
            raise ValueError(f"repo_id must look like USER/NAME, got {self.repo_id!r}")
        if not _URL.match(self.repository):
            raise ValueError(
                f"repository must be an http(s) URL without a trailing slash, got {self.repository!r}"
            )


def _split_ranges(info: dict, root: Path) -> list[dict]:
    """The splits of ``meta/info.json`` as rows, validated by ``schema.read_splits``."""
    return [
        {"name": name, "span": contract.split_text(r), "start": r.start, "end": r.stop, "n": len(r)}
        for name, r in schema.read_splits(info, root, required=()).items()
    ]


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
    if "bump_kind" in attempts and (attempts["bump_kind"] != "none").any():
        for kind in ("weak", "strong"):
            add(f"bump force ({kind})", attempts.loc[attempts["bump_kind"] == kind, "bump_force_n"], "N")
        add("bump control step", attempts.loc[attempts["bump_step"] >= 0, "bump_step"], "step")
    for prefix, name, unit, scale in APPEARANCE_RANGES:
        columns = [c for c in attempts.columns if c.startswith(prefix)]
        if columns:
            add(name, scale * pd.concat([attempts[c] for c in columns]), unit)
    return rows


def _outcomes(record: dict, attempts: pd.DataFrame | None, path: Path) -> dict | None:
    """The outcome summary, with each column's description, or None for a build without criteria."""
    criteria = record.get(CRITERIA_KEY)
    if criteria is None or attempts is None:
        return None
    try:
        criteria = check_criteria(criteria, attempts.columns)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from err
    summary = outcome_summary(attempts, criteria)
    for row in summary["criteria"]:
        row["description"] = OUTCOME_DESCRIPTIONS.get(row["column"], "")
    named = {c["column"] for c in criteria}
    summary["other_columns"] = [
        {"column": c, "description": OUTCOME_DESCRIPTIONS.get(c, "")}
        for c in attempts.columns
        if c.startswith("outcome_") and c not in named
    ]
    summary["examples"] = [
        {**x, "file": f"{ASSETS_DIR}/final_frame_{x['slug']}.png"} for x in example_episodes(attempts)
    ]
    summary["figure"] = OUTCOME_FIGURE
    summary["criteria_json"] = json.dumps(criteria)
    return summary


def gather(
    root: str | Path,
    results: str | Path | None = None,
    repo_id: str = "",
    learned: str | Path | None = None,
    repository: str = REPOSITORY_URL,
) -> dict:
    """Collect every value the card shows.

    Args:
        root: Dataset root.
        results: Optional eval results.json (the baselines).
        repo_id: Repo id for the loading snippets; empty takes the build's.
        learned: Optional second eval results.json, whose plug-in detectors are the learned baselines.
        repository: The project's repository URL (homepage, leaderboard and documentation links).

    Returns:
        The template's context.

    Raises:
        FileNotFoundError: If a required metadata file or a results file is missing.
        ValueError: If a required column is missing, the attempts table does not match the data, or a
            results file is not an eval results.json (naming the file and the key).
    """
    root = Path(root)
    info = schema.read_info(root)
    features = info["features"]
    schema.require_features(info, REQUIRED_FEATURES, root)
    record = schema.read_build_record(root)
    build, task = record.config, record.task
    splits = _split_ranges(info, root)
    episode_files = sorted(root.glob(contract.EPISODES_GLOB))
    if not episode_files:
        raise FileNotFoundError(f"{root / 'meta' / 'episodes'} holds no {contract.EPISODES_GLOB} files")
    episodes = pd.concat(schema.read_parquet(p, ["length"]) for p in episode_files)
    lengths = sorted(set(episodes["length"].astype(int)))
    attempts_path = root / contract.ATTEMPTS_FILE
    composition, observed, attempts = None, [], None
    if attempts_path.is_file():
        attempts = schema.read_attempts(root, ATTEMPT_COLUMNS)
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
        "labels": label_rows(record.labels, task, build.get("flag_mode")),
        "composition": composition,
        "splits": splits,
        "split": {s["name"]: s for s in splits},
        "results": result_rows(read_results(results), Path(results), root, task) if results else None,
        "learned": learned_rows(read_results(learned), Path(learned), root, task) if learned else None,
        "outcomes": _outcomes(record.raw, attempts, record.path),
        "mode_descriptions": MODE_DESCRIPTIONS.get(task, {}),
        "links": links(repository),
        "attempts_config": ATTEMPTS_CONFIG,
    }


def render_card(context: dict) -> str:
    """The card: Hub metadata (:mod:`.metadata`) and the template rendered with :func:`gather`'s context."""
    import jinja2

    template = (importlib.resources.files("silentfail.dataset_card") / "template.md").read_text()
    env = jinja2.Environment(trim_blocks=True, lstrip_blocks=True, undefined=jinja2.StrictUndefined)
    header = front_matter(
        context["task"], int(context["info"]["total_frames"]), attempts=context["composition"] is not None
    )
    return header + env.from_string(template).render(**context)


def _replace(path: Path, write) -> None:
    """Write a file through a temporary one beside it, so it is replaced whole, never half-written."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "wb") as f:
        write(f)
    os.chmod(tmp, 0o644)  # mkstemp makes the file private; a card is for reading
    os.replace(tmp, path)


def card_images(root: str | Path, context: dict) -> dict[str, object]:
    """The card's images, made in memory: ``{path relative to the card: PIL image}``.

    Args:
        root: Dataset root (its video holds the final frames).
        context: :func:`gather`'s context; without outcome criteria there are no images.

    Raises:
        ValueError: If a final frame cannot be decoded.
    """
    import io

    import matplotlib.pyplot as plt
    from PIL import Image

    from silentfail.eval.data.load import final_frames
    from silentfail.eval.report.figures import fig_outcomes

    outcomes = context.get("outcomes")
    if not outcomes:
        return {}
    fig = fig_outcomes(outcomes, f"{context['repo_id']}: outcome quantities of kept episodes")
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    images = {outcomes["figure"]: Image.open(io.BytesIO(buffer.getvalue()))}
    frames = final_frames(root, [x["episode_index"] for x in outcomes["examples"]])
    for x in outcomes["examples"]:
        images[x["file"]] = Image.fromarray(frames[x["episode_index"]])
    return images


def write_card(config: CardConfig) -> Path:
    """Gather, render and write the card and its images (``assets/`` beside the card).

    Everything is computed before anything is written, and each file is replaced whole.

    Returns:
        The card's path.

    Raises:
        FileNotFoundError, ValueError: As :func:`gather`, or if a final frame cannot be decoded.
    """
    preflight(config.root)  # one line naming the first missing or unreadable file
    context = gather(
        config.root, config.results or None, config.repo_id, config.learned or None, config.repository
    )
    text = render_card(context)
    images = card_images(config.root, context)
    out = Path(config.out) if config.out else Path(config.root) / "README.md"
    for name, image in images.items():
        path = out.parent / name
        path.parent.mkdir(parents=True, exist_ok=True)
        _replace(path, lambda f, image=image: image.save(f, format="PNG"))
    _replace(out, lambda f: f.write(text.encode()))
    return out
