"""Algorithm 1's collection with a Python policy.

The Rust library's collector runs the loop: reset each episode on
``episode_seed(seed, round, k)``, ask the policy, the expert and (for
uncertainty gates) the samples and their score, let the gate decide, step,
label, and hand every finished episode to the crate's crash-safe dataset
writer (one ``.npz`` per episode plus a manifest, each written atomically).
``uail train --data DIR`` reads the result.

Actions: the policy's and a callable expert's actions are clipped to the
action space [-1, 1] before the gate sees them, as the car clips them, so
the dataset's ``executed`` and ``labels`` hold what was executed (a NaN or
a wrong length raises ``UailError``).

When a callback raises (the policy, the expert, the sampler), the exception
reaches you unchanged, and the crate's collector first hands the episode in
flight to the dataset up to its last complete frame, so that no collected
label is lost: the directory then holds every finished episode *and* that
partial one, stored like the others (its ``visited`` frames are fewer than a
finished episode's) and counted in the round's statistics (``episodes``,
``frames``, ``labels``). Drop the last episode (the highest ``id``) when you
want finished episodes only.
"""

from __future__ import annotations

import inspect
import json
from os import PathLike
from typing import Any, Callable, Optional, Union

import gymnasium as gym

from . import _checks, _native
from .envs import ENV_IDS, env_spec
from .gates import Gate
from .scores import Score

__all__ = ["Collector", "load_dataset", "env_kwargs"]


def env_kwargs(env: Union[str, dict, None] = None, **overrides: Any) -> dict:
    """The keyword arguments of a uail environment id (or a dict), with overrides."""
    if env is None:
        env = ENV_IDS["intersections"]
    if isinstance(env, str):
        if env not in ENV_IDS.values():
            raise ValueError(f"{env!r} is not a uail environment id (one of {sorted(ENV_IDS.values())})")
        kwargs = dict(gym.spec(env).kwargs)
    else:
        kwargs = dict(env)
    kwargs.update(overrides)
    kwargs.pop("render_mode", None)
    return env_spec(**kwargs)


def _two_argument(expert: Callable) -> Callable:
    """Adapts ``expert(obs)`` to the collector's ``expert(obs, info)``."""
    try:
        params = [
            p
            for p in inspect.signature(expert).parameters.values()
            if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) and p.default is p.empty
        ]
        varargs = any(p.kind == p.VAR_POSITIONAL for p in inspect.signature(expert).parameters.values())
    except (TypeError, ValueError):
        return expert
    if len(params) == 1 and not varargs:
        return _ObsOnly(expert)
    return expert


class _ObsOnly:
    def __init__(self, expert):
        self.expert = expert

    def __call__(self, obs, info):
        return self.expert(obs)

    def __getattr__(self, name):
        return getattr(self.expert, name)


class Collector:
    """One round of gated collection with a Python policy.

    Args:
        policy: ``policy(obs) -> action``, or ``-> (action, samples)`` with
            ``samples`` of shape ``(N, 2)`` for uncertainty gates. A
            ``reset(seed)`` method, if it has one, is called at each episode's
            start (seed your dropout masks there for reproducible runs).
        gate: a :mod:`uail.gates` gate.
        env: a uail environment id or a dict of its keyword arguments
            (default ``uail/Intersections-v0``); ``**env_overrides`` override them.
        expert: ``None`` for the bundled expert, or any callable
            ``expert(obs) -> action`` or ``expert(obs, info) -> action`` (a
            human at a keyboard, another controller); ``info`` holds the
            bundled expert's ``expert_action``, the ``command`` and the ego
            ``pose``. Optional methods ``reset(seed)`` and
            ``on_control_change(in_control)`` are called when present.
        sampler: ``sampler(obs) -> (N, 2)`` samples, when the policy does not
            return them itself.
        score: a :mod:`uail.scores` score (needed by uncertainty gates).
    """

    def __init__(
        self,
        policy: Callable,
        gate: Gate,
        *,
        env: Union[str, dict, None] = None,
        expert: Optional[Callable] = None,
        sampler: Optional[Callable] = None,
        score: Optional[Score] = None,
        **env_overrides: Any,
    ):
        if not callable(policy):
            raise TypeError(f"policy must be callable, got {type(policy).__name__}")
        if not isinstance(gate, Gate):
            raise TypeError(f"gate must be a uail.gates gate, got {type(gate).__name__}")
        if expert is not None and not callable(expert):
            raise TypeError(f"expert must be callable or None, got {type(expert).__name__}")
        if score is not None and not isinstance(score, Score):
            raise TypeError(f"score must be a uail.scores score, got {type(score).__name__}")
        self.policy = policy
        self.gate = gate
        self.env = env_kwargs(env, **env_overrides)
        self.expert = expert
        self.sampler = sampler
        self.score = score

    def collect(
        self,
        out: Union[str, PathLike],
        *,
        seed: int = 0,
        round: int = 0,
        frames: Optional[int] = None,
        labels: Optional[int] = None,
        episodes: Optional[int] = None,
        first_episode: int = 0,
        max_episode_steps: Optional[int] = None,
        metadata: Optional[dict] = None,
    ) -> dict:
        """Collects into the new dataset directory ``out``; returns the round's statistics.

        The budget is ``frames`` (collection time), ``labels`` (stop at this
        many labels) and/or ``episodes``. ``first_episode`` starts at that
        episode index (a shard of a larger collection): episode ``k`` always
        runs on ``episode_seed(seed, round, k)`` and keeps id ``k``.
        ``metadata`` (a dict) goes into the dataset's JSON manifest: it may
        not hold NaN or infinity. If a callback raises, see the module docs:
        the episode in flight is kept up to its last frame.
        """
        seed = _checks.seed("seed", seed)
        round = _checks.integer("round", round)
        frames = _checks.optional_integer("frames", frames)
        labels = _checks.optional_integer("labels", labels)
        episodes = _checks.optional_integer("episodes", episodes)
        first_episode = _checks.integer("first_episode", first_episode)
        max_episode_steps = _checks.optional_integer("max_episode_steps", max_episode_steps)
        if metadata is not None:
            if not isinstance(metadata, dict):
                raise TypeError(f"metadata must be a dict, got {type(metadata).__name__}")
            _checks.json_safe("metadata", metadata)
        record = {
            "tool": "uail-python",
            "env": self.env,
            "gate": repr(self.gate),
            "score": repr(self.score),
            "seed": seed,
            "round": round,
            "first_episode": first_episode,
            "episodes": episodes,
            "frames": frames,
            "labels": labels,
        }
        if metadata:
            record["metadata"] = metadata
        stats = _native.collect(
            json.dumps(self.env),
            str(out),
            self.policy,
            self.gate._native,
            expert=None if self.expert is None else _two_argument(self.expert),
            sampler=self.sampler,
            score=None if self.score is None else self.score._native,
            seed=seed,
            round=round,
            frames=frames,
            labels=labels,
            episodes=episodes,
            first_episode=first_episode,
            max_episode_steps=max_episode_steps,
            collection=json.dumps(record, default=str, allow_nan=False),
        )
        return json.loads(stats)


def load_dataset(path: Union[str, PathLike]) -> dict:
    """Reads a dataset directory (validated by the crate) as numpy arrays.

    Returns ``{"episodes": [...], "progress": [...]}``; each episode is a dict
    with ``id``, ``round``, ``seed``, ``visited``, ``infractions``, ``end``
    (how it ended: ``"terminated"``, ``"truncated"``, ``"budget"``,
    ``"dropped"``, ``"failed"``, ``"stopped"``, or ``"unknown"`` for datasets
    written before it was kept), ``observations`` (T, F), ``labels``
    (T, A), ``executed`` (T, A), ``expert_in_control`` (T,), ``uncertainty``
    (T,, NaN where none), ``steps`` (T,), ``commands`` (T,).
    """
    d = _native.load_dataset(str(path))
    d["progress"] = json.loads(d["progress"])
    return d


def dataset_summary(path: Union[str, PathLike]) -> dict:
    """What a dataset directory holds, checked whole as ``load_dataset`` reads it.

    Returns ``{"feature_dim", "action_dim", "image_shape", "parts", "total"}``
    (the crate's ``DatasetSummary``, what ``uail inspect --json`` prints under
    ``summary``): ``parts`` lists the initial demonstrations (``round`` None)
    and then each round; each part and ``total`` count ``episodes``,
    ``labels``, ``visited``, ``expert_labels``, ``agent_labels``,
    ``perturbed_labels``, ``infractions``, ``ends`` (episodes by how they
    ended), ``labels_by_command`` and ``uncertainty`` (``count``, ``min``,
    ``median``, ``p90``, ``max`` of the scores, or None).
    """
    return json.loads(_native.dataset_summary(str(path)))
