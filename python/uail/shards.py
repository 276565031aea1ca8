"""Deterministic shards of one collection, for any scheduler.

Episode ``k`` of a collection always runs on ``episode_seed(seed, round, k)``,
so a collection of ``episodes`` episodes splits into contiguous episode ranges
that run anywhere (Ray tasks, Kubernetes indexed jobs, Slurm array tasks) and
merge, in range order, into the dataset a single process would have written,
episode for episode::

    # on worker i of n (JOB_COMPLETION_INDEX or SLURM_ARRAY_TASK_ID):
    uail.shards.run_shard(collector, "/shared/run", index=i, count=n, episodes=600, seed=0)
    # once all are done:
    uail.shards.merge("/shared/run", count=n, episodes=600)
"""

from __future__ import annotations

import json
import os
from os import PathLike
from typing import List, Optional, Tuple, Union

from . import _native
from .collector import Collector

__all__ = ["plan", "shard_dir", "run_shard", "merge"]


def plan(episodes: int, count: int) -> List[Tuple[int, int]]:
    """Splits ``range(episodes)`` into ``count`` contiguous ``(first, n)`` ranges."""
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f"count must be an int >= 1, got {count!r}")
    count = min(count, episodes)
    base, extra = divmod(episodes, count)
    out, first = [], 0
    for i in range(count):
        n = base + (1 if i < extra else 0)
        out.append((first, n))
        first += n
    return out


def shard_dir(root: Union[str, PathLike], index: int) -> str:
    """Where shard ``index`` writes: ``ROOT/shards/shard-0003``."""
    return os.path.join(os.fspath(root), "shards", f"shard-{index:04d}")


def run_shard(
    collector: Collector,
    root: Union[str, PathLike],
    *,
    index: int,
    count: int,
    episodes: int,
    seed: int = 0,
    round: int = 0,
    max_episode_steps: Optional[int] = None,
) -> dict:
    """Runs shard ``index`` of ``count`` into :func:`shard_dir`; returns its statistics."""
    ranges = plan(episodes, count)
    if not 0 <= index < len(ranges):
        raise ValueError(f"index must lie in [0, {len(ranges)}), got {index}")
    first, n = ranges[index]
    return collector.collect(
        shard_dir(root, index),
        seed=seed,
        round=round,
        episodes=n,
        first_episode=first,
        max_episode_steps=max_episode_steps,
        metadata={"shard": index, "of": count},
    )


def merge(
    root: Union[str, PathLike],
    *,
    count: int,
    episodes: int,
    out: Optional[Union[str, PathLike]] = None,
) -> list:
    """Merges the shards under ``root`` into ``out`` (default ``ROOT/merged``).

    Returns the merged statistics of each round.
    """
    ranges = plan(episodes, count)
    dirs = [shard_dir(root, i) for i in range(len(ranges))]
    missing = [d for d in dirs if not os.path.exists(os.path.join(d, "manifest.json"))]
    if missing:
        raise FileNotFoundError(f"shards not finished (no manifest): {missing}")
    target = os.path.join(os.fspath(root), "merged") if out is None else os.fspath(out)
    stats = _native.merge(
        dirs,
        target,
        [first for first, _ in ranges],
        collection=json.dumps({"tool": "uail-python", "merged_shards": dirs}),
    )
    return json.loads(stats)
