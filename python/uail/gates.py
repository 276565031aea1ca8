"""The gates of the DAgger family on numpy arrays.

A gate decides, frame by frame, who drives (the learner or the expert),
whether the expert's action is recorded as a label, and whether a
perturbation is executed instead. Feed it the actions of any Python model and
expert; uncertainty gates (:class:`Uail`, :class:`EnsembleDagger`,
:class:`ThriftyDagger`) also take the model's samples and their score::

    gate = uail.gates.Uail(eta=0.05, window=5)
    score = uail.scores.PaperScore()
    gate.begin_episode(seed)
    d = gate.decide(agent, expert, samples=s, score=score.score(s, previous))
    d.controller  # "agent" or "expert"

Every gate here is the Rust library's; parameters are checked there and
errors name the parameter. The random stream (DAgger's mixing, DART's noise)
is reseeded by :meth:`Gate.begin_episode` exactly as the collector does, so a
Python loop reproduces the Rust collector's decisions.
"""

from __future__ import annotations

import json
from typing import Any, Callable, NamedTuple, Optional, Sequence

import numpy as np

from . import _native

__all__ = [
    "Decision",
    "Gate",
    "BehaviorCloning",
    "Uail",
    "Dagger",
    "Dart",
    "SafeDagger",
    "HgDagger",
    "EnsembleDagger",
    "LazyDagger",
    "ThriftyDagger",
]


class Decision(NamedTuple):
    """What a gate decided for one frame."""

    controller: str
    """``"agent"`` or ``"expert"``: who drives."""
    label: bool
    """Whether the expert's action is recorded as this frame's label."""
    perturbation: Optional[np.ndarray]
    """When set, executed instead of the controller's action (DART's noise)."""

    def executed(self, agent_action, expert_action) -> np.ndarray:
        """The action to execute."""
        if self.perturbation is not None:
            return self.perturbation
        return np.asarray(agent_action if self.controller == "agent" else expert_action, dtype=np.float32)


class Gate:
    """A gate; build one with the subclasses below."""

    kind: str = ""

    def __init__(self, **params: Any):
        self._params = {k: v for k, v in params.items() if v is not None}
        self._native = _native.Gate(self.kind, json.dumps(self._params))

    def __reduce__(self):
        # Pickles by parameters (for Ray and multiprocessing): the copy is a
        # fresh gate, without the state of prepare_round or an episode.
        return (_rebuild, (type(self), self._params))

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self._params.items())
        return f"{type(self).__name__}({args})"

    @property
    def name(self) -> str:
        """The gate's short name."""
        return self._native.name

    @property
    def uses_uncertainty(self) -> bool:
        """Whether :meth:`decide` needs ``samples`` and ``score``."""
        return self._native.uses_uncertainty

    def begin_episode(self, seed: int) -> None:
        """Clears windows and hysteresis, resets the step counter and reseeds."""
        self._native.begin_episode(int(seed))

    def decide(
        self,
        agent_action,
        expert_action,
        *,
        observation=None,
        command: int = 0,
        samples=None,
        score: Optional[float] = None,
        step: Optional[int] = None,
        round: Optional[int] = None,
        previous: Optional[str] = None,
    ) -> Decision:
        """Decides one frame.

        Args:
            agent_action: the learner's action (1-D float array).
            expert_action: the expert's action, same shape.
            observation: the learner's features (SafeDAgger, LazyDAgger and
                ThriftyDAgger read them).
            command: the high-level command (UAIL's per-command threshold).
            samples: ``(N, action_dim)`` samples of the learner's output.
            score: the uncertainty score of this frame.
            step: the frame's index in the episode (default: counted since
                :meth:`begin_episode`).
            round: the aggregation round (default: the prepared round).
            previous: who drove the previous frame (default: tracked).
        """
        controller, label, perturbation = self._native.decide(
            agent_action,
            expert_action,
            observation=observation,
            command=int(command),
            samples=samples,
            score=None if score is None else float(score),
            step=step,
            round=round,
            previous=previous,
        )
        return Decision(controller, label, perturbation)

    def observe(
        self,
        executed,
        *,
        terminated: bool = False,
        truncated: bool = False,
        infractions: Sequence[str] = (),
        progress_m: float = 0.0,
        goal_reached: bool = False,
    ) -> None:
        """Tells the gate what the executed frame led to (ThriftyDAgger learns from it)."""
        self._native.observe(
            executed,
            terminated=terminated,
            truncated=truncated,
            infractions=list(infractions),
            progress_m=float(progress_m),
            goal_reached=goal_reached,
        )

    def prepare_round(
        self,
        observations,
        labels,
        policy: Callable,
        *,
        sampler: Optional[Callable] = None,
        score=None,
        round: int = 0,
        seed: int = 0,
    ) -> None:
        """Prepares a round on the aggregated data (SafeDAgger and LazyDAgger
        fit their classifier, ThriftyDAgger calibrates, DAgger moves β).

        Args:
            observations: ``(n, F)`` features of the aggregated frames.
            labels: ``(n, A)`` expert labels.
            policy: the round's policy, ``policy(obs) -> action``.
            sampler: ``sampler(obs) -> (N, A)`` samples (ThriftyDAgger).
            score: a :mod:`uail.scores` score.
        """
        self._native.prepare_round(
            observations,
            labels,
            policy,
            sampler=sampler,
            score=None if score is None else score._native,
            round=int(round),
            seed=int(seed),
        )


def _rebuild(cls, params):
    obj = cls.__new__(cls)
    Gate.__init__(obj, **params)
    return obj


class BehaviorCloning(Gate):
    """The expert drives and labels every frame."""

    kind = "bc"

    def __init__(self):
        super().__init__()


class Uail(Gate):
    """UAIL: the expert takes over while the windowed uncertainty is at or above ``eta``.

    Args:
        eta: threshold on the sum of the last ``window`` scores.
        window: frames in the window.
    """

    kind = "uail"

    def __init__(self, eta: float = 0.05, window: int = 5):
        super().__init__(eta=float(eta), window=int(window))


class Dagger(Gate):
    """DAgger's stochastic mixing: the expert drives a frame with probability β.

    Args:
        beta: constant β (default 0.6, the paper's 40% agent control).
        agent_share: ``1 - beta``, as the paper states it.
        schedule: ``"constant"``, ``"linear"`` (β = 1 - round / rounds) or
            ``"exponential"`` (β = p ** round).
        rounds: the linear schedule's length.
        p: the exponential schedule's base.
    """

    kind = "dagger"

    def __init__(
        self,
        beta: Optional[float] = None,
        *,
        agent_share: Optional[float] = None,
        schedule: str = "constant",
        rounds: Optional[int] = None,
        p: Optional[float] = None,
    ):
        super().__init__(beta=beta, agent_share=agent_share, schedule=schedule, rounds=rounds, p=p)


class Dart(Gate):
    """DART: the expert drives, its action perturbed.

    Args:
        noise: ``"heading"`` (the paper's random heading noise) or
            ``"gaussian"`` (DART's covariance noise, set in :meth:`prepare_round`).
        **params: the noise's parameters (heading: ``max_deviation_deg``,
            ``period``, ``hold``, ``steer_index``, ``full_lock_deg``;
            gaussian: ``scale``).
    """

    kind = "dart"

    def __init__(self, noise: str = "heading", **params: Any):
        if noise not in ("heading", "gaussian"):
            raise ValueError(f"noise must be 'heading' or 'gaussian', got {noise!r}")
        self._params = {noise: params}
        self._native = _native.Gate(self.kind, json.dumps(self._params))

    def __reduce__(self):
        (noise, params), = self._params.items()
        return (_rebuild_dart, (noise, params))


def _rebuild_dart(noise, params):
    return Dart(noise, **params)


class SafeDagger(Gate):
    """SafeDAgger: a classifier predicts where the learner errs; the expert drives there.

    Call :meth:`Gate.prepare_round` before deciding (it fits the classifier).
    """

    kind = "safe_dagger"

    def __init__(self, tau: Optional[float] = None, threshold: Optional[float] = None, alpha: Optional[float] = None):
        super().__init__(tau=tau, threshold=threshold, alpha=alpha)


class HgDagger(Gate):
    """HG-DAgger: the expert takes over when the learner strays and hands back after recovery."""

    kind = "hg_dagger"

    def __init__(
        self,
        takeover_margin: Optional[float] = None,
        handback_margin: Optional[float] = None,
        handback_frames: Optional[int] = None,
    ):
        super().__init__(
            takeover_margin=takeover_margin, handback_margin=handback_margin, handback_frames=handback_frames
        )


class EnsembleDagger(Gate):
    """EnsembleDAgger: the learner drives while it is close to the expert and certain."""

    kind = "ensemble_dagger"

    def __init__(self, tau: Optional[float] = None, chi: Optional[float] = None, label_all: Optional[bool] = None):
        super().__init__(tau=tau, chi=chi, label_all=label_all)


class LazyDagger(Gate):
    """LazyDAgger: a classifier switches to the expert, hysteresis switches back.

    Call :meth:`Gate.prepare_round` before deciding (it fits the classifier).
    """

    kind = "lazy_dagger"

    def __init__(self, **params: Any):
        super().__init__(**params)


class ThriftyDagger(Gate):
    """ThriftyDAgger: novelty (ensemble variance) and risk (a success critic) gate the expert."""

    kind = "thrifty_dagger"

    def __init__(self, **params: Any):
        super().__init__(**params)
