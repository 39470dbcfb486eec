"""Benchmark: the builder against its floor and against ACT's way of recording, measured in one run.

Usage::

    silentfail bench                     # 480x640: builds of 10 and 100 kept episodes, floor, reference
    silentfail bench --quick             # smoke check in about a minute (small frames, tiny builds)
    python tests/benchmarks/bench_build.py --sizes 10 --ref-episodes 2

What it measures, all on this machine and in this run:

* **ours**: real builds (``silentfail build`` in a subprocess) of each ``--sizes`` kept episodes. Per kept
  episode: the build's wall time (``build()``'s three phases), the CPU time of its whole process tree,
  and the worker-seconds the build reports for physics, render, and encode+write. Also the peak
  memory of the process tree (sum of RSS, sampled every 0.05 s) and of its largest process.
* **floor**: the same work with nothing around it, serially in this process, on the first kept
  episodes of the largest build: physics of both passes (``Simulator.run``), drawing 400 top-camera
  frames with the builder's settings (``top_camera``, no shadows or MSAA), and encoding those 400
  frames with the builder's codec settings straight through PyAV. Its core-seconds divided over the
  cores used. It is also measured with every core busy, in one process per core at once
  (:func:`measure_busy_floor`), which shows how much the cores slow each other down.
* **reference**: ACT's ``record_sim_episodes.py`` pattern on the same episodes: the end-effector pass
  and the joint replay, each rendering top, angle and front_close at the scenes' default quality
  (shadows, 4x MSAA) after the reset and after every control step. Writing its HDF5 is excluded,
  which makes the reference faster than ACT's script, so reference/ours is a lower bound.

The ratios ours/floor (goal <= 1.1 by wall at 100 kept episodes, <= 1.15 at 500) and reference/ours
(goal >= 30) are printed per wall second and per CPU second. The floor's wall time is its parts'
core-seconds over the cores (see :func:`floor_wall_per_episode`). Markdown tables go to stdout and
a JSON object of every number is its last line.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from silentfail.eval.data.schema import read_parquet

if TYPE_CHECKING:
    from silentfail.builder.config import BuildConfig
    from silentfail.builder.sim.perturb import EpisodeSetup

CAMERAS = ("top", "angle", "front_close")  # the three cameras ACT's sim environments render
# ours / floor by wall, from a build size up (issue 17): 1.2 below 100 kept episodes, 1.1 from 100, 1.15
# from 500 (the fixed costs weigh less, but a longer build's merge is longer).
GOALS_OURS_OVER_FLOOR = {0: 1.2, 100: 1.1, 500: 1.15}
GOAL_REFERENCE_OVER_OURS = 30.0
RSS_SAMPLE_S = 0.05


@contextmanager
def _clock(out: dict, key: str):
    """Store ``(wall_s, cpu_s)`` of the block in ``out[key]``; CPU counts every thread of this process."""
    wall, cpu = time.perf_counter(), time.process_time()
    yield
    out[key] = (time.perf_counter() - wall, time.process_time() - cpu)


# --- ours: a real build in a subprocess -------------------------------------------------------------


def _sample_tree_rss(pid: int, peak: dict, stop: threading.Event) -> None:
    import psutil

    try:
        root = psutil.Process(pid)
    except psutil.Error:
        return
    while not stop.is_set():
        total = 0
        try:
            procs = [root, *root.children(recursive=True)]
        except psutil.Error:
            break
        for proc in procs:
            try:
                total += proc.memory_info().rss
            except psutil.Error:
                continue
        peak["tree_rss_b"] = max(peak.get("tree_rss_b", 0), total)
        stop.wait(RSS_SAMPLE_S)


def run_build(task: str, n_episodes: int, image_size: str, workers: int, seed: int, root: Path) -> dict:
    """Build ``n_episodes`` kept episodes with the CLI; time it and watch its memory.

    Returns:
        The build's JSON summary plus ``process_wall_s``, ``tree_cpu_s`` (user + system of the CLI
        process and every worker), ``peak_tree_rss_mb`` (sampled sum of RSS) and ``peak_process_rss_mb``
        (the largest single process, from the kernel's ``ru_maxrss``).

    Raises:
        RuntimeError: If the build fails.
    """
    cmd = [
        sys.executable,
        "-m",
        "silentfail.cli.main",
        "build",
        "--task",
        task,
        "--episodes",
        str(n_episodes),
        "--seed",
        str(seed),
        "--image-size",
        image_size,
        "--workers",
        str(workers),
        "--root",
        str(root),
    ]
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        start = time.perf_counter()
        # Its own process group, so an interrupted benchmark takes the build's workers down with it.
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, start_new_session=True)
        peak, stop = {}, threading.Event()
        sampler = threading.Thread(target=_sample_tree_rss, args=(proc.pid, peak, stop), daemon=True)
        sampler.start()
        try:
            # wait4 gives the rusage of the CLI process and of every worker it reaped: CPU and max RSS.
            _, status, usage = os.wait4(proc.pid, 0)
        except BaseException:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            raise
        finally:
            stop.set()
        wall = time.perf_counter() - start
        proc.returncode = os.waitstatus_to_exitcode(status)
        sampler.join()
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
    if proc.returncode != 0:
        raise RuntimeError(f"build of {n_episodes} episodes failed: {stderr.strip().splitlines()[-1:]}")
    summary = json.loads(stdout.strip().splitlines()[-1])
    summary.update(
        process_wall_s=wall,
        tree_cpu_s=usage.ru_utime + usage.ru_stime,
        peak_tree_rss_mb=peak.get("tree_rss_b", 0) / 2**20,
        peak_process_rss_mb=usage.ru_maxrss / 1024,  # KiB on Linux
        video_frames=count_video_frames(root),
    )
    return summary


def count_video_frames(root: Path) -> int:
    """Frames in every video file of a dataset (from the MP4 headers)."""
    import av

    total = 0
    for path in sorted((root / "videos").rglob("*.mp4")):
        with av.open(str(path)) as container:
            total += container.streams.video[0].frames
    return total


def kept_attempts(root: Path) -> tuple[BuildConfig, list[int]]:
    """The stored BuildConfig of a dataset and its kept attempt indices in episode order."""
    from silentfail.builder.config import BuildConfig
    from silentfail.contract import ATTEMPTS_FILE, BUILD_RECORD_FILE

    cfg = BuildConfig.from_dict(json.loads((root / BUILD_RECORD_FILE).read_text())["config"])
    table = read_parquet(root / ATTEMPTS_FILE)
    kept = table[table["kept"]].sort_values("episode_index")
    return cfg, [int(i) for i in kept["attempt_index"]]


def attempt_setup(cfg: BuildConfig, index: int) -> EpisodeSetup:
    """The :class:`silentfail.builder.sim.perturb.EpisodeSetup` of attempt ``index``, as ``run_attempt`` draws
    it."""
    from silentfail.builder.attempts import AttemptSpec

    return AttemptSpec(cfg.task, cfg.seed, cfg.perturbation, cfg.plan_from, cfg.flag_mode).setup(index)


# --- floor ------------------------------------------------------------------------------------------


def encode_frames(frames: list[np.ndarray], encoder, path: Path) -> None:
    """Encode ``frames`` to ``path`` with the builder's PyAV calls and codec settings, nothing else.

    This is the builder's video encoder without its thread, queue and image statistics.

    Args:
        frames: (H, W, 3) uint8 RGB frames.
        encoder: lerobot's ``RGBEncoderConfig``, as :func:`silentfail.builder.dataset.writer.encoder_config`
        makes it.
        path: Output MP4 file.
    """
    from silentfail.builder.dataset.video import encode_frame, open_stream
    from silentfail.builder.dataset.writer import ENCODER_THREADS
    from silentfail.contract import FPS

    height, width = frames[0].shape[:2]
    container, stream = open_stream(path, encoder, FPS, height, width, ENCODER_THREADS)
    with container:
        for i, frame in enumerate(frames):
            encode_frame(container, stream, frame, i)
        container.mux(stream.encode())


FLOOR_PARTS = ("physics", "render", "encode")
# The build's stages, as its summary reports their CPU seconds (``stage_cpu_s``).
STAGES = ("physics", "draw", "encode", "lerobot_writer", "merge")
# Episodes drawn and encoded for the floor: software rendering times vary by about 10 % from one run
# to the next here, so the floor takes the median of a few episodes rather than one.
FLOOR_DRAWN_EPISODES = 3


def _median(times: list[tuple[float, float]]) -> tuple[float, float]:
    return float(np.median([t[0] for t in times])), float(np.median([t[1] for t in times]))


def measure_floor(
    root: Path, n_physics: int, image_size: tuple[int, int], tmp: Path, before_timing=None
) -> dict:
    """Physics, drawing and encoding alone, serially, on the first kept episodes of the build at ``root``.

    Returns:
        ``{"physics", "render", "encode"}``: ``(wall_s, cpu_s)`` per episode (physics: mean over
        ``n_physics`` episodes; render and encode: median over up to ``FLOOR_DRAWN_EPISODES``), and
        ``same_episodes``: whether the replayed states equal the dataset's first episode.
    """
    from silentfail.builder.attempts import worker_simulator
    from silentfail.builder.dataset.writer import encoder_config
    from silentfail.builder.sim.render import top_camera
    from silentfail.builder.sim.render_model import render_scene
    from silentfail.contract import STATE_KEY

    cfg, kept = kept_attempts(root)
    sim = worker_simulator(cfg.task)
    sim.run(attempt_setup(cfg, kept[0]))  # warm-up: first-call allocations
    if before_timing is not None:
        before_timing()
    records, times = [], {}
    for i, index in enumerate(kept[:n_physics]):
        setup = attempt_setup(cfg, index)
        with _clock(times, i):
            records.append(sim.run(setup))
    physics = tuple(np.mean([times[i][k] for i in times]) for k in (0, 1))
    first = read_parquet(sorted((root / "data").rglob("*.parquet"))[0])
    stored = np.stack(first.loc[first["episode_index"] == 0, STATE_KEY].to_numpy())
    same = bool(np.array_equal(stored, records[0].state.astype(np.float32)))
    encoder = encoder_config(cfg.vcodec)
    draws, encodes = {}, {}
    # Drawn with what the build drew its frames with (its record's render_meshes).
    with top_camera(render_scene(cfg.task, cfg.render_meshes), *image_size) as draw:
        draw(records[0].qpos[0])  # the builder creates its renderer once per shard, not per frame
        for i, record in enumerate(records[:FLOOR_DRAWN_EPISODES]):
            with _clock(draws, i):
                frames = [draw(q) for q in record.qpos]
            if i == 0:
                # Importing lerobot and probing the codecs happen once per worker in a build.
                encode_frames(frames[:2], encoder, tmp / "warmup.mp4")
            with _clock(encodes, i):
                encode_frames(frames, encoder, tmp / f"floor_{i}.mp4")
            del frames
    return {
        "physics": physics,
        "same_episodes": same,
        "render": _median(list(draws.values())),
        "encode": _median(list(encodes.values())),
    }


def measure_floor_on(root: Path, args, image_size: tuple[int, int], tmp: Path) -> dict:
    """:func:`measure_floor` on the build at ``root``, announced on stderr."""
    print(f"measuring the floor on {root.name} ...", file=sys.stderr, flush=True)
    return measure_floor(root, args.floor_episodes, image_size, tmp)  # capped at the build's episodes


def run_together(cmds: list[list[str]]) -> list[dict]:
    """Run ``cmds`` at once, their timed work started together; each one's result, in order.

    Each process prints ``ready`` once it has warmed up, waits for a line on its stdin, does its timed
    work and prints its result as one JSON line. Processes still running when one fails are killed.

    Raises:
        RuntimeError: If a process ends before its timed work, or exits with a non-zero status.
    """
    procs = [subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True) for cmd in cmds]
    try:
        for proc in procs:
            if proc.stdout.readline().strip() != "ready":
                raise RuntimeError("a benchmark process ended before its timed work")
        for proc in procs:
            proc.stdin.write("go\n")
            proc.stdin.flush()
        results = [json.loads(proc.stdout.readline()) for proc in procs]
        for proc in procs:
            if proc.wait() != 0:
                raise RuntimeError(f"a benchmark process failed (exit status {proc.returncode})")
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return results


_BUSY_FLOOR_WORKER = """
import json, sys
from pathlib import Path
sys.path.insert(0, sys.argv[1])
import bench_build

def wait_for_go():
    print("ready", flush=True)
    sys.stdin.readline()

root, tmp = Path(sys.argv[2]), Path(sys.argv[6])
n_physics, height, width = (int(v) for v in sys.argv[3:6])
floor = bench_build.measure_floor(root, n_physics, (height, width), tmp, before_timing=wait_for_go)
print(json.dumps(floor), flush=True)
"""


def measure_busy_floor(root: Path, args, image_size: tuple[int, int], tmp: Path, cores: int) -> dict:
    """The floor measured in ``cores`` processes at once, one per core: the bare work with every core busy.

    The serial floor runs alone, so the other cores idle while it draws and encodes; a build keeps every
    core busy, and cores that share caches, memory bandwidth and the host slow each other down. Each
    process loads the scene and warms up, then all start their timed work together; the one that ends
    first leaves the others a few seconds alone, so this is still a lower bound on the contended cost.

    Returns:
        :func:`mean_floor` of the processes' floors.
    """
    print(f"measuring the floor on {cores} cores at once on {root.name} ...", file=sys.stderr, flush=True)
    height, width = image_size
    cmds = []
    for i in range(cores):
        work = tmp / f"busy_floor_{i}"
        work.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-c", _BUSY_FLOOR_WORKER, str(Path(__file__).parent), str(root)]
        cmds.append(cmd + [str(args.floor_episodes), str(height), str(width), str(work)])
    floors = run_together(cmds)
    return mean_floor(floors)


def mean_floor(floors: list[dict]) -> dict:
    """The mean of floor measurements, component by component, with each measurement kept in ``runs``."""
    mean = {k: tuple(float(np.mean([f[k][i] for f in floors])) for i in (0, 1)) for k in FLOOR_PARTS}
    return {**mean, "same_episodes": all(f["same_episodes"] for f in floors), "runs": floors}


# --- reference: ACT's record_sim_episodes.py --------------------------------------------------------


class _PassCutError(Exception):
    """Raised by the reference's observer to end a pass after ``--ref-steps`` steps."""


def reference_episode(cfg: BuildConfig, index: int, image_size: tuple[int, int], n_steps: int) -> dict:
    """One episode the way ACT records it: both passes, three cameras at default quality at every step.

    It runs :class:`silentfail.builder.sim.rollout.Simulator`'s two passes with ACT's observation (three
    renders) as their ``observe`` hook, which is called after the reset and after every control step. With
    ``n_steps`` below the episode length, each pass is cut there and the times are scaled to the
    full 401 observations per pass.

    Returns:
        ``wall_s`` and ``cpu_s`` for the episode, ``steps`` simulated per pass, and ``same_physics``:
        whether the observed passes gave the same joint targets and states as unobserved ones (so the
        reference does the builder's physics; checked on a full episode only).
    """
    import mujoco

    from silentfail.builder.sim.rollout import Simulator
    from silentfail.builder.sim.tasks import get_task
    from silentfail.contract import EPISODE_FRAMES

    setup = attempt_setup(cfg, index)
    sim = Simulator(get_task(cfg.task))  # freshly loaded scenes: default quality, shadows and 4x MSAA
    targets = sim.end_effector_pass(setup)  # untimed: the replay's input when a cut pass has none
    record = sim.replay(setup, targets)
    height, width = image_size
    for model in (sim.ee_model, sim.joint_model):
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    renderers = {id(m): mujoco.Renderer(m, height, width) for m in (sim.ee_model, sim.joint_model)}
    images: list[np.ndarray] = []

    def observe(model, data) -> None:
        renderer = renderers[id(model)]
        for camera in CAMERAS:
            renderer.update_scene(data, camera=camera)
            images.append(renderer.render())
        if len(images) == (n_steps + 1) * len(CAMERAS) and n_steps < EPISODE_FRAMES:
            raise _PassCutError

    def observed(run_pass):
        images.clear()  # ACT keeps them for its HDF5; writing is not timed here
        try:
            return run_pass()
        except _PassCutError:
            return None

    timing: dict = {}
    try:
        with _clock(timing, "episode"):
            observed_targets = observed(lambda: sim.end_effector_pass(setup, observe=observe))
            observed_record = observed(lambda: sim.replay(setup, targets, observe=observe))
    finally:
        for renderer in renderers.values():
            renderer.close()
    scale = (EPISODE_FRAMES + 1) / (n_steps + 1)
    result = {"wall_s": timing["episode"][0] * scale, "cpu_s": timing["episode"][1] * scale, "steps": n_steps}
    if n_steps == EPISODE_FRAMES:
        result["same_physics"] = bool(
            np.array_equal(observed_targets, targets) and np.array_equal(observed_record.state, record.state)
        )
    return result


# --- report -----------------------------------------------------------------------------------------


def goal_for(episodes: int) -> float:
    """The ours / floor goal by wall for a build of ``episodes`` kept episodes."""
    return GOALS_OURS_OVER_FLOOR[max(n for n in GOALS_OURS_OVER_FLOOR if n <= episodes)]


def _cores(workers: int) -> int:
    available = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return min(workers or available, available)


def floor_wall_per_episode(floor: dict, cores: int) -> float:
    """The least wall time per episode that the floor's work can take on ``cores`` cores.

    Each part occupies the cores for its CPU seconds, or its wall seconds where it waited: the part's
    core-seconds, spread over every core. The serial wall time alone is not that bound: llvmpipe
    draws on several threads, so the serial drawing already uses more than one core (its wall time
    is below its CPU time), and dividing that wall time by the cores again counts the same
    parallelism twice; that earlier definition is still reported as ``floor_serial_wall_s_per_episode``.
    """
    return sum(max(floor[k]) for k in FLOOR_PARTS) / cores


def build_ratios(build: dict, floor: dict, cores: int, busy_floor: dict | None = None) -> dict:
    """ours / floor of one build, per wall second and per CPU second of a kept episode.

    With ``busy_floor`` (:func:`measure_busy_floor`), also ours over the floor measured with every core busy.
    """
    n = build["episodes"]
    ours_wall, ours_cpu = sum(build["wall_s"].values()) / n, build["tree_cpu_s"] / n
    floor_wall = floor_wall_per_episode(floor, cores)
    serial_wall = sum(floor[k][0] for k in FLOOR_PARTS) / cores
    floor_cpu = sum(floor[k][1] for k in FLOOR_PARTS)
    busy_wall = floor_wall_per_episode(busy_floor, cores) if busy_floor is not None else None
    return {
        "episodes": n,
        "ours_wall_s_per_episode": ours_wall,
        "ours_cpu_s_per_episode": ours_cpu,
        "floor_wall_s_per_episode": floor_wall,
        "floor_serial_wall_s_per_episode": serial_wall,
        "floor_cpu_s_per_episode": floor_cpu,
        "ours_over_floor_wall": ours_wall / floor_wall,
        "ours_over_floor_serial_wall": ours_wall / serial_wall,
        "ours_over_floor_cpu": ours_cpu / floor_cpu,
        "cores_used": ours_cpu / ours_wall,
        **(
            {"busy_floor_wall_s_per_episode": busy_wall, "ours_over_busy_floor_wall": ours_wall / busy_wall}
            if busy_wall is not None
            else {}
        ),
    }


def stage_shares(build: dict, floor: dict) -> list[dict]:
    """CPU seconds per kept episode of each stage of a build, beside the floor's, with their shares.

    The build reports its stages' CPU (``stage_cpu_s``: physics of every attempt, drawing, the
    encoder threads, the rest of lerobot's writer, the merge); what the process tree used besides
    them (worker start-up and imports, the main process, the pool) is "other".
    """
    n, stages = build["episodes"], build.get("stage_cpu_s", {})
    ours = {k: stages[k] / n for k in STAGES if k in stages}
    ours["other"] = build["tree_cpu_s"] / n - sum(ours.values())
    floor_cpu = {"physics": floor["physics"][1], "draw": floor["render"][1], "encode": floor["encode"][1]}
    total_ours, total_floor = build["tree_cpu_s"] / n, sum(floor_cpu.values())
    return [
        {
            "stage": k,
            "ours_cpu_s": ours.get(k),
            "ours_share": ours[k] / total_ours if k in ours else None,
            "floor_cpu_s": floor_cpu.get(k),
            "floor_share": floor_cpu[k] / total_floor if k in floor_cpu else None,
        }
        for k in (*STAGES, "other")
    ]


def summarize(
    builds: list[dict], floor: dict, reference: list[dict], cores: int, busy_floor: dict | None = None
) -> dict:
    """The ratios of every build, those of the largest (the most amortized) at the top level."""
    by_size = [build_ratios(b, floor, cores, busy_floor) for b in builds]
    out = {k: v for k, v in by_size[-1].items() if k != "episodes"}
    out["by_size"] = by_size
    out["stages"] = {b["episodes"]: stage_shares(b, floor) for b in builds}
    ours_wall, ours_cpu = out["ours_wall_s_per_episode"], out["ours_cpu_s_per_episode"]
    if reference:
        ref_wall = float(np.mean([r["wall_s"] for r in reference]))
        ref_cpu = float(np.mean([r["cpu_s"] for r in reference]))
        out.update(
            reference_wall_s_per_episode=ref_wall,
            reference_cpu_s_per_episode=ref_cpu,
            reference_over_ours_wall=ref_wall / ours_wall,
            reference_over_ours_cpu=ref_cpu / ours_cpu,
        )
    return out


def print_report(
    args,
    builds: list[dict],
    floor: dict,
    reference: list[dict],
    ratios: dict,
    cores: int,
    load: tuple,
    busy_floor: dict | None = None,
) -> None:
    """Markdown tables of the run."""
    from silentfail.contract import EPISODE_FRAMES

    print(
        f"\n## Build benchmark: {args.task}, {args.image_size}, {cores} cores used, seed {args.seed}"
        f"{' (--quick: a smoke check, not representative)' if args.quick else ''}\n"
    )
    print(f"Load average before / after: {load[0]:.2f} / {load[1]:.2f} on {os.cpu_count()} CPUs\n")
    print(
        "| ours: build of | attempts | wall s | wall s / kept ep | CPU s / kept ep | physics (all attempts) "
        "| physics (kept) | render | encode+write | peak RSS tree MB | largest process MB | video frames |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for b in builds:
        n, per, wall = b["episodes"], b["per_kept_episode_worker_s"], sum(b["wall_s"].values())
        print(
            f"| {n} kept | {b['attempts']} | {wall:.1f} | {wall / n:.2f} | {b['tree_cpu_s'] / n:.2f} "
            f"| {per['physics_all_attempts']:.2f} | {per['physics_kept_only']:.2f} "
            f"| {per['render']:.2f} | {per['encode_and_write']:.2f} | {b['peak_tree_rss_mb']:.0f} "
            f"| {b['peak_process_rss_mb']:.0f} | {b['video_frames']}/{n * EPISODE_FRAMES} |"
        )
    print(
        "\nPhysics, render and encode+write of ours are worker-seconds per kept episode (wall time inside "
        "the workers); render overlaps with the encoder thread.\n"
    )
    runs = floor["runs"]
    labels = ["before the largest build", "after it"] if len(runs) == 2 else ["after the build"]
    columns = [*runs, floor, *([busy_floor] if busy_floor else [])]
    busy = [f"{cores} at once, after it (mean)"] if busy_floor else []
    print("| floor, per episode, wall / CPU s | " + " | ".join([*labels, "used (mean)", *busy]) + " |")
    print("|---|" + "---|" * len(columns))
    for key, label in (
        ("physics", "physics, both passes"),
        ("render", "draw 400 top frames"),
        ("encode", "encode 400 frames (PyAV)"),
    ):
        cells = [f"{r[key][0]:.2f} / {r[key][1]:.2f}" for r in columns]
        print(f"| {label} | " + " | ".join(cells) + " |")
    print(
        f"\nFloor per episode on {cores} cores: {ratios['floor_wall_s_per_episode']:.2f} s wall "
        f"(each part's core-seconds, the larger of its CPU and wall seconds, over {cores} cores), "
        f"{ratios['floor_cpu_s_per_episode']:.2f} CPU s (not divided); the serial wall time over {cores}, "
        f"which counts llvmpipe's own threads twice, is {ratios['floor_serial_wall_s_per_episode']:.2f} s."
    )
    print(f"\nFloor replays the build's own episodes: {'yes' if floor['same_episodes'] else 'NO'}")
    if reference:
        steps = reference[0]["steps"]
        note = "" if steps == 400 else f" (extrapolated from {steps} steps per pass)"
        print(
            f"\nReference (ACT pattern, 3 cameras, default quality, writing excluded), "
            f"{len(reference)} episode(s){note}: {ratios['reference_wall_s_per_episode']:.1f} s wall, "
            f"{ratios['reference_cpu_s_per_episode']:.1f} s CPU per episode"
        )
        if "same_physics" in reference[0]:
            print(
                f"Reference simulates the builder's physics exactly: "
                f"{'yes' if all(r['same_physics'] for r in reference) else 'NO'}"
            )
    print(
        "\n| ratio | wall | CPU | wall, over the serial floor | wall, over the floor with every core busy "
        "| cores busy | goal (wall) |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in ratios["by_size"]:
        over_busy = f"{r['ours_over_busy_floor_wall']:.2f}" if "ours_over_busy_floor_wall" in r else "-"
        print(
            f"| ours / floor, build of {r['episodes']} | {r['ours_over_floor_wall']:.2f} "
            f"| {r['ours_over_floor_cpu']:.2f} | {r['ours_over_floor_serial_wall']:.2f} | {over_busy} "
            f"| {r['cores_used']:.2f} of {cores} | <= {goal_for(r['episodes'])} |"
        )
    if reference:
        print(
            f"| reference / ours | {ratios['reference_over_ours_wall']:.1f} "
            f"| {ratios['reference_over_ours_cpu']:.1f} | | | | >= {GOAL_REFERENCE_OVER_OURS:.0f} |"
        )
    print(
        f"\nreference / ours uses the build of {builds[-1]['episodes']} kept episodes. Wall: ours is the "
        f"build's wall time per kept episode on {cores} cores, the floor its core-seconds over {cores}, "
        "the reference one process as ACT runs it. CPU: CPU seconds per episode of each, all processes "
        "and threads."
    )
    for n, rows in ratios["stages"].items():
        print(f"\nWhere the CPU goes, build of {n} kept episodes (CPU s per kept episode, share of total):\n")
        print("| stage | ours | ours share | floor | floor share |")
        print("|---|---|---|---|---|")
        for row in rows:
            cells = [
                "-"
                if row[k] is None
                else (f"{100 * row[k]:.1f} %" if k.endswith("share") else f"{row[k]:.2f}")
                for k in ("ours_cpu_s", "ours_share", "floor_cpu_s", "floor_share")
            ]
            print(f"| {row['stage']} | " + " | ".join(cells) + " |")
    if len(builds) > 1:
        growth = builds[-1]["peak_tree_rss_mb"] / builds[0]["peak_tree_rss_mb"]
        print(
            f"Peak memory, {builds[-1]['episodes']} vs {builds[0]['episodes']} kept episodes: x{growth:.2f}"
        )


def make_parser() -> argparse.ArgumentParser:
    """The benchmark's options (also those of ``silentfail bench``)."""
    parser = argparse.ArgumentParser(
        prog="silentfail bench", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="smoke check: --sizes 1,2 --image-size 96x128 --workers 1 --ref-steps 20 --floor-episodes 1",
    )
    parser.add_argument("--task", default="transfer", choices=("transfer", "insertion"))
    parser.add_argument(
        "--sizes", default=None, help="kept episodes of each build, comma-separated (default 10,100)"
    )
    parser.add_argument(
        "--at-scale",
        action="store_true",
        help="also build 500 kept episodes (sizes 10,100,500; about 40 more minutes on 2 cores)",
    )
    parser.add_argument("--image-size", default=None, help="HxW of the frames (default 480x640)")
    parser.add_argument("--workers", type=int, default=None, help="build workers (default: one per CPU)")
    parser.add_argument("--seed", type=int, default=42)
    parser.add_argument(
        "--floor-episodes",
        type=int,
        default=None,
        help="episodes for the physics floor (default 4; up to 3 of them are also drawn and encoded)",
    )
    parser.add_argument("--ref-episodes", type=int, default=1, help="episodes for the reference (0: skip it)")
    parser.add_argument(
        "--ref-steps",
        type=int,
        default=None,
        help="control steps per reference pass, times scaled to 400 (default 400)",
    )
    parser.add_argument("--keep", default=None, help="write the builds under this directory and keep them")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print its tables and, last, one JSON line of every number."""
    args = make_parser().parse_args(argv)
    # SIGTERM unwinds like Ctrl-C: the running build is killed and the temporary builds are removed.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    # --quick: one worker runs the units inline, which spares a pool whose start-up (each worker
    # imports lerobot) would dominate builds this small.
    quick = {"sizes": "1,2", "image_size": "96x128", "ref_steps": 20, "floor_episodes": 1, "workers": 1}
    full = {"sizes": "10,100", "image_size": "480x640", "ref_steps": 400, "floor_episodes": 4, "workers": 0}
    if args.at_scale:
        full["sizes"] = "10,100,500"
    for key, value in (quick if args.quick else full).items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    from silentfail.builder.config import BuildConfig
    from silentfail.contract import EPISODE_FRAMES

    sizes = sorted(int(s) for s in args.sizes.split(","))
    # BuildConfig validates the frame size as a build would (and raises ValueError the same way).
    image_size = BuildConfig(task=args.task, root=".", image_size=args.image_size).image_size
    if not 1 <= args.ref_steps <= EPISODE_FRAMES:
        raise ValueError(f"ref_steps must be in [1, {EPISODE_FRAMES}], got {args.ref_steps!r}")
    if min(sizes) < 1 or args.floor_episodes < 1 or args.ref_episodes < 0:
        raise ValueError("sizes and floor_episodes must be >= 1 and ref_episodes >= 0")
    cores = _cores(args.workers)
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(args.keep) if args.keep else Path(tmp)
        base.mkdir(parents=True, exist_ok=True)
        builds, floors = [], []
        for n in sizes:
            if n == sizes[-1] and builds:
                # The machine's speed drifts over minutes here (other tenants), so the floor brackets the
                # largest build: once before it, on the previous build (same seed, same first episodes),
                # and once after. The ratios use the mean of the two.
                floors.append(measure_floor_on(base / f"build_{sizes[-2]}", args, image_size, Path(tmp)))
            print(f"building {n} kept episodes at {args.image_size} ...", file=sys.stderr, flush=True)
            b = run_build(args.task, n, args.image_size, args.workers, args.seed, base / f"build_{n}")
            builds.append(b)
            # Each build's figures as soon as it ends, so an interrupted run keeps them.
            print(
                f"  {n} kept: {sum(b['wall_s'].values()):.1f} s wall, {b['tree_cpu_s']:.1f} s CPU, "
                f"peak tree RSS {b['peak_tree_rss_mb']:.0f} MB, per kept ep {b['per_kept_episode_worker_s']}",
                file=sys.stderr,
                flush=True,
            )
        largest = base / f"build_{sizes[-1]}"
        floors.append(measure_floor_on(largest, args, image_size, Path(tmp)))
        floor = mean_floor(floors)
        # With one core there is nothing to contend with: the serial floor is the busy one.
        busy_floor = measure_busy_floor(largest, args, image_size, Path(tmp), cores) if cores > 1 else None
        cfg, kept = kept_attempts(largest)
        reference = []
        for index in kept[: args.ref_episodes]:
            print(f"reference episode (attempt {index}) ...", file=sys.stderr, flush=True)
            reference.append(reference_episode(cfg, index, image_size, args.ref_steps))
    ratios = summarize(builds, floor, reference, cores, busy_floor)
    load = (load_before, os.getloadavg()[0])
    print_report(args, builds, floor, reference, ratios, cores, load, busy_floor)
    print(
        json.dumps(
            {
                "args": vars(args),
                "cores": cores,
                "load_avg": load,
                "builds": builds,
                "floor": floor,
                "busy_floor": busy_floor,
                "reference": reference,
                "ratios": ratios,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
