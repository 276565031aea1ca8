"""The Python collector: the crate's dataset format, readable by `uail train`."""

import json
import os
import subprocess

import numpy as np
import pytest

import uail
from uail import gates, scores


class NoisyPolicy:
    """A stand-in for an MC-Dropout network: steers like the features say,
    returns seeded samples around its action."""

    def __init__(self, spread=0.2):
        self.spread = spread
        self.rng = np.random.default_rng(0)
        self.resets = []

    def reset(self, seed):
        self.resets.append(seed)
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs):
        action = np.array([np.clip(-0.8 * obs[1] - 0.5 * obs[2], -1, 1), 0.4], np.float32)
        samples = action + self.spread * self.rng.standard_normal((10, 2)).astype(np.float32)
        return action, np.clip(samples, -1, 1).astype(np.float32)


def test_collector_writes_a_dataset_uail_train_reads(tmp_path, uail_binary):
    policy = NoisyPolicy()
    c = uail.Collector(
        policy,
        gates.Uail(eta=1.0, window=5),
        score=scores.PaperScore(),
        env="uail/Intersections-v0",
        town="town2",
    )
    stats = c.collect(tmp_path / "d", frames=400, seed=3)
    assert stats["frames"] == 400 and stats["labels"] > 0
    assert stats["expert_frames"] + stats["agent_frames"] == 400
    assert policy.resets[0] == uail._native.episode_seed(3, 0, 0)
    manifest = json.load(open(tmp_path / "d" / "manifest.json"))
    assert manifest["feature_dim"] == 28 and manifest["action_dim"] == 2
    assert manifest["collection"]["tool"] == "uail-python"
    data = uail.load_dataset(tmp_path / "d")
    assert sum(len(e["labels"]) for e in data["episodes"]) == stats["labels"]
    ep = data["episodes"][0]
    assert ep["observations"].shape[1] == 28 and not np.isnan(ep["uncertainty"]).any()
    # How each episode ended: the task or a time limit, or the frame budget for the last.
    ends = [e["end"] for e in data["episodes"]]
    assert set(ends[:-1]) <= {"terminated", "truncated"}, ends
    assert ends[-1] in {"terminated", "truncated", "budget"}, ends
    summary = uail.dataset_summary(tmp_path / "d")
    assert summary["feature_dim"] == 28 and summary["image_shape"] is None
    total = summary["total"]
    assert total["labels"] == stats["labels"] and total["episodes"] == len(ends)
    assert total["expert_labels"] + total["agent_labels"] == stats["labels"]
    assert sum(total["ends"].values()) == len(ends)
    assert total["uncertainty"]["count"] == stats["labels"]
    assert [p["round"] for p in summary["parts"]] == [0]
    out = subprocess.run(
        [uail_binary, "train", "--data", str(tmp_path / "d"), "--out", str(tmp_path / "model"), "--epochs", "2", "--json"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["frames"] == stats["labels"]
    assert os.path.isfile(tmp_path / "model")  # one file, at exactly --out


def test_callable_expert_and_episode_budget(tmp_path):
    calls = []

    def expert(obs, info):
        calls.append(info["command"])
        return info["expert_action"]

    c = uail.Collector(lambda obs: np.zeros(2, np.float32), gates.BehaviorCloning(), expert=expert, town="town2", traffic=0)
    stats = c.collect(tmp_path / "d", episodes=2, seed=1)
    assert stats["episodes"] == 2 and stats["labels"] == stats["frames"] == len(calls)
    data = uail.load_dataset(tmp_path / "d")
    assert [e["id"] for e in data["episodes"]] == [0, 1]
    # An episode budget never cuts an episode.
    assert all(e["end"] in {"terminated", "truncated"} for e in data["episodes"])
    assert [e["seed"] for e in data["episodes"]] == [uail._native.episode_seed(1, 0, k) for k in range(2)]


def test_obs_only_expert_is_accepted(tmp_path):
    c = uail.Collector(lambda o: np.zeros(2, np.float32), gates.BehaviorCloning(), expert=lambda o: np.array([0.0, 0.3], np.float32), town="town2")
    stats = c.collect(tmp_path / "d", frames=30)
    data = uail.load_dataset(tmp_path / "d")
    np.testing.assert_array_equal(data["episodes"][0]["labels"][0], np.array([0.0, 0.3], np.float32))
    assert stats["frames"] == 30


def test_collection_is_deterministic(tmp_path):
    def run(d):
        c = uail.Collector(NoisyPolicy(), gates.Dagger(0.5), town="town2")
        c.collect(d, frames=200, seed=7)
        return uail.load_dataset(d)

    a, b = run(tmp_path / "a"), run(tmp_path / "b")
    assert len(a["episodes"]) == len(b["episodes"])
    for x, y in zip(a["episodes"], b["episodes"]):
        for key in ("observations", "labels", "executed", "expert_in_control"):
            np.testing.assert_array_equal(x[key], y[key])


def test_policy_errors_reach_the_caller_and_keep_the_data(tmp_path):
    class Boom(Exception):
        pass

    n = {"calls": 0}

    def policy(obs):
        n["calls"] += 1
        if n["calls"] > 50:
            raise Boom("policy failed")
        return np.zeros(2, np.float32)

    c = uail.Collector(policy, gates.BehaviorCloning(), town="town2")
    with pytest.raises(Boom, match="policy failed"):
        c.collect(tmp_path / "d", frames=1000)
    data = uail.load_dataset(tmp_path / "d")
    assert sum(len(e["labels"]) for e in data["episodes"]) == 50
    assert data["episodes"][-1]["end"] == "failed"


def test_bad_policy_output_names_the_problem(tmp_path):
    c = uail.Collector(lambda o: np.zeros(3, np.float32), gates.BehaviorCloning(), town="town2")
    with pytest.raises(uail.UailError, match="agent action"):
        c.collect(tmp_path / "a", frames=10)
    c = uail.Collector(lambda o: np.array([np.nan, 0], np.float32), gates.BehaviorCloning(), town="town2")
    with pytest.raises(uail.UailError, match="non-finite|NaN"):
        c.collect(tmp_path / "b", frames=10)
    c = uail.Collector(lambda o: np.zeros(2, np.float32), gates.Uail(), score=scores.PaperScore(), town="town2")
    with pytest.raises(uail.UailError, match="samples"):
        c.collect(tmp_path / "c", frames=10)
    with pytest.raises(uail.UailError, match="score"):
        uail.Collector(lambda o: np.zeros(2, np.float32), gates.Uail(), town="town2").collect(tmp_path / "e", frames=10)
    with pytest.raises(uail.UailError, match="budget"):
        c.collect(tmp_path / "f")
    with pytest.raises(ValueError, match="not a uail environment"):
        uail.Collector(lambda o: o, gates.BehaviorCloning(), env="CartPole-v1")
    with pytest.raises(TypeError, match="unexpected keyword"):
        uail.Collector(lambda o: o, gates.BehaviorCloning(), colour="red")
    c = uail.Collector(lambda o: np.zeros(2, np.float32), gates.BehaviorCloning(), town="town2")
    c.collect(tmp_path / "g", frames=5)
    with pytest.raises(uail.UailError, match="already exists"):
        c.collect(tmp_path / "g", frames=5)
