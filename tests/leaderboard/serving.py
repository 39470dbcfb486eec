"""Drive a real ``silentfail serve`` over loopback: start it, submit to it, read what it stored and shows.

Used by tests/leaderboard/test_serve_load.py and tests/benchmarks/bench_serve.py. The server is the
console script in its own process (so it can be killed with SIGKILL), listening on 127.0.0.1 only;
uploads go through Gradio's own client (``gradio_client``), and where that client refuses to send
something (a file over the page's size limit, a name that is not UTF-8) through plain HTTP to the
same API (``/gradio_api/upload``, ``/gradio_api/call/on_submit``). No request leaves the loopback
interface: every HTTP client here ignores proxy settings.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from silentfail.eval.leaderboard.private_set.answer_key import write_answer_key
from silentfail.eval.leaderboard.publish.space import REFUSED  # how the page opens a refusal
from silentfail.eval.leaderboard.truth import make_split

LOOPBACK = "127.0.0.1"
# Cells of a table row: rank, name, difference to the leader and the seven metrics (main_track/table.py
# COLUMNS).
ROW_CELLS = 10


def free_port() -> int:
    """A TCP port free on the loopback interface just now."""
    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def write_key(path: Path, n: int, task: str = "transfer", seed: int = 0):
    """A synthetic answer key of ``n`` test episodes (about 40 % false successes); returns its split."""
    y = np.random.default_rng(seed).random(n) < 0.4
    split = make_split(path, task, np.arange(n), np.ones(n, bool), ~y, n)
    write_answer_key(path, split, np.arange(n) + 1000, ["left_behind" if v else "none" for v in y], "p/t")
    return split


def valid_csv(path: Path, split, seed: int) -> Path:
    """A valid predictions file for ``split``: right on about 80-95 % of episodes, varying by seed."""
    rng = np.random.default_rng(seed)
    y = split.is_false_success.astype(float)
    right = rng.random(len(y)) < rng.uniform(0.8, 0.95)
    score = np.clip(np.where(right, y, 1 - y) * 0.8 + 0.2 * rng.random(len(y)), 0, 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(
        "episode_index,score\n"
        + "".join(f"{e},{s:.6f}\n" for e, s in zip(split.episode_index, score, strict=True))
    )
    return path


def _rows(split, scores=None):
    scores = split.is_false_success.astype(float) if scores is None else scores
    return [f"{e},{s}" for e, s in zip(split.episode_index, scores, strict=True)]


def _file(folder, name, text: str | bytes):
    path = folder / name
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


def malformed_files(folder: Path, split) -> dict[str, Path]:
    """Each malformed upload Gradio's client will send (14 cases), by case name; files under ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    good = _rows(split)
    header = "episode_index,score\n"
    nan_one = [*good[:-1], f"{split.episode_index[-1]},nan"]
    return {
        "wrong columns (no score)": _file(folder, "a.csv", "episode_index,prob\n" + "\n".join(good)),
        "wrong columns (extra)": _file(
            folder, "b.csv", "episode_index,score,confidence\n" + "\n".join(f"{r},1" for r in good)
        ),
        "NaN scores": _file(folder, "c.csv", header + "".join(f"{e},nan\n" for e in split.episode_index)),
        "one NaN score": _file(folder, "d.csv", header + "\n".join(nan_one)),
        "infinite score": _file(folder, "e.csv", header + "\n".join([*good[1:], "0,inf"])),
        "duplicate episode": _file(folder, "f.csv", header + "\n".join([*good, good[0]])),
        "duplicate in place of one": _file(folder, "g.csv", header + "\n".join([*good[:-1], good[0]])),
        "empty file": _file(folder, "h.csv", b""),
        "header only": _file(folder, "i.csv", header),
        "not UTF-8": _file(
            folder, "j.csv", (header + "\n".join(good) + "\n# d\xe9j\xe0\n").encode("latin-1")
        ),
        "not csv or parquet": _file(folder, "k.txt", header + "\n".join(good)),
        "score out of range": _file(folder, "l.csv", header + "\n".join([*good[1:], "0,1.5"])),
        "missing episode": _file(folder, "m.csv", header + "\n".join(good[1:])),
        "other task": _file(folder, "det_insertion.csv", header + "\n".join(good)),
    }


def _silentfail() -> list[str]:
    script = Path(sys.executable).parent / "silentfail"
    return [str(script)] if script.exists() else [sys.executable, "-m", "silentfail.cli.main"]


class Server:
    """``silentfail serve`` in a child process on 127.0.0.1.

    Args:
        keys: Answer key files.
        results: The results directory it stores entries in.
        work: A folder for its log and Gradio's upload cache (``GRADIO_TEMP_DIR``).
        keys_env: An environment variable's name: the keys' JSON (a list) is put in the server's
            environment under it and the server is given ``--answer-keys-env`` instead of the files, as a
            Space runs it; "" passes ``--answer-key`` per file.
        train_roots: Labelled training datasets passed as ``--train-root`` (the success-only track's
            calibration sets).
    """

    def __init__(
        self, keys: list[Path], results: Path, work: Path, keys_env: str = "", train_roots: tuple = ()
    ):
        self.keys, self.results, self.work, self.keys_env = keys, results, work, keys_env
        self.train_roots = tuple(train_roots)
        self.port = free_port()
        self.upload_cache = work / "gradio-cache"
        self.process: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        """The page's address."""
        return f"http://{LOOPBACK}:{self.port}/"

    def start(self, timeout_s: float = 120) -> Server:
        """Start it and wait until its page answers.

        Raises:
            RuntimeError: If it exits or does not answer within ``timeout_s`` (its log's tail attached).
        """
        import httpx

        env = {**os.environ, "GRADIO_TEMP_DIR": str(self.upload_cache), "GRADIO_ANALYTICS_ENABLED": "False"}
        if self.keys_env:
            keys = ["--answer-keys-env", self.keys_env]
            env[self.keys_env] = json.dumps([json.loads(Path(k).read_text()) for k in self.keys])
        else:
            keys = [arg for key in self.keys for arg in ("--answer-key", str(key))]
        command = [*_silentfail(), "serve", *keys, "--results", str(self.results)]
        command += [arg for root in self.train_roots for arg in ("--train-root", str(root))]
        command += ["--host", LOOPBACK, "--port", str(self.port)]
        self.work.mkdir(parents=True, exist_ok=True)
        self.log = self.work / f"serve-{self.port}.log"
        with self.log.open("ab") as log:
            self.process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"silentfail serve exited with {self.process.returncode}: {self.tail()}")
            try:
                if httpx.get(self.url + "config", timeout=2, trust_env=False).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.25)
        self.stop()
        raise RuntimeError(f"silentfail serve did not answer within {timeout_s} s: {self.tail()}")

    def tail(self, n_chars: int = 2000) -> str:
        """The end of its log."""
        return self.log.read_text(errors="replace")[-n_chars:] if self.log.exists() else ""

    def kill(self) -> None:
        """SIGKILL: no handler, no cleanup, no flush."""
        if self.process and self.process.poll() is None:
            os.kill(self.process.pid, signal.SIGKILL)
            self.process.wait(timeout=30)

    def stop(self) -> None:
        """Stop it (SIGTERM, then SIGKILL after 15 s)."""
        if self.process and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.kill()

    def client(self, timeout_s: float = 300):
        """Gradio's own client for this page (no analytics, no downloads, no proxies).

        Args:
            timeout_s: Its HTTP timeout (gradio_client's default, 20 s, is shorter than an upload waits
                while the page's queue holds dozens on a small machine).
        """
        from gradio_client import Client

        return Client(
            self.url,
            verbose=False,
            analytics_enabled=False,
            download_files=False,
            httpx_kwargs={"trust_env": False, "timeout": timeout_s},
            max_workers=64,
        )


@dataclass
class Outcome:
    """What the page answered to one submission.

    Attributes:
        name: The submission name sent.
        ok: Whether the page stored it.
        message: The page's status line, or the HTTP or client error's text when the page never ran.
        table: The table the page showed after it ('' when none came back).
        seconds: From sending to the answer.
    """

    name: str
    ok: bool
    message: str
    table: str = ""
    seconds: float = 0.0


def first_line_of(error: BaseException) -> str:
    """An error's text (its type name when it has none)."""
    return str(error).strip() or type(error).__name__


def submit_via_client(client, path: Path, name: str, task: str):
    """Send one submission through gradio_client without waiting; returns ``(job, started)``."""
    from gradio_client import handle_file

    return client.submit(handle_file(str(path)), name, task, api_name="/on_submit"), time.monotonic()


def collect(job, started: float, name: str, timeout_s: float) -> Outcome:
    """Wait for a job from :func:`submit_via_client` and turn its answer into an :class:`Outcome`."""
    try:
        message, table = job.result(timeout=timeout_s)
    except Exception as err:  # noqa: BLE001 - any client-side failure is an outcome to report
        return Outcome(name, False, first_line_of(err), "", time.monotonic() - started)
    return Outcome(name, not message.startswith(REFUSED), message, table, time.monotonic() - started)


def upload_raw(server: Server, file_name: str | bytes, content: bytes, timeout_s: float) -> tuple[int, str]:
    """POST one file to the page's upload route as a browser would; returns ``(status, body)``."""
    import httpx

    name = file_name if isinstance(file_name, bytes) else file_name.encode()
    boundary = b"silentfail-boundary-7f3a"
    body = b"".join(
        [
            b"--" + boundary + b"\r\n",
            b'Content-Disposition: form-data; name="files"; filename="' + name + b'"\r\n',
            b"Content-Type: text/csv\r\n\r\n",
            content,
            b"\r\n--" + boundary + b"--\r\n",
        ]
    )
    headers = {"Content-Type": "multipart/form-data; boundary=" + boundary.decode()}
    response = httpx.post(
        server.url + "gradio_api/upload", content=body, headers=headers, timeout=timeout_s, trust_env=False
    )
    return response.status_code, response.text


def call_raw(server: Server, body: bytes, timeout_s: float) -> tuple[int, str, list | None]:
    """POST a raw JSON body to the submit API and read its server-sent events.

    Returns:
        ``(status, text, data)``: the HTTP status of the call, its error text or the final event's
        text, and the outputs (status line, table) when the page answered.
    """
    import httpx

    with httpx.Client(timeout=timeout_s, trust_env=False) as http:
        started = http.post(
            server.url + "gradio_api/call/on_submit",
            content=body,
            headers={"Content-Type": "application/json"},
        )
        if started.status_code != 200:
            return started.status_code, started.text, None
        event_id = started.json()["event_id"]
        stream = http.get(server.url + f"gradio_api/call/on_submit/{event_id}")
    event, data = None, None
    for line in stream.text.splitlines():
        if line.startswith("event:"):
            event = line.split(":", 1)[1].strip()
        elif line.startswith("data:") and event in ("complete", "error"):
            data = json.loads(line.split(":", 1)[1])
    if event == "complete" and isinstance(data, list):
        return stream.status_code, data[0], data
    return stream.status_code, f"{event}: {data}", None


def file_data(server_path: str, orig_name: str) -> dict:
    """The API's value for an uploaded file."""
    return {"path": server_path, "orig_name": orig_name, "meta": {"_type": "gradio.FileData"}}


def parse_table(markdown: str) -> dict[str, list[list[str]]]:
    """Each task's table rows (cells stripped) from the page's Markdown.

    Raises:
        ValueError: If a row does not have :data:`ROW_CELLS` cells or a rank that is a positive integer.
    """
    tables: dict[str, list[list[str]]] = {}
    task = None
    for line in markdown.splitlines():
        if line.startswith("## "):
            task = line[3:].strip()
            tables[task] = []
        elif line.startswith("| ") and task is not None and not line.startswith("| Rank"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if len(cells) != ROW_CELLS or not cells[0].isdigit() or int(cells[0]) < 1:
                raise ValueError(f"unparseable row in the {task} table: {line!r}")
            tables[task].append(cells)
    return tables


def stored(results: Path) -> Counter:
    """How many stored result files name each (task, submission); every ``*.json`` must parse.

    Raises:
        ValueError: If a result file is not complete JSON.
    """
    names: Counter = Counter()
    for path in sorted(results.glob("*.json")):
        try:
            entry = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise ValueError(f"{path.name} is not complete JSON: {err}") from err
        names[entry["task"], entry["submission"]] += 1
    return names


def partial_files(results: Path) -> list[str]:
    """Files in ``results`` other than complete ``*.json`` results (temporary files of cut writes)."""
    return sorted(p.name for p in results.iterdir() if not p.name.endswith(".json") or p.name.startswith("."))


def big_files(folder: Path, limit_bytes: int) -> list[str]:
    """Files under ``folder`` larger than ``limit_bytes`` (an oversized upload left behind)."""
    if not folder.exists():
        return []
    return sorted(str(p) for p in folder.rglob("*") if p.is_file() and p.stat().st_size > limit_bytes)
