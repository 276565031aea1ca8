"""The native vector environment against N single environments."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ClosedEnvironmentError
from gymnasium.vector import AutoresetMode

import uail


def make_vec(n, **kwargs):
    return gym.make_vec("uail/Intersections-v0", num_envs=n, vectorization_mode="vector_entry_point", **kwargs)


def test_make_vec_builds_the_native_env():
    venv = make_vec(4, town="town2")
    assert isinstance(venv.unwrapped, uail.DriveVectorEnv)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert venv.num_envs == 4
    assert venv.single_action_space.shape == (2,)
    assert venv.observation_space.shape == (4, len(uail.envs.FEATURE_NAMES))
    obs, info = venv.reset(seed=0)
    assert obs.shape == (4, 28) and obs.dtype == np.float32
    obs, rew, term, trunc, info = venv.step(np.zeros((4, 2), np.float32))
    assert rew.shape == term.shape == trunc.shape == (4,)
    assert term.dtype == bool and info["expert_action"].shape == (4, 2)
    assert info["infractions"].shape == (4, 3)
    venv.close()


def test_vector_equals_n_single_envs_with_next_step_autoreset():
    n, steps, seed = 4, 450, 100
    venv = make_vec(n, town="town2", traffic=8)
    singles = [uail.DriveEnv(town="town2", suite="intersections", traffic=8) for _ in range(n)]
    vobs, vinfo = venv.reset(seed=seed)
    sobs, sinfo = zip(*[e.reset(seed=seed + i) for i, e in enumerate(singles)])
    np.testing.assert_array_equal(vobs, np.stack(sobs))
    rng = np.random.default_rng(0)
    pending = [False] * n
    expert = np.stack([i["expert_action"] for i in sinfo])
    resets = 0
    for t in range(steps):
        # Envs 0 and 1 follow the expert (they reach goals), 2 and 3 drive randomly.
        actions = expert.copy()
        actions[2:] = rng.uniform(-1, 1, size=(n - 2, 2)).astype(np.float32)
        vobs, vrew, vterm, vtrunc, vinfo = venv.step(actions)
        for i, env in enumerate(singles):
            if pending[i]:
                o, info = env.reset()
                r, te, tr = 0.0, False, False
                pending[i] = False
                resets += 1
            else:
                o, r, te, tr, info = env.step(actions[i])
                pending[i] = te or tr
            np.testing.assert_array_equal(vobs[i], o, err_msg=f"env {i} step {t}")
            assert vrew[i] == r and vterm[i] == te and vtrunc[i] == tr, (i, t)
            np.testing.assert_array_equal(vinfo["expert_action"][i], info["expert_action"])
            expert[i] = info["expert_action"]
    assert resets >= 2, "the test must cross episode ends"
    venv.close()


def test_camera_vector_equals_n_single_envs():
    n, steps, seed = 3, 40, 7
    venv = make_vec(n, town="town2", traffic=8, observation="camera")
    singles = [
        uail.DriveEnv(town="town2", suite="intersections", traffic=8, observation="camera") for _ in range(n)
    ]
    vobs, _ = venv.reset(seed=seed)
    sobs = [e.reset(seed=seed + i)[0] for i, e in enumerate(singles)]
    rng = np.random.default_rng(1)
    for t in range(steps + 1):
        assert vobs["image"].shape == (n, 64, 64, 3) and vobs["image"].dtype == np.uint8
        for i in range(n):
            np.testing.assert_array_equal(vobs["image"][i], sobs[i]["image"], err_msg=f"env {i} step {t}")
            np.testing.assert_array_equal(vobs["features"][i], sobs[i]["features"], err_msg=f"env {i} step {t}")
        actions = rng.uniform(-1, 1, size=(n, 2)).astype(np.float32)
        vobs, *_ = venv.step(actions)
        sobs = [e.step(actions[i])[0] for i, e in enumerate(singles)]
    assert vobs["image"].any(), "the camera must see something"
    venv.close()


def test_vector_bad_input_raises():
    venv = make_vec(3, town="town2")
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3, 2\)"):
        venv.step(np.zeros((2, 2), np.float32))
    with pytest.raises(ValueError, match="non-finite"):
        venv.step(np.array([[0, 0], [np.nan, 0], [0, 0]], np.float32))
    with pytest.raises(TypeError, match="dtype"):
        venv.step(np.zeros((3, 2), np.int32))
    venv.step(np.zeros((3, 2), np.float64))
    with pytest.raises(ValueError, match="num_envs"):
        uail.DriveVectorEnv(num_envs=0)
    venv.close()
    with pytest.raises(ClosedEnvironmentError):
        venv.step(np.zeros((3, 2), np.float32))


def test_vector_seeds_are_reproducible():
    a, b = make_vec(2, town="town2"), make_vec(2, town="town2")
    oa, _ = a.reset(seed=5)
    ob, _ = b.reset(seed=5)
    np.testing.assert_array_equal(oa, ob)
    for _ in range(20):
        act = np.full((2, 2), 0.3, np.float32)
        np.testing.assert_array_equal(a.step(act)[0], b.step(act)[0])
