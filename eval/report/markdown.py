"""The eval's Markdown report (``report.md``), rendered from the one results dict, section by section.

Nothing in the report computes a metric; every number comes from :func:`silentfail.eval.evaluate.evaluate`'s
results, read through :mod:`.results` (Table I's counts too, which :func:`.composition.composition`
reads from the builder's attempts table at evaluation time). :func:`render_markdown` puts the sections in
order; they are written by :mod:`.dataset_sections` (Table I, each dataset's outcomes, Table III),
:mod:`.detector_tables` (Tables II, II-T, IV, V and the controls), :mod:`.curation_section` and
:mod:`.measurement` (paired differences, seed spread), with the paper's numbers beside ours where it
has them (:mod:`.paper`).
"""

from __future__ import annotations

from collections.abc import Mapping

from ..measure.metrics import THRESHOLD
from .curation_section import curation_section
from .dataset_sections import outcomes_section, table_i_section, table_iii_section
from .detector_tables import (
    controls_section,
    noise_ladder_section,
    sensitivity_section,
    table_ii_section,
    table_v_section,
)
from .formatting import fmt, table
from .measurement import render_measurement
from .results import Results


def render_markdown(results: Results | Mapping, figures: bool = True, frames: set[str] | None = None) -> str:
    """The full report.

    Args:
        results: The run's results: the dict returned by :func:`silentfail.eval.evaluate.evaluate` (or
            read from results.json), or those read by :func:`.results.read_results`.
        figures: Link the PNG figures.
        frames: File names of the example final frames written beside the report; only these are linked.

    Returns:
        Markdown text.

    Raises:
        ValueError: If a results dict lacks a key (:meth:`.results.Results.from_dict`).
    """
    if not isinstance(results, Results):
        results = Results.from_dict(results)
    first = results.first_level
    conf = round(100 * results.config.confidence)
    lines = _preamble(results, conf)
    lines += table_i_section(results)
    lines += table_ii_section(results, first)
    lines += sensitivity_section(results, first)
    for d in results.datasets:
        if d.outcomes:
            lines += outcomes_section(d, figures, frames or set())
    for d in results.datasets:
        if d.curation:
            lines += curation_section(d, figures, conf)
    lines += controls_section(results, first)
    for d in results.datasets:
        lines += table_iii_section(d, first)
    lines += noise_ladder_section(results)
    lines += render_measurement(results)  # paired differences, seed spread, Table III definitions
    lines += table_v_section(results, first)
    if figures:
        lines += _figures(results)
    lines += _timing(results)
    return "\n".join(lines)


def _preamble(results: Results, conf: int) -> list[str]:
    """The title, how detectors are trained and scored, the datasets' table and the run's notes."""
    lines = [
        "# silentfail evaluation",
        "",
        f"Detectors are trained on each dataset's stored train split and scored on its test split. "
        f"Brackets are {conf}% percentile bootstrap intervals over test episodes "
        f"({results.config.n_bootstrap} resamples, seed {results.config.seed}). "
        f"The positive class is the false success; an episode is called one where its score exceeds "
        f"{THRESHOLD:g} (eval/measure/metrics.py `decide`, the rule of the scorer and of "
        "`silentfail filter` too).",
        "",
    ]
    lines += table(
        ["Dataset", "Root", "Task", "Seed", "Slip", "Episodes", "Train", "Test"],
        [
            [
                d.name,
                f"`{d.root}`",
                d.task,
                str(d.seed),
                str(d.slip),
                str(d.n_episodes),
                str(d.n_train),
                str(d.n_test),
            ]
            for d in results.datasets
        ],
    )
    if results.notes:
        lines += ["", "**Notes.**", *(f"- {n}" for n in results.notes)]
    return lines


def _figures(results: Results) -> list[str]:
    """Links to Figs. 1-3, and Fig. 4 where the run has a noise ladder."""
    lines = [
        "",
        "## Figures",
        "",
        "![Fig. 1](fig1_recall_by_modality.png)",
        "",
        "![Fig. 2](fig2_d_per_window.png)",
        "",
        "![Fig. 3](fig3_d_per_joint.png)",
    ]
    if len(results.noise_levels) > 1:
        lines += ["", "![Fig. 4](fig4_recall_vs_noise.png)"]
    return lines


def _timing(results: Results) -> list[str]:
    """How long the evaluation took, before writing its outputs."""
    timing = results.timing_s
    return [
        "",
        f"Evaluation time: {fmt(timing.total_before_writing, 1)} s "
        f"(loading {fmt(timing.load, 1)} s, "
        f"curation cross-fitting {fmt(timing.curation, 1)} s).",
        "",
    ]
