"""The gates of the DAgger family on numpy arrays.

A gate decides, frame by frame, who drives (the learner or the expert),
whether the expert's action is recorded as a label, and whether a
perturbation is executed instead. Feed it the actions of any Python model and
expert; uncertainty gates (:class:`Uail`, :class:`EnsembleDagger`,
:class:`ThriftyDagger`, and :class:`HgDagger` while it learns its risk
threshold, ``learn_threshold=True``, the default) also take the model's
samples and their score (:attr:`Gate.uses_uncertainty` says which)::

    gate = uail.gates.Uail(eta=0.05, window=5)
    score = uail.scores.PaperScore()
    gate.begin_episode(seed)
    d = gate.decide(agent, expert, samples=s, score=score.score(s, previous))
    d.controller  # "agent" or "expert"

Every gate here is the Rust library's; its keyword arguments are the
fields of the crate's config struct (``UailConfig``, ``HgDaggerConfig``, ...),
handed over as Python values (no JSON: ``Uail(eta=float("inf"))``, which
never hands over, works), checked there, and errors name the parameter. A
NaN parameter, a float for an integer field (``window=2.7``) or a value of
the wrong type is refused, never rounded or coerced. The random stream
(DAgger's mixing, DART's noise) is reseeded by :meth:`Gate.begin_episode`
exactly as the collector does, so a Python loop reproduces the Rust
collector's decisions.

Copies: :func:`copy.deepcopy` (and :func:`copy.copy`) copy a gate with all
its state — the classifier, thresholds or β of :meth:`Gate.prepare_round`
and the episode in progress — where the crate can copy it (its ``fork``);
ThriftyDAgger and HG-DAgger while learning its threshold keep state across
episodes that the crate does not copy, so copying them once prepared or in
an episode raises ``TypeError``. Pickling (Ray, multiprocessing) is by
parameters: the unpickled gate is fresh, as if just built.
"""

from __future__ import annotations

import copy as _copy
from typing import Any, Callable, NamedTuple, Optional, Sequence

import numpy as np

from . import _checks, _native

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
        self._native = _native.Gate(self.kind, self._params)

    def __reduce__(self):
        # Pickles by parameters (for Ray and multiprocessing): the copy is a
        # fresh gate, without the state of prepare_round or an episode.
        return (_rebuild, (type(self), self._params))

    def __deepcopy__(self, memo):
        native = self._native.fork()
        if native is None:
            if self._native.touched:
                raise TypeError(
                    f"cannot copy this {type(self).__name__}: it was prepared or is in an episode, and "
                    "it keeps state across episodes that the crate does not copy; build a new gate "
                    "with the same parameters (and prepare_round it), or pickle it for a fresh one"
                )
            native = _native.Gate(self.kind, self._params)
        obj = type(self).__new__(type(self))
        memo[id(self)] = obj
        for k, v in self.__dict__.items():
            if k != "_native":
                setattr(obj, k, _copy.deepcopy(v, memo))
        obj._native = native
        return obj

    def __copy__(self):
        # A shallow copy sharing the native gate would decide for both; copy
        # the state as deepcopy does.
        return self.__deepcopy__({})

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={_checks.literal(v)}" for k, v in self._params.items())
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
        """Clears windows and hysteresis, resets the step counter and reseeds
        (``seed``: an int in [0, 2**64 - 1])."""
        self._native.begin_episode(_checks.seed("seed", seed))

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
            command: the high-level command, an int in [0, 255] (UAIL's
                per-command threshold; the driving env uses 0-3).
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
            command=_checks.integer("command", command, hi=255),
            samples=samples,
            score=None if score is None else _checks.real("score", score),
            step=_checks.optional_integer("step", step),
            round=_checks.optional_integer("round", round),
            previous=_checks.string("previous", previous, none=True),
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
        """Tells the gate what the frame of the last :meth:`decide` led to
        (ThriftyDAgger learns from it); it follows a ``decide`` of the episode.

        Args:
            executed: the executed action (1-D, finite, as long as the
                actions of the last :meth:`decide`).
            infractions: a sequence of kind names (``("collision",)``; one
                entry per infraction), not a single str.
            progress_m: metres driven in the frame (finite, >= 0).
        """
        if isinstance(infractions, (str, bytes)):
            raise TypeError(
                f"infractions must be a sequence of infraction kinds such as ('collision',), got the str {infractions!r}"
            )
        kinds = list(infractions)
        for k in kinds:
            if not isinstance(k, str):
                raise TypeError(f"infractions must hold str kinds, got {type(k).__name__} {k!r}")
        self._native.observe(
            executed,
            terminated=_checks.boolean("terminated", terminated),
            truncated=_checks.boolean("truncated", truncated),
            infractions=kinds,
            progress_m=_checks.real("progress_m", progress_m),
            goal_reached=_checks.boolean("goal_reached", goal_reached),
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
            policy: the round's policy, ``policy(obs) -> action`` (an
                ``(A,)`` finite action; a NaN or another length raises
                ``UailError`` before the gate learns from it).
            sampler: ``sampler(obs) -> (N, A)`` samples (ThriftyDAgger).
            score: a :mod:`uail.scores` score.
        """
        from .scores import Score

        if not callable(policy):
            raise TypeError(f"policy must be callable, got {type(policy).__name__}")
        if sampler is not None and not callable(sampler):
            raise TypeError(f"sampler must be callable or None, got {type(sampler).__name__}")
        if score is not None and not isinstance(score, Score):
            raise TypeError(f"score must be a uail.scores score, got {type(score).__name__}")
        self._native.prepare_round(
            observations,
            labels,
            policy,
            sampler=sampler,
            score=None if score is None else score._native,
            round=_checks.integer("round", round),
            seed=_checks.seed("seed", seed),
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
        eta: threshold on the sum of the last ``window`` scores (>= 0;
            ``float("inf")`` never hands over).
        window: frames in the window (an int in [1, 1_000_000]).
    """

    kind = "uail"

    def __init__(self, eta: float = 0.05, window: int = 5):
        super().__init__(eta=eta, window=window)


class Dagger(Gate):
    """DAgger's stochastic mixing: the expert drives a frame with probability β.

    Args:
        beta: constant β (default 0.6, the paper's 40% agent control).
        agent_share: ``1 - beta``, as the paper states it.
        schedule: ``"constant"``, ``"linear"`` (β = 1 - round / rounds) or
            ``"exponential"`` (β = p ** round).
        rounds: the linear schedule's length (linear only).
        p: the exponential schedule's base (exponential only).

    Each schedule takes only its own parameters: ``beta`` / ``agent_share``
    with ``"constant"``, ``rounds`` with ``"linear"``, ``p`` with
    ``"exponential"``; another one raises ``UailError`` (it would be ignored).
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
        self._native = _native.Gate(self.kind, self._params)

    def __reduce__(self):
        (noise, params), = self._params.items()
        return (_rebuild_dart, (noise, params))

    def __repr__(self) -> str:
        (noise, params), = self._params.items()
        args = "".join(f", {k}={_checks.literal(v)}" for k, v in params.items())
        return f"Dart({noise!r}{args})"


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
    """HG-DAgger: the expert takes over when the learner strays and hands back after recovery.

    Args:
        takeover_margin: the expert takes over when ``‖agent - expert‖ >`` this.
        handback_margin: ... and hands back once within this (at most ``takeover_margin``) ...
        handback_frames: ... for this many consecutive frames.
        learn_threshold: log the learner ensemble's doubt at every
            intervention and learn the risk threshold from it (Kelly et al.;
            the default). It then uses uncertainty: :meth:`Gate.decide` needs
            ``samples`` and ``score``. ``False`` gates on the margins alone.
        threshold_tail: the threshold is the mean doubt over this final
            share of the intervention log, in (0, 1] (default 0.25).
    """

    kind = "hg_dagger"

    def __init__(
        self,
        takeover_margin: Optional[float] = None,
        handback_margin: Optional[float] = None,
        handback_frames: Optional[int] = None,
        learn_threshold: Optional[bool] = None,
        threshold_tail: Optional[float] = None,
    ):
        super().__init__(
            takeover_margin=takeover_margin,
            handback_margin=handback_margin,
            handback_frames=handback_frames,
            learn_threshold=learn_threshold,
            threshold_tail=threshold_tail,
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
