"""Type stubs of the private native module (see the pure-Python wrappers)."""

from os import PathLike
from typing import Any, Callable, Optional, Sequence

import numpy as np

__version__: str

class UailError(ValueError): ...

def suite_names() -> list[str]: ...
def weather_names() -> list[str]: ...
def feature_names() -> list[str]: ...
def episode_seed(seed: int, round: int, episode: int) -> int: ...
def derive_seed(parent: int, stream: int) -> int: ...
def rust_expert_rollouts(
    town: str, traffic: int, seeds: Sequence[int], max_steps: int, difficulty: str = "easy"
) -> list[tuple[list[list[float]], list[list[float]]]]: ...

class DriveCore:
    feature_dim: int
    camera: bool
    num_cases: int
    def __init__(self, spec_json: str) -> None: ...
    def reset(
        self, seed: Optional[int] = None, case: Optional[int] = None, weather: Optional[str] = None
    ) -> tuple[Any, dict]: ...
    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]: ...
    def render(self, scale: int = 4) -> np.ndarray: ...
    def pose(self) -> list[float]: ...
    def frame(self) -> int: ...

class VecCore:
    num_envs: int
    feature_dim: int
    camera: bool
    def __init__(self, spec_json: str, num_envs: int) -> None: ...
    def reset(self, seeds: Sequence[Optional[int]]) -> dict: ...
    def step(self, actions: Any) -> dict: ...

class Gate:
    name: str
    uses_uncertainty: bool
    touched: bool
    def __init__(self, kind: str, params: dict[str, Any]) -> None: ...
    def fork(self) -> Optional[Gate]: ...
    def begin_episode(self, seed: int) -> None: ...
    def decide(
        self,
        agent_action: Any,
        expert_action: Any,
        *,
        observation: Any = None,
        command: int = 0,
        samples: Any = None,
        score: Optional[float] = None,
        step: Optional[int] = None,
        round: Optional[int] = None,
        previous: Optional[str] = None,
    ) -> tuple[str, bool, Optional[np.ndarray]]: ...
    def observe(
        self,
        executed: Any,
        *,
        terminated: bool = False,
        truncated: bool = False,
        infractions: Sequence[str] = ...,
        progress_m: float = 0.0,
        goal_reached: bool = False,
    ) -> None: ...
    def prepare_round(
        self,
        observations: Any,
        labels: Any,
        policy: Callable,
        *,
        sampler: Optional[Callable] = None,
        score: Optional[Score] = None,
        round: int = 0,
        seed: int = 0,
    ) -> None: ...

class Score:
    name: str
    def __init__(self, kind: str, params: dict[str, Any]) -> None: ...
    def score(self, samples: Any, previous: Any = None) -> float: ...

class WindowedSum:
    def __init__(self, window: int) -> None: ...
    def push(self, score: float) -> float: ...
    def sum(self) -> float: ...
    def clear(self) -> None: ...
    def __len__(self) -> int: ...

def collect(
    env_spec: str,
    out: str | PathLike,
    policy: Callable,
    gate: Gate,
    *,
    expert: Optional[Callable] = None,
    sampler: Optional[Callable] = None,
    score: Optional[Score] = None,
    seed: int = 0,
    round: int = 0,
    frames: Optional[int] = None,
    labels: Optional[int] = None,
    episodes: Optional[int] = None,
    first_episode: int = 0,
    max_episode_steps: Optional[int] = None,
    collection: Optional[str] = None,
) -> str: ...
def merge(
    shards: Sequence[str | PathLike], out: str | PathLike, first_episodes: Sequence[int], collection: Optional[str] = None
) -> str: ...
def load_dataset(dir: str | PathLike) -> dict: ...
def dataset_summary(dir: str | PathLike) -> str: ...
