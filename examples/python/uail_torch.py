#!/usr/bin/env python3
"""UAIL with a torch MC-Dropout policy on the bundled driving simulator.

    python examples/python/uail_torch.py --rounds 3 --out runs/torch

Round 0 records expert demonstrations. Each later round trains the policy on
all data so far and collects with UAIL's gate: the learner drives, the
expert takes over where the windowed paper score of its 20 dropout samples
reaches η (set for a target expert share), every frame is labelled. The
learner then drives alone on the intersections suite.

``--backend numpy`` runs the same loop with a linear MC-Dropout stand-in
(no torch needed; the test suite runs it that way).
"""
import argparse
import os
import sys

import gymnasium as gym
import numpy as np

import uail
from uail import gates, scores

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from policies import NumpyDropoutPolicy, TorchDropoutPolicy, stack, uail_threshold  # noqa: E402


def evaluate(policy, episodes, town, seed):
    env = gym.make("uail/Intersections-v0", town=town)
    goals = infractions = 0
    metres = 0.0
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        policy.reset(seed + k)
        while True:
            action, _ = policy(obs)
            obs, _, term, trunc, info = env.step(action)
            goals += info["goal_reached"]
            infractions += len(info["infractions"])
            metres += info["progress_m"]
            if term or trunc:
                break
    return goals / episodes, infractions / max(metres / 1000.0, 1e-9)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="runs/uail-torch")
    ap.add_argument("--rounds", type=int, default=3, help="aggregation rounds after the demonstrations")
    ap.add_argument("--demo-frames", type=int, default=3000)
    ap.add_argument("--frames", type=int, default=2000, help="collection frames per round")
    ap.add_argument("--expert-share", type=float, default=0.3, help="target share of expert frames (sets eta)")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--eval-episodes", type=int, default=12)
    ap.add_argument("--town", default="town1")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--backend", choices=["torch", "numpy"], default="torch")
    args = ap.parse_args()

    def new_policy():
        if args.backend == "numpy":
            return NumpyDropoutPolicy()
        return TorchDropoutPolicy()

    def fit(policy, datasets, round):
        obs, labels = stack(datasets)
        if args.backend == "numpy":
            return policy.fit(obs, labels, seed=args.seed + round)
        return policy.fit(obs, labels, epochs=args.epochs, seed=args.seed + round)

    os.makedirs(args.out, exist_ok=True)
    demo_dir = os.path.join(args.out, "round-0")
    demo = uail.Collector(lambda o: np.zeros(2, np.float32), gates.BehaviorCloning(), town=args.town)
    stats = demo.collect(demo_dir, frames=args.demo_frames, seed=args.seed)
    print(f"round 0: {stats['labels']} expert frames -> {demo_dir}")
    datasets = [uail.load_dataset(demo_dir)]
    for r in range(1, args.rounds + 1):
        policy = fit(new_policy(), datasets, r)
        eta = uail_threshold(policy, datasets, args.expert_share)
        collector = uail.Collector(policy, gates.Uail(eta=eta, window=5), score=scores.PaperScore(), town=args.town)
        out = os.path.join(args.out, f"round-{r}")
        stats = collector.collect(out, round=r, frames=args.frames, seed=args.seed)
        datasets.append(uail.load_dataset(out))
        share = stats["expert_frames"] / max(stats["frames"], 1)
        print(
            f"round {r}: eta {eta:.3f}, expert drove {100 * share:.1f}% of {stats['frames']} frames, "
            f"{stats['labels']} labels, {stats['infractions']} infractions -> {out}"
        )
    policy = fit(new_policy(), datasets, args.rounds + 1)
    goal, per_km = evaluate(policy, args.eval_episodes, args.town, seed=10_000 + args.seed)
    print(f"learner alone on {args.eval_episodes} intersection episodes: goal rate {goal:.2f}, {per_km:.2f} infractions/km")
    print(f"train the crate's network on the same data: uail train --data {demo_dir} --out model")


if __name__ == "__main__":
    main()
