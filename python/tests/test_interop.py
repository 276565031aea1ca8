"""uail datasets in other libraries' shapes (uail.interop)."""

import dataclasses
import sys
import types as pytypes

import numpy as np
import pytest

import uail
from uail import gates, interop


@pytest.fixture
def dataset(tmp_path):
    def policy(obs):
        return np.array([np.clip(-0.8 * obs[1], -1, 1), 0.3], np.float32)

    c = uail.Collector(policy, gates.Dagger(0.5), town="town2", traffic=5)
    stats = c.collect(tmp_path / "d", frames=300, seed=4)
    return tmp_path / "d", stats


def test_as_arrays_holds_every_labelled_frame_in_order(dataset):
    path, stats = dataset
    arrays = interop.as_arrays(path)
    data = uail.load_dataset(path)
    assert arrays["obs"].shape == (stats["labels"], 28) and arrays["obs"].dtype == np.float32
    assert arrays["acts"].shape == (stats["labels"], 2) and arrays["acts"].dtype == np.float32
    np.testing.assert_array_equal(arrays["obs"], np.concatenate([e["observations"] for e in data["episodes"]]))
    np.testing.assert_array_equal(arrays["acts"], np.concatenate([e["labels"] for e in data["episodes"]]))
    first = data["episodes"][0]
    info = arrays["infos"][0]
    assert set(info) == set(interop.INFO_KEYS)
    assert info["episode"] == first["id"] and info["step"] == first["steps"][0]
    assert info["expert_in_control"] == bool(first["expert_in_control"][0])
    # The same from load_dataset's dict.
    again = interop.as_arrays(data)
    np.testing.assert_array_equal(again["acts"], arrays["acts"])


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="load_dataset"):
        interop.as_arrays({"frames": []})
    with pytest.raises(ValueError, match="pair up"):
        interop.as_arrays(
            {"episodes": [{"id": 3, "observations": np.zeros((2, 28)), "labels": np.zeros((3, 2))}]}
        )


def test_to_transitions_without_imitation_says_what_to_install(dataset, monkeypatch):
    monkeypatch.setitem(sys.modules, "imitation", None)
    with pytest.raises(ImportError, match="pip install imitation"):
        interop.to_transitions(dataset[0])


def test_to_transitions_builds_imitations_type(dataset, monkeypatch):
    # A stand-in with the fields and length checks of imitation's
    # `TransitionsMinimal` (imitation itself pulls in torch; CI does not
    # install it).
    @dataclasses.dataclass(frozen=True)
    class TransitionsMinimal:
        obs: np.ndarray
        acts: np.ndarray
        infos: np.ndarray

        def __post_init__(self):
            if len(self.obs) != len(self.acts) or len(self.infos) != len(self.obs):
                raise ValueError("lengths differ")

    data_module = pytypes.ModuleType("imitation.data")
    data_module.types = pytypes.SimpleNamespace(TransitionsMinimal=TransitionsMinimal)
    root = pytypes.ModuleType("imitation")
    root.data = data_module
    monkeypatch.setitem(sys.modules, "imitation", root)
    monkeypatch.setitem(sys.modules, "imitation.data", data_module)
    t = interop.to_transitions(dataset[0])
    assert isinstance(t, TransitionsMinimal)
    assert len(t.obs) == dataset[1]["labels"] and t.acts.shape[1] == 2
