"""Aerodynamic wheel loads: torque proportional to the square of the wheel speed (paper Sec. 5.1, Fig. 6).

Own-sense torque on wheel i: T_i = -sigma_i kappa_i omega_i^2 with sigma = +1 for compressor stages (absorb) and -1
for the expander (delivers); kappa_i = P_i / Omega_ref,i^3 from the power at the reference (maximum operating) point.
Linearised at the operating speed Omega: omega^2 ~ 2 Omega omega - Omega^2, i.e. a damping sigma 2 kappa Omega on the
wheel's angle rate plus a constant torque.
"""

import math

from .dofs import ROTATION_SENSE

SIGMA = {"stage1": 1.0, "stage2": 1.0, "stage3": 1.0, "expander": -1.0}


def kappa(params, stage: str) -> float:
    """Load coefficient kappa (N m s^2/rad^2) of ``stage`` at load factor 1."""
    ratio = params.ratio("pinion1" if stage in ("stage1", "stage2") else "pinion2")
    omega_ref = 2.0 * math.pi * params["aero.reference_bull_gear_hz"] * ratio
    return params[f"aero.{stage}_power_W"] / omega_ref**3


def own_torque(params, stage: str, omega_own_rad_s: float, load_factor: float = 1.0) -> float:
    """Exact own-sense load torque (N m) at wheel speed ``omega_own_rad_s``."""
    return -SIGMA[stage] * load_factor * kappa(params, stage) * omega_own_rad_s * abs(omega_own_rad_s)


def linearised(params, stage: str, omega_own_rad_s: float, load_factor: float = 1.0):
    """(damping N m s/rad on the common-frame angle rate, constant common-frame torque N m) at the given speed."""
    k = load_factor * kappa(params, stage)
    w = abs(omega_own_rad_s)
    sense = ROTATION_SENSE[stage]
    return SIGMA[stage] * 2.0 * k * w, sense * SIGMA[stage] * k * w * w
