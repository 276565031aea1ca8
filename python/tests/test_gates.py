"""Gates and scores from Python against the Rust library's decisions.

`data/gates.json` is written and checked by the Rust test
`tests/it/python_fixtures.rs` straight through the library; here the same
inputs go through `uail.gates` / `uail.scores` and must give the same scores
and decisions, frame for frame.
"""

import json
import os
import pickle

import numpy as np
import pytest

import uail
from uail import gates, scores

FIXTURE = json.load(open(os.path.join(os.path.dirname(__file__), "data", "gates.json")))

KINDS = {
    "bc": gates.BehaviorCloning,
    "uail": gates.Uail,
    "dagger": gates.Dagger,
    "safe_dagger": gates.SafeDagger,
    "hg_dagger": gates.HgDagger,
    "ensemble_dagger": gates.EnsembleDagger,
    "lazy_dagger": gates.LazyDagger,
    "thrifty_dagger": gates.ThriftyDagger,
}


def build(case):
    if case["gate"] == "dart":
        ((noise, params),) = case["params"].items()
        return gates.Dart(noise, **params)
    return KINDS[case["gate"]](**case["params"])


def policy(obs):
    obs = np.asarray(obs, np.float32)
    return np.array([0.5, -0.5], np.float32) * obs[:2]


OFFSETS = np.array(FIXTURE["prepare"]["offsets"], np.float32)


def sampler(obs):
    return np.asarray(obs, np.float32)[:2] + OFFSETS


def test_scores_equal_the_rust_scores():
    score = scores.PaperScore()
    previous = None
    for frame in FIXTURE["frames"]:
        s = np.array(frame["samples"], np.float32)
        # Equal up to the last bits: the extension and the test binary are two
        # builds of the library (different dependency features).
        assert score.score(s, previous) == pytest.approx(frame["score"], rel=1e-12, abs=1e-12)
        previous = s


@pytest.mark.parametrize("index", range(len(FIXTURE["cases"])))
def test_gate_decisions_equal_the_rust_gates(index):
    case = FIXTURE["cases"][index]
    gate = build(case)
    if case["prepare"]:
        p = FIXTURE["prepare"]
        gate.prepare_round(
            np.array(p["observations"], np.float32),
            np.array(p["labels"], np.float32),
            policy,
            sampler=sampler,
            score=scores.PaperScore(),
            seed=p["seed"],
        )
    gate.begin_episode(FIXTURE["seed"])
    frames = FIXTURE["frames"]
    for t, (frame, expected) in enumerate(zip(frames, case["decisions"])):
        agent = np.array(frame["agent"], np.float32)
        expert = np.array(frame["expert"], np.float32)
        d = gate.decide(
            agent,
            expert,
            observation=np.array(frame["features"], np.float32),
            command=frame["command"],
            samples=np.array(frame["samples"], np.float32),
            score=frame["score"],
        )
        assert d.controller == expected["controller"], (case["gate"], t)
        assert d.label == expected["label"], (case["gate"], t)
        if expected["perturbation"] is None:
            assert d.perturbation is None
        else:
            np.testing.assert_array_equal(d.perturbation, np.array(expected["perturbation"], np.float32))
        gate.observe(d.executed(agent, expert), truncated=t + 1 == len(frames))


def test_gates_pickle_by_parameters():
    for gate in [gates.Uail(eta=0.1, window=3), gates.Dagger(0.7), gates.Dart("heading", period=4), gates.HgDagger()]:
        copy = pickle.loads(pickle.dumps(gate))
        assert type(copy) is type(gate) and repr(copy) == repr(gate) and copy.name == gate.name
    s = pickle.loads(pickle.dumps(scores.PaperScore(lambda_=5.0)))
    assert repr(s) == "PaperScore(lambda_=5.0)"


def test_windowed_sum():
    w = scores.WindowedSum(3)
    assert [w.push(x) for x in (1.0, 2.0, 3.0, 4.0)] == [1.0, 3.0, 6.0, 9.0]
    assert len(w) == 3
    w.clear()
    assert w.sum() == 0.0


def test_other_scores():
    s = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 1.0], [1.0, 1.0]], np.float32)
    assert scores.SampleVariance().score(s) == pytest.approx(1.0 / 3.0)
    assert scores.ControlDeviation(0).score(s) > 0
    assert scores.EnsembleDisagreement().score(s) > 0


def test_bad_gate_and_score_input_raises():
    with pytest.raises(uail.UailError, match="eta"):
        gates.Uail(eta=-1.0)
    with pytest.raises(uail.UailError, match="unknown field"):
        gates.LazyDagger(margin=1.0)
    with pytest.raises(ValueError, match="noise"):
        gates.Dart("pink")
    with pytest.raises(uail.UailError, match="agent_share"):
        gates.Dagger(agent_share=1.5)
    g = gates.Uail()
    g.begin_episode(0)
    with pytest.raises(uail.UailError, match="uses uncertainty"):
        g.decide(np.zeros(2, np.float32), np.zeros(2, np.float32))
    with pytest.raises(ValueError, match="one length"):
        gates.Dagger().decide(np.zeros(2, np.float32), np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="non-finite"):
        gates.Dagger().decide(np.array([np.nan, 0], np.float32), np.zeros(2, np.float32))
    with pytest.raises(TypeError, match="dtype"):
        gates.Dagger().decide(np.zeros(2, np.int64), np.zeros(2, np.float32))
    with pytest.raises(ValueError, match="samples must have shape"):
        scores.PaperScore().score(np.zeros(4, np.float32))
    with pytest.raises(uail.UailError, match="non-finite|NaN|finite"):
        scores.PaperScore().score(np.array([[np.nan, 0.0]], np.float32))
    with pytest.raises(uail.UailError, match="classifier|prepare|fit|SafeDagger"):
        gates.SafeDagger().decide(np.zeros(2, np.float32), np.zeros(2, np.float32), observation=np.zeros(6, np.float32))
