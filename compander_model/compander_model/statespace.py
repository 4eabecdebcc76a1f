"""State-space form (paper Eqs. 44-45) extended with the speed controller and an imbalance exosystem.

x = [q, q', z, (cos theta_s, sin theta_s) for each shaft s, 1]. The exosystem rotates at the shaft's operating speed
so that imbalance forces m e Omega^2 (cos, sin) and all constant inputs are states: the augmented system is
autonomous and LTI at a fixed operating point, and its exact discretisation is a single matrix exponential.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg

from . import clearance, exosystem, gravity, misalignment
from .dofs import DOF_NAMES, I_EXO, I_ONE, I_OSC, I_PI, I_V, N_DOF, N_STATE, ROTATION_SENSE, lateral
from .memo import remember
from .model import OperatingPoint, build_assembly, constant_force, imbalance_columns, spin_rad_s
from .params import INERTIAS, SHAFTS
from .rotor import station_matrix
from .sensors import probe_layout

if TYPE_CHECKING:
    from .assembly import Assembly
    from .faults import Condition
    from .params import Parameters


def mechanical_matrix(asm: Assembly) -> np.ndarray:
    """40x40 first-order matrix [[0, I], [-M^-1 K, -M^-1 (C + G)]] of paper Eq. (45)."""
    minv_k = np.linalg.solve(asm.M, asm.K)
    minv_d = np.linalg.solve(asm.M, asm.damping_with_gyro())
    n = asm.M.shape[0]
    return np.block([[np.zeros((n, n)), np.eye(n)], [-minv_k, -minv_d]])


def system_matrix(params: Parameters, cond: Condition, op: OperatingPoint, reactions: bool = True) -> np.ndarray:
    """Augmented autonomous system matrix A (N_STATE x N_STATE) at operating point ``op``.

    With ``reactions`` the bearings' static reactions (clearance.py), linearised in the bull-gear speed about the
    operating speed, are added: the lateral states are then deviations from the static equilibrium.
    Shared and read-only (computed once per parameter set, condition and operating point, memo.py): copy to change.
    """
    return remember(params, "system_matrix", cond, (op, reactions), lambda: _system(params, cond, op, reactions))


def _system(params: Parameters, cond: Condition, op: OperatingPoint, reactions: bool) -> np.ndarray:
    asm = build_assembly(params, cond, op)
    a = np.zeros((N_STATE, N_STATE))
    a[: 2 * N_DOF, : 2 * N_DOF] = mechanical_matrix(asm)
    forces = np.zeros((N_DOF, N_STATE))  # generalised force = forces @ x
    forces[:, I_ONE] = constant_force(params, cond, op)
    motor = DOF_NAMES.index("motor.theta")
    if op.motor_mode == 0:
        kp, ki = params["motor.kp_N_m_s_rad"], params["motor.ki_N_m_rad"]
        forces[motor, N_DOF + motor] -= kp
        forces[motor, I_PI] += ki
        forces[motor, I_ONE] += kp * op.setpoint_rad_s
        a[I_PI, N_DOF + motor] = -1.0
        a[I_PI, I_ONE] = op.setpoint_rad_s
    for shaft in SHAFTS:
        ic, is_ = I_EXO[shaft]
        forces[:, [ic, is_]] += imbalance_columns(params, cond, shaft, op)
        w = spin_rad_s(params, shaft, op.speed_rad_s)
        a[ic, is_] = -w
        a[is_, ic] = w
    forces[:, I_ONE] += gravity.weight_force(params) + misalignment.preload_force(params, cond)
    if reactions:
        constant, slope = clearance.linearised_reaction(params, cond, op.speed_rad_s, op.coast)
        forces[:, I_ONE] += constant
        forces[:, N_DOF + DOF_NAMES.index("bull_gear.theta")] += slope
    for name, (ic, is_) in I_OSC.items():
        forces[:, [ic, is_]] += exosystem.columns(name, params, cond, op)
        w = exosystem.frequency_rad_s(name, params, cond, op)
        a[ic, is_] = -w
        a[is_, ic] = w
    a[I_V, :] += np.linalg.solve(asm.M, forces)
    return a


def input_matrix(params: Parameters, cond: Condition, op: OperatingPoint) -> np.ndarray:
    """B (N_STATE x 20): generalised external forces u (N, N m) enter as M^-1 u in the q'' rows."""
    asm = build_assembly(params, cond, op)
    b = np.zeros((N_STATE, N_DOF))
    b[I_V, :] = np.linalg.inv(asm.M)
    return b


def output_matrix(params: Parameters) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(C_probe 12 x N, C_speed 8 x N, C_angle 3 x N): probe displacements (m), own-sense speeds, shaft angles."""
    rows = []
    for shaft, z, angle in probe_layout(params):
        direction = np.array([np.sin(angle), np.cos(angle)])
        row = np.zeros(N_STATE)
        row[lateral(shaft)] = direction @ station_matrix(z)
        rows.append(row)
    c_probe = np.array(rows)
    c_speed = np.zeros((len(INERTIAS), N_STATE))
    for k, i in enumerate(INERTIAS):
        c_speed[k, N_DOF + DOF_NAMES.index(f"{i}.theta")] = ROTATION_SENSE[i]
    c_angle = np.zeros((len(SHAFTS), N_STATE))
    for k, s in enumerate(SHAFTS):
        c_angle[k, DOF_NAMES.index(f"{s}.theta")] = ROTATION_SENSE[s]
    return c_probe, c_speed, c_angle


def eigenvalues(a: np.ndarray) -> np.ndarray:
    """Eigenvalues of the plant part (q, q', z) of an augmented system matrix."""
    n = 2 * N_DOF + 1
    return scipy.linalg.eigvals(a[:n, :n])
