"""Results of the model's set-up functions, remembered per parameter set (pure functions of params, cond, op).

A run's set-up asks for the same static balance or assembly many times (the bearing reactions' speed derivative,
the probes' static offset, the clearance check, the stability check, the steady state...), and the runs of a
dataset share one parameter set. :func:`remember` computes each (function, fault condition, arguments) once per
:class:`~compander_model.params.Parameters` object; the entries die with it. The condition's key is its ``repr``
(every field, floats round-trip exactly), so a condition changed after use gets a new entry. Values are returned
shared and read-only (a caller that wrote into one would raise instead of corrupting the others).
"""

from __future__ import annotations

import threading
import weakref

import numpy as np

MAX_ENTRIES = 64
"""Per parameter set, least recently used first out (a long-running node visits many operating points; one run's
set-up uses ~10-20 entries of ~30 kB)."""

_tables: dict[int, dict] = {}
_lock = threading.Lock()


def _freeze(value):
    if isinstance(value, np.ndarray):
        value.setflags(write=False)
    elif hasattr(value, "__dict__"):  # e.g. an Assembly: its matrices
        _freeze(vars(value))
    elif isinstance(value, dict | tuple | list):
        for v in value.values() if isinstance(value, dict) else value:
            _freeze(v)
    return value


def _table(params) -> dict:
    key = id(params)
    table = _tables.get(key)
    if table is None:
        table = _tables[key] = {}
        weakref.finalize(params, _tables.pop, key, None)
    return table


def remember(params, name: str, cond, args: tuple, make):
    """make() for (name, cond, args) under ``params``, computed once (``args`` hashable)."""
    key = (name, repr(cond), args)
    with _lock:
        table = _table(params)
        value = table.pop(key, None)
        if value is not None:
            table[key] = value
            return value
    value = _freeze(make())  # outside the lock: another thread may compute the same value meanwhile (same bits)
    with _lock:
        table = _table(params)
        table[key] = value
        while len(table) > MAX_ENTRIES:
            del table[next(iter(table))]
    return value
