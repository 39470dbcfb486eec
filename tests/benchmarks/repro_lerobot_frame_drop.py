"""Minimal reproduction, with lerobot alone, of lerobot 0.6.1's StreamingVideoEncoder dropping frames.

Run: python tests/benchmarks/repro_lerobot_frame_drop.py [--frames 400] [--size 480x640]

Feeds N frames of one episode to ``lerobot.datasets.video_utils.StreamingVideoEncoder`` with its
defaults (queue of 30 frames, lerobot's default RGB encoder) as fast as a producer can make them, then
counts the frames in the MP4 it wrote. Cause: ``feed_frame`` calls ``queue.put(frame, timeout=0.1)``
and, on ``queue.Full``, drops the frame with only a log warning, so whenever the encoder is slower than
the producer for 0.1 s (a loaded machine, a slow codec) the video has fewer frames than the episode
has rows, and the dataset's timestamps then point past the end of the video. Nothing of silentfail is
imported.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import av
import lerobot
import numpy as np
from lerobot.configs import RGBEncoderConfig
from lerobot.datasets.video_utils import StreamingVideoEncoder


def main() -> None:
    """Encode one episode and print the frames fed and written."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=400)
    parser.add_argument("--size", default="480x640")
    parser.add_argument("--vcodec", default="", help="e.g. h264 (default: lerobot's default codec)")
    parser.add_argument("--preset", default=None, help="codec preset, e.g. veryslow")
    parser.add_argument("--encoder-threads", type=int, default=None)
    args = parser.parse_args()
    height, width = (int(v) for v in args.size.split("x"))
    rng = np.random.default_rng(0)
    # Noise is the hardest content to encode, so the encoder falls behind as a loaded machine's would.
    frames = [rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8) for _ in range(8)]
    with tempfile.TemporaryDirectory() as tmp:
        rgb = RGBEncoderConfig(vcodec=args.vcodec, preset=args.preset) if args.vcodec else None
        encoder = StreamingVideoEncoder(fps=50, rgb_encoder=rgb, encoder_threads=args.encoder_threads)
        encoder.start_episode(["observation.images.top"], Path(tmp))
        start = time.perf_counter()
        for i in range(args.frames):
            encoder.feed_frame("observation.images.top", frames[i % len(frames)])
        results = encoder.finish_episode()
        elapsed = time.perf_counter() - start
        path, _ = results["observation.images.top"]
        with av.open(str(path)) as container:
            written = sum(1 for _ in container.decode(video=0))
    print(f"lerobot {lerobot.__version__}, PyAV {av.__version__}, queue_maxsize {encoder.queue_maxsize}")
    print(f"frames fed {args.frames}, frames in the video {written}, dropped {args.frames - written}")
    print(f"{elapsed:.1f} s for the episode at {args.size}")


if __name__ == "__main__":
    main()
