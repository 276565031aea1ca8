"""Uncertainty scores on numpy arrays of samples.

A score turns the ``(N, action_dim)`` samples of the current step (and the
previous step's, for the paper's temporal divergence) into one number,
higher meaning less sure::

    s = uail.scores.PaperScore()
    u = s.score(samples, previous)
"""

from __future__ import annotations

from typing import Any, Dict, Optional

from . import _checks, _native

__all__ = ["Score", "PaperScore", "SampleVariance", "ControlDeviation", "EnsembleDisagreement", "WindowedSum"]

WindowedSum = _native.WindowedSum
WindowedSum.__doc__ = (
    "The sum of the last ``window`` scores (an int in [1, 1_000_000]): "
    "``push(score) -> sum``, ``sum()``, ``clear()``."
)


class Score:
    """An uncertainty score; build one with the subclasses below."""

    kind: str = ""
    #: Python keyword -> the crate's field, where they differ (``lambda_``).
    _fields: Dict[str, str] = {}

    def __init__(self, **params: Any):
        # Kept under the Python keywords (for repr and pickling), handed to
        # the crate under its field names, as Python values (no JSON, so a
        # NaN is refused naming its parameter and an infinity reaches the
        # crate's checks).
        self._params = {k: v for k, v in params.items() if v is not None}
        native = {self._fields.get(k, k): v for k, v in self._params.items()}
        try:
            self._native = _native.Score(self.kind, native)
        except _native.UailError as e:
            message = str(e)
            for keyword, field in self._fields.items():
                message = message.replace(f"`{field}`", f"`{field}` (keyword `{keyword}`)")
            raise _native.UailError(message) from None

    def __reduce__(self):
        return (_rebuild, (type(self), self._params))

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={_checks.literal(v)}" for k, v in self._params.items())
        return f"{type(self).__name__}({args})"

    def score(self, samples, previous=None) -> float:
        """The score of ``samples`` (N, A) given the previous step's samples (or None)."""
        return self._native.score(samples, previous)

    __call__ = score


def _rebuild(cls, params):
    obj = cls.__new__(cls)
    Score.__init__(obj, **params)
    return obj


class PaperScore(Score):
    """The paper's U: entropy, variation ratio, deviation from the mode and
    temporal divergence of the binned samples, per control.

    Args:
        lambda_: weight λ of the deviation from the mode (default 10).
        alpha: weight of the second and later controls (default 0.6).
        smoothing: pseudo-count of the temporal divergence (default 0.1).
        binning: the bins, as the crate's ``Binning``: a dict with ``low``,
            ``high`` and ``width``.
    """

    kind = "paper"
    _fields = {"lambda_": "lambda"}

    def __init__(
        self,
        lambda_: Optional[float] = None,
        alpha: Optional[float] = None,
        smoothing: Optional[float] = None,
        binning: Optional[dict] = None,
    ):
        super().__init__(lambda_=lambda_, alpha=alpha, smoothing=smoothing, binning=binning)


class SampleVariance(Score):
    """Mean per-component variance of the samples."""

    kind = "sample_variance"

    def __init__(self):
        super().__init__()


class ControlDeviation(Score):
    """Deviation from the mode of one control (the paper's steer/throttle error)."""

    kind = "control_deviation"

    def __init__(self, control: int = 0):
        super().__init__(control=_checks.integer("control", control))


class EnsembleDisagreement(Score):
    """Mean Euclidean distance between all pairs of samples."""

    kind = "ensemble_disagreement"

    def __init__(self):
        super().__init__()
