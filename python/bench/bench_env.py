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

Each figure is given per wall-clock second and per CPU-second of this
process (all its threads): on a shared, loaded machine the second says what
the code costs, the first what this machine delivered at that moment.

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
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(steps):
        _, _, term, trunc, _ = env.step(actions[i])
        if term or trunc:
            env.reset()
            resets += 1
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    return steps / dt, steps / dc, resets


def run_vector(venv, steps, seed):
    n = venv.num_envs
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, size=(64, n, 2)).astype(np.float32)
    actions[..., 1] = np.abs(actions[..., 1])
    venv.reset(seed=seed)
    calls = max(1, steps // n)
    ended = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(calls):
        _, _, term, trunc, _ = venv.step(actions[i & 63])
        ended += int(term.sum() + trunc.sum())
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    return calls * n / dt, calls * n / dc, ended


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--town", default="town1")
    ap.add_argument(
        "--highway-steps",
        type=int,
        default=0,
        help="also step highway-env's intersection-v0 (continuous actions, Kinematics obs; default "
        "policy_frequency and per-frame control policy_frequency=15) this many steps per repeat",
    )
    args = ap.parse_args()
    results = {}
    cases = {
        "single": lambda: gym.make("uail/Intersections-v0", town=args.town),
        "single_raw": lambda: uail.DriveEnv(town=args.town, suite="intersections"),
    }
    if args.highway_steps:
        import highway_env  # noqa: F401

        hw = {
            "action": {"type": "ContinuousAction", "longitudinal": True, "lateral": True},
            "observation": {"type": "Kinematics", "vehicles_count": 15,
                            "features": ["presence", "x", "y", "vx", "vy", "cos_h", "sin_h"],
                            "absolute": True, "flatten": False, "observe_intentions": False},
        }
        cases["highway_intersection"] = lambda: gym.make("intersection-v0", config=hw)
        cases["highway_intersection_pf15"] = lambda: gym.make("intersection-v0", config=dict(hw, policy_frequency=15))
    for name, make in cases.items():
        env = make()
        steps = args.highway_steps if name.startswith("highway") else args.steps
        run_single(env, 20 if name.startswith("highway") else 500, 99)  # warm-up
        rates, cpu = [], []
        for r in range(args.repeats):
            rate, per_cpu, resets = run_single(env, steps, r)
            rates.append(rate)
            cpu.append(per_cpu)
            print(
                f"{name:12s} rep{r} {rate:10.0f} steps/s wall, {per_cpu:10.0f} per CPU-second ({resets} resets)",
                file=sys.stderr,
            )
        results[name] = {
            "steps_per_s_median": statistics.median(rates),
            "steps_per_cpu_s_median": statistics.median(cpu),
            "runs": rates,
        }
        env.close()
    venv = gym.make_vec(
        "uail/Intersections-v0", num_envs=args.num_envs, vectorization_mode="vector_entry_point", town=args.town
    )
    run_vector(venv, 2000, 99)
    rates, cpu = [], []
    for r in range(args.repeats):
        rate, per_cpu, ended = run_vector(venv, args.steps * 10, r)
        rates.append(rate)
        cpu.append(per_cpu)
        print(
            f"vector x{args.num_envs} rep{r} {rate:10.0f} env-steps/s wall, {per_cpu:10.0f} per CPU-second "
            f"({ended} episode ends)",
            file=sys.stderr,
        )
    results[f"vector_{args.num_envs}"] = {
        "steps_per_s_median": statistics.median(rates),
        "steps_per_cpu_s_median": statistics.median(cpu),
        "runs": rates,
    }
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
