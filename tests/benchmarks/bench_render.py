"""Benchmark: top-camera draw time and picture quality of the render model's simplified meshes.

Usage::

    python tests/benchmarks/bench_render.py                     # ratios 1, 0.5, 0.25, 0.1, 0.05 at 480x640
    python tests/benchmarks/bench_render.py --aggs 4.5,7 --out docs/img
    python tests/benchmarks/bench_render.py --ratios 1,0.25 --hulls 0,20   # small parts drawn as hulls
    python tests/benchmarks/bench_render.py --overhead          # also: where a build's draw CPU goes

What it measures, all in this process and this run:

* **frames**: ``--frames`` recorded ``qpos`` rows per task, evenly spaced over the first ``--episodes``
  attempts of each task, simulated as a build simulates them (``Simulator.run``).
* **draw time** per frame at ``--size``, of the full joint scene and of the render model
  (:func:`silentfail.builder.sim.render_model.load_render_model`) at each ``--ratios`` x ``--aggs`` x
  ``--hulls`` (the extent in mm under which a mesh's parts are drawn as their convex hull; 0: none).
  Every model has its own renderer; the models take turns in blocks of all the frames of a task, in
  an order rotated every repeat, so that the machine's drift falls on all of them alike. Wall and
  process CPU milliseconds (the CPU includes Mesa's rasterizer threads), medians over ``--repeats``,
  and each model's time over the full model's in the same repeat. A last row draws the joint scene
  with every mesh geom hidden: the floor of what simplifying meshes can save.
* **quality** against the full meshes' frame of the same ``qpos``: SSIM
  (:func:`silentfail.builder.sim.render_model.ssim`, luma, Wang et al. 2004), mean and worst over the
  frames, the mean absolute difference in 8-bit levels (MAD, over every pixel and channel), and
  the largest change of the vision detectors' features over the frames
  (:func:`silentfail.eval.detectors.features.vision_features`: the red object's centroid, in pixels,
  and its area, in pixels; inf where the object is seen in one frame only).
* **the picture**: the default setting's worst frame of each task, full | simplified | absolute
  difference x4, saved as ``render_meshes.png`` under ``--out``.
* ``--overhead``: a frame's draw CPU as the build counts it (process CPU less the encoder thread's),
  split into the calling thread and Mesa's rasterizer threads (``/proc/self/task``): drawing alone,
  drawing beside the builder's video encoder, and two such processes at once (a build's two workers
  on two cores), each with Mesa's default thread count and with ``LP_NUM_THREADS=0``; and, in this
  process, ``Renderer.render()`` against ``render(out=buffer)`` and the cost of ``mj_kinematics`` with
  ``mj_camlight``.

Markdown tables go to stdout and a JSON object of every number is its last line.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np

OUT_NAME = "render_meshes.png"


def sample_qpos(task: str, n_episodes: int, n_frames: int, seed: int = 42) -> np.ndarray:
    """(n_frames, nq) recorded joint-scene positions, evenly spaced over the task's first attempts.

    The attempts are simulated with the task's default perturbations, as a build simulates them;
    kept or not, each one's replay is recorded.
    """
    from silentfail.builder.attempts import AttemptSpec, worker_simulator
    from silentfail.builder.config import PerturbationConfig
    from silentfail.builder.sim.tasks import get_task

    spec = AttemptSpec(task, seed, PerturbationConfig.default(task), get_task(task).default_plan_from)
    qpos = np.concatenate([worker_simulator(task).run(spec.setup(i)).qpos for i in range(n_episodes)])
    return qpos[np.linspace(0, len(qpos) - 1, n_frames).round().astype(int)]


def mesh_triangles(model) -> int:
    """Triangles of every mesh geom of ``model`` that the default visual groups (0-2) draw, per geom."""
    import mujoco

    meshes = (model.geom_type == mujoco.mjtGeom.mjGEOM_MESH) & (model.geom_group < 3)
    return int(model.mesh_facenum[model.geom_dataid[meshes]].sum())


def mean_abs_diff(a: np.ndarray, b: np.ndarray) -> float:
    """Mean absolute difference of two uint8 images over every pixel and channel (8-bit levels)."""
    return float(np.abs(a.astype(np.int16) - b.astype(np.int16)).mean())


NO_MESHES = (0.0, None, 0.0)  # the setting that hides every mesh geom: the floor of what meshes can save


def _label(ratio: float | None, agg: float | None, hull: float = 0.0) -> str:
    if (ratio, agg, hull) == NO_MESHES:
        return "no meshes"
    if ratio is None:
        return "full"
    return f"{ratio:g} (agg {agg:g})" + (f", hulls < {hull:g} mm" if hull > 0 else "")


def _load(task: str, ratio: float | None, agg: float | None, hull: float, cache: Path):
    """The model of one setting: the joint scene, its render model, or the joint scene without meshes."""
    import mujoco

    from silentfail.builder.sim.render_model import load_render_model
    from silentfail.builder.sim.scenes import load_scene

    if ratio is None or (ratio, agg, hull) == NO_MESHES:
        model = load_scene(task, "joint")
        if ratio is not None:
            # Group 5 is not among the groups MuJoCo draws by default (0-2).
            model.geom_group[model.geom_type == mujoco.mjtGeom.mjGEOM_MESH] = 5
        return model
    return load_render_model(task, ratio, agg, cache=cache, hull_below_mm=hull)


def measure(args) -> dict:
    """The draw-time and quality table over both tasks; see the module docstring."""
    from silentfail.builder.sim.render import top_camera
    from silentfail.builder.sim.render_model import SIMPLIFY_AGG, SIMPLIFY_RATIO, ssim
    from silentfail.eval.detectors.features import vision_features

    height, width = args.size
    settings = (
        [(None, None, 0.0)]
        + [(r, a, h) for h in args.hulls for a in args.aggs for r in args.ratios]
        + [NO_MESHES]
    )
    simplified = settings[1:-1]
    chosen = (SIMPLIFY_RATIO, SIMPLIFY_AGG, 0.0)  # the default meshes, "simplified"
    default = chosen if chosen in simplified else simplified[0]
    rows = {
        _label(*s): {
            "ratio": s[0],
            "agg": s[1],
            "hull_below_mm": s[2],
            **{k: [] for k in ("ssim", "mad", "red", "wall", "cpu")},
        }
        for s in settings
    }
    worst = {}
    cache = tempfile.TemporaryDirectory(prefix="bench_render_cache_")  # simplified afresh, and timed
    for task in args.tasks:
        print(f"simulating {args.episodes} {task} attempt(s) ...", file=sys.stderr, flush=True)
        qpos = sample_qpos(task, args.episodes, args.frames)
        models = {}
        for setting in settings:
            label = _label(*setting)
            t = time.perf_counter()
            models[label] = _load(task, *setting, Path(cache.name))
            rows[label].setdefault("load_s", {})[task] = time.perf_counter() - t
            rows[label].setdefault("triangles", {})[task] = mesh_triangles(models[label])
        with ExitStack() as stack:
            draws = {label: stack.enter_context(top_camera(m, height, width)) for label, m in models.items()}
            reference = [draws["full"](q) for q in qpos]
            red = [vision_features(ref) for ref in reference]
            for label, draw in draws.items():  # also the warm-up of every renderer
                for q, ref, ref_red in zip(qpos, reference, red, strict=True):
                    frame = draw(q)
                    score = ssim(ref, frame)
                    rows[label]["ssim"].append(score)
                    rows[label]["mad"].append(mean_abs_diff(ref, frame))
                    # The vision detectors' features (red object's centroid and area), in pixels.
                    shift = np.abs(vision_features(frame) - ref_red) * (width, height, height * width)
                    rows[label]["red"].append(np.nan_to_num(shift, nan=np.inf))
                    if label == _label(*default) and score < worst.get(task, (2.0,))[0]:
                        worst[task] = (score, ref, frame)
            labels = list(draws)
            for rep in range(args.repeats):
                order = labels[rep % len(labels) :] + labels[: rep % len(labels)]
                for label in order:
                    wall, cpu = time.perf_counter(), time.process_time()
                    for q in qpos:
                        draws[label](q)
                    times = rows[label]
                    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
                    if len(times["wall"]) <= rep:
                        times["wall"].append(0.0)
                        times["cpu"].append(0.0)
                    times["wall"][rep] += wall
                    times["cpu"][rep] += cpu
    cache.cleanup()
    n = args.frames * len(args.tasks)
    full = rows["full"]
    table = []
    for label, row in rows.items():
        table.append(
            {
                "setting": label,
                "ratio": row["ratio"],
                "agg": row["agg"],
                "hull_below_mm": row["hull_below_mm"],
                "triangles": row["triangles"],
                "load_s": row["load_s"],
                "wall_ms": float(np.median(row["wall"])) / n * 1e3,
                "cpu_ms": float(np.median(row["cpu"])) / n * 1e3,
                "wall_vs_full": float(np.median(np.divide(row["wall"], full["wall"]))),
                "cpu_vs_full": float(np.median(np.divide(row["cpu"], full["cpu"]))),
                "ssim_mean": float(np.mean(row["ssim"])),
                "ssim_min": float(np.min(row["ssim"])),
                "mad_mean": float(np.mean(row["mad"])),
                "red_centroid_px_max": float(np.max(np.array(row["red"])[:, :2])),
                "red_area_px_max": float(np.max(np.array(row["red"])[:, 2])),
            }
        )
    args.out.mkdir(parents=True, exist_ok=True)
    picture = args.out / OUT_NAME
    save_comparison(picture, [worst[task][1:] for task in args.tasks])
    return {
        "size": [height, width],
        "frames": n,
        "repeats": args.repeats,
        "default": _label(*default),
        "picture": str(picture),
        "rows": table,
    }


def save_comparison(path: Path, pairs: list[tuple[np.ndarray, np.ndarray]]) -> None:
    """Save one row per ``(full, simplified)`` pair: full | simplified | absolute difference x4 (PNG)."""
    from PIL import Image

    rows = []
    for full, simplified in pairs:
        diff = np.abs(full.astype(np.int16) - simplified.astype(np.int16)) * 4
        rows.append(np.concatenate([full, simplified, np.clip(diff, 0, 255).astype(np.uint8)], axis=1))
    Image.fromarray(np.concatenate(rows, axis=0)).save(path)


def print_table(result: dict) -> None:
    """The measured rows as a Markdown table."""
    print(
        f"\n### Top-camera draw at {result['size'][0]}x{result['size'][1]}, {result['frames']} recorded "
        f"frames, median of {result['repeats']} repeats\n"
    )
    print(
        "| setting | mesh triangles | ms/frame wall | ms/frame CPU | CPU vs full | SSIM mean (min) | MAD "
        "| red centroid / area, px |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for row in result["rows"]:
        triangles = " / ".join(str(v) for v in row["triangles"].values())
        print(
            f"| {row['setting']} | {triangles} | {row['wall_ms']:.2f} | {row['cpu_ms']:.2f} | "
            f"{row['cpu_vs_full']:.2f} | {row['ssim_mean']:.4f} ({row['ssim_min']:.4f}) | "
            f"{row['mad_mean']:.2f} | {row['red_centroid_px_max']:.2f} / {row['red_area_px_max']:.0f} |"
        )
    print(f"\nThe default setting's worst frame per task: {result['picture']}")


# --- where a build's draw CPU goes ------------------------------------------------------------------


_WORKER = """
import json, os, sys, tempfile, time
from pathlib import Path
import silentfail.builder
import numpy as np
from silentfail.builder.dataset.video import EpisodeVideoEncoder, encoder_cpu_seconds
from silentfail.builder.dataset.writer import ENCODER_THREADS, encoder_config
from silentfail.builder.sim.render import top_camera
from silentfail.builder.sim.render_model import load_render_model
from silentfail.builder.sim.scenes import load_scene

mode, meshes, qpos_path = sys.argv[1:4]
height, width = int(sys.argv[4]), int(sys.argv[5])
qpos = np.load(qpos_path)
task = "transfer"
model = load_scene(task, "joint") if meshes == "full" else load_render_model(task)
encoder = encoder_config("h264")  # imports lerobot's encoder settings before the timed work

def thread_seconds():
    ticks, out = os.sysconf("SC_CLK_TCK"), {}
    for tid in os.listdir("/proc/self/task"):
        try:
            name = Path(f"/proc/self/task/{tid}/comm").read_text().strip()
            stat = Path(f"/proc/self/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # the thread ended
        out[tid] = (name, (int(stat[11]) + int(stat[12])) / ticks)
    return out

with top_camera(model, height, width) as draw, tempfile.TemporaryDirectory() as tmp:
    for q in qpos[:10]:
        draw(q)
    print("ready", flush=True)
    sys.stdin.readline()
    before = thread_seconds()
    wall, cpu, encoded, calling = time.perf_counter(), time.process_time(), encoder_cpu_seconds(), 0.0
    if mode == "encode":
        video = EpisodeVideoEncoder(50, encoder, threads=ENCODER_THREADS)
        video.start_episode(["top"], Path(tmp))
    for q in qpos:
        t = time.thread_time()
        frame = draw(q)
        calling += time.thread_time() - t
        if mode == "encode":
            video.feed_frame("top", frame)
    threads = thread_seconds()  # before the encoder thread ends
    if mode == "encode":
        video.finish_episode()
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    encoded = encoder_cpu_seconds() - encoded
mesa = sum(
    seconds - before.get(tid, ("", 0.0))[1]
    for tid, (name, seconds) in threads.items()
    if name.startswith("llvmpipe")  # Mesa's rasterizer threads
)
ms = lambda seconds: seconds / len(qpos) * 1e3
print(json.dumps({"wall_ms": ms(wall), "draw_cpu_ms": ms(cpu - encoded), "calling_thread_ms": ms(calling),
                  "mesa_threads_ms": ms(mesa), "encoder_ms": ms(encoded)}), flush=True)
"""


def in_process_costs(qpos: np.ndarray, height: int, width: int, repeats: int) -> dict:
    """``Renderer.render()`` against ``render(out=buffer)``, and ``mj_kinematics`` + ``mj_camlight`` (ms)."""
    import mujoco

    from silentfail.builder.sim.render import set_fast_quality
    from silentfail.builder.sim.scenes import load_scene
    from silentfail.contract import CAMERA

    model = load_scene("transfer", "joint")
    set_fast_quality(model)
    data = mujoco.MjData(model)
    buffer = np.empty((height, width, 3), np.uint8)
    times = {"render": [], "render_out": []}
    with mujoco.Renderer(model, height=height, width=width) as renderer:
        for rep in range(repeats):
            for key in ("render", "render_out") if rep % 2 == 0 else ("render_out", "render"):
                t = time.process_time()
                for q in qpos:
                    data.qpos[:] = q
                    mujoco.mj_kinematics(model, data)
                    mujoco.mj_camlight(model, data)
                    renderer.update_scene(data, camera=CAMERA)
                    renderer.render() if key == "render" else renderer.render(out=buffer)
                times[key].append((time.process_time() - t) / len(qpos) * 1e3)
    t = time.process_time()
    for _ in range(20):
        for q in qpos:
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            mujoco.mj_camlight(model, data)
    kinematics = (time.process_time() - t) / (20 * len(qpos)) * 1e3
    return {
        "render_ms": float(np.median(times["render"])),
        "render_out_ms": float(np.median(times["render_out"])),
        "kinematics_camlight_ms": kinematics,
    }


def measure_overhead(args) -> dict:
    """Where a frame's draw CPU goes in a build's worker; see the module docstring."""
    from bench_build import run_together  # this script's folder is first on sys.path

    height, width = args.size
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "qpos.npy"
        qpos = sample_qpos("transfer", 1, 400)[: args.overhead_frames]
        np.save(path, qpos)
        rows = []
        for meshes in ("full", "simplified"):
            for threads in ("default", "0"):
                # Mesa reads LP_NUM_THREADS when a process first creates a context.
                env = (
                    ["env", "-u", "LP_NUM_THREADS"]
                    if threads == "default"
                    else ["env", f"LP_NUM_THREADS={threads}"]
                )
                for mode, n_processes in (("draw", 1), ("encode", 1), ("encode", 2)):
                    print(
                        f"overhead: {meshes} {mode} x{n_processes} LP_NUM_THREADS={threads}", file=sys.stderr
                    )
                    cmd = env + [
                        sys.executable,
                        "-c",
                        _WORKER,
                        mode,
                        meshes,
                        str(path),
                        str(height),
                        str(width),
                    ]
                    results = run_together([cmd] * n_processes)
                    mean = {k: float(np.mean([r[k] for r in results])) for k in results[0]}
                    rows.append(
                        {"meshes": meshes, "lp_num_threads": threads, "mode": mode, "processes": n_processes}
                    )
                    rows[-1].update(mean)
        costs = in_process_costs(qpos[:100], height, width, args.repeats + 1 - args.repeats % 2)
    return {"frames": len(qpos), "rows": rows, "in_process": costs}


def print_overhead(result: dict) -> None:
    """The overhead rows as a Markdown table."""
    print(f"\n### A frame's draw CPU as a build counts it ({result['frames']} transfer frames, ms/frame)\n")
    print(
        "| meshes | LP_NUM_THREADS | work | processes | wall | draw CPU | calling thread | Mesa | encoder |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in result["rows"]:
        work = "draw" if r["mode"] == "draw" else "draw + encode"
        print(
            f"| {r['meshes']} | {r['lp_num_threads']} | {work} | {r['processes']} | {r['wall_ms']:.2f} | "
            f"{r['draw_cpu_ms']:.2f} | {r['calling_thread_ms']:.2f} | {r['mesa_threads_ms']:.2f} | "
            f"{r['encoder_ms']:.2f} |"
        )
    c = result["in_process"]
    print(
        f"\nIn one process (CPU ms/frame, full meshes): Renderer.render() {c['render_ms']:.2f}, "
        f"render(out=buffer) {c['render_out_ms']:.2f}; "
        f"mj_kinematics + mj_camlight {c['kinematics_camlight_ms']:.4f}"
    )


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",")]


def main(argv=None) -> int:
    import silentfail.builder  # noqa: F401  (sets MUJOCO_GL=egl before anything imports mujoco)

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--ratios", type=_floats, default=[1.0, 0.5, 0.25, 0.1, 0.05])
    parser.add_argument("--aggs", type=_floats, default=None, help="default: the module's SIMPLIFY_AGG")
    parser.add_argument(
        "--hulls", type=_floats, default=[0.0], help="hull parts under this size (mm); 0: none"
    )
    parser.add_argument("--tasks", type=lambda s: s.split(","), default=["transfer", "insertion"])
    parser.add_argument("--episodes", type=int, default=1, help="attempts simulated per task")
    parser.add_argument("--frames", type=int, default=25, help="frames sampled per task")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--size", default="480x640")
    parser.add_argument("--out", type=Path, default=Path("/tmp"), help="folder of the comparison PNG")
    parser.add_argument("--overhead", action="store_true", help="also measure where a build's draw CPU goes")
    parser.add_argument("--overhead-frames", type=int, default=300)
    args = parser.parse_args(argv)
    args.size = tuple(int(v) for v in args.size.split("x"))
    if args.aggs is None:
        from silentfail.builder.sim.render_model import SIMPLIFY_AGG

        args.aggs = [SIMPLIFY_AGG]
    result = {"quality": measure(args)}
    print_table(result["quality"])
    if args.overhead:
        result["overhead"] = measure_overhead(args)
        print_overhead(result["overhead"])
    import mujoco

    result["machine"] = {
        "cpus": os.cpu_count(),
        "load_average": os.getloadavg(),
        "mujoco": mujoco.__version__,
    }
    result["gl_renderer"] = _gl_renderer()
    print(json.dumps(result))
    return 0


def _gl_renderer() -> str:
    """The OpenGL renderer string of an EGL context (``llvmpipe`` on a machine without a GPU)."""
    probe = (
        "import silentfail.builder, mujoco\n"
        "from OpenGL import GL\n"
        "from silentfail.builder.sim.scenes import load_scene\n"
        "with mujoco.Renderer(load_scene('transfer', 'joint'), 16, 16):\n"
        "    print(GL.glGetString(GL.GL_RENDERER).decode())\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    return done.stdout.strip().splitlines()[-1] if done.returncode == 0 and done.stdout.strip() else "unknown"


if __name__ == "__main__":
    sys.exit(main())
