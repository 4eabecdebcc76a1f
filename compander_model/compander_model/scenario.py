"""One run of the compander as data (:class:`Scenario`) and the one loop that steps it (:func:`run_scenario`).

``compander-model simulate`` and every run of ``compander-model dataset`` go through :func:`run_scenario`, so a
dataset run is regenerated bit for bit by ``simulate`` with the same values (the dataset's label table holds them).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

from .faults import FaultSpec
from .noise import NoiseConfig
from .recording import block_arrays, intervals_from_timeline

DEFAULT_BLOCK_S = 0.1
"""Simulation block length, s: the stepping (and so the bits of the output) depend on it."""


@dataclass(frozen=True)
class PlannedFault:
    """A fault with its start and (optional) clear time, s, and sample indices (stop None = to the end)."""

    spec: FaultSpec
    at_s: float
    until_s: float | None
    start_index: int
    stop_index: int | None


@dataclass(frozen=True)
class SetpointChange:
    """A speed setpoint change at ``at_s`` (sample ``index``) to ``speed_hz`` (bull gear)."""

    at_s: float
    speed_hz: float
    index: int


@dataclass(frozen=True)
class Scenario:
    """Everything one run depends on. ``speed_hz`` None = the parameter file's rated speed."""

    fs_hz: float = 25600.0
    duration_s: float = 1.0
    speed_hz: float | None = None
    start: str = "steady"
    seed: int = 0
    noise: NoiseConfig | None = None
    probe_output: str = "displacement"
    faults: tuple[PlannedFault, ...] = ()
    setpoints: tuple[SetpointChange, ...] = ()
    block_s: float = DEFAULT_BLOCK_S
    process_excitation: float | None = None  # scale of the parameter file's process-noise levels (None: 1)
    residual_imbalance: float | None = None  # fraction of the API 617 tolerance (None: the parameter file's)

    @property
    def n_total(self) -> int:
        return round(self.duration_s * self.fs_hz)

    @property
    def block_n(self) -> int:
        return max(1, round(self.block_s * self.fs_hz))

    def config(self) -> dict:
        """JSON-able run configuration (stored with the recording)."""
        return {
            "fs_hz": self.fs_hz,
            "duration_s": self.n_total / self.fs_hz,
            "n_samples": self.n_total,
            "speed_setpoint_hz": self.speed_hz,
            "start": self.start,
            "seed": self.seed,
            "probe_output": self.probe_output,
            "noise": dataclasses.asdict(self.noise) if self.noise is not None else None,
            "faults": [
                {
                    "kind": f.spec.kind,
                    "target": f.spec.target,
                    "params": dict(f.spec.params),
                    "at_s": f.at_s,
                    "until_s": f.until_s,
                }
                for f in self.faults
            ],
            "setpoint_changes": [{"at_s": s.at_s, "speed_hz": s.speed_hz} for s in self.setpoints],
            "block_s": self.block_s,
            "process_excitation": self.process_excitation,
            "residual_imbalance": self.residual_imbalance,
        }


def plan_fault(spec: FaultSpec, at_s: float, until_s: float | None, fs_hz: float, n_total: int) -> PlannedFault:
    """A PlannedFault with sample indices; a clear at or after the end means 'active to the end'."""
    start = round(at_s * fs_hz)
    stop = None if until_s is None else round(until_s * fs_hz)
    return PlannedFault(spec, at_s, until_s, start, stop if stop is None or stop < n_total else None)


def _actions(sc: Scenario) -> list[tuple[int, int, int]]:
    """[(sample_index, 0 clear | 1 inject | 2 setpoint, number)] after sample 0, in execution order."""
    acts = [(f.start_index, 1, k) for k, f in enumerate(sc.faults) if f.start_index > 0]
    acts += [(f.stop_index, 0, k) for k, f in enumerate(sc.faults) if f.stop_index is not None]
    acts += [(s.index, 2, k) for k, s in enumerate(sc.setpoints) if s.index < sc.n_total]
    return sorted(acts)


def make_simulator(sc: Scenario, params):
    from .simulator import Simulator

    return Simulator(
        params=params,
        fs_hz=sc.fs_hz,
        speed_setpoint_hz=sc.speed_hz,
        start=sc.start,
        noise=sc.noise,
        seed=sc.seed,
        faults=[f.spec for f in sc.faults if f.start_index == 0],
        probe_output=sc.probe_output,
        process_excitation=sc.process_excitation,
        residual_imbalance=sc.residual_imbalance,
    )


def run_scenario(sc: Scenario, params, sink, progress=None, sim=None):
    """Step ``sc`` to its end in blocks, applying faults and setpoint changes on time; every block goes to
    ``sink.append({group: (channels, n)}, keyphasor_events)``. Returns (simulator, fault intervals, wall s).

    ``progress(samples_done)`` is called after each block when given; ``sim`` is a fresh simulator made by
    :func:`make_simulator` (made here when None).
    """
    wall = time.perf_counter()
    sim = make_simulator(sc, params) if sim is None else sim
    n_total, block_n = sc.n_total, sc.block_n
    initial = [k for k, f in enumerate(sc.faults) if f.start_index == 0]  # given to the constructor, in order
    ids = dict(zip(initial, (r.id for r in sim.active_faults), strict=True))
    pending = _actions(sc)
    while sim.sample_index < n_total:
        while pending and pending[0][0] <= sim.sample_index:
            _, action, k = pending.pop(0)
            if action == 1:
                ids[k] = sim.inject(sc.faults[k].spec).id
            elif action == 0:
                sim.clear(ids[k])
            else:
                sim.set_speed_setpoint(sc.setpoints[k].speed_hz)
        stop = min(sim.sample_index + block_n, n_total)
        if pending:
            stop = min(stop, pending[0][0])
        block = sim.advance(stop - sim.sample_index)
        sink.append(block_arrays(block), block.keyphasor_events)
        if progress is not None:
            progress(sim.sample_index)
    return sim, intervals_from_timeline(sim.fault_timeline), time.perf_counter() - wall
