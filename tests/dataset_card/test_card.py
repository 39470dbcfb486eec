import copy
import json
import shutil

import pytest

from silentfail.cli import card as cli
from silentfail.dataset_card.card import CardConfig, gather, write_card
from silentfail.dataset_card.metadata import REPOSITORY_URL
from silentfail.eval.config import EvalConfig
from silentfail.eval.data.schema import read_parquet
from silentfail.eval.evaluate import evaluate
from silentfail.eval.measure.metrics import METRIC_KEYS

# Five episodes give a test split of two, shared with the leaderboard tests' build.
N_EPISODES = 5
# Two noise levels give the card its noise ladder.
NOISE = ("clean", "0.03")


@pytest.fixture(scope="module")
def evaluated(tiny_dataset, tmp_path_factory):
    """An eval results.json of both tiny builds, as `silentfail eval` writes it, read back as a dict."""
    roots = tuple(str(tiny_dataset(task, n_episodes=N_EPISODES)) for task in ("transfer", "insertion"))
    out = tmp_path_factory.mktemp("card_eval")
    evaluate(EvalConfig(roots=roots, out=str(out), noise=NOISE, n_bootstrap=100, figures=False))
    return json.loads((out / "results.json").read_text())


@pytest.fixture
def copy_of(tiny_dataset, tmp_path):
    """A private copy of a tiny build, so that a test may write its card or edit its metadata."""

    def make(task: str):
        root = tmp_path / task
        shutil.copytree(tiny_dataset(task, n_episodes=N_EPISODES), root)
        return root

    return make


@pytest.mark.parametrize("task", ["transfer", "insertion"])
def test_card_front_matter_lets_the_hub_and_datasets_read_it(copy_of, task):
    """The card's metadata (DatasetCardData): license, category, tags, annotation creators, source
    datasets, size, name, and configs for the frames and the attempts table."""
    from huggingface_hub import DatasetCard

    root = copy_of(task)
    data = DatasetCard.load(write_card(CardConfig(root=str(root)))).data.to_dict()
    assert data["license"] == "apache-2.0"
    assert data["task_categories"] == ["robotics"]
    assert "LeRobot" in data["tags"]
    assert data["annotations_creators"] == ["machine-generated"]
    assert data["source_datasets"] == ["original"]
    assert data["configs"] == [
        {"config_name": "default", "data_files": "data/*/*.parquet"},
        {"config_name": "attempts", "data_files": "meta/attempts.parquet"},
    ]
    n_frames = json.loads((root / "meta" / "info.json").read_text())["total_frames"]
    assert data["size_categories"] == ["n<1K" if n_frames < 1000 else "1K<n<10K"]
    assert data["pretty_name"] == f"Silent manipulation failures: ALOHA {task}"


def test_a_card_without_attempts_table_has_no_attempts_config(copy_of):
    """Rendered for a root without meta/attempts.parquet, the card offers no config that would fail."""
    from huggingface_hub import DatasetCard

    from silentfail.dataset_card.card import render_card

    root = copy_of("transfer")
    (root / "meta" / "attempts.parquet").unlink()
    text = render_card(gather(root))
    assert [c["config_name"] for c in DatasetCard(text).data.to_dict()["configs"]] == ["default"]
    assert '"attempts", split="train")' not in text


@pytest.mark.parametrize(
    ("n_rows", "bucket"),
    [(0, "n<1K"), (999, "n<1K"), (1000, "1K<n<10K"), (200_000, "100K<n<1M"), (10**12, "n>1T")],
)
def test_size_category_follows_the_hubs_buckets(n_rows, bucket):
    from silentfail.dataset_card.metadata import size_category

    assert size_category(n_rows) == bucket


@pytest.mark.parametrize("task", ["transfer", "insertion"])
def test_composition_and_split_come_from_the_attempts_table(copy_of, task):
    """Table I counts and the split's class counts equal those computed from meta/attempts.parquet."""
    root = copy_of(task)
    text = write_card(CardConfig(root=str(root))).read_text()
    attempts = read_parquet(root / "meta" / "attempts.parquet")
    kept = attempts[attempts["kept"]]
    n_fs = int((~kept["gt_success"]).sum())
    assert f"| Attempts simulated | {len(attempts)} |" in text
    assert f"| False successes | {n_fs} |" in text
    assert f"| True successes | {len(kept) - n_fs} |" in text
    splits = json.loads((root / "meta" / "info.json").read_text())["splits"]
    for name, span in splits.items():
        start, end = map(int, span.split(":"))
        part = kept[(kept["episode_index"] >= start) & (kept["episode_index"] < end)]
        fs = int((~part["gt_success"]).sum())
        assert f"| {name} | {end - start} | `{span}` | {len(part) - fs} | {fs} |" in text


def test_thresholds_and_perturbations_are_read_not_typed(copy_of):
    """Changing the stored criteria, thresholds and perturbation changes the card; no labels says so."""
    root = copy_of("transfer")
    path = root / "meta" / "silentfail_build.json"
    record = json.loads(path.read_text())
    last = record["gt_criteria"][-1]
    last["tolerance"] = 0.0123
    record["labels"]["GT_TRANSFER_HOLD_RADIUS_M"] = 0.0456
    record["config"]["perturbation"]["yaw_jitter_deg"] = 7.25
    path.write_text(json.dumps(record))
    text = write_card(CardConfig(root=str(root))).read_text()
    assert f"| `{last['column']}` | `{last['op']}` | 0.0123 | {last['unit']} |" in text
    assert "| `GT_TRANSFER_HOLD_RADIUS_M` | 0.0456 | m |" in text
    assert "±7.25°" in text
    assert "GT_INSERT_DEPTH_TOL_M" not in text  # the other task's thresholds are left out
    del record["labels"]
    path.write_text(json.dumps(record))
    assert "did not record its label thresholds" in write_card(CardConfig(root=str(root))).read_text()


@pytest.mark.parametrize(
    ("task", "mode", "shown"),
    [
        ("transfer", "loose", {"FLAG_MAX_TRACKING_ERROR_RAD", "FLAG_WINDOW_S"}),
        ("insertion", "loose", {"FLAG_MAX_TRACKING_ERROR_RAD", "FLAG_WINDOW_S"}),
        (
            "transfer",
            "strict",
            {
                "FLAG_MAX_TRACKING_ERROR_RAD",
                "FLAG_WINDOW_S",
                "FLAG_MIN_HOLD_OPENING",
                "FLAG_MIN_RELEASE_OPENING",
            },
        ),
        ("insertion", "strict", {"FLAG_MAX_TRACKING_ERROR_RAD", "FLAG_WINDOW_S", "FLAG_MIN_HOLD_OPENING"}),
    ],
)
def test_threshold_table_shows_only_the_flag_thresholds_its_mode_reads(copy_of, task, mode, shown):
    """The flag mode of the build record picks the robot_flag rows: loose reads tracking only."""
    root = copy_of(task)
    path = root / "meta" / "silentfail_build.json"
    record = json.loads(path.read_text())
    record["config"]["flag_mode"] = mode
    path.write_text(json.dumps(record))
    text = write_card(CardConfig(root=str(root))).read_text()
    table = text.split("Every threshold this task's labels read")[1].split("## Composition")[0]
    flags = {name for name in record["labels"] if name.startswith("FLAG_")}
    assert {name for name in flags if f"| `{name}` |" in table} == shown
    assert f"`{mode}` mode" in table


def test_transfer_table_clearance_is_a_failure_mode_threshold(copy_of):
    """Transfer's gt_success never reads TABLE_CLEARANCE_M (its failure_mode does); insertion's does."""
    labels = {}
    for task in ("transfer", "insertion"):
        text = write_card(CardConfig(root=str(copy_of(task)))).read_text()
        labels[task] = next(line for line in text.splitlines() if line.startswith("| `TABLE_CLEARANCE_M` |"))
    assert labels["transfer"].endswith("| `failure_mode` |")
    assert labels["insertion"].endswith("| `gt_success` |")


def _set_failure_mode(root, mode: str) -> None:
    """Name the first kept attempt's failure mode ``mode`` in the attempts table."""
    path = root / "meta" / "attempts.parquet"
    attempts = read_parquet(path)
    attempts.loc[attempts.index[attempts["kept"]][0], "failure_mode"] = mode
    attempts.to_parquet(path, index=False)


@pytest.mark.parametrize(
    ("task", "description"),
    [
        ("transfer", "lifted, then back on the table"),
        ("insertion", "the peg or the socket ends on the table (its centre below the table clearance)"),
    ],
)
def test_dropped_means_what_the_task_drops(copy_of, task, description):
    """`dropped` is described per task: transfer's cube lifted and back down, insertion's peg or socket
    on the table."""
    root = copy_of(task)
    _set_failure_mode(root, "dropped")
    text = write_card(CardConfig(root=str(root))).read_text()
    row = next(line for line in text.splitlines() if line.startswith("| `dropped` |"))
    assert row.startswith(f"| `dropped` | {description} |")


@pytest.mark.parametrize("task", ["transfer", "insertion"])
def test_controller_caveat_follows_plan_from(copy_of, task):
    """Planning from the nominal pose, the controller never reads the true pose; with plan_from true, it
    reads it (the build record's plan_from decides)."""
    root = copy_of(task)
    path = root / "meta" / "silentfail_build.json"
    record = json.loads(path.read_text())
    assert record["config"]["plan_from"] == "nominal"
    caveats = write_card(CardConfig(root=str(root))).read_text().split("## Caveats")[1]
    prose = " ".join(caveats.split())
    assert "never reads the object's true pose: it plans from the nominal (unjittered) pose" in prose
    assert "reads the object pose from the simulator" not in prose
    record["config"]["plan_from"] = "true"
    path.write_text(json.dumps(record))
    prose = " ".join(write_card(CardConfig(root=str(root))).read_text().split("## Caveats")[1].split())
    assert "reads the object's true (jittered) pose from the simulator and plans from it" in prose
    assert "never reads" not in prose


def _snippet(text: str) -> str:
    """The card's re-derivation snippet: the python block after its marker."""
    return text.split("<!-- rederive-labels -->")[1].split("```python\n")[1].split("```")[0]


@pytest.mark.parametrize("task", ["transfer", "insertion"])
def test_card_snippet_rederives_every_label(copy_of, task):
    """The card's pandas snippet, run as printed on the dataset, gives gt_success on every flagged attempt."""
    from silentfail.eval.data.criteria import labels_from_criteria

    root = copy_of(task)
    text = write_card(CardConfig(root=str(root))).read_text()
    code = _snippet(text)
    assert len([line for line in code.splitlines() if line.strip()]) == 5  # as the card says
    namespace = {}
    exec(code.replace("path/to/root", str(root)), namespace)  # the card's own snippet, as printed
    attempts = read_parquet(root / "meta" / "attempts.parquet")
    criteria = json.loads((root / "meta" / "silentfail_build.json").read_text())["gt_criteria"]
    derived = namespace["gt_success"].to_numpy(bool)
    flagged = attempts["robot_flag"].to_numpy(bool)
    assert (derived[flagged] == attempts["gt_success"].to_numpy(bool)[flagged]).all()
    assert (derived == labels_from_criteria(attempts, criteria)).all()


@pytest.mark.parametrize("task", ["transfer", "insertion"])
def test_card_documents_outcome_columns_criteria_and_later_label(copy_of, task):
    """Each criterion (from gt_criteria), gt_success_later's agreement and every kept mode are on the card."""
    from silentfail.eval.measure.outcomes import outcome_summary

    root = copy_of(task)
    text = write_card(CardConfig(root=str(root))).read_text()
    attempts = read_parquet(root / "meta" / "attempts.parquet")
    criteria = json.loads((root / "meta" / "silentfail_build.json").read_text())["gt_criteria"]
    summary = outcome_summary(attempts, criteria)
    for c, row in zip(criteria, summary["criteria"], strict=True):
        line = next(line for line in text.splitlines() if line.startswith(f"| `{c['column']}` |"))
        assert f"| `{c['op']}` | {c['tolerance']} | {c['unit']} |" in line
        assert f"({row['n_near']} of {row['n_kept']}) |" in line
        assert "| — |" not in line  # the builder's columns are described
    later = summary["later"]
    assert f"agrees with `gt_success` on {later['n_agree']} of {later['n']}" in " ".join(text.split())
    assert "| `gt_success_later` |" in text
    for mode in attempts.loc[attempts["kept"], "failure_mode"].unique():
        assert f"| `{mode}` |" in text


def test_card_writes_outcome_figure_and_final_frames_under_assets(copy_of):
    """Every image the card links exists beside it, under assets/; frames are the video's, full size."""
    import re

    import numpy as np
    from PIL import Image

    from silentfail.eval.data.load import load_task

    root = copy_of("transfer")
    text = write_card(CardConfig(root=str(root))).read_text()
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert "assets/outcomes.png" in links
    assert all(link.startswith("assets/") and (root / link).is_file() for link in links)
    frames = {ep.episode_index: ep.final_frame for ep in load_task(str(root)).episodes}
    kept = read_parquet(root / "meta" / "attempts.parquet").query("kept")
    shown = re.findall(r"episode (\d+)\]\((assets/final_frame_[^)]+)\)", text)
    assert len(shown) == 1 + kept.loc[~kept["gt_success"], "failure_mode"].nunique()
    for episode, link in shown:
        png = np.asarray(Image.open(root / link).convert("RGB"))
        np.testing.assert_array_equal(png, frames[int(episode)])
    info = json.loads((root / "meta" / "info.json").read_text())
    assert png.shape == tuple(info["features"]["observation.images.top"]["shape"])


def test_card_of_a_build_without_criteria_says_so_and_writes_no_images(copy_of):
    """An old build (no gt_criteria): the card says the labels cannot be re-derived, and links nothing."""
    root = copy_of("insertion")
    path = root / "meta" / "silentfail_build.json"
    record = json.loads(path.read_text())
    del record["gt_criteria"]
    path.write_text(json.dumps(record))
    text = write_card(CardConfig(root=str(root))).read_text()
    assert "predates the published outcome columns" in text
    assert "![" not in text and not (root / "assets").exists()
    assert "<!-- rederive-labels -->" not in text


def _interval(point: float | None) -> dict:
    return {"point": point, "ci_low": point and point - 0.01, "ci_high": point and point + 0.01}


def _set_metric(entries: list, dataset: str, detector: str, noise: str, key: str, point: float | None):
    """Set one metric of the entries of (dataset, detector, noise) to ``point`` ± 0.01."""
    found = [e for e in entries if (e["dataset"], e["detector"], e["noise"]) == (dataset, detector, noise)]
    assert found, (dataset, detector, noise)
    for e in found:
        e["aggregated"][key] = _interval(point)


def _results_file(results: dict, path) -> str:
    path.write_text(json.dumps(results))
    return str(path)


def _as_other_dataset(results: dict, name: str, root: str, fs_recall: float) -> None:
    """Add a copy of the transfer dataset's entries under another name and root (a second seed, say)."""
    source = next(d for d in results["datasets"] if d["name"] == "transfer")
    results["datasets"].append({**copy.deepcopy(source), "name": name, "root": root})
    for key in ("per_task", "tolerance_sensitivity"):
        copies = [{**copy.deepcopy(e), "dataset": name} for e in results[key] if e["dataset"] == "transfer"]
        for e in copies:
            e["aggregated"]["fs_recall"] = _interval(fs_recall)
        results[key] += copies


def test_baseline_results_and_noise_ladder_are_shown(copy_of, evaluated, tmp_path):
    """Given eval's results.json, the card shows this dataset's rows and the noise ladder, no other's."""
    root = copy_of("transfer")
    results = copy.deepcopy(evaluated)
    next(d for d in results["datasets"] if d["name"] == "transfer")["root"] = str(root)
    _as_other_dataset(results, "other", "/elsewhere", 0.1111)
    for e in results["per_task"] + results["tolerance_sensitivity"]:
        for key in METRIC_KEYS:
            if key != "fs_recall" and e["dataset"] == "transfer":
                e["aggregated"][key] = _interval(None)  # undefined (null), as on a one-class test split
    _set_metric(results["per_task"], "transfer", "proprio", "clean", "fs_recall", 0.9712)
    _set_metric(results["per_task"], "transfer", "proprio", "0.03", "fs_recall", 0.5521)
    _set_metric(results["per_task"], "insertion", "vision", "clean", "fs_recall", 0.2222)
    sensitivity = [e for e in results["tolerance_sensitivity"] if e["dataset"] == "transfer"]
    row = next(e for e in sensitivity if e["detector"] == "proprio" and e["scale"] != 1)
    row.update(n_changed=1, false_success_rate=0.5)
    row["aggregated"]["fs_recall"] = _interval(0.6543)
    path = _results_file(results, tmp_path / "results.json")
    text = write_card(CardConfig(root=str(root), results=path)).read_text()
    assert "| proprio | 0.971 [0.961, 0.981] |" in text
    assert "| proprio | 0.971 [0.961, 0.981] | 0.552 [0.542, 0.562] |" in text
    assert "0.111" not in text and "0.222" not in text  # another dataset's and another task's rows
    assert f"| proprio | {row['scale']} | 1 | 50.0 % | 0.654 [0.644, 0.664] |\n" in text  # its sensitivity
    assert "0.654" not in text.split("Tolerance sensitivity")[0]  # and not among the baselines
    assert "AUROC" not in text.split("## Baseline results")[1].split("## Caveats")[0]  # all undefined
    del results["per_task"][0]["aggregated"]["auroc"]
    path = _results_file(results, tmp_path / "results.json")
    with pytest.raises(
        ValueError, match=r"results.json is not an eval results.json: per_task\[0\]\.aggregated "
    ):
        write_card(CardConfig(root=str(root), results=path))


def test_noise_ladder_links_the_noise_doc_and_the_caveat_quotes_its_numbers(copy_of, evaluated, tmp_path):
    """The ladder links docs/noise.md; the noise caveat gives proprio's FS recall at the first and last
    rung, read from the results (no velocity claim typed into the card)."""
    root = copy_of("transfer")
    results = copy.deepcopy(evaluated)
    _set_metric(results["per_task"], "transfer", "proprio", "clean", "fs_recall", 0.9712)
    _set_metric(results["per_task"], "transfer", "proprio", "0.03", "fs_recall", 0.5521)
    path = _results_file(results, tmp_path / "results.json")
    text = write_card(CardConfig(root=str(root), results=path)).read_text()
    assert f"[`docs/noise.md`]({REPOSITORY_URL}/blob/main/docs/noise.md) defines them" in text
    assert "README lists" not in text
    caveats = " ".join(text.split("## Caveats")[1].split("## Citation")[0].split())
    assert (
        "`proprio`'s false-success recall is 0.971 [0.961, 0.981] on the stored signals and "
        "0.552 [0.542, 0.562] at `0.03`" in caveats
    )
    assert "one part in a thousand" not in caveats and "far below a real encoder" not in caveats
    without = " ".join(write_card(CardConfig(root=str(root))).read_text().split("## Caveats")[1].split())
    assert "0.971" not in without and "docs/noise.md" in without


def test_learned_baselines_come_from_a_second_results_file(copy_of, evaluated, tmp_path):
    """The learned file's plug-in detectors (config.detectors) are tabulated with their numbers; its
    built-in detectors are not repeated, and without the file there is no such section."""
    root = copy_of("transfer")
    learned = copy.deepcopy(evaluated)
    spec = "eval/detectors/learned.py:FrameCNNDetector"
    learned["config"]["detectors"] = [spec]
    learned["detectors"].append("cnn_frame")
    plugin = [
        {**copy.deepcopy(e), "detector": "cnn_frame"}
        for e in learned["per_task"]
        if e["detector"] == "proprio"
    ]
    learned["per_task"] += plugin
    _set_metric(learned["per_task"], "transfer", "cnn_frame", "clean", "fs_recall", 0.8762)
    _set_metric(learned["per_task"], "insertion", "cnn_frame", "clean", "fs_recall", 0.4321)
    (tmp_path / "learned").mkdir()
    path = _results_file(learned, tmp_path / "learned" / "results.json")
    main = _results_file(evaluated, tmp_path / "results.json")
    text = write_card(CardConfig(root=str(root), results=main, learned=path)).read_text()
    section = text.split("### Learned baselines")[1].split("## Caveats")[0]
    assert "from `learned/results.json`" in " ".join(section.split())
    row = next(line for line in section.splitlines() if line.startswith("| cnn_frame |"))
    assert row.startswith(f"| cnn_frame | `{spec}` |") and "| 0.876 [0.866, 0.886] |" in row
    assert "0.432" not in text  # the other task's
    assert "| proprio |" not in section  # the built-in detectors are the baselines' table
    assert "Learned baselines" not in write_card(CardConfig(root=str(root), results=main)).read_text()
    alone = write_card(CardConfig(root=str(root), learned=path)).read_text()
    assert "## Baseline results" in alone and "| cnn_frame |" in alone
    del learned["config"]["detectors"]
    _results_file(learned, tmp_path / "learned" / "results.json")
    with pytest.raises(ValueError, match=r"learned/results.json is not an eval results.json: config lacks"):
        write_card(CardConfig(root=str(root), learned=path))


def test_curation_cut_is_shown_for_this_dataset_only(copy_of, evaluated, tmp_path):
    """The default cut on the curation scores (eval's ``curation`` entry) is tabulated, others' are not."""
    root = copy_of("transfer")
    results = copy.deepcopy(evaluated)

    def default_cut(dataset, dropped, after):
        d = next(d for d in results["datasets"] if d["name"] == dataset)
        detector = next(x for x in d["curation"]["detectors"] if x["detector"] == "fused")
        detector["reliability"]["ece"] = 0.0421
        point = next(op for op in detector["operating_points"] if "threshold" in op)
        share = {"point": 0.4, "ci_low": 0.2, "ci_high": 0.6}
        point.update(n_dropped=dropped, true_lost=1, fs_rate_before=share)
        point["fs_rate_after"] = {"point": after, "ci_low": after / 2, "ci_high": after * 1.5}
        point["true_lost_share"] = {"point": 0.25, "ci_low": 0.125, "ci_high": 0.375}
        return point["threshold"]

    threshold = default_cut("transfer", 3, 0.02)
    default_cut("insertion", 7, 0.3)
    path = _results_file(results, tmp_path / "results.json")
    text = write_card(CardConfig(root=str(root), results=path)).read_text()
    row = (
        f"| fused | {threshold} | 3 | 40.0% [20.0, 60.0] | 2.0% [1.0, 3.0] | 1 (25.0% [12.5, 37.5]) | 0.042 |"
    )
    assert row in text
    assert f"| fused | {threshold} | 7 |" not in text


def test_homepage_leaderboard_and_asset_licence_are_linked(copy_of):
    """The card links the project's repository, its leaderboard and the assets' source and licence (that
    of the installed gym-aloha); the repository URL is configurable and checked."""
    import importlib.metadata

    root = copy_of("transfer")
    text = write_card(CardConfig(root=str(root))).read_text()
    assert f"- **Homepage:** {REPOSITORY_URL} " in text
    assert f"({REPOSITORY_URL}/blob/main/eval/leaderboard/LEADERBOARD.md)" in text
    licence = importlib.metadata.distribution("gym-aloha").metadata["License"]
    assert f"[gym-aloha](https://github.com/huggingface/gym-aloha), {licence}." in " ".join(text.split())
    fork = "https://example.org/someone/fork"
    text = write_card(CardConfig(root=str(root), repository=fork)).read_text()
    assert (
        f"- **Homepage:** {fork} " in text and f"({fork}/blob/main/eval/leaderboard/LEADERBOARD.md)" in text
    )
    assert REPOSITORY_URL not in text  # the citation too
    for bad in ("github.com/x/y", "https://github.com/x/y/", ""):
        with pytest.raises(ValueError, match="repository must be an http"):
            CardConfig(root=str(root), repository=bad)


def test_card_states_intended_and_out_of_scope_uses(copy_of):
    """A Uses section names the intended uses and, out of scope, the privileged columns as inputs."""
    text = write_card(CardConfig(root=str(copy_of("insertion")))).read_text()
    uses = text.split("## Uses")[1].split("## How it was made")[0]
    intended, out_of_scope = uses.split("Out of scope:")
    assert "false-success detectors" in intended and "curation" in intended.lower()
    for column in ("`gt_success`", "`failure_mode`", "`outcome_*`"):
        assert column in out_of_scope
    assert "real-robot" in out_of_scope


def test_datasets_load_dataset_reads_frames_with_both_labels(copy_of, tmp_path):
    """With its card, datasets.load_dataset(root, split="train") gives every frame with both labels, and
    its "attempts" config every attempt."""
    import datasets

    root = copy_of("transfer")
    write_card(CardConfig(root=str(root)))
    frames = datasets.load_dataset(str(root), split="train", cache_dir=str(tmp_path / "hf_cache"))
    info = json.loads((root / "meta" / "info.json").read_text())
    assert frames.num_rows == info["total_frames"]
    assert {"robot_flag", "gt_success", "episode_index", "observation.state"} <= set(frames.column_names)
    table = frames.select_columns(["episode_index", "robot_flag", "gt_success"]).to_pandas()
    per_episode = table.groupby("episode_index").first()
    attempts = read_parquet(root / "meta" / "attempts.parquet")
    kept = attempts.query("kept").set_index("episode_index")
    assert per_episode["robot_flag"].all()
    assert (per_episode["gt_success"] == kept.loc[per_episode.index, "gt_success"]).all()
    rows = datasets.load_dataset(str(root), "attempts", split="train", cache_dir=str(tmp_path / "hf_cache"))
    assert rows.num_rows == len(attempts) and set(rows.column_names) == set(attempts.columns)
    assert rows.to_pandas()["gt_success"].tolist() == attempts["gt_success"].tolist()


def test_lerobot_dataset_loads_the_carded_dataset(copy_of):
    """LeRobotDataset(repo_id, root=root) loads the dataset with its card, labels included."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = copy_of("transfer")
    write_card(CardConfig(root=str(root)))
    dataset = LeRobotDataset("silentfail/aloha_transfer", root=root)
    assert dataset.num_episodes == N_EPISODES
    item = dataset[0]
    assert {"robot_flag", "gt_success", "observation.images.top"} <= set(item)


def test_missing_metadata_is_a_clear_error(copy_of, tmp_path):
    """A root without LeRobot metadata, or without the build record, raises FileNotFoundError."""
    with pytest.raises(FileNotFoundError, match="info.json"):
        gather(tmp_path)
    root = copy_of("transfer")
    (root / "meta" / "silentfail_build.json").unlink()
    with pytest.raises(FileNotFoundError, match="build record"):
        gather(root)


def test_cli_card_subcommand_writes_readme(copy_of, capsys):
    """`silentfail card --root DIR --repo-id` writes DIR/README.md with that repo id in its snippets."""
    import argparse

    root = copy_of("transfer")
    parser = argparse.ArgumentParser(prog="silentfail")
    cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["card", "--root", str(root), "--repo-id", "me/aloha"])
    assert args.func(args) == 0
    assert 'load_dataset("me/aloha", split="train")' in (root / "README.md").read_text()
    assert "README.md" in capsys.readouterr().out


def test_bump_regime_card_shows_its_event_its_appearance_and_its_thresholds(tiny_dataset, tmp_path):
    """The third regime's card names the bump and the varied view, gives the drawn ranges of both from
    the attempts table, keeps insertion's thresholds and no transfer one; a paper regime's says its
    view is fixed."""
    root = tmp_path / "bump"
    shutil.copytree(tiny_dataset("insertion_bump", seed=42, appearance=True), root)
    text = write_card(CardConfig(root=str(root))).read_text()
    assert "| Bump on the held peg during the final hold |" in text
    assert "| Camera, lights and table | drawn per episode (`appearance_*` columns) |" in text
    attempts = read_parquet(root / "meta" / "attempts.parquet")
    strong = attempts.loc[attempts["bump_kind"] == "strong", "bump_force_n"]
    assert f"| bump force (strong) (N) | {strong.min():.3f} | {strong.max():.3f} |" in text
    assert "| camera shift, each axis (mm) |" in text and "| table colour, each channel |" in text
    assert "GT_INSERT_DEPTH_TOL_M" in text and "GT_TRANSFER_HOLD_RADIUS_M" not in text
    assert "the bump backed the peg's end" in text
    paper = tmp_path / "insertion"
    shutil.copytree(tiny_dataset("insertion", n_episodes=N_EPISODES), paper)
    paper_text = write_card(CardConfig(root=str(paper))).read_text()
    assert "| Camera, lights and table | the same in every episode |" in paper_text
    assert "Bump on the held peg" not in paper_text and "GT_INSERT_DEPTH_TOL_M" in paper_text
