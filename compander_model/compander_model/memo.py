"""Results of the model's set-up functions, remembered per parameter set (pure functions of params, cond, op).

A run's set-up asks for the same static balance or assembly many times (the bearing reactions' speed derivative,
the probes' static offset, the clearance check, the stability check, the steady state...), and the runs of a
dataset share one parameter set. :func:`remember` computes each (function, fault condition, arguments) once per
:class:`~compander_model.params.Parameters` object; the entries die with it (they are held by the object itself, so
a value that refers back to it, e.g. a mesh excitation, makes a cycle the garbage collector frees, not a leak). The
condition's key is its ``repr`` (every field, floats round-trip exactly), so a condition changed after use gets a
new entry. Values are returned shared and read-only (a caller that wrote into one would raise instead of corrupting
the others).

A function that does not depend on some fields of the condition passes the condition without them (e.g.
:func:`compander_model.model.balanced`: without its imbalances) both to its computation and as the key, so the key is
complete by construction: the runs of a dataset, whose residual imbalances differ by seed, share those results.
The large values (a run's discretisation and mesh excitation, 2-3.5 MB each) have their own, shorter table.
"""

from __future__ import annotations

import threading

import numpy as np

MAX_ENTRIES = 128
"""Small values per parameter set, least recently used first out (a long-running node visits many operating points;
one run's set-up uses ~20-30 entries of ~10 kB: ~1.5 MB at most)."""
MAX_LARGE = 8
"""Large values (``large=True``: discretisations, mesh excitations; measured 3.5 MB and 2.1 MB with process noise and
a tooth crack) per parameter set: ~30 MB at most, as the simulator's former own caches (4 of each)."""

_ATTRIBUTE = "_memo_tables"  # on the parameter set: {False: small values, True: large values}
_lock = threading.Lock()


def _freeze(value, skip, seen: set):
    """Make every array reachable from ``value`` read-only (not descending into ``skip``, the parameter set)."""
    if value is skip or id(value) in seen:
        return
    seen.add(id(value))
    if isinstance(value, np.ndarray):
        value.setflags(write=False)
    elif hasattr(value, "__dict__"):  # e.g. an Assembly: its matrices; a Discretization: its tables
        _freeze(vars(value), skip, seen)
    elif isinstance(value, dict | tuple | list):
        for v in value.values() if isinstance(value, dict) else value:
            _freeze(v, skip, seen)


def _table(params, large: bool) -> dict:
    tables = vars(params).get(_ATTRIBUTE)
    if tables is None:
        tables = {False: {}, True: {}}
        object.__setattr__(params, _ATTRIBUTE, tables)  # Parameters is frozen; this is not one of its fields
    return tables[large]


def remember(params, name: str, cond, args: tuple, make, large: bool = False):
    """make() for (name, cond, args) under ``params``, computed once (``args`` hashable; ``large``: kept in the
    table of MAX_LARGE entries)."""
    key = (name, repr(cond), args)
    with _lock:
        table = _table(params, large)
        value = table.pop(key, None)
        if value is not None:
            table[key] = value
            return value
    value = make()  # outside the lock: another thread may compute the same value meanwhile (same bits)
    _freeze(value, params, set())
    with _lock:
        table = _table(params, large)
        value = table.pop(key, value)  # the first one stored wins: every user then shares one object
        table[key] = value
        while len(table) > (MAX_LARGE if large else MAX_ENTRIES):
            del table[next(iter(table))]
    return value


def sizes(params) -> tuple[int, int]:
    """(small, large) entries held for ``params`` (for tests and diagnostics)."""
    with _lock:
        tables = vars(params).get(_ATTRIBUTE, {False: {}, True: {}})
        return len(tables[False]), len(tables[True])
