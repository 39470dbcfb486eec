"""The leaderboard's submission page: a Gradio app, the one a Hugging Face Space runs.

``silentfail serve --answer-key KEY [--answer-key KEY2] --results DIR [--train-root TRAIN]`` starts it; on
a Space, where the key must not be a file of the (public) Space repository, ``silentfail serve
--answer-keys-env VAR --results DIR`` reads the keys from the secret ``VAR`` instead (one key's JSON or
a JSON list of keys, parsed in memory, never written to disk).

The page has one tab per track. **Main track**: each task's table with its intervals, and a form that
takes a predictions file and a submission name. **Success-only track** and **Early-detection track**:
each task's table of that track, as ``silentfail leaderboard`` renders them into
``eval/leaderboard/TRACKS.md``, and a form that takes a track's predictions table, its protocol file
and a name (what ``silentfail score --protocol`` scores). The success-only track takes a task only where
the server holds its labelled training data (``--train-root``, a release's ``<repo>_train``), whose
train split gives the calibration set. Every upload goes through :class:`~.board.Board`: checked with
the scorer's own checks, scored against the answer key, stored in ``DIR`` and ranked; a refused upload
gets a one-line message on its tab (:data:`REFUSED` opens it) and writes nothing.

The answer keys are read once, on the server; no component, route or message carries them or a path
to them. Each table opens with the set it was scored on (the key's ``test_set`` and
``public_dataset``: the private test set ``<repo>_private_test``, or a released split).

A Space runs the same app from a short ``app.py``, its keys in the secret ``SILENTFAIL_ANSWER_KEYS``
(eval/leaderboard/OPERATING.md)::

    from silentfail.eval.leaderboard.publish.board import ServeConfig
    from silentfail.eval.leaderboard.publish.space import launch

    config = ServeConfig(answer_keys=(), results="results", answer_keys_env="SILENTFAIL_ANSWER_KEYS")
    launch(config, host="0.0.0.0")
"""

from __future__ import annotations

from ..main_track.groups import PRIMARY_METRIC
from ..main_track.text import difference_text
from ..tracks.protocol import EARLY, SUCCESS_ONLY, TRACK_NAMES
from ..tracks.table import METRIC_TEXTS, RANKINGS, TRACK_TITLES
from .board import Board, ServeConfig

# How the page opens the message of a refused upload.
REFUSED = "**Refused:**"
# What each track's form asks for, above it.
TRACK_FORMS = {
    SUCCESS_ONLY: (
        "Upload a CSV or parquet table with `split` (`calibration` or `test`), `episode_index` and `score` "
        "(your anomaly score, higher for a likelier false success) for every episode of the track's "
        "calibration set and every test episode, and a protocol file declaring "
        '`"training_data": "train_true_successes"` and `"calibration_held_out": true`; see '
        "`eval/leaderboard/SUBMITTING.md` §7."
    ),
    EARLY: (
        "Upload a CSV or parquet table with `episode_index`, `prefix` (50, 100, ..., 400) and `score` for "
        "every test episode at every prefix, each score from the frames before its prefix only, and a "
        'protocol file declaring `"prefix_only": true`; see `eval/leaderboard/SUBMITTING.md` §7.'
    ),
}


def _status(result: dict) -> str:
    """The line a stored upload gets: its ranking metric with its interval, its rank group, its difference."""
    track = result.get("track")
    key = RANKINGS[track].metric if track else PRIMARY_METRIC
    metric = METRIC_TEXTS[track] if track else PRIMARY_METRIC.replace("_", " ")
    where = f"{result['task']}, {TRACK_TITLES[track].lower()}" if track else result["task"]
    value = result["aggregated"][key]
    point = "n/a" if value["point"] is None else f"{value['point']:.3f}"
    interval = "" if value["ci_low"] is None else f" [{value['ci_low']:.3f}, {value['ci_high']:.3f}]"
    shared = f", shared with {result['n_sharing']} other(s)" if result["n_sharing"] else ""
    if result["vs_leader"] is None:
        versus = "it leads"
    else:
        versus = f"against the leader {result['leader']}: {difference_text(result['vs_leader'])} (paired)"
    return (
        f"**{result['submission']}** ({where}): {metric} {point}{interval}; "
        f"rank **{result['rank']}** of {result['n_ranked']}{shared}; {versus}."
    )


def _on_submit(board: Board):
    """The main track's Submit: the status line (or the refusal) and the main track's tables."""

    def on_submit(upload, name, task):
        try:
            message = _status(board.submit(upload, name, task))
        except ValueError as err:
            message = f"{REFUSED} {err}"
        return message, board.markdown()

    return on_submit


def _on_submit_track(board: Board, track: str):
    """A track's Submit: the status line (or the refusal) and that track's tables."""

    def on_submit_track(upload, protocol, name, task):
        try:
            message = _status(board.submit_track(upload, protocol, name, task, track))
        except ValueError as err:
            message = f"{REFUSED} {err}"
        return message, board.track_markdown(track)

    return on_submit_track


def _track_tables(board: Board, track: str):
    """A track's tables as they stand (the page's refresh of that tab)."""

    def markdown() -> str:
        return board.track_markdown(track)

    return markdown


def make_app(config: ServeConfig):
    """The Gradio app: a tab per track, each with its tables, an upload form and the last upload's outcome.

    The main track's form is the API's ``/on_submit`` (predictions file, name, task), a track's is
    ``/on_submit_<track>`` (predictions file, protocol file, name, task); each answers with its status
    line and its tab's tables; ``/markdown`` and ``/markdown_<track>`` give a tab's tables.

    Returns:
        A ``gradio.Blocks``; call ``.launch()`` on it. Its ``max_file_size`` launch setting should not
        exceed ``config.max_upload_bytes``; :func:`launch` sets it.

    Raises:
        As :class:`~.board.Board`.
    """
    import gradio as gr

    board = Board(config)
    limits = f"At most {config.max_upload_bytes:,} bytes and {config.max_rows:,} rows; a name is taken once."
    # Gradio keeps every upload in its cache; files older than an hour are deleted hourly, so a flood of
    # uploads cannot fill a Space's disk (a submitter has an hour between upload and Submit).
    with gr.Blocks(title="silentfail leaderboard", delete_cache=(3600, 3600)) as app:
        # Each tab's tables are re-read when the page opens; the API's /markdown (the main track's) and
        # /markdown_<track> give the same text.
        app.load(board.markdown, outputs=_main_tab(gr, board, limits), api_name="markdown")
        for track in TRACK_NAMES:
            table = _track_tab(gr, board, track, limits)
            app.load(_track_tables(board, track), outputs=table, api_name=f"markdown_{track}")
    app.board = board  # for callers that want the server state (tests, a Space's health check)
    return app


def _main_tab(gr, board: Board, limits: str):
    """The main track's tab: its form, its status line and its tables (returned, for the page's refresh)."""
    with gr.Tab("Main track", elem_id="main-tab"):
        gr.Markdown(
            "Upload one predictions file per task: a CSV or parquet file with `episode_index` and `score` "
            "(your probability of a false success) for every episode of the public test dataset; see "
            f"`eval/leaderboard/SUBMITTING.md`. {limits}"
        )
        with gr.Row():
            upload = gr.File(label="Predictions file", file_types=[".csv", ".parquet"], elem_id="upload")
            with gr.Column():
                name = gr.Textbox(label="Submission name", max_length=64, elem_id="name")
                task = gr.Dropdown(choices=board.tasks, value=board.tasks[0], label="Task", elem_id="task")
                button = gr.Button("Submit", variant="primary", elem_id="submit")
        status = gr.Markdown(elem_id="status")
        table = gr.Markdown(board.markdown(), elem_id="board")
        inputs = [upload, name, task]
        button.click(_on_submit(board), inputs=inputs, outputs=[status, table], api_name="on_submit")
    return table


def _track_tab(gr, board: Board, track: str, limits: str):
    """One track's tab: its form, its status line and its tables (returned, for the page's refresh)."""
    tasks = board.track_tasks(track)
    with gr.Tab(TRACK_TITLES[track], elem_id=f"{track}-tab"):
        gr.Markdown(f"{TRACK_FORMS[track]} {limits}")
        with gr.Row():
            upload = gr.File(
                label="Predictions file", file_types=[".csv", ".parquet"], elem_id=f"{track}-upload"
            )
            protocol = gr.File(label="Protocol file", file_types=[".json"], elem_id=f"{track}-protocol")
            with gr.Column():
                name = gr.Textbox(label="Submission name", max_length=64, elem_id=f"{track}-name")
                task = gr.Dropdown(
                    choices=tasks, value=tasks[0] if tasks else None, label="Task", elem_id=f"{track}-task"
                )
                button = gr.Button("Submit", variant="primary", elem_id=f"{track}-submit")
        status = gr.Markdown(elem_id=f"{track}-status")
        table = gr.Markdown(board.track_markdown(track), elem_id=f"{track}-board")
        button.click(
            _on_submit_track(board, track),
            inputs=[upload, protocol, name, task],
            outputs=[status, table],
            api_name=f"on_submit_{track}",
        )
    return table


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
