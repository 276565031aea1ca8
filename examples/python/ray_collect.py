#!/usr/bin/env python3
"""Sharded UAIL collection on Ray.

    python examples/python/ray_collect.py --episodes 48 --shards 8 --out runs/ray

Trains a small MC-Dropout stand-in on expert demonstrations, then splits one
UAIL collection round into deterministic shards by episode range, runs each
as a Ray task and merges them into one dataset (``ROOT/merged``), equal to a
single-process collection with the same seed. Point ``--address`` at a Ray
cluster (``ray start --head`` on one node, ``ray start --address=...`` on
the others) and ``--out`` at a shared directory to scale out.
"""
import argparse
import os
import sys

import numpy as np
import ray

import uail
import uail.ray
from uail import gates, scores

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from policies import NumpyDropoutPolicy, stack, uail_threshold  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="runs/ray")
    ap.add_argument("--episodes", type=int, default=24)
    ap.add_argument("--shards", type=int, default=4)
    ap.add_argument("--demo-frames", type=int, default=2000)
    ap.add_argument("--town", default="town1")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--address", default=None, help="a Ray cluster address (default: start a local Ray)")
    args = ap.parse_args()

    demo_dir = os.path.join(args.out, "demonstrations")
    uail.Collector(lambda o: np.zeros(2, np.float32), gates.BehaviorCloning(), town=args.town).collect(
        demo_dir, frames=args.demo_frames, seed=args.seed
    )
    demos = [uail.load_dataset(demo_dir)]
    policy = NumpyDropoutPolicy().fit(*stack(demos), seed=args.seed)
    eta = uail_threshold(policy, demos, rate=0.3)
    collector = uail.Collector(policy, gates.Uail(eta=eta, window=5), score=scores.PaperScore(), town=args.town)

    ray.init(address=args.address, runtime_env={"env_vars": {"PYTHONPATH": os.path.dirname(os.path.abspath(__file__))}})
    try:
        result = uail.ray.collect(
            collector, os.path.join(args.out, "round-1"), episodes=args.episodes, shards=args.shards, seed=args.seed, round=1
        )
    finally:
        ray.shutdown()
    merged = result["merged"][0]
    print(
        f"{len(result['shards'])} shards -> {result['dataset']}: {merged['episodes']} episodes, "
        f"{merged['frames']} frames, {merged['labels']} labels, expert drove "
        f"{100 * merged['expert_frames'] / max(merged['frames'], 1):.1f}%"
    )


if __name__ == "__main__":
    main()
