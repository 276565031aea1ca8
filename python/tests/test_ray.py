"""Sharded collection: merged shards equal one process, locally and on Ray."""

import numpy as np
import pytest

import uail
import uail.ray
from uail import gates, scores, shards

from test_collector import NoisyPolicy


def collector():
    return uail.Collector(NoisyPolicy(), gates.Uail(eta=1.0, window=5), score=scores.PaperScore(), town="town2", traffic=5)


def assert_same(a, b):
    assert [e["id"] for e in a["episodes"]] == [e["id"] for e in b["episodes"]]
    for x, y in zip(a["episodes"], b["episodes"]):
        assert x["seed"] == y["seed"] and x["visited"] == y["visited"]
        for key in ("observations", "labels", "executed", "expert_in_control", "uncertainty", "steps"):
            np.testing.assert_array_equal(x[key], y[key])
    pa, pb = a["progress"], b["progress"]
    assert len(pa) == len(pb) == 1
    for key in ("episodes", "frames", "labels", "expert_frames", "agent_frames", "switches", "infractions"):
        assert pa[0][key] == pb[0][key], key
    assert pa[0]["distance_m"] == pytest.approx(pb[0]["distance_m"], rel=1e-9)


EPISODES = 5


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    d = tmp_path_factory.mktemp("single") / "d"
    collector().collect(d, episodes=EPISODES, seed=4, max_episode_steps=60)
    return uail.load_dataset(d)


def test_plan_covers_every_episode_once():
    assert shards.plan(10, 3) == [(0, 4), (4, 3), (7, 3)]
    assert shards.plan(2, 5) == [(0, 1), (1, 1)]
    with pytest.raises(ValueError):
        shards.plan(0, 2)


def test_shards_merge_to_the_single_run(tmp_path, single):
    for i in range(3):
        shards.run_shard(collector(), tmp_path, index=i, count=3, episodes=EPISODES, seed=4, max_episode_steps=60)
    shards.merge(tmp_path, count=3, episodes=EPISODES)
    assert_same(uail.load_dataset(tmp_path / "merged"), single)


def test_ray_collect_equals_the_single_run(tmp_path, single):
    ray = pytest.importorskip("ray")
    ray.init(
        num_cpus=2,
        include_dashboard=False,
        _node_ip_address="127.0.0.1",
        log_to_driver=False,
        configure_logging=False,
        runtime_env={"env_vars": {"PYTHONPATH": __import__("os").path.dirname(__file__)}},
    )
    try:
        out = uail.ray.collect(collector(), tmp_path, episodes=EPISODES, shards=3, seed=4, max_episode_steps=60)
    finally:
        ray.shutdown()
    assert len(out["shards"]) == 3
    assert_same(uail.load_dataset(out["dataset"]), single)
