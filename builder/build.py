"""Build a dataset: simulate attempts until enough are flagged, render and write them, merge.

The build runs in resumable units inside ``ROOT/.work``, on one queue of the backend's workers:

1. physics: attempts in index order, in blocks; each flagged attempt's arrays go to
   ``physics/attempt_NNNNNN.npz`` and every attempt's row is appended to ``attempts.jsonl`` in index
   order, whatever order the blocks finish in. The kept episodes are the first ``n_episodes``
   flagged attempts by index, whatever the worker count.
2. shards: kept episodes in contiguous blocks, each rendered and written as its own LeRobot dataset
   ``shards/shard_NNNN`` (built under a ``.tmp`` name and renamed when finalized). A shard starts as
   soon as its episodes are known, so the last physics blocks and the first shards share the
   workers instead of one phase waiting for the other's last unit.
3. merges: lerobot's aggregator joins the shards in a tree (:mod:`silentfail.builder.merge_tree`): groups of
   shards in ``merges/`` as soon as a group is written, while later shards are still being written,
   and last the root, which joins what is left into ``merged`` with the split, the attempts table
   and the config; the result is moved into ROOT.

A killed build restarts from what the finished units left, so it ends with the same data. Every
argument is checked before the root is created (a build that fails before its first attempt is
logged removes the root it created); a build holds ``ROOT/.work/build.lock`` while it runs
(:mod:`silentfail.builder.lock`), so a second build on the root is refused; SIGINT and SIGTERM stop the
workers and raise :class:`BuildInterrupted`, which says how far the build got.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import copy
import errno
import functools
import json
import logging
import os
import shutil
import signal
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from silentfail.contract import ATTEMPTS_FILE, BUILD_RECORD_FILE, EPISODE_FRAMES, FPS, LOCK_FILE, lock_holder

from .attempts import AttemptSpec, label_record, run_attempt, summarize
from .backends import running
from .config import BuildConfig, SimulateConfig
from .lock import BuildLock, RootLockedError
from .merge_tree import Merge, Shard, merge_tree
from .sim.labels import gt_criteria, label_thresholds
from .sim.rollout import EpisodeRecord

logger = logging.getLogger(__name__)

WORK_DIR = ".work"
BLOCK_SIZE = 4  # attempts per physics unit
SHARD_EPISODES = 10  # kept episodes per shard unit
MERGE_FAN_IN = 8  # sources per merge unit (silentfail.builder.merge_tree)
_MERGED_MARKER = "merged.done"
# A finished build's work area is renamed to this before it is deleted, so a kill during the deletion
# leaves a complete root (no .work) and only this leftover, which the next command removes.
_DONE_WORK_DIR = ".work.done"

# Test-only fault injection. With SILENTFAIL_FAULT_AT=<point> in the environment, the process (the
# main process or a worker) that reaches <point> sends SIGKILL to its whole process group, the build
# and its workers, exactly as `kill -9 -PGID` would; tests/builder/test_faults.py uses it to kill a real
# build at each point and checks that rerunning the command gives the uninterrupted dataset. Unset, it
# does nothing. The points, in build order:
FAULT_ENV = "SILENTFAIL_FAULT_AT"
FAULT_POINTS = (
    "physics",  # a physics worker, after it saved attempt FAULT_ATTEMPT's arrays
    "shard",  # a shard worker, after the first episode of shard 1 was added (a half-written shard)
    "rename",  # a shard worker, with shard 0 finalized under its .tmp name, before the rename
    "group",  # a merge worker, with merge level1_0000 written under its .tmp name, before the rename
    "merge",  # the root merge's worker, after the aggregator wrote .work/merged, before split and attempts
    "finalize",  # the main process, with half of the merged files moved into the root
)
FAULT_ATTEMPT = 1  # in the first block, which every build simulates before anything else


def _fault(point: str) -> None:
    if os.environ.get(FAULT_ENV) == point:
        os.killpg(0, signal.SIGKILL)


class BuildInterrupted(KeyboardInterrupt):
    """A build stopped by SIGINT or SIGTERM; its root resumes with the same command.

    A KeyboardInterrupt, so code that stops on Ctrl-C stops on it, and ``except Exception`` passes it on.

    Attributes:
        signum: The signal that stopped it.
        message: One line saying how far it got.
    """

    def __init__(self, signum: int, message: str):
        """Store the signal and the line."""
        super().__init__(message)
        self.signum, self.message = signum, message


class _Stop(BaseException):
    """Raised in the main thread by the SIGINT/SIGTERM handler (a BaseException, as KeyboardInterrupt)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


@contextlib.contextmanager
def _stop_on_signals():
    """SIGINT and SIGTERM raise :class:`_Stop` in the block; a second signal during the cleanup is ignored.

    While a local worker pool starts, :mod:`silentfail.builder.backends` holds the handler off until the pool
    stands, then aborts the pool; its workers ignore both signals from their first instruction. Only
    the main thread can set handlers; elsewhere the block runs with the process's own.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum, frame):
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, signal.SIG_IGN)
        raise _Stop(signum)

    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


class _Progress:
    """How far a build got, for the line an interrupt prints."""

    def __init__(self, total: int):
        self.total, self.phase, self.simulated, self.written = total, "physics", 0, 0

    def line(self) -> str:
        if self.phase == "physics" and not self.written:
            done = f"{self.simulated} of {self.total} episodes (simulated, none written yet)"
        elif self.phase == "physics":
            done = f"{self.simulated} of {self.total} episodes simulated and {self.written} written"
        elif self.phase == "shards":
            done = f"{self.written} of {self.total} episodes (written; all simulated)"
        else:
            done = f"{self.total} of {self.total} episodes (written; interrupted while merging)"
        return f"interrupted after {done}; run the same command to resume"


def simulate(cfg: SimulateConfig, progress: bool = True) -> dict:
    """Physics only: run ``cfg.n_attempts`` attempts and count their labels (nothing is written).

    Returns:
        The :func:`silentfail.builder.attempts.summarize` dict.
    """
    return summarize(simulate_rows(cfg, progress), cfg.task)


def simulate_rows(cfg: SimulateConfig, progress: bool = True) -> list[dict]:
    """Physics only: every attempt's row (its labels and what they are judged from), by attempt index.

    A build with the same task, seed and physics keeps the first ``n_episodes`` flagged rows.
    """
    spec = AttemptSpec(cfg.task, cfg.seed, cfg.perturbation, cfg.plan_from, cfg.flag_mode)
    blocks = [
        list(range(i, min(i + BLOCK_SIZE, cfg.n_attempts))) for i in range(0, cfg.n_attempts, BLOCK_SIZE)
    ]
    rows = []
    bar = _bar(progress, cfg.n_attempts, f"simulate {cfg.task}")
    with running("local", cfg.workers) as backend, bar:
        for block_rows in backend.map(_physics_rows, [(spec, b) for b in blocks]):
            rows.extend(block_rows)
            bar.update(len(block_rows))
    return sorted(rows, key=lambda r: r["attempt_index"])


def _physics_rows(spec: AttemptSpec, indices: list[int]) -> list[dict]:
    return [run_attempt(spec, i, keep_record=False).row for i in indices]


# --- physics phase -----------------------------------------------------------------------------------


def _physics_unit(spec: AttemptSpec, indices: list[int], physics_dir: str) -> list[dict]:
    """Simulate a block of attempts; save each flagged attempt's arrays; return the rows."""
    rows = []
    for index in indices:
        outcome = run_attempt(spec, index)
        if outcome.record is not None:
            _save_record(Path(physics_dir) / f"attempt_{index:06d}.npz", outcome.record)
        if index == FAULT_ATTEMPT:
            _fault("physics")
        rows.append(outcome.row)
    return rows


def _save_record(path: Path, record: EpisodeRecord) -> None:
    tmp = path.with_suffix(".tmp.npz")
    arrays = {k: v for k, v in vars(record).items() if v is not None}
    np.savez(tmp, **arrays)
    os.replace(tmp, path)  # atomic: a file under its final name is always complete


def _load_record(path: Path) -> EpisodeRecord:
    with np.load(path) as z:
        fields = {k: z[k] for k in z.files}
    optional = {k: fields.get(k) for k in ("fixture_pose", "later_fixture_pose")}
    return EpisodeRecord(**{**fields, **optional})


def _read_rows(path: Path) -> list[dict]:
    """Rows of the attempts log; a last line cut short by a kill is dropped."""
    rows = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                break
    return rows


class _AttemptLog:
    """The attempts in index order, appended to ``attempts.jsonl`` as their blocks come back in any order.

    The kept episodes are the first ``n_episodes`` flagged attempts by index: rows are logged only up
    to the attempt that completes them, so the log and the kept set are the same whatever the order
    in which the workers finish.
    """

    def __init__(self, cfg: BuildConfig, work: Path):
        self.path = work / "attempts.jsonl"
        self.n_episodes, self.max_attempts = cfg.n_episodes, cfg.max_attempts
        self.rows = _read_rows(self.path)
        # Rewrite the log without a truncated tail before appending to it.
        self.path.write_text("".join(json.dumps(r) + "\n" for r in self.rows))
        self.kept = [r["attempt_index"] for r in self.rows if r["robot_flag"]]
        self.next_attempt = len(self.rows)  # the first attempt not yet submitted
        self._waiting: dict[int, list[dict]] = {}  # finished blocks ahead of the log, by first index

    @property
    def complete(self) -> bool:
        """Enough flagged attempts were logged."""
        return len(self.kept) >= self.n_episodes

    @property
    def all_submitted(self) -> bool:
        """Every attempt that ``max_attempts`` allows was handed out by :meth:`next_block`."""
        return self.next_attempt >= self.max_attempts

    def next_block(self) -> list[int]:
        """The next ``BLOCK_SIZE`` attempt indices (fewer at ``max_attempts``), marked as submitted."""
        block = list(range(self.next_attempt, min(self.next_attempt + BLOCK_SIZE, self.max_attempts)))
        self.next_attempt += len(block)
        return block

    def flag_rate(self) -> float:
        """The share of logged attempts flagged, counting one flagged attempt more (1 before any)."""
        return (len(self.kept) + 1) / (len(self.rows) + 1)

    def add(self, first: int, rows: list[dict]) -> int:
        """Take a finished block; log every row the log can now reach in order. Returns the kept gained."""
        self._waiting[first] = rows
        before = len(self.kept)
        with open(self.path, "a") as log:
            while not self.complete and len(self.rows) in self._waiting:
                for row in self._waiting.pop(len(self.rows)):
                    if self.complete:
                        break
                    self.rows.append(row)
                    log.write(json.dumps(row) + "\n")
                    if row["robot_flag"]:
                        self.kept.append(row["attempt_index"])
        if self.complete:
            self._waiting.clear()  # blocks past the last kept attempt are not logged
        return len(self.kept) - before


@dataclass
class _Run:
    """What :func:`_run_units` hands back: the attempts, the kept set, the timings, the phase ends."""

    rows: list[dict]
    kept: list[int]
    timings: dict  # the shards' summed timings and every merge's CPU seconds (``merge_cpu_s``)
    physics_end: float  # perf_counter when the last needed attempt was logged
    shards_end: float  # perf_counter when the last shard was written


def _run_units(
    cfg: BuildConfig, spec: AttemptSpec, work: Path, backend, progress: bool, state: _Progress
) -> _Run:
    """Simulate attempts until ``n_episodes`` are flagged, write each shard and merge as soon as it can.

    One queue of units for the backend, each chosen when a worker is free (one physics block is
    queued ahead), in this order: physics blocks while more flagged attempts are needed; a merge of
    the tree (:mod:`silentfail.builder.merge_tree`) whose sources are all written; the next shard whose
    episodes are all known; speculative physics for a worker that would otherwise idle. A worker that finds no
    physics left writes a shard instead of waiting for the other workers' last blocks, and most of the
    merging is done while shards are still being written, so after the last shard only the root merge,
    of at most ``MERGE_FAN_IN`` sources, is left. No more attempts are submitted than the flag rate so
    far says are needed (an attempt simulated past the last kept one is lost work).

    Raises:
        RuntimeError: If ``max_attempts`` attempts yield too few flagged ones.
    """
    physics_dir, t0 = work / "physics", time.perf_counter()
    physics_dir.mkdir(parents=True, exist_ok=True)
    (work / "shards").mkdir(exist_ok=True)
    (work / "merges").mkdir(exist_ok=True)
    log = _AttemptLog(cfg, work)
    timings = dict.fromkeys(
        ("render_s", "write_s", "encode_cpu_s", "writer_cpu_s", "draw_cpu_s", "merge_cpu_s"), 0.0
    )
    tree = merge_tree(-(-cfg.n_episodes // SHARD_EPISODES), MERGE_FAN_IN)
    merges = [*tree.inner(), tree]  # each after the merges it joins
    written: set[str] = set()  # names of the shards and merges that are done
    inflight: dict = {}  # future -> (kind, index or merge, count) for "physics", "shard" and "merge"
    next_shard, physics_end, shards_end = 0, None, None
    state.simulated, state.written = len(log.kept), 0

    def physics_wanted(speculative: bool = False) -> bool:
        """More attempts are expected to be needed, or (``speculative``) may be and a worker is idle."""
        if log.complete or log.all_submitted:
            return False
        if speculative:
            return len(inflight) < backend.workers
        pending = sum(n for kind, _, n in inflight.values() if kind == "physics")
        return len(log.kept) + log.flag_rate() * pending < cfg.n_episodes

    def submit_physics() -> None:
        block = log.next_block()
        future = backend.submit(_physics_unit, (spec, block, str(physics_dir)))
        inflight[future] = ("physics", block[0], len(block))

    def ready_merge() -> Merge | None:
        """The first merge not yet submitted whose sources are all written (the root's: every shard)."""
        for node in merges:
            if all(source.name in written for source in node.sources):
                return node
        return None

    def ready_shard() -> list[int] | None:
        """The next shard's episodes once they are all known (the last shard's once physics is done)."""
        episodes = log.kept[next_shard * SHARD_EPISODES : (next_shard + 1) * SHARD_EPISODES]
        if len(episodes) == SHARD_EPISODES or (log.complete and episodes):
            return episodes
        return None

    def submit_merge(node: Merge) -> None:
        merges.remove(node)
        sources = [str(_output_path(work, source)) for source in node.sources]
        if node.root:
            state.phase = "merge"
            shards = [str(_output_path(work, shard)) for shard in node.shards()]
            args = (cfg.to_dict(), str(work), sources, shards, log.rows, log.kept)
            inflight[backend.submit(_root_merge_unit, args)] = ("merge", node, 0)
        elif _output_path(work, node).exists():  # merged before an interruption
            written.add(node.name)
        else:
            future = backend.submit(_merge_unit, (cfg.to_dict(), sources, str(_output_path(work, node))))
            inflight[future] = ("merge", node, 0)

    # The simulate bar until the last needed attempt is logged (shards written meanwhile show in its
    # postfix), then the write bar: one bar at a time, so a log or a pipe gets plain lines.
    bars = contextlib.ExitStack()
    if log.complete:  # resumed after the physics
        physics_end, state.phase = t0, "shards"
        bar = bars.enter_context(_bar(progress, cfg.n_episodes, f"write {cfg.task}"))
    else:
        simulate = _bar(progress, cfg.n_episodes, f"simulate {cfg.task}", initial=state.simulated)
        bar = bars.enter_context(simulate)

    def count_written(shard: int, n: int) -> None:
        nonlocal shards_end
        written.add(Shard(shard).name)
        state.written += n
        if state.written == cfg.n_episodes:
            shards_end = time.perf_counter()
        if log.complete:
            bar.update(n)
        else:
            bar.set_postfix(attempted=len(log.rows), written=state.written)

    with bars:
        while True:
            # A unit is chosen when a worker is free, except that one needed physics block is queued
            # ahead of the workers: blocks are short, and a worker finishing one takes the next without
            # a round trip. A shard queued ahead would be taken before a merge that became ready after it.
            while len(inflight) < backend.workers or (len(inflight) == backend.workers and physics_wanted()):
                if physics_wanted():
                    submit_physics()
                elif (node := ready_merge()) is not None:
                    submit_merge(node)
                elif (episodes := ready_shard()) is not None:
                    if _shard_path(work, next_shard).exists():  # written before an interruption
                        count_written(next_shard, len(episodes))
                    else:
                        future = backend.submit(_shard_unit, (cfg.to_dict(), next_shard, episodes, str(work)))
                        inflight[future] = ("shard", next_shard, len(episodes))
                    next_shard += 1
                elif physics_wanted(speculative=True):
                    submit_physics()
                else:
                    break
            if not inflight:
                break
            every_shard_submitted = next_shard * SHARD_EPISODES >= cfg.n_episodes
            if len(inflight) < backend.workers and log.complete and every_shard_submitted:
                backend.unpin()  # the tail: a worker is idle for good, and the others may use its core
            done, _ = concurrent.futures.wait(inflight, return_when=concurrent.futures.FIRST_COMPLETED)
            for future in done:
                kind, index, n = inflight.pop(future)
                result = future.result()
                if kind == "merge":
                    timings["merge_cpu_s"] += result
                    written.add(index.name)
                elif kind == "shard":
                    for key, value in result.items():
                        timings[key] += value
                    count_written(index, n)
                elif not log.complete:
                    bar.update(log.add(index, result))
                    state.simulated = len(log.kept)
                    bar.set_postfix(attempted=len(log.rows), written=state.written)
                    if log.complete:
                        physics_end, state.phase = time.perf_counter(), "shards"
                        bars.close()
                        write = _bar(progress, cfg.n_episodes, f"write {cfg.task}", initial=state.written)
                        bar = bars.enter_context(write)
    if not log.complete:  # the loop ends with nothing left to run: every allowed attempt was logged
        raise RuntimeError(
            f"only {len(log.kept)} of {len(log.rows)} attempts were flagged successes; "
            f"max_attempts={cfg.max_attempts} is too few for n_episodes={cfg.n_episodes}"
        )
    end = time.perf_counter()
    return _Run(log.rows, log.kept, timings, physics_end or end, shards_end or physics_end or end)


# --- shard phase --------------------------------------------------------------------------------------


def _shard_path(work: Path, shard: int) -> Path:
    return work / "shards" / f"shard_{shard:04d}"


@functools.lru_cache(maxsize=4)
def _render_model(task: str, meshes: str):
    """The model a worker draws ``task``'s frames from, compiled once per worker process."""
    from .sim.render_model import render_scene

    return render_scene(task, meshes)


def _appearance(cfg: BuildConfig, index: int, n_lights: int):
    """Attempt ``index``'s appearance (``vary_appearance`` builds only), drawn from its own stream."""
    from .sim.appearance import draw_appearance

    return draw_appearance(cfg.seed, index, n_lights)


def _appearance_columns(cfg: BuildConfig, rows: list[dict]) -> list[dict]:
    """``rows`` with each attempt's ``appearance_*`` draws added, for a ``vary_appearance`` build."""
    from .sim.appearance import directional_lights

    if not cfg.vary_appearance:
        return rows
    n_lights = len(directional_lights(_render_model(cfg.task, cfg.render_meshes)))
    return [{**row, **_appearance(cfg, row["attempt_index"], n_lights).to_row()} for row in rows]


def _shard_unit(cfg_dict: dict, shard: int, attempts: list[int], work: str) -> dict:
    """Render and write kept attempts ``attempts`` as the LeRobot dataset ``shards/shard_NNNN``."""
    from .dataset.video import encoder_cpu_seconds
    from .dataset.writer import add_episode, create_dataset
    from .sim.appearance import appearance_setter, directional_lights
    from .sim.render import top_camera
    from .sim.tasks import get_task

    cfg = BuildConfig.from_dict(cfg_dict)
    final = _shard_path(Path(work), shard)
    if final.exists():
        return {}
    tmp = final.with_name(final.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    task = get_task(cfg.task)
    model = _render_model(cfg.task, cfg.render_meshes)
    if cfg.vary_appearance:
        # Each episode edits its own copy, so the worker's cached model keeps the scene's appearance.
        model = copy.copy(model)
        set_appearance, n_lights = appearance_setter(model), len(directional_lights(model))
    # Wall seconds of drawing and of the rest of the writing, and this unit's CPU seconds by stage:
    # the encoder threads' own, this thread's outside drawing (lerobot's writer), and the remainder
    # of the process's (drawing, with Mesa's rasterizer threads).
    # Counted from after the dataset is created, so a worker's one-off import of lerobot is not a stage.
    timings = {"render_s": 0.0, "write_s": 0.0, "draw_thread_cpu_s": 0.0}
    dataset = create_dataset(tmp, f"{cfg.repo_id}_shard{shard}", cfg.image_size, cfg.vcodec)
    cpu0, thread0, encode0 = time.process_time(), time.thread_time(), encoder_cpu_seconds()
    with top_camera(model, *cfg.image_size) as draw:

        def frames(qpos):
            # Frames are drawn one at a time as the writer takes them, so the encoder thread encodes
            # frame t while frame t + 1 is drawn, and a worker holds one frame, not a whole episode
            # (400 frames are 369 MB at 480x640). The time spent drawing is counted as render.
            for q in qpos:
                t, c = time.perf_counter(), time.thread_time()
                frame = draw(q)
                timings["render_s"] += time.perf_counter() - t
                timings["draw_thread_cpu_s"] += time.thread_time() - c
                yield frame

        for index in attempts:
            record = _load_record(Path(work) / "physics" / f"attempt_{index:06d}.npz")
            row = label_record(cfg.task, record, cfg.flag_mode)
            t0, render_before = time.perf_counter(), timings["render_s"]
            labels = row["robot_flag"], row["gt_success"]
            if cfg.vary_appearance:
                set_appearance(_appearance(cfg, index, n_lights))
            add_episode(dataset, record, frames(record.qpos), task.description, *labels)
            timings["write_s"] += time.perf_counter() - t0 - (timings["render_s"] - render_before)
            if shard == 1:
                _fault("shard")
    t0 = time.perf_counter()
    dataset.finalize()
    timings["write_s"] += time.perf_counter() - t0
    if shard == 0:
        _fault("rename")
    os.replace(tmp, final)
    encode = encoder_cpu_seconds() - encode0
    writer = time.thread_time() - thread0 - timings.pop("draw_thread_cpu_s")
    timings.update(
        encode_cpu_s=encode,
        writer_cpu_s=writer,
        draw_cpu_s=time.process_time() - cpu0 - encode - writer,
    )
    return timings


# --- checks before anything is written -------------------------------------------------------------------


# Encodes one black frame; run in a child process, since an encoder can abort the whole process on a size
# it cannot take (SVT-AV1 dies of SIGFPE at 16x16), and encoders print their banners on stderr.
_PROBE = """
import sys, av, numpy as np
vcodec, path = sys.argv[1], sys.argv[5]
height, width, fps = (int(v) for v in sys.argv[2:5])
with av.open(path, "w") as container:
    stream = container.add_stream(vcodec, rate=fps)
    stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
    frame = av.VideoFrame.from_ndarray(np.zeros((height, width, 3), np.uint8), format="rgb24")
    frame.pts = 0
    container.mux(stream.encode(frame))
    container.mux(stream.encode())
"""


def check_encoder(vcodec: str, image_size: tuple[int, int]) -> None:
    """Encode one black frame with ``vcodec`` at ``image_size`` (yuv420p, as lerobot writes every codec).

    It takes about half a second, before the root exists, where the build's first shard would
    otherwise fail after the whole physics phase (a codec missing from this FFmpeg, or a size the
    codec refuses). The frame goes to a temporary file, deleted at once.

    Raises:
        ValueError: If the encoder cannot open or encode at that size.
    """
    import subprocess
    import sys

    height, width = image_size
    with tempfile.TemporaryDirectory(prefix="silentfail-probe-") as tmp:
        args = [vcodec, str(height), str(width), str(FPS), str(Path(tmp) / "probe.mp4")]
        result = subprocess.run(
            [sys.executable, "-c", _PROBE, *args], capture_output=True, text=True, timeout=120
        )
    if result.returncode != 0:
        lines = result.stderr.strip().splitlines()
        if result.returncode < 0:
            reason = f"the encoder crashed ({signal.Signals(-result.returncode).name})"
        else:
            reason = lines[-1] if lines else f"exit status {result.returncode}"
        raise ValueError(f"vcodec {vcodec!r} cannot encode {height}x{width} frames here: {reason}")


def _check_backend(cfg: BuildConfig) -> None:
    if cfg.backend == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise ValueError("backend 'ray' needs the ray extra: pip install 'silentfail[ray]'")


def _holds_only_a_lock(root: Path) -> bool:
    """True if ``root`` holds only a work area with nothing in it but the lock file.

    A build stopped between taking the lock and writing its config leaves that: it counts as a new root.
    """
    entries = list(root.iterdir())
    if [e.name for e in entries] != [WORK_DIR]:
        return False
    return {e.name for e in (root / WORK_DIR).iterdir()} <= {Path(LOCK_FILE).name}


def check_root(cfg: BuildConfig) -> str:
    """Decide what to do with ``cfg.root`` before anything is written.

    Returns:
        ``"new"``, ``"resume"`` or ``"complete"``.

    Raises:
        RootLockedError: If a running build holds the root (a FileExistsError naming its pid).
        FileExistsError: If the root holds something else, or a build with a different config.
        PermissionError: If the root cannot be created or written.
    """
    root = Path(cfg.root)
    if root.exists() and not root.is_dir():
        raise FileExistsError(f"root {root} exists and is not a directory")
    running_build = lock_holder(root) if root.is_dir() else None
    if running_build is not None and running_build.get("pid") != os.getpid():
        raise RootLockedError(root, running_build)
    if root.exists() and any(root.iterdir()) and not _holds_only_a_lock(root):
        stored_path = root / BUILD_RECORD_FILE
        if not stored_path.exists():
            raise FileExistsError(
                f"root {root} exists, is not empty and holds no silentfail build; choose a new root"
            )
        try:
            stored = BuildConfig.from_dict(json.loads(stored_path.read_text())["config"]).data_fingerprint()
        except (ValueError, KeyError, TypeError) as err:
            raise FileExistsError(
                f"{stored_path} is not a silentfail build record ({err}); choose a new root"
            ) from None
        wanted = cfg.data_fingerprint()
        if stored != wanted:
            diff = [k for k in wanted if stored.get(k) != wanted[k]]
            key = diff[0]
            raise FileExistsError(
                f"root {root} holds a build with a different config ({key}: stored {stored.get(key)!r}, "
                f"requested {wanted[key]!r}); choose a new root"
            )
        return (
            "resume"
            if (root / WORK_DIR).exists() or not (root / "meta" / "info.json").exists()
            else "complete"
        )
    ancestor = root
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise FileExistsError(f"root {root} cannot be created: {ancestor} is not a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise PermissionError(f"root {root} is not writable (no write permission on {ancestor})")
    return "new"


# --- root handling and merge ---------------------------------------------------------------------------


def _make_work_dir(root: Path) -> Path | None:
    """Create ``root/.work`` (and the root); return the top-most directory this call created, or None."""
    top = root
    while not top.parent.exists():
        top = top.parent
    created = None if root.exists() else top
    try:
        (root / WORK_DIR).mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise PermissionError(f"cannot write root {root}: {err.strerror or err}") from err
    return created


def _claim_root(cfg: BuildConfig) -> None:
    from .sim.render_model import render_meshes_info

    meta = Path(cfg.root) / "meta"
    meta.mkdir(parents=True, exist_ok=True)
    (Path(cfg.root) / WORK_DIR).mkdir(exist_ok=True)
    payload = {
        "config": cfg.to_dict(),
        "labels": label_thresholds(),
        "gt_criteria": gt_criteria(cfg.task),
        "n_test": cfg.n_test,
        # Which meshes drew the frames (and, for simplified ones, the settings and the asset hash).
        "render": render_meshes_info(cfg.task, cfg.render_meshes),
    }
    (meta / Path(BUILD_RECORD_FILE).name).write_text(json.dumps(payload, indent=2, sort_keys=True))


def _output_path(work: Path, item: Shard | Merge) -> Path:
    """Where a shard or a merge of the tree is written (the root's output is ``.work/merged``)."""
    if isinstance(item, Shard):
        return _shard_path(work, item.index)
    return work / "merged" if item.root else work / "merges" / item.name


def _merge_unit(cfg_dict: dict, sources: list[str], out: str) -> float:
    """Merge ``sources`` into ``out``, a merge of the tree below the root (built as ``.tmp``, renamed).

    Returns:
        The CPU seconds it took (0 where an earlier run had merged).
    """
    from .dataset.writer import merge_datasets

    cpu0, final = time.process_time(), Path(out)
    if final.exists():
        return 0.0
    tmp = final.with_name(final.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    merge_datasets([Path(p) for p in sources], tmp, BuildConfig.from_dict(cfg_dict).repo_id)
    if final.name == "level1_0000":
        _fault("group")
    os.replace(tmp, final)
    return time.process_time() - cpu0


def _root_merge_unit(
    cfg_dict: dict, work: str, sources: list[str], shards: list[str], rows: list[dict], kept: list[int]
) -> float:
    """The root merge: ``sources`` into ``.work/merged``, with the split and the attempts table (idempotent).

    Its statistics are aggregated from the ``shards``' own, as one merge of every shard would have
    them. It runs on the backend, in a worker that has already loaded lerobot for its shards, so the
    main process never loads lerobot (about 5 CPU s and 0.7 GB) and the merge needs no pool of its own.

    Returns:
        The CPU seconds it took (0 where an earlier run had merged).
    """
    import pandas as pd

    from .dataset.writer import merge_datasets, split_ranges, write_splits

    cpu0 = time.process_time()
    cfg, work = BuildConfig.from_dict(cfg_dict), Path(work)
    if (work / _MERGED_MARKER).exists():
        return 0.0
    merged = work / "merged"
    shutil.rmtree(merged, ignore_errors=True)
    merge_datasets([Path(p) for p in sources], merged, cfg.repo_id, stats_from=[Path(p) for p in shards])
    _fault("merge")
    write_splits(merged, split_ranges(cfg.n_episodes, cfg.n_test))
    table = pd.DataFrame(_appearance_columns(cfg, rows))
    episode_of = {a: e for e, a in enumerate(kept)}
    table.insert(1, "kept", table["attempt_index"].isin(episode_of))
    table.insert(2, "episode_index", table["attempt_index"].map(episode_of).fillna(-1).astype(int))
    table.to_parquet(merged / ATTEMPTS_FILE, index=False)
    (work / _MERGED_MARKER).write_text("ok")
    return time.process_time() - cpu0


def _publish(root: Path, work: Path) -> None:
    """Move the merged dataset into ``root`` entry by entry; a rerun after a kill redoes what is missing.

    The work area goes last, renamed out of the way in one step and then deleted, so the root is
    complete the moment it has no ``.work``.
    """
    merged = work / "merged"
    entries = [e for e in sorted(merged.rglob("*")) if e.is_file()]
    for n, entry in enumerate(entries):
        if n == len(entries) // 2:
            _fault("finalize")
        target = root / entry.relative_to(merged)
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(entry, target)
    done = root / _DONE_WORK_DIR
    shutil.rmtree(done, ignore_errors=True)
    os.replace(work, done)
    shutil.rmtree(done, ignore_errors=True)


def _has_attempts(work: Path) -> bool:
    log = work / "attempts.jsonl"
    return log.exists() and log.stat().st_size > 0


_DISK_FULL = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)
# A full disk does not always surface as one of those: FFmpeg's muxer, one of whose writes failed for
# want of space, can report the error of its next step instead ("Invalid data found when processing
# input" on the truncated file). So a failure while the root's filesystem has less than this left
# counts as a full disk too.
_LOW_SPACE_BYTES = 1 << 20


def _disk_full(err: BaseException, root: Path | None = None) -> bool:
    """True for a write that failed for want of space or quota, however the library reports it."""
    seen, visited = err, set()
    while seen is not None and id(seen) not in visited:  # the error and what it was raised from
        visited.add(id(seen))
        if isinstance(seen, OSError) and seen.errno in _DISK_FULL:
            return True
        if any(os.strerror(code) in str(seen) for code in _DISK_FULL):
            return True
        seen = seen.__cause__ or seen.__context__
    if root is not None:
        try:
            space = os.statvfs(root)
        except OSError:
            return False
        return space.f_bavail * space.f_frsize < _LOW_SPACE_BYTES
    return False


def build(cfg: BuildConfig, progress: bool = True) -> dict:
    """Build the dataset of ``cfg`` at ``cfg.root``, resuming an interrupted build of the same config.

    Every argument is checked before the root is created. While it runs the build holds the root's
    lock (:class:`silentfail.builder.lock.BuildLock`). If it fails or is stopped before its first attempt is
    logged, what this call wrote is removed again (the root too, if this call created it); later
    failures leave a root that the same call resumes.

    Returns:
        A summary: the attempts' label counts, episodes kept, split sizes and seconds per phase.

    Raises:
        ValueError: If the encoder cannot write ``cfg.image_size`` frames, or the backend is missing.
        RootLockedError: If another running build holds the root (naming its pid).
        FileExistsError: If the root holds other data or another build.
        PermissionError: If the root is not writable.
        OSError: If the disk fills up (the message says so; the root resumes once there is space).
        RuntimeError: If ``max_attempts`` attempts yield too few flagged episodes.
        BuildInterrupted: On SIGINT or SIGTERM, once the workers are stopped.
    """
    state = _Progress(cfg.n_episodes)
    try:
        with _stop_on_signals():
            return _build(cfg, progress, state)
    except _Stop as stop:
        raise BuildInterrupted(stop.signum, state.line()) from None


def _build(cfg: BuildConfig, progress: bool, state: _Progress) -> dict:
    _check_backend(cfg)
    check_encoder(cfg.vcodec, cfg.image_size)
    root = Path(cfg.root)
    if check_root(cfg) == "complete":
        shutil.rmtree(root / _DONE_WORK_DIR, ignore_errors=True)
        return {"status": "complete", "root": str(root)}
    was_empty = not root.exists() or not any(root.iterdir())
    created = _make_work_dir(root)
    work = root / WORK_DIR
    lock = BuildLock(root)
    try:
        lock.acquire()
        if lock.stale:
            logger.info("took over the lock of build pid %s, which is not running", lock.stale.get("pid"))
        if check_root(cfg) == "complete":  # another build finished it meanwhile
            return {"status": "complete", "root": str(root)}
        _claim_root(cfg)
        return _build_locked(cfg, root, work, progress, state)
    except BaseException as err:
        # Ours unless another live build holds the root; a signal can land after this process wrote the
        # lock's body and before it counts the lock as held, so a body naming this process is ours too.
        other = lock_holder(root)
        ours = lock.held or (
            not isinstance(err, RootLockedError) and (other is None or other.get("pid") == os.getpid())
        )
        if ours and was_empty and not _has_attempts(work):
            # Nothing worth resuming was made: leave the path as it was before the command.
            if created is not None:
                shutil.rmtree(created, ignore_errors=True)
            else:
                for name in (WORK_DIR, "meta"):
                    shutil.rmtree(root / name, ignore_errors=True)
        if _disk_full(err, root if root.exists() else None):
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise OSError(
                f"out of disk space while building {root} ({first}); free space and run the same "
                "command to resume"
            ) from None
        raise
    finally:
        lock.release()


def _build_locked(cfg: BuildConfig, root: Path, work: Path, progress: bool, state: _Progress) -> dict:
    """The phases of :func:`build`, run while the lock is held."""
    spec = AttemptSpec(cfg.task, cfg.seed, cfg.perturbation, cfg.plan_from, cfg.flag_mode)
    with running(cfg.backend, cfg.workers, cfg.ray_address, cfg.pin_workers) as backend:
        t0 = time.perf_counter()
        run = _run_units(cfg, spec, work, backend, progress, state)
    _publish(root, work)
    t3 = time.perf_counter()
    rows, kept, timings = run.rows, run.kept, run.timings
    summary = summarize(rows, cfg.task)
    kept_physics = sum(r["physics_s"] for r in rows if r["robot_flag"])
    summary.update(
        status="built",
        root=str(root),
        episodes=len(kept),
        frames=len(kept) * EPISODE_FRAMES,
        splits={"train": cfg.n_episodes - cfg.n_test, "test": cfg.n_test},
        # physics: until the last kept attempt was logged; shards: from then until the last shard was
        # written (shards start as soon as their episodes are known, while physics still runs).
        # merge: from then until the root merge was published (the merges below it ran meanwhile).
        wall_s={
            "physics": run.physics_end - t0,
            "shards": run.shards_end - run.physics_end,
            "merge": t3 - run.shards_end,
        },
        # Seconds a worker spent per kept episode in each stage, timed by its clock (wall time inside
        # the worker, so it grows with the machine's load); stage_cpu_s below holds the CPU time.
        per_kept_episode_worker_s={
            "physics_all_attempts": sum(r["physics_s"] for r in rows) / len(kept),
            "physics_kept_only": kept_physics / len(kept),
            "render": timings["render_s"] / len(kept),
            "encode_and_write": timings["write_s"] / len(kept),
        },
        # CPU seconds of each stage over the build (shards written before a resume are not counted).
        stage_cpu_s={
            "physics": sum(r["physics_s"] for r in rows),
            "draw": timings["draw_cpu_s"],
            "encode": timings["encode_cpu_s"],
            "lerobot_writer": timings["writer_cpu_s"],
            "merge": timings["merge_cpu_s"],
        },
    )
    return summary


class _NullBar:
    def update(self, n=1):
        pass

    def set_postfix(self, **kwargs):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def _bar(progress: bool, total: int, desc: str, initial: int = 0):
    if not progress:
        return _NullBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, initial=initial, unit="ep", dynamic_ncols=True)
