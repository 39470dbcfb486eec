"""What results.json records of each dataset itself, before any detector is fit.

The parts of a :class:`~silentfail.eval.report.results.DatasetResult` that describe its episodes: its
composition (:class:`Composition`, Table I), its separability at each noise level (:class:`Diagnostics`:
Cohen's d per window, joint and feature), its outcome summary (:class:`Outcomes`, with the label
criteria and the kept episodes' outcome values) and the example episodes the report shows
(:class:`Example`). Read and written by :mod:`.parts`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .parts import Part


@dataclass(frozen=True)
class Composition(Part):
    """Table I of a dataset, from its attempts table."""

    attempts: int
    flagged: int  # attempts with robot_flag
    kept: int  # episodes of the dataset
    true_success: int
    false_success: int
    false_success_rate: float | None  # over kept episodes
    failure_modes: dict[str, int]  # failure_mode -> kept episodes
    perturbation: dict[str, Any] | None  # the build's perturbation config, as stored
    matches_dataset: bool  # the attempts table agrees with the dataset's own labels


@dataclass(frozen=True)
class WindowStat(Part):
    """A window feature's class means and Cohen's d (true minus false)."""

    window: str  # "t000-100": control steps
    mean_true: float | None
    mean_false: float | None
    abs_gap: float | None
    d: float | None


@dataclass(frozen=True)
class JointStat(Part):
    """Cohen's d of one arm joint's RMS speed."""

    joint: str
    d: float | None


@dataclass(frozen=True)
class FeatureStat(Part):
    """Cohen's d of one detector feature."""

    block: str  # the feature block (proprio, effort, vision, ...)
    feature: str
    d: float | None


@dataclass(frozen=True)
class Diagnostics(Part):
    """Separability over every episode at one noise level."""

    per_window: tuple[WindowStat, ...]
    per_joint: tuple[JointStat, ...]
    per_feature: tuple[FeatureStat, ...]


@dataclass(frozen=True)
class CriterionShare(Part):
    """A gt_criteria entry and the share of kept episodes near its tolerance."""

    column: str  # an outcome_* column of the attempts table
    op: str  # "<=" or ">="
    tolerance: float
    unit: str
    n_kept: int
    n_near: int  # kept episodes within the band around the tolerance
    near_share: float | None


@dataclass(frozen=True)
class Later(Part):
    """Agreement of gt_success_later with gt_success over kept episodes."""

    n: int
    n_agree: int
    agreement: float | None
    n_true_to_false: int
    n_false_to_true: int


@dataclass(frozen=True)
class KeptOutcomes(Part):
    """The kept episodes' outcome values, in episode order (for the outcome figure)."""

    episode_index: tuple[int, ...]
    gt_success: tuple[bool, ...]
    values: dict[str, tuple[float | None, ...]]  # criterion column -> one value per kept episode


@dataclass(frozen=True)
class Outcomes(Part):
    """The outcome summary (:func:`silentfail.eval.measure.outcomes.outcome_summary`)."""

    criteria: tuple[CriterionShare, ...]
    band: float  # the near-tolerance band, a fraction of the tolerance
    n_kept: int
    n_true_success: int
    n_false_success: int
    false_success_rate: float | None
    failure_modes: dict[str, int]
    n_flagged: int
    n_criteria_mismatch: int  # flagged attempts whose criteria disagree with gt_success
    later: Later | None  # None without gt_success_later
    kept: KeptOutcomes


@dataclass(frozen=True)
class Example(Part):
    """An example episode whose final frame the report shows."""

    kind: str  # "true_success" or "false_success"
    failure_mode: str
    episode_index: int
    slug: str
    file: str  # the frame's file name beside the report
