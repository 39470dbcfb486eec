"""The merge as a tree of units, so that most of it runs while shards are still being written.

lerobot's aggregator costs about 0.4 s per source dataset on the 2-core machine, almost all of it in
loading each source's episode metadata, and one merge of every shard runs on one worker after the last
shard while the other workers idle: 21 s of a 500-episode build, and the largest serial part of a
build on many nodes. Here shards are merged in groups of ``fan_in`` as soon as a group's shards are
written, groups in groups of groups where there are more than ``fan_in`` of them, and the root, the
one merge after the last shard, joins at most ``fan_in`` sources.

A node's sources are always consecutive, so every level keeps the episodes in shard order, and the
plan depends only on the shard count and the fan-in: a resumed build finds the same nodes, and a
node whose output exists is not merged again.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Shard:
    """A shard, the tree's leaf: kept episodes ``[index * SHARD_EPISODES, ...)`` written as a dataset."""

    index: int

    @property
    def name(self) -> str:
        """The shard's directory name under ``.work/shards``."""
        return f"shard_{self.index:04d}"

    def shards(self) -> list[Shard]:
        """The shard itself, so that a shard and a merge answer the same question."""
        return [self]


@dataclass(frozen=True)
class Merge:
    """A merge of ``sources``, consecutive shards or merges.

    Attributes:
        level: 1 for a merge of shards, one more per level above; the root is the highest.
        index: Position among the merges of its level.
        sources: What it joins, in episode order.
        root: Whether this is the last merge, the one that becomes the dataset.
    """

    level: int
    index: int
    sources: tuple[Shard | Merge, ...]
    root: bool = False

    @property
    def name(self) -> str:
        """The merge's directory name under ``.work/merges`` (the root's output is ``.work/merged``)."""
        return f"level{self.level}_{self.index:04d}"

    def shards(self) -> list[Shard]:
        """Every shard under this merge, in episode order."""
        out: list[Shard] = []
        for source in self.sources:
            out.extend(source.shards())
        return out

    def inner(self) -> list[Merge]:
        """The merges below this one, each after the merges it joins."""
        out: list[Merge] = []
        for source in self.sources:
            if isinstance(source, Merge):
                out.extend([*source.inner(), source])
        return out


def merge_tree(n_shards: int, fan_in: int) -> Merge:
    """The merge plan for ``n_shards`` shards, in levels of merges of ``fan_in`` consecutive sources.

    While a level has more than ``fan_in`` items, each full run of ``fan_in`` of them becomes a merge
    and the last few, fewer than ``fan_in``, go up as they are; the root joins the last level's items.
    So the root merges at most ``fan_in`` sources, the last shards go straight into it instead of
    through a merge of their own after the last shard is written, and it always merges, even a single
    shard, since it is what turns shards into the dataset.

    Raises:
        ValueError: If there is no shard, or ``fan_in`` is below 2.
    """
    if n_shards < 1:
        raise ValueError(f"a merge needs at least one shard, got {n_shards}")
    if fan_in < 2:
        raise ValueError(f"fan_in must be at least 2, got {fan_in}")
    items: list[Shard | Merge] = [Shard(i) for i in range(n_shards)]
    level = 1
    while len(items) > fan_in:
        full = len(items) // fan_in * fan_in
        merges = [Merge(level, j, tuple(items[i : i + fan_in])) for j, i in enumerate(range(0, full, fan_in))]
        items = [*merges, *items[full:]]
        level += 1
    return Merge(level, 0, tuple(items), root=True)
