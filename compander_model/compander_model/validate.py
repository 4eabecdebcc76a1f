"""Small validators that raise errors naming the field and the allowed range."""

import math

from .errors import ParameterError


def finite(name: str, value, error=ParameterError) -> float:
    """Return ``value`` as float, or raise ``error`` if it is not a finite real number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise error(f"{name} must be a finite number, got {value!r}") from None
    if not math.isfinite(v):
        raise error(f"{name} must be a finite number, got {v}")
    return v


def in_range(name, value, lo=-math.inf, hi=math.inf, lo_open=False, hi_open=False, error=ParameterError):
    """Return ``value`` as float if it lies in the interval, else raise ``error`` naming the interval."""
    v = finite(name, value, error)
    below = v <= lo if lo_open else v < lo
    above = v >= hi if hi_open else v > hi
    if below or above:
        raise error(f"{name} = {v:g} is out of range; allowed {interval_text(lo, hi, lo_open, hi_open)}")
    return v


def interval_text(lo, hi, lo_open=False, hi_open=False) -> str:
    """Human-readable interval such as ``(0, 100]``."""
    left = "(" if lo_open or lo == -math.inf else "["
    right = ")" if hi_open or hi == math.inf else "]"
    return f"{left}{lo:g}, {hi:g}{right}"


def positive(name, value, error=ParameterError) -> float:
    """Return ``value`` if it is finite and > 0."""
    return in_range(name, value, 0.0, math.inf, lo_open=True, error=error)
