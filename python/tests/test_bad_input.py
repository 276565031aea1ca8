"""Hostile and out-of-range input from Python: clear exceptions naming the
parameter, never a crash, never a silent coercion or a wrong result (the
reviewer's defects D1-D12)."""

import ast
import copy
import inspect
import math
import os
import re
import threading

import numpy as np
import pytest

import uail
import uail.shards
from uail import _native, gates, scores

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
RNG = np.random.default_rng(0)
OBS = RNG.normal(size=(120, 28)).astype(np.float32)
LABELS = RNG.uniform(-1, 1, (120, 2)).astype(np.float32)


def zero_policy(obs):
    return np.zeros(2, np.float32)


def sampler(obs):
    return np.random.default_rng(1).normal(0, 0.1, (10, 2)).astype(np.float32)


# D1: sizes beyond the crate's limits are errors, not an allocation abort.


def test_huge_windows_are_errors_naming_the_window():
    with pytest.raises(uail.UailError, match="`window`"):
        gates.Uail(eta=2.0, window=2**40)
    with pytest.raises(uail.UailError, match="`window`"):
        scores.WindowedSum(2**40)
    # Beyond 64 bits: still named, not a bare OverflowError.
    with pytest.raises(uail.UailError, match="`window`"):
        gates.Uail(window=2**70)
    with pytest.raises(ValueError, match="window"):
        scores.WindowedSum(2**70)
    with pytest.raises(TypeError, match="window"):
        scores.WindowedSum(2.5)


# D2: prepare_round checks the policy's output before a gate learns from it.


@pytest.mark.parametrize("make", [gates.SafeDagger, gates.LazyDagger, gates.ThriftyDagger])
def test_prepare_round_refuses_a_nan_policy(make):
    gate = make()
    nan_policy = lambda o: np.array([np.nan, np.nan], np.float32)  # noqa: E731
    with pytest.raises(uail.UailError, match="policy action holds a non-finite value NaN"):
        gate.prepare_round(OBS, LABELS, nan_policy, sampler=sampler, score=scores.PaperScore(), round=1)


def test_prepare_round_refuses_actions_and_samples_of_another_length():
    with pytest.raises(uail.UailError, match=r"policy action must have shape \(2,\)"):
        gates.ThriftyDagger().prepare_round(
            OBS, LABELS, lambda o: np.zeros(5, np.float32), sampler=sampler, score=scores.PaperScore()
        )
    with pytest.raises(uail.UailError, match=r"samples must have shape \(N, 2\)"):
        gates.ThriftyDagger().prepare_round(
            OBS, LABELS, zero_policy, sampler=lambda o: np.zeros((4, 3), np.float32), score=scores.PaperScore()
        )
    with pytest.raises(TypeError, match="policy must be callable"):
        gates.SafeDagger().prepare_round(OBS, LABELS, "not a policy")


# D3: a reset that raises changes nothing.


def test_a_failed_reset_keeps_the_seed_sequence():
    a, b = uail.DriveEnv(suite="intersections"), uail.DriveEnv(suite="intersections")
    a.reset(seed=5)
    b.reset(seed=5)
    with pytest.raises(uail.UailError, match="case"):
        b.reset(options={"case": 10**6})
    with pytest.raises(uail.UailError, match="case"):
        b.reset(seed=99, options={"case": 10**6})
    _, ia = a.reset()
    _, ib = b.reset()
    assert ia["seed"] == ib["seed"] == _native.derive_seed(5, 1)


def test_a_failed_reset_keeps_np_random_and_the_episode():
    env = uail.DriveEnv(suite="intersections", town="town2")
    env.reset(seed=5)
    env.step(np.array([0.0, 0.5], np.float32))
    state = env.np_random.bit_generator.state
    pose = env.pose()
    for bad in ({"case": 10**6}, {"case": -1}, {"weather": 3}, {"weather": "snow"}):
        with pytest.raises((ValueError, TypeError)):
            env.reset(seed=99, options=bad)
    assert env.np_random.bit_generator.state == state
    assert env.pose() == pose
    env.step(np.array([0.0, 0.5], np.float32))  # the episode goes on


# D4: NaN and infinite parameters.


@pytest.mark.parametrize(
    "make, name",
    [
        (lambda: gates.Uail(eta=float("nan")), "eta"),
        (lambda: gates.Dagger(float("nan")), "beta"),
        (lambda: gates.SafeDagger(tau=float("nan")), "tau"),
        (lambda: gates.HgDagger(takeover_margin=np.float32("nan")), "takeover_margin"),
        (lambda: gates.Dart("heading", max_deviation_deg=float("nan")), "heading.max_deviation_deg"),
        (lambda: scores.PaperScore(binning={"low": -1.0, "high": float("nan"), "width": 0.1}), "binning.high"),
    ],
)
def test_nan_parameters_are_refused_naming_them(make, name):
    with pytest.raises(uail.UailError, match=f"`{name}` = nan"):
        make()


def test_infinite_parameters_reach_the_crate():
    # The crate's "never hands over".
    gate = gates.Uail(eta=float("inf"), window=2)
    gate.begin_episode(0)
    s = np.array([[-1.0, -1.0], [1.0, 1.0]], np.float32)
    for _ in range(5):
        d = gate.decide(np.zeros(2, np.float32), np.ones(2, np.float32), samples=s, score=1e300)
        assert d.controller == "agent"
    with pytest.raises(uail.UailError, match="`tau` = inf"):
        gates.SafeDagger(tau=float("inf"))
    with pytest.raises(uail.UailError, match=r"`lambda` \(keyword `lambda_`\) = inf"):
        scores.PaperScore(lambda_=float("inf"))


def test_nan_metadata_is_refused_naming_the_entry(tmp_path):
    c = uail.Collector(zero_policy, gates.BehaviorCloning(), town="town2")
    with pytest.raises(ValueError, match=r"metadata\['run'\]\['x'\] = nan"):
        c.collect(tmp_path / "d", frames=5, metadata={"run": {"x": float("nan")}})
    assert not (tmp_path / "d").exists()


# D5: out-of-range integers name their parameter.


def test_out_of_range_reset_arguments_name_the_argument():
    env = uail.DriveEnv(suite="intersections", town="town2")
    with pytest.raises(ValueError, match=r"seed must lie in \[0, 2\*\*64 - 1\]"):
        env.reset(seed=2**64)
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=-1)
    with pytest.raises(TypeError, match="seed must be an int"):
        env.reset(seed=1.5)
    _, info = env.reset(seed=2**64 - 1)
    assert info["seed"] == 2**64 - 1
    with pytest.raises(ValueError, match=r"options\['case'\]"):
        env.reset(seed=1, options={"case": -1})
    with pytest.raises(TypeError, match=r"options\['case'\]"):
        env.reset(seed=1, options={"case": 1.0})
    with pytest.raises(TypeError, match=r"options\['weather'\]"):
        env.reset(seed=1, options={"weather": 3})


def test_out_of_range_gate_arguments_name_the_argument():
    g = gates.Uail()
    s = np.zeros((2, 2), np.float32)
    with pytest.raises(ValueError, match="command"):
        g.decide([0.0, 0.0], [0.0, 0.0], command=-1, samples=s, score=0.0)
    with pytest.raises(ValueError, match="command"):
        g.decide([0.0, 0.0], [0.0, 0.0], command=256, samples=s, score=0.0)
    with pytest.raises(ValueError, match="step"):
        g.decide([0.0, 0.0], [0.0, 0.0], step=-1, samples=s, score=0.0)
    with pytest.raises(ValueError, match="seed"):
        g.begin_episode(2**64)
    with pytest.raises(ValueError, match="seed"):
        gates.SafeDagger().prepare_round(OBS, LABELS, zero_policy, seed=-1)
    with pytest.raises(ValueError, match="round"):
        uail.Collector(zero_policy, gates.BehaviorCloning(), town="town2").collect("/nonexistent/x", frames=5, round=-1)


def test_vector_seeds_wrap_around_2_to_the_64():
    venv = uail.DriveVectorEnv(num_envs=4, town="town2")
    obs, info = venv.reset(seed=2**64 - 2)
    assert list(info["seed"]) == [2**64 - 2, 2**64 - 1, 0, 1]
    single = uail.DriveEnv(town="town2")
    o, _ = single.reset(seed=0)
    np.testing.assert_array_equal(obs[2], o)
    with pytest.raises(ValueError, match="seed"):
        venv.reset(seed=2**64)
    with pytest.raises(ValueError, match=r"seed\[1\]"):
        venv.reset(seed=[0, -1, 2, 3])
    with pytest.raises(TypeError, match="seed"):
        venv.reset(seed=1.5)


def test_traffic_errors_name_traffic():
    with pytest.raises(uail.UailError, match="`traffic` = 100"):
        uail.DriveEnv(traffic=100)
    with pytest.raises(uail.UailError, match="`traffic`"):
        uail.DriveVectorEnv(num_envs=2, traffic=63)


def test_a_finite_action_beyond_float32_is_not_called_non_finite():
    env = uail.DriveEnv(town="town2")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="1e300 at flat index 0, beyond float32"):
        env.step(np.array([1e300, 0.0]))
    with pytest.raises(ValueError, match="beyond float32"):
        env.step([0.0, -1e300])
    venv = uail.DriveVectorEnv(num_envs=2, town="town2")
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="beyond float32"):
        venv.step(np.array([[0.0, 0.0], [1e300, 0.0]]))


# D6: no silent coercions.


def test_no_silent_coercions_of_parameters():
    with pytest.raises(uail.UailError, match="`window`: invalid type: floating point `2.7`"):
        gates.Uail(eta=2.0, window=2.7)
    with pytest.raises(uail.UailError, match="`label_all`"):
        gates.EnsembleDagger(label_all="no")
    with pytest.raises(TypeError, match="collision_terminates must be a bool"):
        uail.DriveEnv(collision_terminates="no")
    with pytest.raises(TypeError, match="weather must be a str"):
        uail.DriveEnv(weather=3)
    assert uail.DriveEnv(collision_terminates=np.bool_(True))._spec["collision_terminates"] is True
    # numpy scalars are numbers like Python's
    assert gates.Uail(eta=np.float32(0.5), window=np.int64(3))._native.name == "uail"


@pytest.mark.parametrize(
    "params, name",
    [
        (dict(beta=0.3, schedule="linear", rounds=5), "beta"),
        (dict(agent_share=0.3, schedule="exponential", p=0.5), "agent_share"),
        (dict(schedule="linear", rounds=5, p=0.5), "p"),
        (dict(beta=0.3, rounds=5), "rounds"),
    ],
)
def test_dagger_refuses_parameters_its_schedule_ignores(params, name):
    with pytest.raises(uail.UailError, match=f"`{name}` does not apply"):
        gates.Dagger(**params)


def test_begin_episode_refuses_a_float_seed():
    with pytest.raises(TypeError, match="seed must be an int, got float 1.7"):
        gates.Uail().begin_episode(1.7)
    gates.Uail().begin_episode(np.uint64(2**64 - 1))


def test_observe_checks_its_input():
    g = gates.ThriftyDagger()
    with pytest.raises(ValueError, match="executed holds a non-finite"):
        g.observe(np.array([np.nan, 0.0], np.float32))
    with pytest.raises(ValueError, match="progress_m"):
        g.observe(np.zeros(2, np.float32), progress_m=float("nan"))
    with pytest.raises(ValueError, match="progress_m"):
        g.observe(np.zeros(2, np.float32), progress_m=-1.0)
    with pytest.raises(TypeError, match="infractions must be a sequence"):
        g.observe(np.zeros(2, np.float32), infractions="collision")
    with pytest.raises(TypeError, match="terminated must be a bool"):
        g.observe(np.zeros(2, np.float32), terminated="yes")
    d = gates.Dagger(1.0)
    d.begin_episode(0)
    with pytest.raises(ValueError, match="call decide first"):
        d.observe(np.zeros(3, np.float32))
    d.decide(np.zeros(2, np.float32), np.zeros(2, np.float32))
    with pytest.raises(ValueError, match=r"executed must have shape \(2,\)"):
        d.observe(np.zeros(3, np.float32))
    d.observe(np.zeros(2, np.float32), infractions=("collision",), progress_m=0.5)


def _decisions(gate, n=40):
    out = []
    for i in range(n):
        s = sampler(None) * (1 + i % 3)
        d = gate.decide(np.zeros(2, np.float32), LABELS[i], observation=OBS[i], samples=s, score=float(i % 5) / 4)
        out.append(d.controller)
    return out


@pytest.mark.parametrize("make", [gates.SafeDagger, gates.LazyDagger, lambda: gates.Uail(eta=1.0, window=3)])
def test_deepcopy_keeps_the_prepared_and_episode_state(make):
    gate = make()
    gate.prepare_round(OBS, LABELS, lambda o: np.clip(o[:2], -1, 1), seed=3)
    gate.begin_episode(7)
    _decisions(gate, 5)
    for clone in (copy.deepcopy(gate), copy.copy(gate)):
        assert type(clone) is type(gate) and clone._native is not gate._native
        original = copy.deepcopy(gate)
        assert _decisions(clone) == _decisions(original)


def test_deepcopy_of_a_gate_the_crate_cannot_copy_raises_once_it_has_state():
    gate = gates.ThriftyDagger()
    assert repr(copy.deepcopy(gate)) == repr(gate)  # fresh: a copy by parameters
    gate.prepare_round(OBS, LABELS, zero_policy, sampler=sampler, score=scores.PaperScore())
    with pytest.raises(TypeError, match="cannot copy this ThriftyDagger"):
        copy.deepcopy(gate)


# D7: every HG-DAgger field is reachable.


def test_hg_dagger_takes_every_config_field():
    g = gates.HgDagger(learn_threshold=False)
    assert not g.uses_uncertainty
    g.begin_episode(0)
    assert g.decide(np.zeros(2, np.float32), np.ones(2, np.float32)).controller == "expert"
    assert gates.HgDagger().uses_uncertainty
    assert gates.HgDagger(threshold_tail=0.5).uses_uncertainty
    with pytest.raises(uail.UailError, match="`threshold_tail`"):
        gates.HgDagger(threshold_tail=0.0)
    assert ":class:`HgDagger`" in gates.__doc__.split("::")[0]


# D8: the shards example is a valid call.


def test_the_shards_docstring_example_binds_to_merge():
    calls = re.findall(r"uail\.shards\.merge\((.*)\)", uail.shards.__doc__)
    assert calls
    signature = inspect.signature(uail.shards.merge)
    for call in calls:
        tree = ast.parse(f"f({call})").body[0].value
        signature.bind(*[None for _ in tree.args], **{k.arg: None for k in tree.keywords})


# D9: what an exception in the policy leaves on disk, as documented.


def test_an_interrupted_episode_is_kept_as_documented(tmp_path):
    n = [0]

    def policy(obs):
        n[0] += 1
        if n[0] == 150:
            raise RuntimeError("boom")
        return np.zeros(2, np.float32)

    c = uail.Collector(policy, gates.Dagger(0.0), town="town2", traffic=0)
    with pytest.raises(RuntimeError, match="boom"):
        c.collect(tmp_path / "d", frames=1000, max_episode_steps=100)
    data = uail.load_dataset(tmp_path / "d")
    assert [len(e["steps"]) for e in data["episodes"]] == [100, 49]
    assert data["progress"][0]["episodes"] == 2
    assert "episode in flight" in " ".join(uail.collector.__doc__.split())
    docs = open(os.path.join(ROOT, "docs", "PYTHON.md")).read()
    assert "episode in flight" in " ".join(docs.split())


# D10: out-of-space actions are stored as executed (clipped).


def test_out_of_range_actions_are_stored_as_executed(tmp_path):
    c = uail.Collector(
        zero_policy, gates.BehaviorCloning(), expert=lambda o: np.array([5.0, -5.0], np.float32), town="town2"
    )
    c.collect(tmp_path / "a", frames=10)
    e = uail.load_dataset(tmp_path / "a")["episodes"][0]
    np.testing.assert_array_equal(e["labels"], np.tile([1.0, -1.0], (10, 1)))
    np.testing.assert_array_equal(e["executed"], e["labels"])
    # The agent driving (β = 0: DAgger labels every frame).
    c = uail.Collector(lambda o: np.array([-3.0, 2.0], np.float32), gates.Dagger(0.0), town="town2")
    c.collect(tmp_path / "b", frames=10)
    e = uail.load_dataset(tmp_path / "b")["episodes"][0]
    assert not e["expert_in_control"].any()
    np.testing.assert_array_equal(e["executed"], np.tile([-1.0, 1.0], (10, 1)))


# D11: the policy's return value, and threads.


def test_a_tuple_of_two_numbers_is_an_action(tmp_path):
    c = uail.Collector(lambda o: (0.0, 0.5), gates.Dagger(0.0), town="town2")
    c.collect(tmp_path / "a", frames=5)
    e = uail.load_dataset(tmp_path / "a")["episodes"][0]
    np.testing.assert_array_equal(e["executed"], np.tile([0.0, 0.5], (5, 1)))


def test_a_2d_action_is_refused_inside_action_samples(tmp_path):
    policy = lambda o: (np.zeros((1, 2), np.float32), np.zeros((4, 2), np.float32))  # noqa: E731
    with pytest.raises(uail.UailError, match=r"1-D, got shape \[1, 2\]"):
        uail.Collector(policy, gates.BehaviorCloning(), town="town2").collect(tmp_path / "b", frames=5)
    policy = lambda o: (np.zeros(2, np.float32), np.zeros((4, 3), np.float32))  # noqa: E731
    with pytest.raises(uail.UailError, match=r"samples must have shape \(N, 2\)"):
        uail.Collector(policy, gates.BehaviorCloning(), town="town2").collect(tmp_path / "c", frames=5)


def test_one_vector_env_from_two_threads_says_so():
    venv = uail.DriveVectorEnv(num_envs=16, town="town2")
    venv.reset(seed=0)
    errors = []
    stop = threading.Event()

    def worker():
        for _ in range(300):
            if stop.is_set():
                return
            try:
                venv.step(np.zeros((16, 2), np.float32))
            except RuntimeError as e:
                errors.append(str(e))
                stop.set()

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors, "no two steps overlapped"
    assert all("another thread" in e for e in errors), set(errors)


def test_a_gate_used_inside_its_own_prepare_round_says_so():
    gate = gates.SafeDagger()

    def policy(obs):
        gate.decide(np.zeros(2, np.float32), np.zeros(2, np.float32), observation=obs)
        return np.zeros(2, np.float32)

    with pytest.raises(RuntimeError, match="gate is already in use"):
        gate.prepare_round(OBS, LABELS, policy)


# D12: docs and repr.


def test_paper_score_repr_is_valid_python():
    s = scores.PaperScore(lambda_=3.0, alpha=0.5)
    assert repr(s) == "PaperScore(lambda_=3.0, alpha=0.5)"
    again = eval(repr(s), {"PaperScore": scores.PaperScore})
    x = RNG.normal(0, 0.3, (20, 2)).astype(np.float32)
    assert again.score(x) == s.score(x) != scores.PaperScore().score(x)
    assert repr(gates.Dart("heading", period=4)) == "Dart('heading', period=4)"


def test_every_id_and_suite_is_documented():
    docs = open(os.path.join(ROOT, "docs", "PYTHON.md")).read()
    for env_id in uail.ENV_IDS.values():
        assert f"`{env_id}`" in docs, env_id
    for suite in uail.envs.SUITES:
        assert f"``{suite}``" in uail.DriveEnv.__doc__, suite


def test_lane_keeping_drives_under_the_suites_gusts():
    # Without disturbances the same case and actions give the same path for
    # any seed; the lane-keeping suite's gusts are drawn from the seed.
    def run(suite, seed):
        env = uail.DriveEnv(suite=suite, town="town2")
        env.reset(seed=seed, options={"case": 0, "weather": "clear_noon"})
        for _ in range(40):
            env.step(np.array([0.0, 0.3], np.float32))
        return env.pose()

    assert run("straight", 1) == run("straight", 2)
    assert run("lane_keeping", 1) != run("lane_keeping", 2)


# The stubs of the native module stay true.


def test_native_stubs_match_the_module():
    tree = ast.parse(open(os.path.join(os.path.dirname(uail.__file__), "_native.pyi")).read())
    stubs = {}
    for node in tree.body:
        if isinstance(node, ast.FunctionDef):
            stubs[node.name] = node
        if isinstance(node, ast.ClassDef):
            stubs[node.name] = node
            for n in node.body:
                if isinstance(n, ast.FunctionDef):
                    stubs[f"{node.name}.{n.name}"] = n
                if isinstance(n, ast.AnnAssign):
                    stubs[f"{node.name}.{n.target.id}"] = n
    for name in dir(_native):
        obj = getattr(_native, name)
        if name.startswith("_") or inspect.ismodule(obj):
            continue
        assert name in stubs, f"{name} is not in _native.pyi"
        if inspect.isclass(obj) and obj.__module__.startswith("uail") and not issubclass(obj, Exception):
            for m in vars(obj):
                if m.startswith("__") and m not in ("__len__",):
                    continue
                assert f"{name}.{m}" in stubs, f"{name}.{m} is not in _native.pyi"
            try:
                runtime = list(inspect.signature(obj).parameters)
            except (TypeError, ValueError):
                continue
            init = stubs.get(f"{name}.__init__")
            assert init is not None and [a.arg for a in init.args.args[1:]] == runtime, name
        elif callable(obj) and not inspect.isclass(obj):
            try:
                runtime = inspect.signature(obj).parameters
            except (TypeError, ValueError):
                continue
            stub = stubs[name]
            names = [a.arg for a in stub.args.args + stub.args.kwonlyargs]
            assert names == list(runtime), name


def test_a_samplers_samples_must_be_of_2d_actions(tmp_path):
    c = uail.Collector(
        zero_policy,
        gates.Uail(eta=1.0),
        sampler=lambda o: np.zeros((4, 3), np.float32),
        score=scores.PaperScore(),
        town="town2",
    )
    with pytest.raises(uail.UailError, match=r"samples must have shape \(N, 2\)"):
        c.collect(tmp_path / "d", frames=5)


def test_renamed_score_parameters_are_named_by_their_keyword():
    with pytest.raises(uail.UailError, match="`lambda` \\(keyword `lambda_`\\) = nan"):
        scores.PaperScore(lambda_=float("nan"))


class ResetFails:
    def __init__(self):
        self.calls = 0

    def reset(self, seed):
        raise KeyError("reset failed")

    def __call__(self, obs):
        self.calls += 1
        return np.zeros(2, np.float32)


def test_a_raising_reset_stops_the_collection_at_once(tmp_path):
    policy = ResetFails()
    c = uail.Collector(policy, gates.BehaviorCloning(), town="town2")
    with pytest.raises(KeyError, match="reset failed"):
        c.collect(tmp_path / "p", frames=500)
    assert policy.calls == 0
    expert = ResetFails()
    c = uail.Collector(zero_policy, gates.BehaviorCloning(), expert=lambda o, info: expert(o), town="town2")
    c.expert.reset = expert.reset
    with pytest.raises(KeyError, match="reset failed"):
        c.collect(tmp_path / "e", frames=500)
    assert expert.calls == 0


def test_num_envs_is_bounded_and_named():
    with pytest.raises(ValueError, match=r"num_envs must lie in \[1, 65536\]"):
        uail.DriveVectorEnv(num_envs=2**70)
    with pytest.raises(ValueError, match="num_envs"):
        uail.DriveVectorEnv(num_envs=10**7)
    with pytest.raises(uail.UailError, match="num_envs"):
        _native.VecCore('{"town": "town2"}', 10**7)


def test_reprs_of_infinite_parameters_are_valid_python():
    g = gates.Uail(eta=float("inf"), window=3)
    assert repr(g) == "Uail(eta=float('inf'), window=3)"
    again = eval(repr(g), {"Uail": gates.Uail})
    assert again._params == g._params
