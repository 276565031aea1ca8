"""A uail dataset in the shapes other imitation-learning libraries read.

A gated collection labels only some frames (the ones the gate handed to the
expert), so a dataset is a set of labelled frames, not a chain of
observation → action → next observation. The natural targets are therefore
the *obs–act* types:

* :func:`as_arrays`: flat numpy arrays (``obs``, ``acts``, ``infos``) for any
  library or a hand-written torch ``DataLoader`` (LeRobot, robomimic,
  Stable-Baselines3 pretraining);
* :func:`to_transitions`: ``imitation.data.types.TransitionsMinimal``, which
  ``imitation.algorithms.bc.BC(demonstrations=...)`` trains on directly
  (``imitation`` is optional: ``pip install imitation``).

Frames keep the dataset's order (episode by episode, step by step).
"""

from os import PathLike
from typing import Union

import numpy as np

from .collector import load_dataset

__all__ = ["as_arrays", "to_transitions"]

#: Per-frame facts carried into ``infos``.
INFO_KEYS = ("episode", "round", "step", "command", "expert_in_control", "uncertainty")


def _dataset(dataset: Union[str, PathLike, dict]) -> dict:
    if isinstance(dataset, dict):
        if "episodes" not in dataset:
            raise ValueError("dataset must be a path or the dict uail.load_dataset returns")
        return dataset
    return load_dataset(dataset)


def as_arrays(dataset: Union[str, PathLike, dict]) -> dict:
    """The labelled frames of ``dataset`` (a directory or ``load_dataset``'s dict).

    Returns ``{"obs": (N, F) float32, "acts": (N, A) float32, "infos": (N,)
    object}``; ``acts`` are the expert's labels, and ``infos[i]`` is a dict
    with the frame's ``episode`` id, ``round``, ``step``, ``command``,
    ``expert_in_control`` and ``uncertainty`` (``nan`` where the gate read
    none). A dataset without frames gives arrays of length 0.
    """
    d = _dataset(dataset)
    episodes = d["episodes"]
    obs, acts, infos = [], [], []
    feature_dim = action_dim = 0
    for e in episodes:
        o, a = np.asarray(e["observations"], np.float32), np.asarray(e["labels"], np.float32)
        if o.ndim != 2 or a.ndim != 2 or len(o) != len(a):
            raise ValueError(f"episode {e['id']}: observations {o.shape} and labels {a.shape} do not pair up")
        feature_dim, action_dim = o.shape[1], a.shape[1]
        obs.append(o)
        acts.append(a)
        for i in range(len(o)):
            infos.append(
                {
                    "episode": int(e["id"]),
                    "round": int(e["round"]),
                    "step": int(e["steps"][i]),
                    "command": int(e["commands"][i]),
                    "expert_in_control": bool(e["expert_in_control"][i]),
                    "uncertainty": float(e["uncertainty"][i]),
                }
            )
    info_array = np.empty(len(infos), dtype=object)
    info_array[:] = infos
    return {
        "obs": np.concatenate(obs) if obs else np.zeros((0, feature_dim), np.float32),
        "acts": np.concatenate(acts) if acts else np.zeros((0, action_dim), np.float32),
        "infos": info_array,
    }


def to_transitions(dataset: Union[str, PathLike, dict]):
    """``dataset`` as ``imitation.data.types.TransitionsMinimal`` (see :func:`as_arrays`).

    Raises ``ImportError`` naming the package when ``imitation`` is not
    installed.
    """
    try:
        from imitation.data import types
    except ImportError as e:
        raise ImportError(
            "uail.interop.to_transitions needs the `imitation` package (pip install imitation); "
            "uail.interop.as_arrays gives the same frames as numpy arrays without it"
        ) from e
    arrays = as_arrays(dataset)
    return types.TransitionsMinimal(obs=arrays["obs"], acts=arrays["acts"], infos=arrays["infos"])
