"""uail: active imitation learning by data aggregation, from Python.

The Rust crate ``uail`` is the core; this package exposes

* Gymnasium environments of the bundled driving simulator, registered on
  import (``uail/Intersections-v0``, one id per bundled suite, and the general
  ``uail/Drive-v0``), with a native vector environment for
  ``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``;
* :mod:`uail.gates` and :mod:`uail.scores`: the DAgger-family gates and the
  uncertainty scores on numpy arrays, for any Python model;
* :class:`uail.Collector`: Algorithm 1's collection with a Python policy and
  the bundled (or any callable) expert, writing the crate's crash-safe dataset
  format (``uail train`` reads it);
* :mod:`uail.ray` and :mod:`uail.shards`: the same collection split into
  deterministic shards by episode range, on Ray or any batch scheduler;
* :mod:`uail.interop`: a dataset as flat numpy arrays or as ``imitation``'s
  ``TransitionsMinimal`` (for its ``BC``).
"""

from ._native import UailError, __version__
from . import gates, interop, scores
from .envs import ENV_IDS, DriveEnv, register_envs
from .vector import DriveVectorEnv
from .collector import Collector, dataset_summary, load_dataset

register_envs()

__all__ = [
    "UailError",
    "__version__",
    "ENV_IDS",
    "DriveEnv",
    "DriveVectorEnv",
    "Collector",
    "load_dataset",
    "dataset_summary",
    "gates",
    "interop",
    "scores",
    "register_envs",
]
