import json
import os
import re
import shutil
import socket
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from silentfail.eval.leaderboard.main_track.rescore import load_entries, recover_truths
from silentfail.eval.leaderboard.private_set.answer_key import write_answer_key
from silentfail.eval.leaderboard.publish.board import Board, ServeConfig
from silentfail.eval.leaderboard.publish.space import _status
from silentfail.eval.leaderboard.truth import make_split

from .test_leaderboard import SHOWN_FINGERPRINT

BOARD_DIR = Path(__file__).parents[2] / "eval" / "leaderboard"

N = 40  # test episodes of the synthetic answer key


@pytest.fixture
def labels():
    return np.random.default_rng(0).random(N) < 0.4  # True = false success


@pytest.fixture
def key(tmp_path, labels):
    path = tmp_path / "private" / "transfer_key.json"
    split = make_split(path, "transfer", np.arange(N), np.ones(N, bool), ~labels, N)
    write_answer_key(path, split, np.arange(N) + 350, ["left_behind" if y else "none" for y in labels], "p/t")
    return path


def _config(tmp_path, key, **kwargs):
    return ServeConfig(answer_keys=(str(key),), results=str(tmp_path / "results"), n_resamples=200, **kwargs)


def _csv(path, rows, header="episode_index,score"):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(header + "\n" + "".join(f"{r}\n" for r in rows))
    return path


def _good_rows(labels, flip=0):
    scores = labels.astype(float)
    scores[:flip] = 1 - scores[:flip]
    return [f"{i},{s}" for i, s in enumerate(scores)]


def test_valid_upload_is_scored_stored_and_ranked(tmp_path, key, labels):
    """A valid upload is scored against the answer key, stored under its name and placed in rank
    groups, with its paired difference against the leader."""
    board = Board(_config(tmp_path, key))
    first = board.submit(
        _csv(tmp_path / "up" / "a.csv", _good_rows(labels, flip=5)), "second-best", "transfer"
    )
    best = board.submit(_csv(tmp_path / "up" / "b.csv", _good_rows(labels)), "best", "transfer")
    assert (first["rank"], first["vs_leader"]) == (1, None)
    assert (best["rank"], best["n_ranked"], best["n_sharing"], best["vs_leader"]) == (1, 2, 0, None)
    stored = json.loads((tmp_path / "results" / "best_transfer.json").read_text())
    assert stored["aggregated"]["balanced_accuracy"]["point"] == 1.0
    assert stored["predictions_file"] == "b.csv"  # not the server's temporary path
    text = board.markdown()
    assert "| 1 | best | leader |" in text and "| 2 | second-best | -0.1" in text  # five of 40 wrong
    assert "- **Rank 2**: second-best, separated from best by -0.1" in text
    # A restarted server re-scores what it stored and ranks it the same way.
    assert [e["submission"] for e in Board(_config(tmp_path, key)).entries] == ["best", "second-best"]


def test_identical_uploads_share_a_rank(tmp_path, key, labels):
    """Two uploads with the same predictions share rank 1, and the page says so with their difference."""
    board = Board(_config(tmp_path, key))
    rows = _good_rows(labels, flip=3)
    board.submit(_csv(tmp_path / "up" / "a.csv", rows), "first", "transfer")
    second = board.submit(_csv(tmp_path / "up" / "b.csv", rows), "second", "transfer")
    assert (second["rank"], second["n_ranked"], second["n_sharing"]) == (1, 2, 1)
    assert second["leader"] == "first" and not second["vs_leader"]["separated"]
    status = _status(second)
    assert "rank **1** of 2, shared with 1 other(s)" in status
    assert "against the leader first: +0.000 [+0.000, +0.000] (paired)" in status


# Each bad upload (file rows or bytes, name, task, limits) and the words of its one-line refusal.
BAD_UPLOADS = {
    "missing episode": (lambda y: _good_rows(y)[1:], "a.csv", {}, "missing 1 test episode(s): 0"),
    "unknown episode": (lambda y: [*_good_rows(y), "999,0.5"], "a.csv", {}, "are not test episodes"),
    "duplicate episode": (lambda y: [*_good_rows(y), "0,0.5"], "a.csv", {}, "duplicate episode_index 0"),
    "NaN score": (lambda y: [f"{i},nan" for i in range(N)], "a.csv", {}, "NaN"),
    "score above 1": (lambda y: [f"{i},1.5" for i in range(N)], "a.csv", {}, "probability in [0, 1]"),
    "text score": (lambda y: [f"{i},high" for i in range(N)], "a.csv", {}, "non-numeric score"),
    "header only": (lambda y: [], "a.csv", {}, "header but no rows"),
    "other task in file name": (_good_rows, "det_insertion.csv", {}, "names task insertion"),
    "not csv or parquet": (_good_rows, "a.txt", {}, "must be .csv or .parquet"),
    "too many bytes": (_good_rows, "a.csv", {"max_upload_bytes": 100}, "the limit is 100"),
    "too many rows": (_good_rows, "a.csv", {"max_rows": 10}, "40 rows; the limit is 10"),
}


@pytest.mark.parametrize("case", sorted(BAD_UPLOADS))
def test_bad_upload_is_refused_in_one_line_and_writes_nothing(tmp_path, key, labels, case):
    """A malformed or oversized upload gets one line naming the problem; no result is written."""
    rows, file_name, limits, message = BAD_UPLOADS[case]
    board = Board(_config(tmp_path, key, **limits))
    upload = _csv(tmp_path / "upload-dir" / file_name, rows(labels))
    with pytest.raises(ValueError) as err:
        board.submit(upload, "mine", "transfer")
    assert message in str(err.value) and "\n" not in str(err.value)
    assert "upload-dir" not in str(err.value)  # the server's paths stay on the server
    assert list((tmp_path / "results").iterdir()) == [] and board.entries == []


@pytest.mark.parametrize(
    ("name", "task", "message"),
    [
        ("", "transfer", "name must be"),
        ("../escape", "transfer", "name must be"),
        ("a" * 65, "transfer", "name must be"),
        ("fine", "insertion", "task must be one of transfer"),
    ],
)
def test_bad_name_or_task_is_refused(tmp_path, key, labels, name, task, message):
    """Names that are not plain tokens, and tasks without an answer key, are refused."""
    board = Board(_config(tmp_path, key))
    with pytest.raises(ValueError, match=message):
        board.submit(_csv(tmp_path / "a.csv", _good_rows(labels)), name, task)
    assert list((tmp_path / "results").iterdir()) == []


def test_existing_name_is_refused_not_overwritten(tmp_path, key, labels):
    """A second upload under a taken name (in any letter case) is refused and the first stays as it was."""
    board = Board(_config(tmp_path, key))
    board.submit(_csv(tmp_path / "a.csv", _good_rows(labels)), "taken", "transfer")
    before = (tmp_path / "results" / "taken_transfer.json").read_bytes()
    for name in ("taken", "TAKEN"):
        with pytest.raises(ValueError, match="is taken for transfer"):
            board.submit(_csv(tmp_path / "b.csv", _good_rows(labels, flip=10)), name, "transfer")
    assert (tmp_path / "results" / "taken_transfer.json").read_bytes() == before
    assert len(list((tmp_path / "results").iterdir())) == 1


def test_edited_stored_result_stops_the_server(tmp_path, key, labels):
    """A stored result edited on disk fails re-scoring when the server starts."""
    Board(_config(tmp_path, key)).submit(
        _csv(tmp_path / "a.csv", _good_rows(labels, flip=8)), "x", "transfer"
    )
    path = tmp_path / "results" / "x_transfer.json"
    result = json.loads(path.read_text())
    result["aggregated"]["balanced_accuracy"]["point"] = 1.0
    path.write_text(json.dumps(result))
    with pytest.raises(ValueError, match="x_transfer.json: claims balanced_accuracy point"):
        Board(_config(tmp_path, key))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _chrome():
    """A headless Debian chromium driven by selenium, or a skip naming what is missing."""
    chromium, driver = shutil.which("chromium"), shutil.which("chromedriver")
    if not chromium or not driver:
        pytest.skip("Debian's chromium and chromium-driver are not installed (.ci/setup installs them)")
    webdriver = pytest.importorskip(
        "selenium.webdriver", reason="selenium is not installed (the space extra)"
    )
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1400,1000"):
        options.add_argument(arg)
    return webdriver.Chrome(service=Service(driver), options=options)


@pytest.mark.slow
def test_page_in_a_real_browser(tmp_path, key, labels):
    """In headless chromium: a valid upload shows its row and rank, a malformed one shows the scorer's
    error and writes nothing, a taken name is refused, and the answer key is not served."""
    pytest.importorskip("gradio", reason="gradio is not installed (the space extra)")
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    from silentfail.eval.leaderboard.publish.space import launch

    driver = _chrome()
    port = _free_port()
    app = launch(_config(tmp_path, key), port=port, block=False)
    results = tmp_path / "results"
    try:
        driver.get(f"http://127.0.0.1:{port}/")
        wait = WebDriverWait(driver, 60)
        status = lambda: driver.find_element(By.ID, "status").text  # noqa: E731

        def upload(path: Path, name: str, expect: str):
            wait.until(lambda d: d.find_elements(By.CSS_SELECTOR, "#upload input[type=file]"))
            driver.find_element(By.CSS_SELECTOR, "#upload input[type=file]").send_keys(str(path))
            wait.until(lambda d: path.stem in d.find_element(By.ID, "upload").text)  # "good\n.csv"
            box = driver.find_element(By.CSS_SELECTOR, "#name textarea, #name input")
            box.clear()
            box.send_keys(name)
            driver.find_element(By.ID, "submit").click()
            wait.until(lambda d: expect in status())
            clear = driver.find_elements(By.CSS_SELECTOR, "#upload button[aria-label='Clear']")
            if clear:
                clear[0].click()

        upload(_csv(tmp_path / "up" / "good.csv", _good_rows(labels, flip=4)), "browser-det", "rank 1 of 1")
        rows = driver.find_elements(By.CSS_SELECTOR, "#board table tr")
        assert any("browser-det" in r.text and "[" in r.text for r in rows)  # its row, with intervals
        assert [p.name for p in results.iterdir()] == ["browser-det_transfer.json"]

        upload(_csv(tmp_path / "up" / "short.csv", _good_rows(labels)[:-1]), "broken", "Refused")
        assert "missing 1 test episode(s): 39" in status() and str(tmp_path) not in status()
        assert [p.name for p in results.iterdir()] == ["browser-det_transfer.json"]

        upload(_csv(tmp_path / "up" / "again.csv", _good_rows(labels)), "browser-det", "is taken")
        assert [p.name for p in results.iterdir()] == ["browser-det_transfer.json"]
        assert "broken" not in driver.find_element(By.ID, "board").text

        secret = key.read_text()
        for url in (f"/gradio_api/file={key}", f"/file={key}", "/config", "/"):
            try:
                body = urllib.request.urlopen(f"http://127.0.0.1:{port}{url}", timeout=10).read().decode()
            except urllib.error.HTTPError:
                continue  # refused: nothing served
            assert str(key) not in body and secret not in body and '"gt_success"' not in body
    finally:
        driver.quit()
        app.close()


def _committed_keys(folder: Path) -> list[Path]:
    """Answer keys for the committed entries: each task's truth rebuilt from them, accepted only at the
    fingerprint LEADERBOARD.md shows (made from the datasets themselves)."""
    shown = re.findall(SHOWN_FINGERPRINT, (BOARD_DIR / "LEADERBOARD.md").read_text(), re.M)
    truths = recover_truths(load_entries(BOARD_DIR / "entries"), dict(shown), BOARD_DIR / "entries")
    keys = []
    for task, split in sorted(truths.items()):
        path = folder / f"{task}.json"
        modes = ["unknown"] * len(split.episode_index)
        write_answer_key(
            path, split, split.episode_index, modes, split.public_dataset, test_set=split.test_set
        )
        keys.append(path)
    return keys


@pytest.mark.slow
def test_page_screenshot_shows_the_committed_table(tmp_path):
    """In headless chromium, the page serving the committed entries (one of them uploaded through the
    form) shows exactly eval/leaderboard/LEADERBOARD.md, and the upload's rank group and difference; its
    screenshot goes to tmp, and to eval/leaderboard/screenshot.png with SILENTFAIL_WRITE_SCREENSHOT=1."""
    pytest.importorskip("gradio", reason="gradio is not installed (the space extra)")
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    from silentfail.eval.leaderboard.publish.space import launch

    keys = _committed_keys(tmp_path / "private")
    results = tmp_path / "results"
    results.mkdir()
    uploaded = "insertion_tcn_proprio.json"
    for path in sorted((BOARD_DIR / "entries").glob("*.json")):
        if path.name != uploaded:
            shutil.copy(path, results / path.name)
    entry = json.loads((BOARD_DIR / "entries" / uploaded).read_text())
    upload = _csv(
        tmp_path / "up" / "baseline-tcn-proprio_insertion.csv",
        [f"{r['episode_index']},{r['score']!r}" for r in entry["per_episode"]],
    )
    driver = _chrome()
    port = _free_port()
    app = launch(ServeConfig(answer_keys=tuple(map(str, keys)), results=str(results)), port=port, block=False)
    try:
        driver.get(f"http://127.0.0.1:{port}/")
        wait = WebDriverWait(driver, 120)

        def element(css: str):  # waits: Gradio re-renders components while it updates them
            return wait.until(lambda d: (d.find_elements(By.CSS_SELECTOR, css) or [False])[0])

        def text_once(element_id: str, words: str) -> str:
            def read(d):
                found = d.find_elements(By.ID, element_id)
                return found[0].text if found and words in found[0].text else False

            return wait.until(read)

        element("#upload input[type=file]").send_keys(str(upload))
        text_once("upload", "baseline-tcn-proprio")
        element("#name textarea, #name input").send_keys(entry["submission"])
        element("#submit").click()  # the task list opens on insertion
        status = text_once("status", "rank")
        assert "rank 1 of 6, shared with 1 other(s)" in status
        assert "against the leader baseline-cnn-frame: -0.017 [-0.053, +0.017] (paired)" in status
        assert app.board.markdown() == (BOARD_DIR / "LEADERBOARD.md").read_text()
        board = text_once("board", "baseline-tcn-proprio")
        assert board.count("baseline-") >= 12 and "Saturated:" in board and "Rank groups" in board
        height = 1000
        for _ in range(5):  # the whole page: resizing re-wraps it, so measure again until it fits
            driver.set_window_size(1500, height)
            needed = driver.execute_script(
                "return Math.max(document.documentElement.scrollHeight, document.body.scrollHeight)"
            )
            if needed <= driver.execute_script("return window.innerHeight"):
                break
            height += needed - driver.execute_script("return window.innerHeight") + 20
        shot = tmp_path / "screenshot.png"
        assert driver.save_screenshot(str(shot)) and shot.stat().st_size > 10_000
        if os.environ.get("SILENTFAIL_WRITE_SCREENSHOT") == "1":
            shutil.copy(shot, BOARD_DIR / "screenshot.png")
    finally:
        driver.quit()
        app.close()


def _env_keys(*paths: Path) -> str:
    """The keys' JSON as an operator pastes it into the Space secret (OPERATING.md): a list of keys."""
    return json.dumps([json.loads(p.read_text()) for p in paths], separators=(",", ":"))


def _private_rows(split) -> list[str]:
    return [f"{e},{float(y)}" for e, y in zip(split.episode_index, split.is_false_success, strict=True)]


def test_board_reads_a_real_private_key_from_the_environment(tmp_path, released_key, monkeypatch):
    """`answer_keys_env` serves a real `release --test-set` key held in a variable: the page opens the task
    with the private test set it ranks on, an upload is scored against it and its result names that set
    and the variable, and nothing of the key is written to the results folder."""
    from silentfail.eval.leaderboard.private_set.answer_key import load_answer_key

    key_file = released_key("private")
    split = load_answer_key(key_file)
    monkeypatch.setenv("SILENTFAIL_ANSWER_KEYS", _env_keys(key_file))
    config = ServeConfig(
        answer_keys=(),
        results=str(tmp_path / "results"),
        n_resamples=200,
        answer_keys_env="SILENTFAIL_ANSWER_KEYS",
    )
    board = Board(config)
    opening = "Scored on **the private test set** `silentfail/aloha_transfer_private_test` (labels withheld)."
    assert board.tasks == ["transfer"]
    assert f"## transfer\n\n{opening}\n\nNo submissions yet." in board.markdown()
    result = board.submit(_csv(tmp_path / "up" / "det.csv", _private_rows(split)), "det", "transfer")
    assert result["rank"] == 1 and result["aggregated"]["balanced_accuracy"]["point"] == 1.0
    stored = json.loads((tmp_path / "results" / "det_transfer.json").read_text())
    assert stored["dataset"]["test_set"] == "private"
    assert stored["dataset"]["public_dataset"] == "silentfail/aloha_transfer_private_test"
    assert stored["dataset"]["root"] == "$SILENTFAIL_ANSWER_KEYS[0]"  # the variable's name, not a path
    assert stored["dataset"]["fingerprint"] == split.fingerprint
    assert f"## transfer\n\n{opening}\n\n{split.n_episodes} test episodes" in board.markdown()
    written = "".join(p.read_text() for p in (tmp_path / "results").iterdir())
    assert '"gt_success"' not in written and "source_episode_index" not in written
    # A restarted server re-reads the variable and re-scores what it stored against it.
    assert [e["submission"] for e in Board(config).entries] == ["det"]


def test_serve_config_takes_exactly_one_source_of_keys(tmp_path, key):
    """ServeConfig takes answer key files or an environment variable's name, exactly one of them."""
    results = str(tmp_path / "results")
    with pytest.raises(ValueError, match="exactly one of answer_keys and answer_keys_env"):
        ServeConfig(answer_keys=(), results=results)
    with pytest.raises(ValueError, match="exactly one of answer_keys and answer_keys_env"):
        ServeConfig(answer_keys=(str(key),), results=results, answer_keys_env="KEYS")
    with pytest.raises(ValueError, match="answer_keys_env must be an environment variable's name"):
        ServeConfig(answer_keys=(), results=results, answer_keys_env="$KEYS")
    assert ServeConfig(answer_keys=(), results=results, answer_keys_env="KEYS").answer_keys == ()


def test_board_from_environment_refuses_two_keys_for_one_task(tmp_path, key, monkeypatch):
    """Two keys for one task in the variable are refused, naming their places in it."""
    monkeypatch.setenv("KEYS", _env_keys(key, key))
    config = ServeConfig(answer_keys=(), results=str(tmp_path / "results"), answer_keys_env="KEYS")
    with pytest.raises(
        ValueError, match=r"two ground truths for task 'transfer': \$KEYS\[0\] and \$KEYS\[1\]"
    ):
        Board(config)


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (None, "environment variable SILENTFAIL_ANSWER_KEYS is not set"),
        ('{"format": "silentfail-answer-key/1", "task": "transfer", "episodes": [', "is not JSON"),
        ("keys/transfer.json", "is not JSON"),
    ],
)
def test_serve_refuses_an_unset_or_non_json_variable_in_one_line(
    tmp_path, monkeypatch, capsys, value, message
):
    """`silentfail serve --answer-keys-env VAR` with VAR unset or not JSON exits 2 with one stderr line that
    names the variable and does not repeat its value; nothing is served or written."""
    from silentfail.cli.main import main

    if value is None:
        monkeypatch.delenv("SILENTFAIL_ANSWER_KEYS", raising=False)
    else:
        monkeypatch.setenv("SILENTFAIL_ANSWER_KEYS", value)
    results = tmp_path / "results"
    argv = ["serve", "--answer-keys-env", "SILENTFAIL_ANSWER_KEYS", "--results", str(results), "--port", "1"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("silentfail serve: error:") and message in err[0]
    assert value is None or value not in err[0]
    assert '"task"' not in err[0] and "keys/transfer.json" not in err[0]
    assert not results.exists()


def test_serve_takes_answer_key_files_or_a_variable_not_both(tmp_path, key, capsys):
    """The serve subcommand requires exactly one of --answer-key (repeatable) and --answer-keys-env."""
    from silentfail.cli.main import main

    results = ["--results", str(tmp_path / "results")]
    for argv in (
        ["serve", *results],
        ["serve", "--answer-key", str(key), "--answer-keys-env", "KEYS", *results],
    ):
        with pytest.raises(SystemExit) as stop:
            main(argv)
        assert stop.value.code == 2
        assert "--answer-key" in capsys.readouterr().err


@pytest.mark.slow
def test_real_serve_reads_the_private_key_from_a_space_secret(tmp_path, released_key):
    """The console script `silentfail serve --answer-keys-env VAR` on 127.0.0.1, VAR holding a real private
    key and a second task's key as a Space secret does: the page opens each task with its set, an upload
    through Gradio's client is ranked on the private key, and neither the key nor a path to it is in the
    page's config, its log, the results or Gradio's upload cache."""
    pytest.importorskip("gradio", reason="gradio is not installed (the space extra)")
    pytest.importorskip("gradio_client", reason="gradio_client is not installed (comes with gradio)")
    import httpx

    from silentfail.eval.leaderboard.private_set.answer_key import load_answer_key

    from . import serving

    private = released_key("private")
    insertion = tmp_path / "keys" / "insertion.json"
    serving.write_key(insertion, 30, task="insertion")
    server = serving.Server(
        [private, insertion], tmp_path / "results", tmp_path / "work", "SF_SECRET"
    ).start()
    try:
        split = load_answer_key(private)
        upload = _csv(tmp_path / "up" / "det_transfer.csv", _private_rows(split))
        job, started = serving.submit_via_client(server.client(), upload, "det", "transfer")
        outcome = serving.collect(job, started, "det", 300)
        assert outcome.ok and "rank **1** of 1" in outcome.message, outcome.message
        assert (
            "## transfer\n\nScored on **the private test set** `silentfail/aloha_transfer_private_test`"
            in (outcome.table)
        )
        assert "## insertion\n\nScored on **the released test split** `p/t`" in outcome.table
        config = httpx.get(server.url + "config", timeout=30, trust_env=False).text
    finally:
        server.stop()
    stored = json.loads((tmp_path / "results" / "det_transfer.json").read_text())
    assert (stored["dataset"]["test_set"], stored["dataset"]["root"]) == ("private", "$SF_SECRET[0]")
    served = [config, server.tail(10**6)]
    served += [p.read_text(errors="replace") for p in (tmp_path / "results").rglob("*") if p.is_file()]
    served += [p.read_bytes().decode(errors="replace") for p in server.upload_cache.rglob("*") if p.is_file()]
    for text in served:
        assert str(private.parent) not in text and '"gt_success"' not in text
        assert "source_episode_index" not in text  # a field only the key has
