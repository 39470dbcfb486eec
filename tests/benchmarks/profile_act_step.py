"""Where one ACT training step goes: decode and collation, backbone, transformer and VAE, optimizer.

Runs the step ``lerobot-train`` runs (lerobot 0.6.1's own ``LeRobotDataset``, ``EpisodeAwareSampler``,
``DataLoader``, pre-processor, ``ACTPolicy`` and AdamW preset) on a silentfail dataset and times its
parts with explicit timers, the device synchronised at every boundary:

* **data**: ``next(dataloader)`` (``LeRobotDataset.__getitem__`` per sample: the parquet row, the
  action chunk and the video frame, then collation), the uint8 to float conversion and the
  pre-processor (normalisation, move to the device); of it, the video decode (timed around lerobot's
  ``decode_video_frames``) and the parquet rows (around ``DatasetReader._query_hf_dataset``: the
  action chunk) are shown apart;
* **backbone**: the ResNet's forward (forward hooks on ``model.backbone``) plus its backward (from the
  gradient reaching the backbone's output, a tensor hook, to the gradient of its first convolution's
  weight, a post-accumulate hook: autograd runs the backbone's backward in one stretch, before the
  VAE encoder's, which ran first in forward);
* **transformer + VAE**: the rest of forward and backward (VAE encoder, transformer encoder and
  decoder, projections, the loss);
* **optimizer**: gradient clipping, ``optimizer.step()`` and ``zero_grad()``.

Usage (every size is a knob; the image size is the dataset's unless ``--resize`` is given, which
resizes the decoded batch, so decode is then still the dataset's size)::

    OMP_NUM_THREADS=1 nice -n 15 .venv/bin/python tests/benchmarks/profile_act_step.py \
        --root /tmp/t28/transfer_96 --steps 10 --warmup 2 --batch-size 8
    # a reduced ACT
    ... --dim-model 256 --dim-feedforward 1024 --n-encoder-layers 2 --n-vae-encoder-layers 2 \
        --chunk-size 50

Prints a table (mean seconds per step and share of the step for each part) and, last, one JSON line.
``--torch-profile N`` also prints torch.profiler's top N operators of one step.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import time
from pathlib import Path

import torch

PARTS = ("data", "backbone", "transformer_vae", "optimizer")


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _now() -> tuple[float, float]:
    # Wall and this thread's CPU seconds: on a shared CPU the wall time of a part moves with the
    # other work, its CPU time (one torch thread: all the compute is on this thread) much less.
    return time.perf_counter(), time.thread_time()


def _since(start: tuple[float, float]) -> tuple[float, float]:
    wall, cpu = _now()
    return wall - start[0], cpu - start[1]


class CallTimer:
    """Accumulates the wall time spent in one of lerobot's functions; lerobot's own function does the work."""

    def __init__(self, owner, name: str):
        self.seconds = 0.0
        original = getattr(owner, name)

        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - start

        setattr(owner, name, timed)


class BackboneTimer:
    """Times the backbone's forward and backward through module hooks, synchronising the device."""

    def __init__(self, module: torch.nn.Module, device: torch.device):
        self.device = device
        self.forward_s = (0.0, 0.0)
        self.backward_start = self.backward_end = None
        self._start = (0.0, 0.0)
        module.register_forward_pre_hook(self._pre)
        module.register_forward_hook(self._post)
        # The first convolution's weight gets its gradient last of the backbone's: the end of its
        # backward. (The VAE encoder ran before the backbone in forward, so autograd runs its
        # backward after the backbone's: the end of loss.backward() is not the backbone's end.)
        next(module.parameters()).register_post_accumulate_grad_hook(self._grad_done)

    def _pre(self, module, inputs):
        _sync(self.device)
        self._start = _now()

    def _post(self, module, inputs, output):
        _sync(self.device)
        wall, cpu = _since(self._start)
        self.forward_s = (self.forward_s[0] + wall, self.forward_s[1] + cpu)
        feature = output["feature_map"]
        if feature.requires_grad:
            feature.register_hook(self._grad_reached)

    def _grad_reached(self, grad):
        _sync(self.device)
        if self.backward_start is None:  # one camera: one hook per step; keep the earliest
            self.backward_start = _now()
        return grad

    def _grad_done(self, parameter):
        _sync(self.device)
        self.backward_end = _now()

    def reset(self) -> None:
        """Start a new step."""
        self.forward_s, self.backward_start, self.backward_end = (0.0, 0.0), None, None


def act_config(args, input_features: dict, output_features: dict):
    """lerobot's ``ACTConfig`` at the knobs' sizes, lerobot's defaults elsewhere."""
    from lerobot.policies.act.configuration_act import ACTConfig

    return ACTConfig(
        device=args.device,
        pretrained_backbone_weights=args.backbone_weights or None,
        vision_backbone=args.backbone,
        dim_model=args.dim_model,
        n_heads=args.n_heads,
        dim_feedforward=args.dim_feedforward,
        n_encoder_layers=args.n_encoder_layers,
        n_decoder_layers=args.n_decoder_layers,
        n_vae_encoder_layers=args.n_vae_encoder_layers,
        use_vae=not args.no_vae,
        chunk_size=args.chunk_size,
        n_action_steps=args.chunk_size,
        input_features=input_features,
        output_features=output_features,
    )


def setup(args):
    """The dataset, loader, policy, pre-processor and optimizer, as lerobot-train makes them."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.datasets.sampler import EpisodeAwareSampler
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.utils.feature_utils import dataset_to_policy_features

    root = Path(args.root)
    record = json.loads((root / "meta/silentfail_build.json").read_text())["config"]
    meta = LeRobotDatasetMetadata(record["repo_id"], root=root)
    features = dataset_to_policy_features(meta.features)
    config = act_config(
        args,
        {k: f for k, f in features.items() if k != "action"},
        {"action": features["action"]},
    )
    dataset = LeRobotDataset(
        record["repo_id"],
        root=root,
        delta_timestamps=resolve_delta_timestamps(config, meta),
        return_uint8=True,
        video_backend=args.video_backend or None,
    )
    sampler = EpisodeAwareSampler(
        dataset.meta.episodes["dataset_from_index"],
        dataset.meta.episodes["dataset_to_index"],
        episode_indices_to_use=dataset.episodes,
        shuffle=True,
        seed=args.seed,
        absolute_to_relative_idx=dataset.absolute_to_relative_idx,
    )
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=args.batch_size, sampler=sampler, num_workers=0, drop_last=False
    )
    policy = ACTPolicy(config).to(args.device)
    preprocessor, _ = make_pre_post_processors(config, dataset_stats=meta.stats)
    optimizer = config.get_optimizer_preset().build(policy.get_optim_params())
    return dataset, loader, policy, preprocessor, optimizer, config


def profile(args) -> dict:
    """Time ``args.warmup + args.steps`` training steps; returns the per-step times of the last ``steps``."""
    torch.manual_seed(args.seed)
    device = torch.device(args.device)
    dataset, loader, policy, preprocessor, optimizer, config = setup(args)
    from lerobot.datasets import dataset_reader

    # The video decode (the reader calls decode_video_frames by its module-level name), and the
    # parquet rows of the sample: its action chunk and the current state (a method of the reader).
    decode = CallTimer(dataset_reader, "decode_video_frames")
    rows = CallTimer(dataset_reader.DatasetReader, "_query_hf_dataset")
    backbone = BackboneTimer(policy.model.backbone, device)
    batches = iter(_cycle(loader))
    records = []
    policy.train()
    for step in range(args.warmup + args.steps):
        decode.seconds = rows.seconds = 0.0
        backbone.reset()
        _sync(device)
        t0 = _now()
        batch = next(batches)
        for key in dataset.meta.camera_keys:
            if batch[key].dtype == torch.uint8:
                batch[key] = batch[key].to(dtype=torch.float32) / 255.0
            if args.resize:
                batch[key] = torch.nn.functional.interpolate(
                    batch[key], size=args.resize, mode="bilinear", antialias=True
                )
        batch = preprocessor(batch)
        _sync(device)
        t1 = _now()
        loss, _ = policy.forward(batch)
        loss.backward()
        _sync(device)
        t2 = _now()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)  # lerobot's grad_clip_norm default
        optimizer.step()
        optimizer.zero_grad()
        _sync(device)
        t3 = _now()
        if step < args.warmup:
            continue
        record = {"decode": (decode.seconds, math.nan), "loss": float(loss.item())}
        for i, clock in enumerate(("wall", "cpu")):
            backward = backbone.backward_end[i] - backbone.backward_start[i]
            backbone_s = backbone.forward_s[i] + backward
            record[f"data_{clock}"] = t1[i] - t0[i]
            record[f"backbone_{clock}"] = backbone_s
            record[f"backbone_forward_{clock}"] = backbone.forward_s[i]
            record[f"transformer_vae_{clock}"] = (t2[i] - t1[i]) - backbone_s
            record[f"optimizer_{clock}"] = t3[i] - t2[i]
            record[f"step_{clock}"] = t3[i] - t0[i]
        record["decode_wall"] = record.pop("decode")[0]
        record["rows_wall"] = rows.seconds
        records.append(record)
    chunk = chunk_query_ms(dataset, config.chunk_size)
    if args.torch_profile:
        _torch_profile(args.torch_profile, batches, policy, preprocessor, optimizer, dataset)
    height, width = args.resize or tuple(dataset.meta.features["observation.images.top"]["shape"][:2])
    n_params = sum(p.numel() for p in policy.parameters())
    return {
        "root": str(Path(args.root).absolute()),
        "image_size": f"{height}x{width}",
        "decoded_size": "x".join(map(str, dataset.meta.features["observation.images.top"]["shape"][:2])),
        "video_backend": dataset._video_backend
        if hasattr(dataset, "_video_backend")
        else str(args.video_backend),
        "config": {
            "backbone": config.vision_backbone,
            "dim_model": config.dim_model,
            "dim_feedforward": config.dim_feedforward,
            "n_heads": config.n_heads,
            "n_encoder_layers": config.n_encoder_layers,
            "n_decoder_layers": config.n_decoder_layers,
            "n_vae_encoder_layers": config.n_vae_encoder_layers,
            "use_vae": config.use_vae,
            "chunk_size": config.chunk_size,
            "batch_size": args.batch_size,
        },
        "n_params": n_params,
        "action_chunk_query": chunk,
        "device": args.device,
        "threads": torch.get_num_threads(),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs",
        "steps": records,
        "mean_s": {k: statistics.fmean(r[k] for r in records) for k in records[0]},
        "median_s": {k: statistics.median(r[k] for r in records) for k in records[0]},
    }


def chunk_query_ms(dataset, chunk_size: int, repeats: int = 20) -> dict:
    """Milliseconds to read one sample's action chunk: lerobot's way, and with the column selected first.

    lerobot 0.6.1's ``DatasetReader._query_hf_dataset`` reads ``hf_dataset[key][indices]``; under its
    custom torch format, HF ``datasets`` then formats every column of those rows before picking
    ``key``, so the cost grows with the dataset's column count. Selecting the column first is what
    it would cost otherwise.
    """
    hf = dataset._ensure_reader().hf_dataset
    indices = list(range(chunk_size))
    action = hf.select_columns(["action"])

    def timed(read) -> float:
        read()
        start = time.perf_counter()
        for _ in range(repeats):
            read()
        return (time.perf_counter() - start) / repeats * 1e3

    return {
        "columns": len(hf.column_names),
        "lerobot_ms": timed(lambda: hf["action"][indices]),
        "column_first_ms": timed(lambda: action["action"][indices]),
    }


def _cycle(loader):
    while True:
        yield from loader


def _torch_profile(n_rows, batches, policy, preprocessor, optimizer, dataset) -> None:
    from torch.profiler import ProfilerActivity, profile

    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if torch.cuda.is_available() else [])
    with profile(activities=activities) as prof:
        batch = next(batches)
        for key in dataset.meta.camera_keys:
            batch[key] = batch[key].to(dtype=torch.float32) / 255.0
        loss, _ = policy.forward(preprocessor(batch))
        loss.backward()
        optimizer.step()
        optimizer.zero_grad()
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=n_rows))


def table(result: dict) -> str:
    """The split as Markdown: per part, mean wall and CPU seconds per step, and shares of the step."""
    mean, median = result["mean_s"], result["median_s"]
    c = result["config"]
    lines = [
        f"ACT ({c['backbone']}, dim_model {c['dim_model']}, ffn {c['dim_feedforward']}, "
        f"{c['n_encoder_layers']} enc / {c['n_decoder_layers']} dec / {c['n_vae_encoder_layers']} VAE "
        f"layers, chunk {c['chunk_size']}, batch {c['batch_size']}, {result['n_params'] / 1e6:.1f} M params) "
        f"at {result['image_size']} on {result['device']}, {result['threads']} thread(s); "
        f"{len(result['steps'])} timed steps",
        "",
        "| part | wall s / step, mean | wall, median | CPU s / step, mean | share of wall | share of CPU |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    rows = [(p, p) for p in (*PARTS, "step")] + [("(of backbone: forward)", "backbone_forward")]
    for label, key in rows:
        wall, cpu = mean[f"{key}_wall"], mean[f"{key}_cpu"]
        lines.append(
            f"| {label} | {wall:.4f} | {median[f'{key}_wall']:.4f} | {cpu:.4f} | "
            f"{wall / mean['step_wall']:.1%} | {cpu / mean['step_cpu']:.1%} |"
        )
    decode = mean["decode_wall"]
    lines.append(
        f"| (of data: video decode) | {decode:.4f} | {median['decode_wall']:.4f} | | "
        f"{decode / mean['step_wall']:.1%} | |"
    )
    lines.append(
        f"| (of data: parquet rows, the action chunk) | {mean['rows_wall']:.4f} | "
        f"{median['rows_wall']:.4f} | | "
        f"{mean['rows_wall'] / mean['step_wall']:.1%} | |"
    )
    chunk = result["action_chunk_query"]
    lines += [
        "",
        f"One sample's action chunk ({c['chunk_size']} rows of {chunk['columns']} columns): "
        f"{chunk['lerobot_ms']:.2f} ms as lerobot reads it, {chunk['column_first_ms']:.2f} ms with the "
        "column selected first.",
    ]
    return "\n".join(lines) + "\n"


def _size(text: str) -> tuple[int, int]:
    height, width = (int(v) for v in text.lower().split("x"))
    return height, width


def main() -> None:
    """Parse the knobs, profile, print the table and the JSON line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", required=True, help="silentfail dataset root (read only)")
    parser.add_argument("--steps", type=int, default=10, help="timed steps")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps first")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--resize", type=_size, default=None, help="HxW: resize the decoded batch to this")
    parser.add_argument("--backbone", default="resnet18")
    parser.add_argument(
        "--backbone-weights", default="", help="torchvision weights, e.g. ResNet18_Weights.IMAGENET1K_V1"
    )
    parser.add_argument("--dim-model", type=int, default=512)
    parser.add_argument("--n-heads", type=int, default=8)
    parser.add_argument("--dim-feedforward", type=int, default=3200)
    parser.add_argument("--n-encoder-layers", type=int, default=4)
    parser.add_argument("--n-decoder-layers", type=int, default=1)
    parser.add_argument("--n-vae-encoder-layers", type=int, default=4)
    parser.add_argument("--no-vae", action="store_true")
    parser.add_argument("--chunk-size", type=int, default=100)
    parser.add_argument("--video-backend", default="", help="torchcodec or pyav (default: lerobot's)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--torch-profile", type=int, default=0, help="print torch.profiler's top N ops")
    parser.add_argument("--out", default="", help="also write the JSON here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    result = profile(args)
    print(table(result))
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2))
    print(json.dumps({k: v for k, v in result.items() if k != "steps"}))


if __name__ == "__main__":
    main()
