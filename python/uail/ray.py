"""Collection on Ray: one deterministic shard per Ray task, merged on the driver.

::

    import ray, uail, uail.ray
    ray.init()
    stats = uail.ray.collect(collector, "/shared/run", episodes=600, shards=16, seed=0)

With the same seed the merged dataset equals ``collector.collect(out,
episodes=600, seed=0)`` run in one process, episode for episode. The
collector (its policy, gate, score and expert) is pickled into each task, so
the policy must be picklable (Ray uses cloudpickle: closures, torch modules
and numpy arrays are). The gate starts each shard fresh from its parameters.
"""

from __future__ import annotations

from os import PathLike
from typing import Optional, Union

from . import shards as _shards
from .collector import Collector

__all__ = ["collect"]


def _shard_task(collector, root, index, count, episodes, seed, round, max_episode_steps):
    return _shards.run_shard(
        collector,
        root,
        index=index,
        count=count,
        episodes=episodes,
        seed=seed,
        round=round,
        max_episode_steps=max_episode_steps,
    )


def collect(
    collector: Collector,
    root: Union[str, PathLike],
    *,
    episodes: int,
    shards: int,
    seed: int = 0,
    round: int = 0,
    max_episode_steps: Optional[int] = None,
    out: Optional[Union[str, PathLike]] = None,
    num_cpus: float = 1,
) -> dict:
    """Runs ``shards`` Ray tasks over ``range(episodes)`` and merges them.

    Shards write under ``ROOT/shards/``, the merged dataset goes to ``out``
    (default ``ROOT/merged``); ``root`` must be visible to every Ray node (a
    shared file system). Uses the running Ray session (``ray.init()``
    first, or Ray starts a local one). Returns
    ``{"dataset": path, "shards": [stats...], "merged": [stats per round]}``.
    """
    import ray  # optional dependency

    ranges = _shards.plan(episodes, shards)
    task = ray.remote(num_cpus=num_cpus)(_shard_task)
    ref = ray.put(collector)
    futures = [
        task.remote(ref, str(root), i, len(ranges), episodes, seed, round, max_episode_steps)
        for i in range(len(ranges))
    ]
    shard_stats = ray.get(futures)
    merged = _shards.merge(root, count=len(ranges), episodes=episodes, out=out)
    import os

    target = os.path.join(os.fspath(root), "merged") if out is None else os.fspath(out)
    return {"dataset": target, "shards": shard_stats, "merged": merged}
