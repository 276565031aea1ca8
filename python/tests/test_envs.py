"""The Gymnasium environments: conformance, determinism, bad input."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ClosedEnvironmentError
from gymnasium.utils.env_checker import check_env

import uail
from uail import _native

IDS = sorted(uail.ENV_IDS.values())


def test_every_bundled_suite_has_an_id():
    assert len(uail.ENV_IDS) == len(_native.suite_names()) + 1
    for env_id in IDS:
        assert env_id in gym.registry
    assert "uail/Intersections-v0" in IDS and "uail/Navigation-v0" in IDS and "uail/Drive-v0" in IDS


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_passes(env_id):
    env = gym.make(env_id, town="town2", render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    env.close()


def test_check_env_passes_with_the_camera():
    env = gym.make("uail/Drive-v0", town="town2", observation="camera", traffic=5)
    check_env(env.unwrapped)
    obs, _ = env.reset(seed=1)
    assert obs["image"].shape == (64, 64, 3) and obs["image"].dtype == np.uint8
    assert obs["features"].shape == (5,) and obs["features"].dtype == np.float32
    env.close()


def test_spaces_step_and_info():
    env = gym.make("uail/Intersections-v0", town="town2", render_mode="rgb_array")
    assert env.observation_space.shape == (len(uail.envs.FEATURE_NAMES),)
    assert env.observation_space.dtype == np.float32
    assert env.action_space.shape == (2,) and env.action_space.dtype == np.float32
    obs, info = env.reset(seed=3)
    assert obs.dtype == np.float32 and obs.shape == env.observation_space.shape
    assert set(info) >= {"command", "expert_action", "seed", "case", "weather"}
    assert info["seed"] == 3 and 0 <= info["case"] < env.unwrapped.num_cases
    obs, reward, terminated, truncated, info = env.step(info["expert_action"])
    assert isinstance(reward, float) and isinstance(terminated, bool) and isinstance(truncated, bool)
    assert set(info) >= {"command", "expert_action", "progress_m", "goal_reached", "infractions"}
    assert info["expert_action"].shape == (2,) and info["expert_action"].dtype == np.float32
    assert info["command"] in (0, 1, 2, 3)
    assert isinstance(info["infractions"], tuple)
    frame = env.render()
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8 and frame.std() > 0
    env.close()


def test_expert_reaches_the_goal_and_events_are_reported():
    env = gym.make("uail/Intersections-v0", town="town2", traffic=0)
    obs, info = env.reset(seed=5)
    progress, goal = 0.0, False
    for _ in range(2000):
        obs, r, term, trunc, info = env.step(info["expert_action"])
        progress += info["progress_m"]
        goal = goal or info["goal_reached"]
        if term or trunc:
            break
    assert goal and term and progress > 20.0


def test_infractions_are_reported_by_kind():
    env = gym.make("uail/Drive-v0", town="town2", traffic=0)
    env.reset(seed=2)
    kinds = set()
    for _ in range(300):
        _, _, term, trunc, info = env.step(np.array([1.0, 1.0], np.float32))
        kinds.update(info["infractions"])
        if term or trunc:
            break
    assert kinds and kinds <= {"collision", "offroad", "opposite_lane"}


def rollout(env, seed, steps):
    obs, info = env.reset(seed=seed)
    poses, observations = [env.unwrapped.pose()], [obs]
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(info["expert_action"])
        poses.append(env.unwrapped.pose())
        observations.append(obs)
        if term or trunc:
            break
    return np.array(poses), np.array(observations)


def test_same_seed_same_trajectory():
    env = gym.make("uail/Drive-v0", town="town2", traffic=10)
    p1, o1 = rollout(env, 42, 150)
    p2, o2 = rollout(env, 42, 150)
    p3, _ = rollout(env, 43, 150)
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(o1, o2)
    assert p1.shape != p3.shape or not np.array_equal(p1, p3)


def test_python_trajectory_equals_the_rust_rollout():
    env = gym.make("uail/Drive-v0", town="town2", traffic=10)
    for seed in (1, 2):
        poses, _ = rollout(env, seed, 120)
        rust_poses, rust_actions = _native.rust_expert_rollouts("town2", 10, [seed], 120)[0]
        np.testing.assert_array_equal(poses, np.array(rust_poses))
        assert len(rust_actions) == len(poses) - 1


@pytest.mark.parametrize("difficulty", ["paper", "hard"])
def test_difficulty_presets_match_the_rust_rollout(difficulty):
    env = gym.make("uail/Drive-v0", town="town2", traffic=10, difficulty=difficulty)
    easy = gym.make("uail/Drive-v0", town="town2", traffic=10)
    poses, observations = rollout(env, 3, 120)
    rust_poses, _ = _native.rust_expert_rollouts("town2", 10, [3], 120, difficulty)[0]
    np.testing.assert_array_equal(poses, np.array(rust_poses))
    # The preset is in force: feature noise makes the observations differ from easy's.
    _, easy_observations = rollout(easy, 3, 120)
    n = min(len(observations), len(easy_observations))
    assert not np.array_equal(observations[:n], easy_observations[:n])


def test_unknown_difficulty_is_refused():
    with pytest.raises(ValueError, match="difficulty"):
        gym.make("uail/Drive-v0", difficulty="extreme")
    with pytest.raises(ValueError, match="difficulty"):
        gym.make_vec("uail/Intersections-v0", num_envs=2, vectorization_mode="vector_entry_point", difficulty="Paper!")


def test_reset_without_seed_continues_the_sequence():
    a = gym.make("uail/Drive-v0", town="town2", traffic=0)
    b = gym.make("uail/Drive-v0", town="town2", traffic=0)
    a.reset(seed=9)
    b.reset(seed=9)
    oa, ia = a.reset()
    ob, ib = b.reset()
    np.testing.assert_array_equal(oa, ob)
    assert ia["seed"] == ib["seed"] == _native.derive_seed(9, 1)


def test_options_choose_case_and_weather():
    env = gym.make("uail/Intersections-v0", town="town2")
    _, info = env.reset(seed=1, options={"case": 2, "weather": "heavy_rain_noon"})
    assert info["case"] == 2 and info["weather"] == "heavy_rain_noon"
    with pytest.raises(ValueError, match="case"):
        env.reset(seed=1, options={"case": 10_000})
    with pytest.raises(ValueError, match="weather"):
        env.reset(seed=1, options={"weather": "snow"})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(seed=1, options={"difficulty": 3})


@pytest.mark.parametrize(
    "action, error, match",
    [
        (np.zeros(3, np.float32), ValueError, r"shape \(2,\)"),
        (np.zeros((1, 2), np.float32), ValueError, r"shape \(2,\)"),
        (np.array([0, 1], np.int64), TypeError, "dtype int64"),
        (np.array([True, False]), TypeError, "dtype bool"),
        (np.array([np.nan, 0.0], np.float32), ValueError, "non-finite"),
        (np.array([0.0, np.inf]), ValueError, "non-finite"),
        ("left", TypeError, "numpy float array"),
        (None, TypeError, "numpy float array"),
    ],
)
def test_bad_actions_raise(action, error, match):
    env = uail.DriveEnv(town="town2")
    env.reset(seed=0)
    with pytest.raises(error, match=match):
        env.step(action)
    # The environment is still usable.
    env.step(np.zeros(2, np.float32))


def test_lists_and_float64_actions_are_accepted():
    env = uail.DriveEnv(town="town2")
    env.reset(seed=0)
    env.step([0.0, 0.5])
    env.step(np.array([0.0, 0.5]))


def test_unknown_ids_and_keywords_raise():
    with pytest.raises(gym.error.Error):
        gym.make("uail/Nowhere-v0")
    with pytest.raises(TypeError, match="colour"):
        gym.make("uail/Drive-v0", colour="red")
    with pytest.raises(uail.UailError, match="suite"):
        gym.make("uail/Drive-v0", suite="loop")
    with pytest.raises(uail.UailError, match="weather"):
        gym.make("uail/Drive-v0", weather="snow")
    with pytest.raises(uail.UailError, match="observation"):
        gym.make("uail/Drive-v0", observation="lidar")
    with pytest.raises(uail.UailError, match="`traffic` = 1000"):
        gym.make("uail/Drive-v0", traffic=1000)
    with pytest.raises(ValueError, match="traffic"):
        gym.make("uail/Drive-v0", traffic=-1)
    with pytest.raises(OSError, match="nowhere.json"):
        gym.make("uail/Drive-v0", town="/nowhere.json")
    with pytest.raises(ValueError, match="render_mode"):
        uail.DriveEnv(render_mode="human")


def test_closed_env_raises():
    env = gym.make("uail/Drive-v0", town="town2")
    env.reset(seed=0)
    env.close()
    with pytest.raises(ClosedEnvironmentError):
        env.step(np.zeros(2, np.float32))
    with pytest.raises(ClosedEnvironmentError):
        env.reset(seed=0)


def test_step_after_the_end_raises():
    env = uail.DriveEnv(town="town2", traffic=0)
    env.reset(seed=2)
    for _ in range(5000):
        _, _, term, trunc, _ = env.step(np.array([1.0, 1.0], np.float32))
        if term or trunc:
            break
    assert term or trunc
    with pytest.raises(uail.UailError, match="reset"):
        env.step(np.zeros(2, np.float32))
