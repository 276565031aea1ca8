#!/usr/bin/env python3
"""Throughput of the uail Gymnasium environments stepped from Python.

Measures env.step() calls per second (resets included; a reset follows each
ended episode, as in training):

* ``single``: ``gymnasium.make("uail/Intersections-v0")`` (with Gymnasium's
  default wrappers), features, random actions drawn beforehand;
* ``single_raw``: the same environment without wrappers (``uail.DriveEnv``);
* ``vector``: ``gymnasium.make_vec(..., num_envs=N,
  vectorization_mode="vector_entry_point")``, total environment steps per
  second (N per call).

Usage: python bench_env.py [--steps 20000] [--num-envs 64] [--repeats 3]
Prints a table to stderr and one JSON line to stdout.
"""
import argparse
import json
import os
import platform
import statistics
import sys
import time

import gymnasium as gym
import numpy as np

import uail


def run_single(env, steps, seed):
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, size=(steps, 2)).astype(np.float32)
    actions[:, 1] = np.abs(actions[:, 1])  # mostly forward, so episodes progress
    env.reset(seed=seed)
    resets = 0
    t0 = time.perf_counter()
    for i in range(steps):
        _, _, term, trunc, _ = env.step(actions[i])
        if term or trunc:
            env.reset()
            resets += 1
    dt = time.perf_counter() - t0
    return steps / dt, resets


def run_vector(venv, steps, seed):
    n = venv.num_envs
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, size=(64, n, 2)).astype(np.float32)
    actions[..., 1] = np.abs(actions[..., 1])
    venv.reset(seed=seed)
    calls = max(1, steps // n)
    ended = 0
    t0 = time.perf_counter()
    for i in range(calls):
        _, _, term, trunc, _ = venv.step(actions[i & 63])
        ended += int(term.sum() + trunc.sum())
    dt = time.perf_counter() - t0
    return calls * n / dt, ended


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--town", default="town1")
    args = ap.parse_args()
    results = {}
    cases = {
        "single": lambda: gym.make("uail/Intersections-v0", town=args.town),
        "single_raw": lambda: uail.DriveEnv(town=args.town, suite="intersections"),
    }
    for name, make in cases.items():
        env = make()
        run_single(env, 500, 99)  # warm-up
        rates = []
        for r in range(args.repeats):
            rate, resets = run_single(env, args.steps, r)
            rates.append(rate)
            print(f"{name:12s} rep{r} {rate:10.0f} steps/s ({resets} resets)", file=sys.stderr)
        results[name] = {"steps_per_s_median": statistics.median(rates), "runs": rates}
        env.close()
    venv = gym.make_vec(
        "uail/Intersections-v0", num_envs=args.num_envs, vectorization_mode="vector_entry_point", town=args.town
    )
    run_vector(venv, 2000, 99)
    rates = []
    for r in range(args.repeats):
        rate, ended = run_vector(venv, args.steps * 10, r)
        rates.append(rate)
        print(f"vector x{args.num_envs} rep{r} {rate:10.0f} env-steps/s ({ended} episode ends)", file=sys.stderr)
    results[f"vector_{args.num_envs}"] = {"steps_per_s_median": statistics.median(rates), "runs": rates}
    venv.close()
    print(
        json.dumps(
            {
                "benchmark": "uail_python_env_throughput",
                "uail": uail.__version__,
                "gymnasium": gym.__version__,
                "numpy": np.__version__,
                "python": platform.python_version(),
                "cpus": os.cpu_count(),
                "loadavg_end": os.getloadavg(),
                "settings": vars(args),
                "results": results,
            }
        )
    )


if __name__ == "__main__":
    main()
