"""What the render model does to the detectors: one dataset's eval with simplified meshes against full.

The render model changes the video only (the frame and attempts tables are byte-identical, which
``tests/builder/test_build_render.py`` checks on a build each way), so the two evals score the same
test episodes with the same labels. This compares each detector's test predictions (the eval's
``predictions/<task>_*.csv``) pairwise, with the paired bootstrap difference of the eval, 2000
resamples. Usage (the published seed-42 evals: full meshes in ``eval/results/seed42``, the render
model's in ``eval/results/seed42/render_model``)::

    PYTHONPATH=. python tests/benchmarks/render_effect.py --root datasets/insertion \\
        --simplified-eval eval/results/seed42/render_model --full-eval eval/results/seed42 \\
        --out eval/results/seed42/render_model/render_effect_insertion.md

Prints the markdown table and writes it (and a ``.json`` beside it).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from silentfail.eval.measure.metrics import N_RESAMPLES
from tests.benchmarks.appearance_effect import compare, labels, markdown, write_table

NAMES = ("simplified", "full")


def main() -> None:
    """Compare the two evals' predictions on the dataset's labels and write the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", required=True, type=Path, help="the dataset (its labels)")
    parser.add_argument(
        "--simplified-eval", required=True, type=Path, help="eval of the render model's video"
    )
    parser.add_argument("--full-eval", required=True, type=Path, help="eval of the full meshes' video")
    parser.add_argument("--out", required=True, type=Path, help="markdown file to write")
    args = parser.parse_args()
    record = json.loads((args.root / "meta" / "silentfail_build.json").read_text())
    task = record["config"]["task"]
    rows = compare(args.simplified_eval, args.full_eval, labels(args.root), task, names=NAMES)
    if not rows:
        raise SystemExit(
            f"no detector's predictions for {task} in both {args.simplified_eval} and {args.full_eval}"
        )
    text = (
        f"`{task}`: the render model's video (`{args.simplified_eval}`) against the full meshes' "
        f"(`{args.full_eval}`), the same {rows[0]['n_test']} test episodes and labels; 95 % intervals, "
        f"paired bootstrap ({N_RESAMPLES} resamples).\n\n" + markdown(rows, names=NAMES)
    )
    write_table(args.out, text, rows)


if __name__ == "__main__":
    main()
