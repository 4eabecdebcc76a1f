"""Process excitation: broadband aerodynamic forces and torques at the wheels and a motor torque ripple.

Continuous-time white noise ``w(t)`` (``E[w(t) w(s)^T] = W delta(t - s)``) enters the equations of motion as
generalised forces, ``x' = A x + G w``:

* at each wheel (stages 1-3 and the expander): radial forces in x and y at the wheel's axial position on its pinion
  (``T(z)^T`` maps them to the pinion's x, y, alpha, beta) and a torque on the wheel's angle;
* at the motor: a torque on the motor angle.

13 inputs, mutually independent. ``W = S / 2`` from the one-sided power spectral densities ``S`` in ``[process]``
(N^2/Hz, (N m)^2/Hz), times the simulator's ``process_excitation`` scale. The discretisation is exact (Van Loan):
``x[k+1] = Phi x[k] + w_d[k]`` with ``Cov(w_d) = Qd = int_0^h e^{As} G W G^T e^{A^T s} ds``, drawn as
``w_d = L u``, ``L L^T = Qd`` (``stepper.noise_factor``), ``u`` standard normal per sample from the seed's own
stream, time-major (so a run split into blocks gives the same numbers).
"""

from __future__ import annotations

import numpy as np

from .dofs import DOF_NAMES, I_V, LATERAL, N_STATE, SHAFT_OF
from .params import STAGES
from .rotor import station_matrix

STREAM_KEY = 8002  # spawn key of the process-noise random stream (independent of the measurement-noise streams)
INPUT_NAMES = tuple(f"{s}.{f}" for s in STAGES for f in ("force_x", "force_y", "torque")) + ("motor.torque",)


def force_columns(params) -> np.ndarray:
    """(20, 13) generalised force per unit input (N or N m), inputs in INPUT_NAMES order."""
    cols = np.zeros((len(DOF_NAMES), len(INPUT_NAMES)))
    for k, stage in enumerate(STAGES):
        shaft = SHAFT_OF[stage]
        idx = [DOF_NAMES.index(f"{shaft}.{d}") for d in LATERAL]
        cols[np.ix_(idx, [3 * k, 3 * k + 1])] = station_matrix(params[f"impellers.{stage}_z_m"]).T
        cols[DOF_NAMES.index(f"{stage}.theta"), 3 * k + 2] = 1.0
    cols[DOF_NAMES.index("motor.theta"), -1] = 1.0
    return cols


def input_matrix(params, mass: np.ndarray) -> np.ndarray:
    """G (N_STATE x 13): the inputs' accelerations M^-1 f in the q'' rows."""
    g = np.zeros((N_STATE, len(INPUT_NAMES)))
    g[I_V, :] = np.linalg.solve(mass, force_columns(params))
    return g


def intensity(params, scale: float = 1.0) -> np.ndarray:
    """W (13 x 13, diagonal): two-sided white-noise intensities S / 2 (N^2 s, (N m)^2 s)."""
    force, torque = params["process.wheel_force_psd_N2_Hz"], params["process.wheel_torque_psd_N2m2_Hz"]
    one_sided = [force, force, torque] * len(STAGES) + [params["process.motor_torque_psd_N2m2_Hz"]]
    return np.diag(0.5 * scale * np.asarray(one_sided))


def resolve_scale(params, value) -> float:
    """The ``process_excitation`` scale of the TOML levels (None: 1 = the TOML levels, 0 = off)."""
    from .validate import in_range

    return 1.0 if value is None else in_range("process_excitation", value, 0.0, 1.0e6)


class ProcessNoise:
    """Seeded standard-normal draws u[k] for the discrete process noise w_d = L u, time-major.

    float32 draws from an SFC64 stream (the fastest of numpy's bit generators here): the stepper then runs the
    in-chunk forced response as a float32 product (stepper module docstring) and the state recursion in float64.
    """

    def __init__(self, seed: int):
        self.rng = _stream(np.random.SeedSequence(int(seed), spawn_key=(STREAM_KEY,)))
        # the casing states' own share (simulator.casing_noise_factor): a second stream, so the model's draws do
        # not depend on the sensor model
        self.rng_sensor = _stream(np.random.SeedSequence(int(seed), spawn_key=(STREAM_KEY, 1)))

    def draw(self, rank, n: int) -> list[np.ndarray]:
        """Time-major float32 standard normals, as the stepper takes them (``Discretization.run``, no copy): [(n, rank)]
        for an int ``rank``; for the split factor (model rank, total rank): [(n, model rank)] from the model's stream,
        then (n, total - model) from the sensor stream when that is not empty."""
        if isinstance(rank, tuple):
            model, total = rank
            u = [self.rng.standard_normal((n, model), dtype=np.float32)]
            if total > model:
                u.append(self.rng_sensor.standard_normal((n, total - model), dtype=np.float32))
            return u
        return [self.rng.standard_normal((n, rank), dtype=np.float32)]


def _stream(seq: np.random.SeedSequence) -> np.random.Generator:
    return np.random.Generator(np.random.SFC64(seq))
