"""The compander: elements built from parameters, fault condition and operating point, assembled (paper Eq. 43)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from . import aero
from .assembly import Assembly
from .bearing import Bearing
from .dofs import DOF_NAMES, LATERAL, ROTATION_SENSE, SHAFT_OF
from .gear_mesh import GearMesh
from .memo import remember
from .params import INERTIAS, SHAFTS, STAGES
from .rotor import RigidRotor, station_matrix
from .tooth_defects import mean_mesh_stiffness
from .torsion import Inertia, RotationalDamper, TorsionalShaft

if TYPE_CHECKING:
    from .faults import Condition
    from .params import Parameters

SHAFT_LINKS: tuple[tuple[str, str, str], ...] = (
    ("motor", "bull_gear", "motor"),
    ("pinion1", "stage1", "stage1"),
    ("pinion1", "stage2", "stage2"),
)
SHAFT_LINKS += (("pinion2", "stage3", "stage3"), ("pinion2", "expander", "expander"))


@dataclass(frozen=True)
class OperatingPoint:
    """Linearisation point: bull-gear speed (rad/s, own sense), speed setpoint (rad/s), motor mode (0 PI, +-1 sat)."""

    speed_rad_s: float
    setpoint_rad_s: float
    motor_mode: int = 0
    coast: frozenset = frozenset()  # pinions whose mesh is in contact on the coast flank (contact.py)


def spin_rad_s(params: Parameters, inertia: str, bull_speed_rad_s: float) -> float:
    """Signed common-frame spin of ``inertia`` when the bull gear turns at ``bull_speed_rad_s``."""
    return ROTATION_SENSE[inertia] * params.ratio(SHAFT_OF[inertia]) * bull_speed_rad_s


def polar_inertia(params: Parameters, shaft: str) -> float:
    """Polar inertia of a whole shaft (kg m^2): the torsional inertias it carries (motor excluded)."""
    return sum(params[f"inertias.{i}_kg_m2"] for i in INERTIAS if SHAFT_OF[i] == shaft and i != "motor")


def rigid_rotation(params: Parameters) -> np.ndarray:
    """q-vector of a rigid rotation of the whole train by 1 rad of the bull gear (K @ v = 0)."""
    v = np.zeros(len(DOF_NAMES))
    for i in INERTIAS:
        v[DOF_NAMES.index(f"{i}.theta")] = ROTATION_SENSE[i] * params.ratio(SHAFT_OF[i])
    return v


def balanced(cond: Condition) -> Condition:
    """``cond`` without its imbalances (residual and faults): everything but the imbalance exosystem's force columns
    of the system matrix (:func:`imbalance_columns`, the only use of ``cond.imbalances`` in the linear model) is a
    function of this. Set-up functions compute from it and are remembered under it (memo.py), so runs that differ
    only in their imbalances (a dataset's residual imbalance phases differ by seed) share them."""
    if not any(cond.imbalances.values()):
        return cond
    return dataclasses.replace(cond, imbalances={s: [] for s in cond.imbalances})


def build_assembly(params: Parameters, cond: Condition, op: OperatingPoint) -> Assembly:
    """Assemble M, C, K and G(Omega) for the fault condition ``cond`` at operating point ``op`` (shared, read-only:
    computed once per parameter set, balanced condition and operating point, memo.py)."""
    cond = balanced(cond)
    return remember(params, "build_assembly", cond, (op,), lambda: _assemble(params, cond, op))


def _assemble(params: Parameters, cond: Condition, op: OperatingPoint) -> Assembly:
    asm = Assembly(DOF_NAMES)
    for shaft in SHAFTS:
        dofs = [f"{shaft}.{d}" for d in LATERAL]
        rotor = RigidRotor(
            dofs,
            params[f"rotors.{shaft}.mass_kg"],
            params[f"rotors.{shaft}.transverse_inertia_kg_m2"],
            polar_inertia(params, shaft),
        )
        asm.add(rotor, spin_rad_s(params, shaft, op.speed_rad_s))
        for side, z in (
            ("1", -params[f"rotors.{shaft}.bearing_a_m"]),
            ("2", params[f"rotors.{shaft}.bearing_b_m"]),
        ):
            name = f"{shaft}_{side}"
            kf, cf = cond.bearing_factors[name]
            asm.add(Bearing(dofs, z, params.bearing(name), kf, cf))
    for i in INERTIAS:
        asm.add(Inertia(f"{i}.theta", params[f"inertias.{i}_kg_m2"]))
        asm.add(RotationalDamper(f"{i}.theta", params[f"hydrodynamic_damping.{i}_N_m_s_rad"]))
    for a, b, key in SHAFT_LINKS:
        asm.add(
            TorsionalShaft(
                f"{a}.theta",
                f"{b}.theta",
                params[f"shafts.{key}.stiffness_N_m_rad"],
                params[f"shafts.{key}.damping_N_m_s_rad"],
            )
        )
    for pinion in SHAFTS[1:]:
        asm.add(mesh_element(params, cond, pinion, pinion in op.coast))
    for stage in STAGES:
        omega = params.ratio(SHAFT_OF[stage]) * op.speed_rad_s
        damping, _ = aero.linearised(params, stage, omega, cond.load_factor[stage])
        asm.add(RotationalDamper(f"{stage}.theta", damping))
    return asm


def mesh_element(params: Parameters, cond: Condition, pinion: str, coast: bool = False) -> GearMesh:
    """Bull gear - ``pinion`` mesh with the tooth-width-dependent stiffness, on the drive or the coast flank."""
    phi = params["gears.pressure_angle_rad"]
    k = mean_mesh_stiffness(params, cond, pinion)  # width laws + the mean of any tooth defect
    dofs = ["bull_gear.x", "bull_gear.y", "bull_gear.theta", f"{pinion}.x", f"{pinion}.y", f"{pinion}.theta"]
    rb_b = params.pitch_radius_m("bull_gear") * math.cos(phi)
    rb_p = params.pitch_radius_m(pinion) * math.cos(phi)
    return GearMesh(
        dofs,
        k,
        params["gears.mesh_damping_N_s_m"],
        phi,
        params[f"gears.mesh_position_{pinion}_rad"],
        rb_b,
        rb_p,
        -1.0 if coast else 1.0,
    )


def constant_force(params: Parameters, cond: Condition, op: OperatingPoint) -> np.ndarray:
    """Generalised force (20,) that does not depend on the state: aero constants, motor torque when saturated."""
    f = np.zeros(len(DOF_NAMES))
    for stage in STAGES:
        omega = params.ratio(SHAFT_OF[stage]) * op.speed_rad_s
        _, torque = aero.linearised(params, stage, omega, cond.load_factor[stage])
        f[DOF_NAMES.index(f"{stage}.theta")] += torque
    if op.motor_mode:
        f[DOF_NAMES.index("motor.theta")] += op.motor_mode * params["motor.max_torque_N_m"]
    return f


def imbalance_columns(params: Parameters, cond: Condition, shaft: str, op: OperatingPoint) -> np.ndarray:
    """(20, 2) generalised-force columns multiplying the shaft's (cos theta, sin theta) exosystem states.

    Each imbalance U at phase p (own sense) and axial position z gives F = U Omega^2 (cos(theta + s p), sin(...)).
    """
    cols = np.zeros((len(DOF_NAMES), 2))
    sense = ROTATION_SENSE[shaft]
    omega2 = (params.ratio(shaft) * op.speed_rad_s) ** 2
    idx = [DOF_NAMES.index(f"{shaft}.{d}") for d in LATERAL]
    for amount, phase, z in cond.imbalances[shaft]:
        c, s = math.cos(sense * phase), math.sin(sense * phase)
        rot = np.array([[c, -s], [s, c]])  # force direction for (cos theta, sin theta) = (1, 0) and (0, 1)
        cols[idx, :] += amount * omega2 * station_matrix(z).T @ rot
    return cols
