"""The evaluation entry point: datasets in, one results dict out, written as JSON, Markdown and figures.

For each dataset and each sensor-noise level, every detector is fit on the stored train split and
scores the stored test split; the scorer alone holds the labels. Metrics carry bootstrap intervals
over test episodes. Diagnostics (Cohen's d per feature, window and joint) use every episode.

Where the build publishes its ``gt_criteria``, the labels are also re-derived from the attempts
table's outcome columns with every tolerance scaled (:mod:`.data.criteria`; nothing is re-simulated), and the
detectors of the first noise level are refit and rescored on them: the tolerance sensitivity.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from .config import EvalConfig
from .curation.curate import curate_dataset
from .data.criteria import CRITERIA_KEY, episode_labels
from .data.load import TaskData, load_tasks
from .detectors import (
    BUILTIN_DETECTORS,
    Detector,
    EpisodeIndexDetector,
    ProprioDetector,
    detector_name,
    false_success_score,
    load_detector,
)
from .detectors.features import feature_blocks, feature_names, joint_rms, stack_channel, window_features
from .fitting import FitPool, factory, make_detector, shared_pool, submit_split
from .measure import metrics
from .measure.compare import measure_dataset
from .measure.noise import NoiseLevel, apply_level, parse_level
from .measure.outcomes import example_episodes, outcome_summary

logger = logging.getLogger(__name__)


def aggregate(y_true: np.ndarray, score: np.ndarray, cfg: EvalConfig) -> dict:
    """Every metric of the registry (:data:`.measure.metrics.METRICS`) with its bootstrap interval.

    Args:
        y_true: (n,) labels, 1 for a false success.
        score: (n,) scores.
        cfg: The run (bootstrap size, confidence and seed).

    Returns:
        ``{metric: {"point", "ci_low", "ci_high"}}`` (the leaderboard's shape) plus the test counts.
    """
    return metrics.aggregate(
        y_true, score, n_resamples=cfg.n_bootstrap, confidence=cfg.confidence, random_state=cfg.seed
    )


def _inputs(detector, episodes: list, blocks: dict):
    """Feature matrix for built-in block detectors (shared, computed once), else the episodes."""
    builtin = isinstance(detector, Detector) and type(detector).featurize is Detector.featurize
    if builtin and detector.blocks and set(detector.blocks) <= set(blocks):
        return np.hstack([blocks[b] for b in detector.blocks])
    return episodes


def diagnostics(episodes: list, y: np.ndarray, blocks: dict) -> dict:
    """Cohen's d between true (y=0) and false (y=1) successes over all episodes.

    Returns:
        ``{"per_window": [...], "per_joint": [...], "per_feature": [...]}``; each window row has the
        class means, their absolute gap and d (signed: true minus false).
    """
    arm = episodes[0].arm_indices
    velocity = stack_channel(episodes, "velocity")
    true, false = y == 0, y == 1
    windows = window_features(velocity, arm)
    steps = velocity.shape[1] // windows.shape[1]
    per_window = []
    for k in range(windows.shape[1]):
        w = windows[:, k]
        mean_true = float(w[true].mean()) if true.any() else math.nan
        mean_false = float(w[false].mean()) if false.any() else math.nan
        per_window.append(
            {
                "window": f"t{k * steps:03d}-{(k + 1) * steps:03d}",
                "mean_true": mean_true,
                "mean_false": mean_false,
                "abs_gap": abs(mean_true - mean_false),
                "d": metrics.cohens_d(w[true], w[false]),
            }
        )
    names = episodes[0].joint_names
    rms = joint_rms(velocity, arm)
    per_joint = [
        {"joint": names[j], "d": metrics.cohens_d(rms[true, i], rms[false, i])} for i, j in enumerate(arm)
    ]
    columns = feature_names(names, arm)
    per_feature = [
        {"block": b, "feature": name, "d": metrics.cohens_d(blocks[b][true, i], blocks[b][false, i])}
        for b in blocks
        for i, name in enumerate(columns[b])
    ]
    return {"per_window": per_window, "per_joint": per_joint, "per_feature": per_feature}


def submit_controls(pool, data: TaskData, blocks: dict, cfg: EvalConfig) -> dict:
    """Schedule two chance-level controls: proprioception on shuffled train labels, and the leak audit.

    The leak audit fits :class:`EpisodeIndexDetector` in cross-validation within the train split (an
    ordering of labels by index would show there) besides its test-split score in ``per_task``.

    Returns:
        Futures for :func:`collect_controls`.
    """
    from sklearn.model_selection import StratifiedKFold

    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 1]))
    shuffled = rng.permutation(data.y[data.train])
    proprio = blocks["proprio"]
    jobs = {
        "shuffled": pool.submit(
            factory(ProprioDetector, cfg.seed), proprio[data.train], shuffled, proprio[data.test]
        ),
        "folds": [],
    }
    y_train = data.y[data.train]
    n_splits = min(5, int(np.bincount(y_train, minlength=2).min()))
    if n_splits >= 2:
        index = blocks["episode_index"][data.train]
        cv = StratifiedKFold(n_splits, shuffle=True, random_state=cfg.seed)
        for fit, held in cv.split(index, y_train):
            make = factory(EpisodeIndexDetector, cfg.seed)
            jobs["folds"].append((held, pool.submit(make, index[fit], y_train[fit], index[held])))
    return jobs


def collect_controls(jobs: dict, data: TaskData, cfg: EvalConfig) -> dict:
    """The controls' results: ``shuffled_labels`` (aggregated) and ``leak_audit_train_cv_auroc``."""
    out = {"shuffled_labels": aggregate(data.y[data.test], jobs["shuffled"].result()[0], cfg)}
    cv_auroc = math.nan
    if jobs["folds"]:
        y_train = data.y[data.train]
        proba = np.zeros(y_train.size)
        for held, job in jobs["folds"]:
            proba[held] = job.result()[0]
        cv_auroc = metrics.auroc(y_train, proba)
    out["leak_audit_train_cv_auroc"] = cv_auroc
    return out


def submit_tolerance(pool, data: TaskData, first: list[tuple], cfg: EvalConfig) -> list[tuple]:
    """Schedule Table II again, with labels re-derived from the outcome columns at each tolerance scale.

    At scale 1 and at each of ``cfg.tolerance_scales`` the kept episodes' labels are recomputed from
    the attempts table (:func:`silentfail.eval.data.criteria.episode_labels`); every detector is refit on the
    same features and split with the same seed and scored against the new test labels. Where the labels
    equal the recorded ones, the first-level scores are reused instead of refitting.

    Args:
        pool: Where the fits run (:class:`silentfail.eval.fitting.FitPool`).
        data: The dataset; ``data.criteria`` must not be None.
        first: ``(cls, detector_name, inputs)`` per detector at the first noise level.
        cfg: The run.

    Returns:
        ``(scale, labels, [(detector_name, future or None)])`` per scale, for :func:`collect_tolerance`;
        None where the first level's fit is reused.
    """
    ep_ids = [e.episode_index for e in data.episodes]
    jobs = []
    for scale in (1.0, *cfg.tolerance_scales):
        y = (~episode_labels(data.attempts, data.criteria, ep_ids, scale)).astype(int)
        same = np.array_equal(y, data.y)
        fits = [
            (det, None if same else submit_split(pool, factory(cls, cfg.seed), inputs, data, y))
            for cls, det, inputs in first
        ]
        jobs.append((scale, y, fits))
    return jobs


def collect_tolerance(name: str, data: TaskData, noise: str, jobs: list, recorded: dict, cfg: EvalConfig):
    """The tolerance-sensitivity rows of :func:`submit_tolerance`'s fits.

    Args:
        name: The dataset's report name.
        data: The dataset.
        noise: The noise level the inputs were computed at (the first).
        jobs: :func:`submit_tolerance`'s result.
        recorded: Detector name -> its (n_test,) first-level scores on the recorded labels.
        cfg: The run.

    Returns:
        One entry per (scale, detector): the dataset's keys, ``scale``, ``n_changed`` (kept episodes
        whose label differs from the recorded ``gt_success``), ``false_success_rate`` over kept
        episodes and ``aggregated`` as in ``per_task``.
    """
    rows = []
    for scale, y, fits in jobs:
        for detector, job in fits:
            score = recorded[detector] if job is None else job.result()[0]
            rows.append(
                {
                    "dataset": name,
                    "task": data.task,
                    "slip": data.slip,
                    "seed": data.seed,
                    "detector": detector,
                    "noise": noise,
                    "scale": scale,
                    "n_changed": int(np.sum(y != data.y)),
                    "false_success_rate": float(y.mean()),
                    "aggregated": aggregate(y[data.test], score, cfg),
                }
            )
    return rows


def dataset_names(datasets: list[TaskData]) -> list[str]:
    """Report names: the task (``_slip`` when built with slip), with ``_seedS`` when a task has several."""
    keys = [d.task + ("_slip" if d.slip else "") for d in datasets]
    counts = defaultdict(int)
    names = []
    for key, d in zip(keys, datasets, strict=True):
        counts[key] += 1
        name = f"{key}_seed{d.seed}" if keys.count(key) > 1 else key
        names.append(name if name not in names else f"{name}_{counts[key]}")
    return names


def across_seeds(per_task: list[dict]) -> list[dict]:
    """Mean and spread of each metric over datasets of one task (slip apart) built with different seeds."""
    groups = defaultdict(list)
    for entry in per_task:
        groups[(entry["task"], entry["slip"], entry["detector"], entry["noise"])].append(entry)
    out = []
    for (task, slip, detector, noise), entries in groups.items():
        if len(entries) < 2:
            continue
        row = {
            "task": task,
            "slip": slip,
            "detector": detector,
            "noise": noise,
            "datasets": [e["dataset"] for e in entries],
            "metrics": {},
        }
        for key in metrics.METRIC_KEYS:
            values = np.array([e["aggregated"][key]["point"] for e in entries], float)
            values = values[np.isfinite(values)]
            row["metrics"][key] = {
                "mean": float(values.mean()) if values.size else math.nan,
                "std": float(values.std(ddof=1)) if values.size > 1 else math.nan,
                "min": float(values.min()) if values.size else math.nan,
                "max": float(values.max()) if values.size else math.nan,
                "n": int(values.size),
            }
        out.append(row)
    return out


def _evaluate_dataset(
    name: str, data: TaskData, levels: list[NoiseLevel], classes: list, cfg: EvalConfig, pool
):
    from .report.composition import composition

    y_test = data.y[data.test]
    notes = []
    if len(np.unique(y_test)) < 2:
        kind = "false" if y_test[0] else "true"
        undefined = "TS recall" if y_test[0] else "FS recall, precision at 95% recall"
        notes.append(
            f"{name}: the test split holds only {kind} successes; AUROC and {undefined} are undefined."
        )
    if len(np.unique(data.y[data.train])) < 2:
        notes.append(f"{name}: the train split holds a single class; detectors predict it everywhere.")
    outcomes, examples = None, []
    if data.criteria is None:
        notes.append(
            f"{name}: the dataset records no {CRITERIA_KEY} (built before the outcome columns), so the "
            "tolerance sensitivity and the outcome figure are skipped."
        )
    else:
        outcomes = outcome_summary(data.attempts, data.criteria)
        examples = [{**x, "file": f"frame_{name}_{x['slug']}.png"} for x in example_episodes(data.attempts)]
        if outcomes["n_criteria_mismatch"]:
            notes.append(
                f"{name}: the {CRITERIA_KEY} disagree with gt_success on {outcomes['n_criteria_mismatch']} "
                f"of {outcomes['n_flagged']} flagged attempts."
            )
    # Telemetry rungs leave the frame (so the vision block) alone; image rungs recompute it below.
    static = feature_blocks(data.episodes, ("vision", "episode_index"))
    summary = {
        "name": name,
        "root": data.root,
        "task": data.task,
        "seed": data.seed,
        "slip": data.slip,
        "n_episodes": len(data.episodes),
        "n_train": len(data.train),
        "n_test": len(data.test),
        "composition": composition(data),
        "diagnostics": {},
        "outcomes": outcomes,
        "examples": examples,
        "notes": notes,
    }
    per_task, sensitivity, fitted = [], [], []
    # (class, feature hash) -> fit: a detector whose features a noise level leaves alone is not refit.
    # Every fit of the dataset is scheduled on the pool before any result is waited for, while the
    # next level's features are computed here; results are collected in order, so nothing depends
    # on timing or on where a fit ran.
    done, pending, curation, control_jobs, tolerance_jobs = {}, [], None, None, None
    side = ThreadPoolExecutor(1)  # the curation waits for its own fits beside the rest
    for level in levels:
        episodes = apply_level(data.episodes, level, cfg.seed)
        blocks = {**feature_blocks(episodes, ("proprio", "effort")), **static}
        if level.image is not None:  # the degraded final frames (eval/measure/noise.py IMAGE_FIELDS)
            blocks["vision"] = feature_blocks(episodes, ("vision",))["vision"]
        summary["diagnostics"][level.name] = diagnostics(episodes, data.y, blocks)
        if level is levels[0]:
            control_jobs = submit_controls(pool, data, blocks, cfg)
            summary["controls"] = None
        for cls in classes:
            detector = make_detector(cls, cfg.seed)
            inputs = _inputs(detector, episodes, blocks)
            key = (
                (cls, hashlib.sha1(inputs.tobytes()).hexdigest())
                if isinstance(inputs, np.ndarray)
                else (cls, level.name)
            )
            if key not in done:
                done[key] = submit_split(pool, factory(cls, cfg.seed), inputs, data)
            pending.append((level, cls, detector_name(detector), inputs, done[key]))
        if level is levels[0]:
            first = [(cls, det, inputs) for _, cls, det, inputs, _ in pending]
            if data.criteria is not None:
                tolerance_jobs = submit_tolerance(pool, data, first, cfg)
            if cfg.curation_folds:
                curation = side.submit(_curate, data, first, cfg, pool)
    for level, cls, detector, inputs, job in pending:
        score, seconds = job.result()
        if level is levels[0]:
            fitted.append((cls, detector, inputs, score))
        per_task.append(
            {
                "dataset": name,
                "task": data.task,
                "slip": data.slip,
                "seed": data.seed,
                "detector": detector,
                "noise": level.name,
                "fit_score_s": seconds,
                "aggregated": aggregate(y_test, score, cfg),
                "per_episode": [
                    {"episode_index": data.episodes[i].episode_index, "score": float(s)}
                    for i, s in zip(data.test, score, strict=True)
                ],
            }
        )
    summary["controls"] = {**collect_controls(control_jobs, data, cfg), "noise": levels[0].name}
    logger.info("%s: %d noise levels done", name, len(levels))
    if tolerance_jobs is not None:
        recorded = {det: score for _, det, _, score in fitted}
        sensitivity = collect_tolerance(name, data, levels[0].name, tolerance_jobs, recorded, cfg)
    # Paired differences, model-seed spread, seed-study sizes, Table III definitions (measure/compare.py).
    summary["measurement"] = measure_dataset(name, data, per_task, fitted, cfg, pool)
    if curation is not None:
        summary["curation"] = curation.result()
    side.shutdown()
    return summary, per_task, sensitivity


def _curate(data: TaskData, first: list[tuple], cfg: EvalConfig, pool) -> dict:
    """Out-of-fold calibrated scores for every episode (:mod:`.curation`), from the first level's inputs.

    Args:
        data: The dataset.
        first: ``(class, detector name, inputs)`` per detector at the first noise level.
        cfg: The run.
        pool: Where the fits run.

    Returns:
        :func:`silentfail.eval.curation.curate_dataset`'s result, with ``seconds`` it took.
    """
    start = time.perf_counter()
    out = curate_dataset(
        data.y,
        np.array([e.episode_index for e in data.episodes]),
        [(det, factory(cls, cfg.seed), inputs, false_success_score) for cls, det, inputs in first],
        n_folds=cfg.curation_folds,
        seed=cfg.seed,
        n_resamples=cfg.n_bootstrap,
        confidence=cfg.confidence,
        pool=pool,
    )
    out["seconds"] = time.perf_counter() - start
    return out


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None  # JSON has no NaN or inf
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def write_outputs(results: dict, out: Path, figures: bool = True, frames: dict | None = None) -> list[Path]:
    """Write ``results.json``, ``report.md``, ``predictions/*.csv``, ``curation/*.csv``, figures and frames.

    Args:
        results: The results dict.
        out: Output directory.
        figures: Write the PNG figures (Figs. 1-4, and Fig. 5 per dataset with outcome columns).
        frames: Example final frames as ``{file name: (H, W, 3) uint8 RGB}``, written (with the
            figures) as PNG at full resolution and linked from the report; the names are those of each
            dataset's ``examples``.

    Returns:
        The written paths.
    """
    from .report import figures as figs
    from .report.markdown import render_markdown

    out.mkdir(parents=True, exist_ok=True)
    (out / "predictions").mkdir(exist_ok=True)
    written = [out / "results.json"]
    written[0].write_text(json.dumps(_jsonable(results), indent=1, allow_nan=False))
    first_level = results["noise_levels"][0]["name"]
    for entry in results["per_task"]:
        if entry["noise"] == first_level:
            path = out / "predictions" / f"{entry['dataset']}_{entry['detector']}.csv"
            rows = [f"{r['episode_index']},{r['score']!r}" for r in entry["per_episode"]]
            path.write_text("\n".join(["episode_index,score", *rows]) + "\n")
            written.append(path)
    for d in results["datasets"]:
        for entry in (d.get("curation") or {}).get("detectors", []):
            written.append(write_curation(out, d["name"], entry))
    if figures:
        import matplotlib.pyplot as plt

        for filename, fn in figs.FIGURES.items():
            fig = fn(results)
            fig.savefig(out / filename, dpi=120)
            plt.close(fig)
            written.append(out / filename)
        for d in results["datasets"]:
            if d.get("outcomes"):
                fig = figs.fig_outcomes(d["outcomes"], f"{d['name']}: outcome quantities of kept episodes")
                fig.savefig(out / figs.outcome_figure_name(d["name"]), dpi=120)
                plt.close(fig)
                written.append(out / figs.outcome_figure_name(d["name"]))
            if d.get("curation"):
                fig = figs.fig_reliability(d["curation"], f"{d['name']}: reliability of the curation scores")
                fig.savefig(out / figs.reliability_figure_name(d["name"]), dpi=120)
                plt.close(fig)
                written.append(out / figs.reliability_figure_name(d["name"]))
        for filename, frame in (frames or {}).items():
            written.append(write_png(out / filename, frame))
    shown = set(frames or ()) if figures else set()
    (out / "report.md").write_text(render_markdown(results, figures=figures, frames=shown))
    written.append(out / "report.md")
    return written


def write_curation(out: Path, dataset: str, entry: dict) -> Path:
    """Write one detector's curation scores as ``OUT/curation/<dataset>_<detector>.csv``.

    The predictions format (``episode_index,score``, one row per episode of the whole dataset) plus
    ``fold``, the cross-fitting fold whose detectors scored the episode; ``silentfail filter`` reads it.

    Returns:
        The written path.
    """
    (out / "curation").mkdir(parents=True, exist_ok=True)
    path = out / "curation" / f"{dataset}_{entry['detector']}.csv"
    rows = entry["per_episode"]
    lines = [
        f"{e},{s!r},{f}" for e, s, f in zip(rows["episode_index"], rows["score"], rows["fold"], strict=True)
    ]
    path.write_text("\n".join(["episode_index,score,fold", *lines]) + "\n")
    return path


def write_png(path: Path, frame: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 RGB frame as a lossless PNG at its own resolution; returns ``path``."""
    from PIL import Image

    Image.fromarray(np.ascontiguousarray(frame, dtype=np.uint8)).save(path, format="PNG")
    return path


def evaluate(cfg: EvalConfig, fits: FitPool | None = None) -> dict:
    """Run the whole evaluation and write its outputs.

    Args:
        cfg: The run.
        fits: Where the detector fits run; None for this process's shared
        :class:`silentfail.eval.fitting.FitPool`
            (the results do not depend on it).

    Returns:
        The results dict (also written to ``cfg.out/results.json``; NaN there is written as null).

    Raises:
        FileExistsError: If ``cfg.out`` already holds results and ``cfg.overwrite`` is False.
        FileNotFoundError: If a dataset or detector file is missing.
        ValueError: If a dataset or detector is not usable.
    """
    start = time.perf_counter()
    out = Path(cfg.out).expanduser()
    if (out / "results.json").exists() and not cfg.overwrite:
        raise FileExistsError(f"out {str(out)!r} already holds results.json; pass overwrite to replace it")
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"out must be a directory, got the file {str(out)!r}")
    levels = [parse_level(name) for name in cfg.noise]
    classes = list(BUILTIN_DETECTORS) + [load_detector(spec) for spec in cfg.detectors]
    names = [detector_name(make_detector(c, cfg.seed)) for c in classes]
    if len(set(names)) != len(names):
        raise ValueError(f"detectors must have distinct names, got {names!r}")
    # The fit workers start (and import scikit-learn) while the datasets load.
    fits = (fits or shared_pool()).start()
    datasets = load_tasks(cfg.roots)  # everything is checked before anything is written
    load_s = time.perf_counter() - start
    results = {
        "config": cfg.to_dict(),
        "noise_levels": [
            {"name": lv.name, "sigma_rad_s": lv.sigma_rad_s, "description": lv.description} for lv in levels
        ],
        "detectors": names,
        "datasets": [],
        "per_task": [],
        "tolerance_sensitivity": [],
        "notes": [],
    }
    frames = {}  # example final frames to write beside the report: file name -> (H, W, 3) uint8
    names = dataset_names(datasets)
    # Each dataset schedules its fits from its own thread, so the workers never wait for one
    # dataset's features; the results are taken in dataset order.
    with ThreadPoolExecutor(len(datasets)) as pool:
        jobs = [
            pool.submit(_evaluate_dataset, name, data, levels, classes, cfg, fits)
            for name, data in zip(names, datasets, strict=True)
        ]
        evaluated = [job.result() for job in jobs]
    for data, (summary, per_task, sensitivity) in zip(datasets, evaluated, strict=True):
        results["datasets"].append(summary)
        results["per_task"].extend(per_task)
        results["tolerance_sensitivity"].extend(sensitivity)
        by_episode = {e.episode_index: e.final_frame for e in data.episodes}
        frames.update({x["file"]: by_episode[x["episode_index"]] for x in summary["examples"]})
        results["notes"].extend(summary.pop("notes"))
    results["across_seeds"] = across_seeds(results["per_task"])
    results["timing_s"] = {
        "load": load_s,
        "curation": sum((d.get("curation") or {}).get("seconds", 0.0) for d in results["datasets"]),
        "total_before_writing": time.perf_counter() - start,
    }
    write_outputs(results, out, cfg.figures, frames)
    results["timing_s"]["total"] = time.perf_counter() - start
    return results
