"""Simulator: the compander stepped in blocks, with faults, sensors and noise."""

from __future__ import annotations

import copy
import dataclasses
import math
import threading
from dataclasses import dataclass

import numpy as np

from . import casing, clearance, exosystem, process_noise
from ._blas import single_thread
from .contact import next_coast, steady_coast
from .dofs import I_EXO, I_ONE, I_OSC, I_PI, I_Q, INDEX, N_DOF, ROTATION_SENSE
from .errors import DivergedError, FaultError, ParameterError, UnstableModelError
from .faults import (
    Condition,
    FaultEvent,
    FaultRecord,
    FaultSpec,
    check_combination,
    condition_from,
    fault_defaults,
    validate_fault,
)
from .gear_mesh import mesh_stiffness_N_m
from .mesh_excitation import MeshExcitation, bull_turns, check_parameters
from .model import OperatingPoint, build_assembly, rigid_rotation
from .motor import SpeedController
from .operating import resting_state, static_state, steady_state
from .params import INERTIAS, SHAFTS, load_parameters
from .residual import residual_imbalances
from .sensors import PROBE_CHANNELS, KeyphasorDetector, KeyphasorEvents, to_volts
from .statespace import input_matrix, output_matrix, system_matrix
from .stepper import Discretization, noise_factor, van_loan
from .validate import in_range

SPEED_CHANNELS = tuple(f"{i}_speed" for i in INERTIAS)
MAX_FS_HZ = 1.0e6
REBASE_RAD = 2.0 * math.pi * 1000.0
V_MOTOR = N_DOF + INDEX["motor.theta"]  # state index of the motor speed
V_BULL = N_DOF + INDEX["bull_gear.theta"]  # state index of the bull-gear speed
Q_SHAFT = {s: INDEX[f"{s}.theta"] for s in SHAFTS}  # q index of each shaft's angle
MAX_SEGMENT = 4096  # samples per stepper call: keeps the output intermediate in cache
CACHED = 4  # system matrices / discretisations kept (least recently used dropped): ~2 MB each, bounded memory
# Stability: the rigid angle mode (lambda = 0 exactly, free shaft angle) is deflated with its known eigenvector; any
# other plant eigenvalue with Re > STABILITY_TOL_PER_S (e-folding faster than 1e6 s = 11.6 days) is growth.
STABILITY_TOL_PER_S = 1.0e-6
# what a block of stepping changes besides the sample index (saved before, restored if the block is not finite)
STEPPING_STATE = ("_x", "_xc", "_op", "_disc", "_ranks", "_transient", "_excitation", "_turns", "_offset")
# measurement chain of each stepped output row: 12 probes, 8 speeds, 3 angles, 6 casing accelerometers
OUTPUT_GROUPS = ("probe",) * 12 + ("speed",) * 8 + ("angle",) * 3 + ("accelerometer",) * len(casing.CHANNELS)
ANGLE_Q = [Q_SHAFT[s] for s in SHAFTS]  # q index of each angle output row's shaft
ANGLE_SENSE = np.array([float(ROTATION_SENSE[s]) for s in SHAFTS])  # own sense of each angle output row
# states that respond to the mesh excitation: q, q', controller integral, casing states (appended after N_STATE)
DYNAMIC_STATES = np.concatenate([np.arange(I_PI + 1), casing.CASING_STATES])


@dataclass(frozen=True)
class PendingChange:
    """A checked fault injection (record, cond) or setpoint change, not yet applied (Simulator.commit)."""

    version: int
    record: FaultRecord | None = None
    cond: object = None
    setpoint_rad_s: float | None = None


@dataclass
class Block:
    """One block of samples. Arrays are (channels, n), rows in the simulator's channel order."""

    first_index: int
    t: np.ndarray
    probes: np.ndarray
    speeds: np.ndarray
    keyphasor_pulse: np.ndarray
    keyphasor_events: KeyphasorEvents  # a Sequence of KeyphasorEvent
    accelerations: np.ndarray  # casing accelerometers (casing.CHANNELS), m/s^2

    @property
    def n(self) -> int:
        return self.t.shape[0]


class Simulator:
    """Steps the 20-DOF compander at sample rate ``fs_hz``; see docs/contract.md for the API."""

    probe_channels = PROBE_CHANNELS
    speed_channels = SPEED_CHANNELS
    accel_channels = casing.CHANNELS
    keyphasor_shafts = SHAFTS

    def __init__(
        self,
        params=None,
        fs_hz=25600.0,
        speed_setpoint_hz=None,
        start="steady",
        noise=None,
        seed=0,
        faults=(),
        probe_output="displacement",
        chunk=256,
        residual_imbalance=None,
        process_excitation=None,
    ):
        self.params = params if params is not None else load_parameters()
        check_parameters(self.params)
        self.fs_hz = in_range("fs_hz", fs_hz, 0.0, MAX_FS_HZ, lo_open=True)
        if start not in ("steady", "rest"):
            raise ParameterError(f"start = {start!r} is not allowed; allowed: steady, rest")
        if probe_output not in ("displacement", "volts"):
            raise ParameterError(f"probe_output = {probe_output!r} is not allowed; allowed: displacement, volts")
        self.probe_output = probe_output
        self.probe_unit = "m" if probe_output == "displacement" else "V"
        self.seed = int(seed)
        self._chunk = int(chunk)
        self._controller = SpeedController.from_params(self.params)
        self._tol = 0.0025 * self.params.rated_speed_rad_s()
        self._c = np.vstack(output_matrix(self.params))
        self._complement = _rigid_mode_complement(self.params)
        self._records, self._timeline, self._next_id = {}, [], 1
        self._residual = residual_imbalances(self.params, residual_imbalance, self.seed)
        self._cond = self._condition([])
        clearance.check(self.params, self._cond, ParameterError)
        self._cond_version = 0  # bumped on every fault change: keys the cached system matrices
        self._systems, self._key = {}, (-1, "")
        self._setpoint = self._checked_setpoint(
            self.params["speed.rated_bull_gear_hz"] if speed_setpoint_hz is None else speed_setpoint_hz
        )
        self.sample_index = 0
        for spec in faults:
            self.inject(spec)
        self._offset = np.zeros(N_DOF)
        self._cache, self._meshes, self._disc, self._transient = {}, {}, None, True
        self._excitation, self._turns = None, 0.0  # mesh excitation and its bull-gear phase (turns)
        self._xc = np.zeros(casing.N_CASING)  # casing states (a sensor model, stepped with the model)
        if start == "steady" and self._setpoint > 0.0:
            self._start_steady()
        else:
            self._x = resting_state(self.params, self._cond)
            self._op = OperatingPoint(0.0, self._setpoint, self._controller.mode(self._setpoint, 0.0, 0.0))
        kp = self.params
        self._keyphasor = KeyphasorDetector(
            SHAFTS, kp["sensors.keyphasor_angle_rad"], kp["sensors.keyphasor_pulse_width_rad"], self.fs_hz
        )
        self._noise_config, self._noise = None, None
        self.set_noise(noise)
        self._process_scale = process_noise.resolve_scale(self.params, process_excitation)
        active = self._process_scale > 0.0 and process_noise.intensity(self.params).any()
        self._process = process_noise.ProcessNoise(self.seed) if active else None
        self._ranks: tuple[int, int] = (0, 0)  # (model rank, total rank) of the current process-noise factor
        self.process_dropped_fraction = 0.0  # trace share of the discrete process covariance not drawn (rank cut)

    # ----------------------------------------------------------------- configuration
    def _checked_setpoint(self, hz) -> float:
        top = self.params["speed.max_bull_gear_hz"]
        hz = in_range("speed_setpoint_hz", hz, 0.0, top)
        omega = 2.0 * math.pi * hz
        if omega > 0.0:
            self._check_stable(self._cond, omega)
        return omega

    def set_speed_setpoint(self, hz: float) -> None:
        """Change the bull-gear speed setpoint (Hz); the speed controller takes the machine there."""
        self.commit(self.check_setpoint(hz))

    def check_setpoint(self, hz: float) -> PendingChange:
        """Every check of ``set_speed_setpoint`` without the change; apply it with ``commit``."""
        return PendingChange(self._cond_version, setpoint_rad_s=self._checked_setpoint(hz))

    def commit(self, change: PendingChange):
        """Apply a change from ``check_inject`` / ``check_setpoint`` (cheap: the costly checks ran there).

        Lets a server check outside the lock it shares with ``advance``; FaultError if the active faults changed in
        between (then nothing changes). Returns the new FaultRecord of an injection."""
        if change.version != self._cond_version:
            raise FaultError("the active faults changed while the request was checked; nothing changed, send it again")
        if change.record is None:
            self._setpoint = change.setpoint_rad_s
            self._op = OperatingPoint(self._op.speed_rad_s, self._setpoint, self._op.motor_mode, self._op.coast)
            self._disc = None
            return None
        record = dataclasses.replace(change.record, start_index=self.sample_index)
        self._records = {**self._records, record.id: record}
        self._cond, self._next_id = change.cond, self._next_id + 1
        self._cond_version += 1
        self._timeline.append(FaultEvent(self.sample_index, "inject", record))
        self._disc = None
        return record

    @property
    def speed_setpoint_hz(self) -> float:
        return self._setpoint / (2.0 * math.pi)

    def set_noise(self, config) -> None:
        """Set the measurement noise (a NoiseConfig, or None for none) from the next sample on.

        The random streams are seeded once from ``seed`` and continue across level changes, so a run is reproducible
        for a given seed and sequence of calls.
        """
        from .noise import NoiseConfig, NoiseGenerator

        config = NoiseConfig() if config is None else config
        self._noise_config = config
        if self._noise is None:
            self._noise = NoiseGenerator(
                config, len(PROBE_CHANNELS), len(SPEED_CHANNELS), self.seed, n_accel=len(casing.CHANNELS)
            )
        else:
            self._noise.set_config(config)

    def _condition(self, records) -> Condition:
        """The model condition of the active fault records plus the healthy machine's residual imbalance."""
        cond = condition_from(records, self.params)
        for shaft, items in self._residual.items():
            cond.imbalances[shaft].extend(items)
        return cond

    def _check_stable(self, cond, omega: float) -> None:
        """UnstableModelError unless the condition is stable at ``omega`` and the motor can hold that speed."""
        a = system_matrix(self.params, cond, OperatingPoint(omega, omega, 0, steady_coast(self.params, cond, omega)))
        q2 = self._complement
        lam = np.linalg.eigvals(q2.T @ a[: I_PI + 1, : I_PI + 1] @ q2)  # the rigid angle mode deflated exactly
        worst = lam[np.argmax(lam.real)]
        if not np.all(np.isfinite(lam)) or worst.real > STABILITY_TOL_PER_S:
            raise UnstableModelError(
                f"the model is unstable at {omega / (2 * math.pi):.4g} Hz: eigenvalue {worst.real:.4g}"
                f"{worst.imag:+.4g}j (rad/s), i.e. {abs(worst.imag) / (2 * math.pi):.4g} Hz growing at "
                f"{worst.real:.3g} 1/s"
            )
        torque = self._controller.ki_N_m_rad * static_state(a, omega, self.params)[I_PI]
        if not torque >= -self._controller.max_torque_N_m:  # (above +max the machine settles at a lower speed)
            raise UnstableModelError(
                f"at {omega / (2 * math.pi):.4g} Hz these faults need a braking motor torque of {torque:.4g} N m; "
                f"the motor brakes with at most {self._controller.max_torque_N_m:g} N m, so the machine would run away"
            )

    # ----------------------------------------------------------------- faults
    def inject(self, spec: FaultSpec) -> FaultRecord:
        """Activate a fault from the next sample on; raises FaultError / UnstableModelError and changes nothing."""
        return self.commit(self.check_inject(spec))

    def check_inject(self, spec: FaultSpec) -> PendingChange:
        """Every check of ``inject`` (ranges, combination, stability, motor torque) without the change."""
        version = self._cond_version
        values = validate_fault(spec, fault_defaults(self.params, spec), self.params)
        record = FaultRecord(self._next_id, spec.kind, spec.target, values, self.sample_index)
        records = {**self._records, record.id: record}
        cond = self._condition(records.values())
        check_combination(records.values(), cond)
        if spec.kind == "tooth_width":
            mesh_stiffness_N_m(self.params, cond.tooth_width_pct["bull_gear"], cond.tooth_width_pct[spec.target])
        if self._setpoint > 0.0:
            self._check_stable(cond, self._setpoint)
        clearance.check(self.params, cond)
        return PendingChange(version, record=record, cond=cond)

    def clear(self, fault_id: int) -> int:
        """Deactivate fault ``fault_id`` from the next sample on; returns that sample index."""
        if fault_id not in self._records:
            active = ", ".join(str(i) for i in self._records) or "none"
            raise FaultError(f"fault id {fault_id} is not active; active ids: {active}")
        records = {k: r for k, r in self._records.items() if k != fault_id}
        self._timeline.append(FaultEvent(self.sample_index, "clear", self._records[fault_id]))
        self._records, self._cond = records, self._condition(records.values())
        self._cond_version += 1
        self._disc = None
        return self.sample_index

    def clear_all(self):
        ids = list(self._records)
        for i in ids:
            self.clear(i)
        return ids, self.sample_index

    @property
    def active_faults(self) -> list:
        return list(self._records.values())

    @property
    def fault_timeline(self) -> list:
        return list(self._timeline)

    def drain_timeline(self) -> list:
        """The fault events since the last drain, removed from memory: a long-running caller (the node) keeps
        them bounded this way; ``fault_timeline`` then lists only the events after the drain."""
        events, self._timeline = self._timeline, []
        return events

    # ----------------------------------------------------------------- stepping
    @property
    def operating_point(self) -> OperatingPoint:
        return self._op

    @property
    def state(self) -> np.ndarray:
        """Copy of the current augmented state (angles relative to the internal rebase offsets)."""
        return self._x.copy()

    def system_matrix(self) -> np.ndarray:
        """A of the current operating point and fault condition (x' = A x); a copy."""
        return self._system().copy()

    def _system(self) -> np.ndarray:
        return _cached(
            self._systems, (self._op, self._cond_key()), lambda: system_matrix(self.params, self._cond, self._op)
        )

    def _cond_key(self) -> str:
        """The fault condition's content (so injecting and clearing the same fault again reuses the cache)."""
        if self._key[0] != self._cond_version:
            self._key = (self._cond_version, repr(self._cond))
        return self._key[1]

    def output_matrix(self) -> np.ndarray:
        """C (23 x N): 12 probe displacements (m), 8 own-sense speeds (rad/s), 3 shaft angles (rad, w/o offset).

        The probe rows include, in the constant state's column, the journals' static position at the current
        operating speed (clearance.py), so y = C x is the probe reading.
        """
        return self._output(self._op)

    def _output(self, op: OperatingPoint) -> np.ndarray:
        c = self._c.copy()
        c[: len(PROBE_CHANNELS), I_ONE] += clearance.probe_offset(self.params, self._cond, op.speed_rad_s, op.coast)
        return c

    def dynamics(self, t: float, x: np.ndarray, u: np.ndarray | None = None) -> np.ndarray:
        """x' = A x + B u at the current operating point; u = extra generalised forces (20,), N and N m."""
        dx = self._system() @ x
        if u is not None:
            dx += input_matrix(self.params, self._cond, self._op) @ np.asarray(u, dtype=float)
        return dx

    def advance(self, n: int) -> Block:
        """Produce the next ``n`` samples."""
        n = int(n)
        if n < 0:
            raise ParameterError(f"advance(n): n must be >= 0, got {n}")
        with single_thread(), np.errstate(over="ignore", invalid="ignore"):  # a non-finite block raises below
            return self._advance(n)

    def _advance(self, n: int) -> Block:
        first, parts, left = self.sample_index, [], n
        saved = self._stepping_state()
        while left > 0:
            self._schedule()
            seg = min(left, self._chunk if self._transient else MAX_SEGMENT)
            ex = self._excitation
            x0 = self._full() if ex is None else self._full() - ex.state(self._turns)
            u = None if self._disc.gamma is None else self._process.draw(self._ranks, seg)
            # with a mesh excitation: step x - x_ss exactly (process noise included), add the periodic part back
            y, x = self._disc.run(x0, seg, u)
            if ex is not None:
                dturns = ex.turns_per_sample
                ex.add_outputs(y, self._turns, dturns)
                self._turns = ex.wrap(self._turns + seg * dturns)
                x += ex.state(self._turns)
            self._set_full(x)
            parts.append(y)
            left -= seg
            self.sample_index += seg
        if len(parts) == 1:
            y = parts[0]
        else:
            y = np.concatenate(parts, axis=1) if parts else np.empty((len(OUTPUT_GROUPS), 0))
        if not (_all_finite(y) and np.isfinite(self._x).all() and np.isfinite(self._xc).all()):
            self._restore(saved)
            self.sample_index = first
            self._recover(first, n)
        block = self._sensors(first, y)
        self._rebase()
        return block

    def _schedule(self) -> None:
        """Pick motor mode and operating point from the state; rediscretise when they change."""
        op, self._transient = self._next_op()
        if op != self._op:
            if op.speed_rad_s != self._op.speed_rad_s:
                self._sync_exosystem()
            self._op, self._disc = op, None
        if self._disc is None:
            self._disc, self._ranks = self._discretization()
            ex = self._mesh_excitation()
            self._excitation = ex if ex.active else None

    def _next_op(self) -> tuple[OperatingPoint, bool]:
        """(operating point, transient) that stepping from the current state uses."""
        x, sp = self._x, self._setpoint
        w_m, w_b = x[V_MOTOR], x[V_BULL]
        mode = self._controller.mode(sp, w_m, x[I_PI])
        if abs(w_b - sp) <= self._tol and mode == 0:
            speed = sp
        elif abs(w_b - self._op.speed_rad_s) > self._tol:
            speed = w_b
        else:
            speed = self._op.speed_rad_s
        op = OperatingPoint(speed, sp, mode, next_coast(self.params, self._cond, self._op, x[I_Q]))
        return op, mode != 0 or abs(w_b - sp) > self._tol

    def prepare(self, change: PendingChange | None = None, clear: tuple[int, ...] = ()) -> None:
        """Build the discretisation and mesh excitation that stepping needs right after ``commit(change)`` (or after
        clearing the faults ``clear``) into the caches, where ``advance`` then finds them: the costly part of a change
        (expm, Van Loan, harmonic balance: 50-400 ms), done by the caller's thread instead of the stepping one.

        For a server that checks changes beside a thread calling ``advance``: reads the state once, changes nothing
        but the bounded caches (thread-safe). If the operating point moves before the commit, ``advance`` builds
        its own as without this call."""
        view = copy.copy(self)  # shares the caches; the condition, setpoint and state below are its own
        view._x = self._x.copy()
        if change is not None and change.record is not None:
            view._cond, view._cond_version = change.cond, change.version + 1
        elif clear:
            view._cond = self._condition([r for k, r in self._records.items() if k not in clear])
            view._cond_version += 1
        if change is not None and change.record is None:
            view._setpoint = change.setpoint_rad_s
            view._op = dataclasses.replace(self._op, setpoint_rad_s=change.setpoint_rad_s)
        view._op = view._next_op()[0]
        with single_thread():
            view._discretization()
            view._mesh_excitation()

    def _discretization(self) -> tuple[Discretization, tuple[int, int]]:
        """The stepped system's discretisation and the (model, total) rank split of its process-noise factor."""
        return _cached(self._cache, (self._op, self._cond_key()), self._make_discretization)

    def _make_discretization(self) -> tuple[Discretization, tuple[int, int]]:
        a, c = self._extended()
        h, gamma, ranks = 1.0 / self.fs_hz, None, (0, 0)
        if self._process is not None:
            gamma, ranks, self.process_dropped_fraction = self._process_gamma(a, h)
        return Discretization(a, c, h, self._chunk, gamma=gamma), ranks

    def _extended(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, C) with the casing states and accelerometer rows appended (the stepped system)."""
        a, c_acc = casing.extend(self.params, self._cond, self._system())
        c_model = self._output(self._op)
        c = np.zeros((c_model.shape[0], a.shape[0]))
        c[:, : c_model.shape[1]] = c_model
        return a, np.vstack([c, c_acc])

    def _full(self) -> np.ndarray:
        return np.concatenate([self._x, self._xc])

    def _set_full(self, x: np.ndarray) -> None:
        self._x, self._xc = x[: self._c.shape[1]].copy(), x[self._c.shape[1] :].copy()

    def _mesh_excitation(self) -> MeshExcitation:
        def make() -> MeshExcitation:
            a, c = self._extended()
            return MeshExcitation(self.params, self._cond, self._op, a, c, DYNAMIC_STATES, OUTPUT_GROUPS, self.fs_hz)

        return _cached(self._meshes, (self._op, self._cond_key()), make)

    def _start_steady(self) -> None:
        """State = the steady state at the setpoint on its flank, casing at rest on its static load, on the periodic
        mesh orbit of the current bull-gear phase."""
        sp = self._setpoint
        self._x = steady_state(self.params, self._cond, sp)
        self._op = OperatingPoint(sp, sp, 0, steady_coast(self.params, self._cond, sp))
        self._xc = casing.steady_casing_state(self.params, self._cond, sp, self._x)
        self._set_full(self._full() + self._mesh_excitation().state(self._turns))

    def _stepping_state(self) -> dict:
        """Everything ``_advance`` changes besides the sample index (restored when a block comes out non-finite)."""
        return {k: (v.copy() if isinstance(v, np.ndarray) else v) for k in STEPPING_STATE for v in [getattr(self, k)]}

    def _restore(self, saved: dict) -> None:
        for k, v in saved.items():
            setattr(self, k, v)

    def _recover(self, first: int, n: int) -> None:
        """A non-finite block: discard it, clear every fault, restart from the healthy state; DivergedError."""
        labels = ", ".join(f"{r.id} {r.label()}" for r in self._records.values()) or "none"
        ids, _ = self.clear_all()
        if self._setpoint > 0.0:
            self._turns = bull_turns(self.params, self._offset[Q_SHAFT["bull_gear"]])  # the mesh phase of the angle
            self._start_steady()
        else:
            self._x, self._op = resting_state(self.params, self._cond), OperatingPoint(0.0, 0.0, 0)
            self._xc = np.zeros(casing.N_CASING)
        self._disc = None
        raise DivergedError(
            f"samples {first}..{first + n - 1} came out non-finite with the faults {labels} active: block discarded, "
            f"fault(s) {ids} cleared, state reset to the healthy "
            f"{'steady state' if self._setpoint > 0.0 else 'rest state'}; sample {first} comes next"
        )

    def _process_gamma(self, a: np.ndarray, h: float) -> tuple[np.ndarray, tuple[int, int], float]:
        """(L, (model rank, total rank), dropped): the exact (Van Loan) discrete process-noise factor at the current
        operating point.

        ``a`` is the stepped (extended) system: the inputs act on the model's q'' rows only (zero rows for the casing
        states), but the Van Loan integral runs over the full A, so the noise that enters during a step reaches the
        casing states within that step through the bearing forces, exactly.
        """
        mass = build_assembly(self.params, self._cond, self._op).M
        g = np.zeros((a.shape[0], len(process_noise.INPUT_NAMES)))
        g[: self._c.shape[1]] = process_noise.input_matrix(self.params, mass)
        w = process_noise.intensity(self.params, self._process_scale)
        _, qd = van_loan(a, g, w, h)
        gamma, model_rank, dropped = casing_noise_factor(qd, self._c.shape[1], self.params["process.rank_rtol"])
        return gamma, (model_rank, gamma.shape[1]), dropped

    def _sync_exosystem(self) -> None:
        k = Q_SHAFT["bull_gear"]
        self._turns = bull_turns(self.params, self._x[k] + self._offset[k])
        for shaft, (ic, is_) in I_EXO.items():
            k = Q_SHAFT[shaft]
            angle = self._x[k] + self._offset[k]
            self._x[ic], self._x[is_] = math.cos(angle), math.sin(angle)
        for name, (ic, is_) in I_OSC.items():
            lock = exosystem.RULES[name].lock
            if lock is not None:
                k = Q_SHAFT[lock[0]]
                angle = lock[1] * (self._x[k] + self._offset[k])
                self._x[ic], self._x[is_] = math.cos(angle), math.sin(angle)

    def _rebase(self) -> None:
        """Move a whole-train rigid rotation from the state into the angle offsets (keeps the state small)."""
        k = Q_SHAFT["bull_gear"]
        if abs(self._x[k]) < REBASE_RAD:
            return
        shift = self._x[k] * rigid_rotation(self.params)
        self._x[I_Q] -= shift
        self._offset += shift

    def _sensors(self, first: int, y: np.ndarray) -> Block:
        n = y.shape[1]
        probes, speeds, angles, accels = y[:12], y[12:20], y[20:23], y[23:]
        angles += (self._offset[ANGLE_Q] * ANGLE_SENSE)[:, None]  # each shaft's own-sense angle offset
        c = self._noise_config
        if not c.is_silent:  # a group whose levels are all zero draws nothing: skipping its zeros changes no number
            if c.probe_white_m or c.probe_ar_m:
                probes += self._noise.probe(n)
            if c.speed_white_rad_s or c.speed_ar_rad_s:
                speeds += self._noise.speed(n)
            if c.accel_white_m_s2:
                accels += self._noise.accel(n)
        if self.probe_output == "volts":
            probes = to_volts(self.params, probes)
        events, pulse = self._keyphasor.process(angles, first)
        t = (first + np.arange(n)) / self.fs_hz
        return Block(
            first,
            t,
            np.ascontiguousarray(probes),
            np.ascontiguousarray(speeds),
            pulse,
            events,
            np.ascontiguousarray(accels),
        )


def _all_finite(a: np.ndarray) -> bool:
    """No NaN or inf in ``a``: its min and max (NaN propagates through both), two passes without the boolean
    temporary of np.isfinite(a).all()."""
    return a.size == 0 or (math.isfinite(a.min()) and math.isfinite(a.max()))


def casing_noise_factor(qd: np.ndarray, n_model: int, rtol: float) -> tuple[np.ndarray, int, float]:
    """(L, r_model, dropped): L L^T = ``qd`` (extended discrete process covariance, model states first, then casing).

    L = [[L_m, 0], [Q_cm Q_mm^+ L_m, L_s]]: the model block is factored as without the casing (stepper.noise_factor),
    so for a seed the model's noise realisation (its first ``r_model`` inputs) is the same with or without the
    sensor states; the casing rows get the part correlated with the model's increment exactly, and L_s factors the
    remainder (the Schur complement Q_cc - Q_cm Q_mm^+ Q_mc), drawn from its own stream. ``dropped``: the trace share
    of the rank cuts.
    """
    lm, dropped_m = noise_factor(qd[:n_model, :n_model], rtol)
    n_c = qd.shape[0] - n_model
    norms2 = np.einsum("ij,ij->j", lm, lm)
    lc = qd[n_model:, :n_model] @ (lm / norms2) if lm.shape[1] else np.zeros((n_c, 0))
    ls, dropped_s = noise_factor(qd[n_model:, n_model:] - lc @ lc.T, rtol)
    out = np.zeros((qd.shape[0], lm.shape[1] + ls.shape[1]))
    out[:n_model, : lm.shape[1]], out[n_model:, : lm.shape[1]], out[n_model:, lm.shape[1] :] = lm, lc, ls
    total = float(np.trace(qd))
    lost = dropped_m * float(np.trace(qd[:n_model, :n_model])) + dropped_s * float(np.trace(ls @ ls.T))
    return out, lm.shape[1], (lost / total if total > 0.0 else 0.0)


_CACHE_LOCK = threading.Lock()  # Simulator.prepare fills the caches from another thread than advance


def _cached(cache: dict, key, make):
    """cache[key], made on a miss (outside the lock); least recently used entries beyond CACHED are dropped."""
    with _CACHE_LOCK:
        value = cache.pop(key, None)
    if value is None:
        value = make()
    with _CACHE_LOCK:
        cache[key] = value
        while len(cache) > CACHED:
            del cache[next(iter(cache))]
    return value


def _rigid_mode_complement(params) -> np.ndarray:
    """Orthonormal basis (plant x plant-1) of the complement of the rigid angle mode (q = rigid rotation, q' = 0)."""
    r = np.zeros(I_PI + 1)
    r[:N_DOF] = rigid_rotation(params)
    q, _ = np.linalg.qr(np.column_stack([r, np.eye(I_PI + 1)]))
    return q[:, 1 : I_PI + 1]


def reference_dynamics(sim: Simulator):
    """Nonlinear reference f(t, x) for ``sim``'s current faults and setpoint (see compander_model.nonlinear)."""
    from .nonlinear import ReferenceDynamics

    return ReferenceDynamics(sim.params, sim._cond, sim._setpoint, sim._offset)
