"""Argument checks shared by the wrappers: errors that name the argument.

Integers must be Python ints or numpy integers (a float such as ``1.7`` is
refused, not truncated; a bool is refused), inside the range the native
side can hold (a seed is a u64), so that a bad value never reaches the
native module as a bare ``OverflowError`` or ``TypeError``.
"""

from __future__ import annotations

import math
import operator
from typing import Any, Optional

import numpy as np

U64_MAX = 2**64 - 1


def _bound(v: int) -> str:
    return "2**64 - 1" if v == U64_MAX else str(v)


def integer(name: str, value: Any, *, lo: int = 0, hi: int = U64_MAX) -> int:
    """``value`` as an int in ``[lo, hi]``, else TypeError / ValueError naming ``name``."""
    if isinstance(value, (bool, np.bool_)) or not hasattr(type(value), "__index__"):
        raise TypeError(f"{name} must be an int, got {type(value).__name__} {value!r}")
    v = operator.index(value)
    if not lo <= v <= hi:
        raise ValueError(f"{name} must lie in [{lo}, {_bound(hi)}], got {v}")
    return v


def optional_integer(name: str, value: Any, *, lo: int = 0, hi: int = U64_MAX) -> Optional[int]:
    """:func:`integer`, passing ``None`` through."""
    return None if value is None else integer(name, value, lo=lo, hi=hi)


def seed(name: str, value: Any) -> int:
    """A u64 seed."""
    return integer(name, value, lo=0, hi=U64_MAX)


def boolean(name: str, value: Any) -> bool:
    """A bool (or numpy bool), else TypeError naming ``name`` (``"no"`` is not False)."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise TypeError(f"{name} must be a bool, got {type(value).__name__} {value!r}")


def string(name: str, value: Any, *, none: bool = False) -> Optional[str]:
    """A str (``None`` too where ``none``), else TypeError naming ``name``."""
    if value is None and none:
        return None
    if isinstance(value, str):
        return value
    raise TypeError(f"{name} must be a str, got {type(value).__name__} {value!r}")


def real(name: str, value: Any, *, finite: bool = True) -> float:
    """A real number (not a bool), finite unless ``finite=False`` (NaN never)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number, got {type(value).__name__} {value!r}")
    v = float(value)
    if math.isnan(v) or (finite and math.isinf(v)):
        raise ValueError(f"{name} must be a finite number, got {v}")
    return v


def json_safe(name: str, value: Any, path: str = "") -> None:
    """Fails naming the entry of ``value`` that JSON cannot hold (NaN, ±inf).

    The dataset's manifest is JSON: a NaN written there would make it
    unreadable, so it is refused here, naming where it is.
    """
    where = f"{name}{path}"
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(
            f"{where} = {value}: the dataset's manifest is JSON, which has no NaN or infinity "
            f"(store it as a string, e.g. {str(value)!r}, or as None)"
        )
    if isinstance(value, np.floating) and not np.isfinite(value):
        json_safe(name, float(value), path)
    elif isinstance(value, dict):
        for k, v in value.items():
            json_safe(name, v, f"{path}[{k!r}]")
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            json_safe(name, v, f"{path}[{i}]")


def literal(value: Any) -> str:
    """``repr(value)``, with ``float("inf")`` for an infinity (``inf`` is no Python literal)."""
    if isinstance(value, float) and math.isinf(value):
        return f"float({str(value)!r})"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{literal(k)}: {literal(v)}" for k, v in value.items()) + "}"
    return repr(value)
