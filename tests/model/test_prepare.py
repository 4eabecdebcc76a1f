"""Simulator.prepare (issue 10): a server builds the discretisation and mesh excitation of a change in its own thread,
so the stepping after the commit only finds them cached, and the samples are exactly those without prepare."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from compander_model import FaultSpec, Simulator, memo
from compander_model import simulator as simulator_module

FS = 25600.0
N = 512


def no_rebuild(sim: Simulator, monkeypatch) -> None:
    """From here on, building a discretisation or a mesh excitation fails the test."""

    def fail(*_args, **_kwargs):
        raise AssertionError("advance rebuilt what prepare should have built")

    monkeypatch.setattr(sim, "_make_discretization", fail)
    monkeypatch.setattr(simulator_module, "MeshExcitation", fail)


def spec(amount: float) -> FaultSpec:
    return FaultSpec("imbalance", "pinion2", {"amount_kg_m": amount})


@pytest.mark.parametrize("change", ["inject", "clear", "setpoint"])
def test_prepared_change_steps_without_a_rebuild_and_exactly_as_unprepared(change, monkeypatch):
    # two parameter sets (each Simulator loads its own): the set-up memo (memo.py) is per parameter set, so what
    # plain builds is not in prepared's
    prepared, plain = Simulator(fs_hz=FS, seed=2), Simulator(fs_hz=FS, seed=2)
    assert prepared.params is not plain.params
    for sim in (prepared, plain):
        sim.inject(spec(1.3e-5))
        sim.advance(N)
    hz = prepared.speed_setpoint_hz * 1.001  # a small step (within the speed tolerance): the next operating point
    ids = tuple(r.id for r in prepared.active_faults)  # after the commit is known exactly
    if change == "inject":
        plain.inject(spec(2.7e-5))
        pending = prepared.check_inject(spec(2.7e-5))
    elif change == "setpoint":
        plain.set_speed_setpoint(hz)
        pending = prepared.check_setpoint(hz)
    else:
        for i in ids:
            plain.clear(i)
        pending = None
    expected = plain.advance(N)
    prepared.prepare(pending, clear=ids if change == "clear" else ())
    no_rebuild(prepared, monkeypatch)
    if pending is None:
        for i in ids:
            prepared.clear(i)
    else:
        prepared.commit(pending)
    got = prepared.advance(N)
    assert np.array_equal(got.probes, expected.probes) and np.array_equal(got.accelerations, expected.accelerations)


def test_prepare_beside_advance_in_another_thread():
    """The node's arrangement: one thread steps, another prepares new conditions into the shared caches."""
    sim = Simulator(fs_hz=FS, seed=3)
    errors = []

    def preparer():
        try:
            for k in range(6):
                sim.prepare(sim.check_inject(spec(1e-6 * (k + 1))))
        except Exception as exc:  # reported below, in the test's thread
            errors.append(exc)

    worker = threading.Thread(target=preparer)
    worker.start()
    while worker.is_alive():
        block = sim.advance(N)
        assert np.isfinite(block.probes).all()
    worker.join()
    small, large = memo.sizes(sim.params)
    assert not errors and small <= memo.MAX_ENTRIES and 0 < large <= memo.MAX_LARGE
