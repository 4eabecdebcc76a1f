"""Which flank is in contact: the quasi-static mesh deflection and the drive/coast flank switch.

When a pinion's mesh load changes sign (a strong expander, ``aero_load:expander:1.5``: -531 N on pinion 2; a setpoint
drop with the motor torque saturated: down to -1.5 kN), the teeth leave the drive flank and meet on the coast flank:
the line of action mirrors about the centre line (gear_mesh.GearMesh, flank = -1). Without backlash (not modelled)
the switch is immediate. Rule (with hysteresis ``SWITCH_M``): at each stepper segment (one 10 ms chunk during
transients) the sign of each mesh's transmission error r_bB theta_B + r_bP theta_P of the current state decides the
flank (coast below -SWITCH_M, drive above +SWITCH_M). The state is continuous (no jump); A changes, so the mesh
force steps: its separating (radial) component changes sign, a step of about 2 sin(phi) |F| at the switch, small
because the switch comes as the load crosses zero (within one segment). The steady state starts on the flank the
quasi-static load calls for. The coast flank's pair pattern is shifted by half a pitch (standard tooth thickness,
no backlash).
"""

from __future__ import annotations

import math

import numpy as np

from .dofs import I_ONE, I_PI, I_Q, I_V, INDEX, N_DOF
from .memo import remember
from .model import OperatingPoint, balanced, mesh_element, rigid_rotation
from .params import SHAFTS

SWITCH_M = 2.0e-6  # hysteresis of the flank switch (m of transmission error): above the imbalance vibration


def quasi_static_q(params, cond, op) -> np.ndarray:
    """Generalised displacements (20,) of the quasi-static state at ``op`` (gauge theta_B = 0), in the model's frame.

    The train turns rigidly at the operating speed with a uniform angular acceleration alpha:
    M^-1 (-K q - (C + G) v Omega + f) = v alpha, with f every constant generalised force of the system matrix
    (aero constants, rotor weights, misalignment preload and the bearings' static reactions, so the lateral
    coordinates are deviations from the static equilibrium as in the stepped state; statespace.system_matrix). In PI
    mode the motor torque balances the loads (the controller integral is free, alpha = 0, the steady state at that
    speed); with the torque saturated it is in f and alpha follows. The mesh compressions h . q do not depend on the
    frame (the mesh loads follow from the torsional balance alone); the transmission errors do, and the flank
    decision compares them with the stepped state's (next_coast), so both must be in the same frame.
    Shared and read-only (it does not see the imbalances: remembered per balanced condition, memo.py).
    """
    cond = balanced(cond)
    return remember(params, "quasi_static_q", cond, (op,), lambda: _quasi_static_q(params, cond, op))


def _quasi_static_q(params, cond, op) -> np.ndarray:
    from .statespace import system_matrix

    a = system_matrix(params, cond, op)
    v = rigid_rotation(params)
    n = N_DOF
    rows = a[I_V]
    lhs = np.zeros((n + 1, n + 1))
    lhs[:n, :n] = rows[:, I_Q]
    lhs[:n, n] = rows[:, I_PI] if op.motor_mode == 0 else -v
    lhs[n, INDEX["bull_gear.theta"]] = 1.0
    rhs = np.zeros(n + 1)
    rhs[:n] = -(rows[:, I_V] @ v * op.speed_rad_s + rows[:, I_ONE])
    return np.linalg.solve(lhs, rhs)[:n]


def mesh_vectors(params, cond, op) -> dict:
    """pinion -> h (20,): the mesh compression delta = h . q on the flank in contact at ``op`` (gear_mesh)."""
    out = {}
    for pinion in SHAFTS[1:]:
        el = mesh_element(params, cond, pinion, pinion in op.coast)
        h = np.zeros(N_DOF)
        h[[INDEX[d] for d in el.dofs]] = el.h
        out[pinion] = h
    return out


def static_deflections(params, cond, op) -> dict:
    """pinion -> quasi-static mesh deflection delta_bar (m); > 0 when the bull gear drives."""
    q = quasi_static_q(params, cond, op)
    return {p: float(h @ q) for p, h in mesh_vectors(params, cond, op).items()}


def transmission_errors(params, cond, q: np.ndarray) -> dict:
    """pinion -> r_bB theta_B + r_bP theta_P (m): the torsional relative displacement along the line of action.

    > 0 when the bull gear leads (drive flank loaded), < 0 when the pinion leads (coast flank). It does not depend on
    the flank chosen, so deciding on it cannot chatter (the full compression also holds the lateral bearing
    deflection built up under the previous flank's load).
    """
    cos_phi = math.cos(params["gears.pressure_angle_rad"])
    rb_bull = params.pitch_radius_m("bull_gear") * cos_phi
    theta_bull = q[INDEX["bull_gear.theta"]]
    return {
        p: float(rb_bull * theta_bull + params.pitch_radius_m(p) * cos_phi * q[INDEX[f"{p}.theta"]]) for p in SHAFTS[1:]
    }


def steady_coast(params, cond, setpoint_rad_s: float) -> frozenset:
    """The coast-flank set of the steady state at the setpoint: meshes whose static drive-flank load is negative."""
    cond = balanced(cond)

    def make() -> frozenset:
        q = quasi_static_q(params, cond, OperatingPoint(setpoint_rad_s, setpoint_rad_s, 0))
        return frozenset(p for p, te in transmission_errors(params, cond, q).items() if te < 0.0)

    return remember(params, "steady_coast", cond, (setpoint_rad_s,), make)


def next_coast(params, cond, op, q: np.ndarray) -> frozenset:
    """The coast-flank set after checking each mesh's transmission error (hysteresis +-SWITCH_M)."""
    coast = set(op.coast)
    for pinion, te in transmission_errors(params, cond, q).items():
        if te < -SWITCH_M:
            coast.add(pinion)
        elif te > SWITCH_M:
            coast.discard(pinion)
    return frozenset(coast)
