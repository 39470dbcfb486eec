"""The leaderboard's submission page: a Gradio app, the one a Hugging Face Space runs.

``silentfail serve --answer-key KEY [--answer-key KEY2] --results DIR`` starts it; on a Space, where the
key must not be a file of the (public) Space repository, ``silentfail serve --answer-keys-env VAR
--results DIR`` reads the keys from the secret ``VAR`` instead (one key's JSON or a JSON list of keys,
parsed in memory, never written to disk). The page shows each task's table with its intervals and
takes a predictions file and a submission name. An upload is checked with the scorer's own checks
(:func:`~silentfail.eval.leaderboard.submission.read_predictions`,
:func:`~silentfail.eval.leaderboard.submission.check_predictions`), bounded in bytes and rows, scored against
the answer key, stored in ``DIR`` as ``<name>_<task>.json`` (written whole or not at all, never replacing a
file: eval/leaderboard/store.py) and placed in its task's rank groups, with its paired difference against
the leader; a refused upload gets a one-line message on the page and writes nothing.

The answer keys are read once, on the server; no component, route or message carries them or a path
to them. Each task's table opens with the set it was scored on (the key's ``test_set`` and
``public_dataset``: the private test set ``<repo>_private_test``, or a released split). Stored results
are re-scored against the keys at start-up, so a results folder that was edited is refused before the
page is served; the temporary file of a write cut short (a server killed while storing) is removed
then.

A Space runs the same app from a short ``app.py``, its keys in the secret ``SILENTFAIL_ANSWER_KEYS``
(eval/leaderboard/OPERATING.md)::

    from silentfail.eval.leaderboard.space import ServeConfig, launch

    config = ServeConfig(answer_keys=(), results="results", answer_keys_env="SILENTFAIL_ANSWER_KEYS")
    launch(config, host="0.0.0.0")
"""

from __future__ import annotations

import logging
import re
import threading
from dataclasses import dataclass
from pathlib import Path

from .groups import PRIMARY_METRIC
from .rescore import load_entries, load_truths, rescore_entries
from .store import remove_partial_writes, write_result
from .submission import bootstrap_protocol, build_result, check_bootstrap, check_predictions, read_predictions
from .table import difference_text, rank, render_markdown
from .text import scored_on

logger = logging.getLogger(__name__)

# A name becomes part of a file name and a table cell: letters, digits, '.', '_', '-', up to 64.
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
# An environment variable's name, as POSIX shells accept it.
ENV_NAME_PATTERN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


@dataclass(frozen=True)
class ServeConfig:
    """A submission server.

    Attributes:
        answer_keys: Answer key files from ``silentfail release``, one per task; empty when
            ``answer_keys_env`` names the keys.
        results: Directory the scored submissions are stored in (created if missing).
        max_upload_bytes: Largest predictions file accepted, in bytes.
        max_rows: Most rows a predictions file may have.
        n_resamples: Bootstrap resamples per metric.
        confidence: Interval confidence level.
        random_state: Bootstrap seed.
        answer_keys_env: Name of an environment variable (a Space secret) holding the answer keys' JSON,
            one key or a list of them, in place of ``answer_keys``; read when the server starts
            (:func:`~silentfail.eval.leaderboard.answer_key.answer_keys_from_env`).
    """

    answer_keys: tuple[str, ...]
    results: str
    max_upload_bytes: int = 1_000_000
    max_rows: int = 10_000
    n_resamples: int = 2000
    confidence: float = 0.95
    random_state: int = 42
    answer_keys_env: str = ""

    def __post_init__(self):
        """Validate values."""
        object.__setattr__(self, "answer_keys", tuple(str(k) for k in self.answer_keys))
        if bool(self.answer_keys) == bool(self.answer_keys_env):
            raise ValueError(
                f"give exactly one of answer_keys and answer_keys_env, got answer_keys={self.answer_keys!r}, "
                f"answer_keys_env={self.answer_keys_env!r}"
            )
        if not all(self.answer_keys):
            raise ValueError(f"answer_keys must name files, got {self.answer_keys!r}")
        if self.answer_keys_env and not ENV_NAME_PATTERN.fullmatch(str(self.answer_keys_env)):
            raise ValueError(
                f"answer_keys_env must be an environment variable's name, got {self.answer_keys_env!r}"
            )
        if not str(self.results):
            raise ValueError("results must be a path, got ''")
        for field_name in ("max_upload_bytes", "max_rows"):
            value = getattr(self, field_name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{field_name} must be a positive integer, got {value!r}")
        check_bootstrap(self.n_resamples, self.confidence)

    @property
    def protocol(self) -> dict:
        """The bootstrap settings, in a result's ``bootstrap`` shape."""
        return bootstrap_protocol(self.n_resamples, self.confidence, self.random_state)


class Board:
    """The server's state: the ground truth per task and the ranked, re-scored entries.

    Args:
        config: The server's settings.

    Raises:
        FileNotFoundError: If an answer key file is missing.
        ValueError: If a key is invalid, the variable of ``answer_keys_env`` is unset or not JSON, or a
            stored result fails re-scoring.
    """

    def __init__(self, config: ServeConfig):
        self.config = config
        self._truths = load_truths(answer_keys=config.answer_keys, answer_keys_env=config.answer_keys_env)
        self.results = Path(config.results)
        self.results.mkdir(parents=True, exist_ok=True)
        for path in remove_partial_writes(self.results):
            logger.warning("removed %s, the temporary file of a write cut short", path.name)
        stored = load_entries(self.results, required=False)
        self.entries = rescore_entries(stored, self._truths, config.protocol)
        self._lock = threading.Lock()
        self._comparisons: dict = {}  # per task, the paired differences computed so far (groups.py)
        self._ranked = rank(list(self.entries), self._truths, self._comparisons) if self.entries else {}
        self._markdown = self._render()

    @property
    def tasks(self) -> list[str]:
        """The tasks that can be submitted to."""
        return sorted(self._truths)

    def _render(self) -> str:
        empty = [
            f"\n## {task}\n\n{scored_on(split.test_set, split.public_dataset)}\n\nNo submissions yet.\n"
            for task, split in sorted(self._truths.items())
            if task not in self._ranked
        ]
        text = render_markdown(self._ranked) if self._ranked else "# Leaderboard: false-success detection\n"
        return text + "".join(empty)

    def markdown(self) -> str:
        """Every task's table, with intervals and rank groups (an empty task gets a line saying so)."""
        return self._markdown  # rendered once per change, not once per page view

    def submit(self, upload: str | Path | None, name: str, task: str) -> dict:
        """Check, score, store and rank one upload.

        Args:
            upload: The uploaded predictions file (a server-side temporary path).
            name: The submission name.
            task: The task it is for.

        Returns:
            The stored result, with ``rank`` (its rank group), ``n_ranked``, ``n_sharing`` (other
            entries with that rank), ``leader`` (the leader's name) and ``vs_leader`` (its paired
            difference against the leader, None when it leads) added.

        Raises:
            ValueError: If the upload, the name or the task is refused; nothing is written then.
        """
        name = (name or "").strip()
        if upload is None:
            raise ValueError("choose a predictions file (.csv or .parquet) to upload")
        if not NAME_PATTERN.fullmatch(name):
            raise ValueError(f"name must be 1-64 letters, digits, '.', '_' or '-', got {name!r}")
        if task not in self._truths:
            raise ValueError(f"task must be one of {', '.join(self.tasks)}, got {task!r}")
        path = Path(upload)
        if not path.is_file():
            raise ValueError(f"{path.name}: the upload is no longer on the server; upload it again")
        size = path.stat().st_size
        if size > self.config.max_upload_bytes:
            raise ValueError(f"{path.name}: {size} bytes; the limit is {self.config.max_upload_bytes}")
        split = self._truths[task]
        try:
            predictions = read_predictions(path)
            if len(predictions) > self.config.max_rows:
                raise ValueError(f"{path}: {len(predictions)} rows; the limit is {self.config.max_rows}")
            check_predictions(predictions, path, split)
        except ValueError as err:
            # Name the file as the submitter knows it, not by its server-side temporary path.
            raise ValueError(str(err).replace(str(path), path.name)) from None
        self._check_free(name, task)  # before scoring, so a taken name costs no bootstrap
        result = build_result(predictions, split, name, path.name, **self.config.protocol)
        with self._lock:
            self._check_free(name, task)  # again: another upload may have taken it meanwhile
            out = self.results / f"{name}_{task}.json"
            try:
                write_result(result, out)
            except FileExistsError:
                raise ValueError(
                    f"name {name!r} is taken for {task}; submissions are never replaced"
                ) from None
            self.entries.append({**result, "path": str(out)})
            self._ranked = rank(list(self.entries), self._truths, self._comparisons)
            self._markdown = self._render()
            group = self._ranked[task]
        mine = next(e for e in group if e["submission"] == name)
        leader = next(e for e in group if e["leader"])
        return {
            **result,
            "rank": mine["rank"],
            "n_ranked": len(group),
            "n_sharing": sum(e["rank"] == mine["rank"] for e in group) - 1,
            "leader": leader["submission"],
            "vs_leader": mine["vs_leader"],
        }

    def _check_free(self, name: str, task: str) -> None:
        if any(e["task"] == task and e["submission"].lower() == name.lower() for e in self.entries):
            raise ValueError(f"name {name!r} is taken for {task}; submissions are never replaced")


def _status(result: dict) -> str:
    value = result["aggregated"][PRIMARY_METRIC]
    point = "n/a" if value["point"] is None else f"{value['point']:.3f}"
    interval = "" if value["ci_low"] is None else f" [{value['ci_low']:.3f}, {value['ci_high']:.3f}]"
    metric = PRIMARY_METRIC.replace("_", " ")
    shared = f", shared with {result['n_sharing']} other(s)" if result["n_sharing"] else ""
    if result["vs_leader"] is None:
        versus = "it leads"
    else:
        versus = f"against the leader {result['leader']}: {difference_text(result['vs_leader'])} (paired)"
    return (
        f"**{result['submission']}** ({result['task']}): {metric} {point}{interval}; "
        f"rank **{result['rank']}** of {result['n_ranked']}{shared}; {versus}."
    )


def make_app(config: ServeConfig):
    """The Gradio app: tables, an upload form and the outcome of the last upload.

    Returns:
        A ``gradio.Blocks``; call ``.launch()`` on it. Its ``max_file_size`` launch setting should not
        exceed ``config.max_upload_bytes``; :func:`launch` sets it.

    Raises:
        As :class:`Board`.
    """
    import gradio as gr

    board = Board(config)

    def on_submit(upload, name, task):
        try:
            message = _status(board.submit(upload, name, task))
        except ValueError as err:
            message = f"**Refused:** {err}"
        return message, board.markdown()

    # Gradio keeps every upload in its cache; files older than an hour are deleted hourly, so a flood of
    # uploads cannot fill a Space's disk (a submitter has an hour between upload and Submit).
    with gr.Blocks(title="silentfail leaderboard", delete_cache=(3600, 3600)) as app:
        gr.Markdown(
            "Upload one predictions file per task: a CSV or parquet file with `episode_index` and `score` "
            "(your probability of a false success) for every episode of the public test dataset; see "
            "`eval/leaderboard/SUBMITTING.md`. "
            f"At most {config.max_upload_bytes:,} bytes and {config.max_rows:,} rows; a name is taken once."
        )
        with gr.Row():
            upload = gr.File(label="Predictions file", file_types=[".csv", ".parquet"], elem_id="upload")
            with gr.Column():
                name = gr.Textbox(label="Submission name", max_length=64, elem_id="name")
                task = gr.Dropdown(choices=board.tasks, value=board.tasks[0], label="Task", elem_id="task")
                button = gr.Button("Submit", variant="primary", elem_id="submit")
        status = gr.Markdown(elem_id="status")
        table = gr.Markdown(board.markdown(), elem_id="board")
        button.click(on_submit, inputs=[upload, name, task], outputs=[status, table])
        app.load(board.markdown, outputs=table)
    app.board = board  # for callers that want the server state (tests, a Space's health check)
    return app


def launch(config: ServeConfig, host: str = "127.0.0.1", port: int = 7860, block: bool = True):
    """Build the app and serve it, with Gradio's own upload limit set to ``config.max_upload_bytes``.

    Args:
        config: The server's settings.
        host: Address to listen on.
        port: Port to listen on.
        block: Serve until interrupted; False returns at once (the server runs in a thread).

    Returns:
        The running app.
    """
    app = make_app(config)
    app.launch(
        server_name=host,
        server_port=port,
        max_file_size=config.max_upload_bytes,
        prevent_thread_lock=not block,
        show_error=False,
        quiet=True,
    )
    return app
