"""Static journal positions inside the bearing clearances (gravity + mesh load), and the probes' DC gap.

The bearing coefficients of paper Tables 1-2 are a linearisation about a static equilibrium the paper does not give;
taken from the bearing centre (``K^-1 F``) they put the pinion-1 journals ~500 um off centre, far outside any real
clearance. The model is therefore linearised the textbook way, about the static equilibrium:

* the static load ``W_b`` of each bearing is the reaction of the static balance (weights, mesh and wheel loads,
  misalignment preload; statically determinate for a rigid rotor on two bearings, so independent of the soft
  coefficients). It is computed from the model's own static solution without reactions, ``W_b = K_b u_b``;
* the bearings' static reactions ``-W_b`` are applied as forces at the bearings (``reaction_force``), linearised in
  the bull-gear speed about the operating speed (``linearised_reaction``; exact, the loads are quadratic in speed),
  so the state's lateral coordinates are deviations from the equilibrium (zero in steady state);
* the equilibrium journal centre follows from the short-bearing (Ocvirk) load law
  ``W = f mu U L^3 / (4 C^2) eps / (1 - eps^2)^2 sqrt(pi^2 (1 - eps^2) + 16 eps^2)``, ``U = |Omega| D / 2``
  (Hamrock, Schmid & Jacobson, *Fundamentals of Fluid Film Lubrication*, 2nd ed., 2004; ``f`` the bearing fault's
  stiffness factor, i.e. a degraded film carries proportionally less), along the load rotated by the attitude angle
  ``atan(pi sqrt(1 - eps^2) / (4 eps))`` in the sense of rotation for a plain journal (``attitude`` 1) or along the
  load for a tilting-pad bearing (``attitude`` 0; the pad law is approximated by the short-bearing one). At zero
  speed the journal rests on the bearing (eps = 1);
* the probes read that centre plus the linear deviation: the simulator puts it in the constant state's column of
  the probe rows of C.

A parameter set or fault whose static position at the rated speed passes ``static.max_eccentricity_ratio`` of a
clearance is refused with the numbers.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.optimize

from .dofs import I_Q, N_DOF, ROTATION_SENSE, lateral
from .errors import FaultError
from .memo import remember
from .model import OperatingPoint, balanced
from .params import BEARINGS
from .rotor import station_matrix


def bearing_station(params, bearing: str):
    """(shaft, z_m) of a bearing."""
    shaft, side = bearing.rsplit("_", 1)
    z = -params[f"rotors.{shaft}.bearing_a_m"] if side == "1" else params[f"rotors.{shaft}.bearing_b_m"]
    return shaft, z


def load_number(eps: float) -> float:
    """Dimensionless short-bearing load eps / (1 - eps^2)^2 sqrt(pi^2 (1 - eps^2) + 16 eps^2)."""
    return eps / (1.0 - eps * eps) ** 2 * math.sqrt(math.pi**2 * (1.0 - eps * eps) + 16.0 * eps * eps)


def geometry(params, bearing: str) -> dict:
    kind = params.bearing_layout[bearing]
    g = {k: params[f"bearing_geometry.{kind}.{k}"] for k in ("diameter_m", "length_m", "radial_clearance_m")}
    g["attitude"] = params[f"bearing_geometry.{kind}.attitude"]
    return g


def equilibrium_eccentricity(params, bearing: str, load_N: float, spin_rad_s: float, capacity=1.0) -> float:
    """Eccentricity ratio of the short-bearing law for the load magnitude (1 when the journal does not turn)."""
    g = geometry(params, bearing)
    u = abs(spin_rad_s) * g["diameter_m"] / 2.0
    scale = capacity * params["oil.viscosity_Pa_s"] * u * g["length_m"] ** 3 / (4.0 * g["radial_clearance_m"] ** 2)
    if load_N <= 0.0:
        return 0.0
    if scale <= 0.0:
        return 1.0
    target = load_N / scale
    if target >= load_number(1.0 - 1e-9):
        return 1.0  # the film cannot carry the load: the journal touches (check() refuses it)
    return scipy.optimize.brentq(lambda e: load_number(e) - target, 0.0, 1.0 - 1e-12, xtol=1e-14, rtol=1e-12)


def journal_position(params, bearing: str, load: np.ndarray, spin_rad_s: float, capacity=1.0) -> np.ndarray:
    """Equilibrium journal centre (x, y) in m for the static bearing load vector ``load`` (N, on the bearing)."""
    w = float(np.hypot(*load))
    if w == 0.0:
        return np.zeros(2)
    eps = equilibrium_eccentricity(params, bearing, w, spin_rad_s, capacity)
    g = geometry(params, bearing)
    phi = g["attitude"] * math.atan2(math.pi * math.sqrt(max(0.0, 1.0 - eps * eps)), 4.0 * eps) if eps > 0 else 0.0
    sense = math.copysign(1.0, spin_rad_s) if spin_rad_s else 1.0
    c, s = math.cos(sense * phi), math.sin(sense * phi)
    direction = np.array([[c, -s], [s, c]]) @ (load / w)
    return eps * g["radial_clearance_m"] * direction


def linear_static_no_reactions(params, cond, speed_rad_s: float, coast: frozenset = frozenset()) -> dict:
    """{bearing: (u (2,) m, W (2,) N)} of the static balance without bearing reactions; W = K_b u is the load.

    ``coast``: the pinions whose mesh is in contact on the coast flank (contact.py); the mesh force's direction, and
    so the bearing loads, depend on the flank. Remembered per balanced condition (memo.py; no imbalance enters).
    """
    cond = balanced(cond)
    return remember(
        params, "static_no_reactions", cond, (speed_rad_s, coast), lambda: _static(params, cond, speed_rad_s, coast)
    )


def _static(params, cond, speed_rad_s: float, coast: frozenset) -> dict:
    from .operating import static_state
    from .statespace import system_matrix

    op = OperatingPoint(speed_rad_s, speed_rad_s, 0, coast)
    a = system_matrix(params, cond, op, reactions=False)
    q = static_state(a, speed_rad_s, params)[I_Q]
    out = {}
    for b in BEARINGS:
        shaft, z = bearing_station(params, b)
        u = station_matrix(z) @ q[lateral(shaft)]
        c = params.bearing(b)
        k = cond.bearing_factors[b][0] * np.array([[c["kxx_N_m"], c["kxy_N_m"]], [c["kyx_N_m"], c["kyy_N_m"]]])
        out[b] = (u, k @ u)
    return out


def static_loads(params, cond, speed_rad_s: float, coast: frozenset = frozenset()) -> dict:
    """{bearing: static load W (2,) N that the journal puts on the bearing}, meshes in contact on ``coast``."""
    return {b: w for b, (_, w) in linear_static_no_reactions(params, cond, speed_rad_s, coast).items()}


def reaction_force(params, loads: dict) -> np.ndarray:
    """(20,) generalised force of the bearings' static reactions ``-W_b`` on the shafts."""
    f = np.zeros(N_DOF)
    for b, w in loads.items():
        shaft, z = bearing_station(params, b)
        f[lateral(shaft)] -= station_matrix(z).T @ w
    return f


def linearised_reaction(params, cond, speed_rad_s: float, coast: frozenset = frozenset()):
    """(constant (20,), slope (20,) per rad/s of bull-gear speed): the reactions R(w) ~ R(W) + R'(W) (w - W).

    R(w) is exactly quadratic in the speed (wheel loads ~ w^2, drag ~ w), so the one-sided three-point derivative is
    exact; with the slope the reactions follow the actual speed between re-linearisations, as the aero torque does.
    Shared and read-only (remembered per balanced condition, memo.py).
    """
    cond = balanced(cond)
    return remember(
        params, "linearised_reaction", cond, (speed_rad_s, coast), lambda: _linearised(params, cond, speed_rad_s, coast)
    )


def _linearised(params, cond, speed_rad_s: float, coast: frozenset):
    d = max(0.05 * speed_rad_s, 1.0)
    r0, r1, r2 = (reaction_force(params, static_loads(params, cond, speed_rad_s + k * d, coast)) for k in range(3))
    slope = (-3.0 * r0 + 4.0 * r1 - r2) / (2.0 * d)
    return r0 - slope * speed_rad_s, slope


def positions(params, cond, speed_rad_s: float, coast: frozenset = frozenset()) -> dict:
    """{bearing: equilibrium journal centre (x, y) m} at bull-gear speed ``speed_rad_s`` under ``cond`` (the arrays
    shared and read-only: remembered per balanced condition, memo.py)."""
    cond = balanced(cond)

    def make() -> dict:
        out = {}
        for b, w in static_loads(params, cond, speed_rad_s, coast).items():
            shaft, _ = bearing_station(params, b)
            spin = ROTATION_SENSE[shaft] * params.ratio(shaft) * speed_rad_s
            out[b] = journal_position(params, b, w, spin, cond.bearing_factors[b][0])
        return out

    return dict(remember(params, "positions", cond, (speed_rad_s, coast), make))


def probe_offset(params, cond, speed_rad_s: float, coast: frozenset = frozenset()) -> np.ndarray:
    """(12,) m: the static journal centre seen by each probe (displacement toward the probe), PROBE_CHANNELS order."""
    pos = positions(params, cond, speed_rad_s, coast)
    out = []
    for b in BEARINGS:
        for axis in ("x", "y"):
            angle = params[f"sensors.probe_angle_{axis}_rad"]
            out.append(np.array([math.sin(angle), math.cos(angle)]) @ pos[b])
    return np.asarray(out)


def check(params, cond, error=FaultError) -> None:
    """Raise ``error`` naming bearing, position and clearance if a static position at the rated speed is too far out."""
    from .contact import steady_coast

    speed = params.rated_speed_rad_s()
    limit = params["static.max_eccentricity_ratio"]
    for b, e in positions(params, cond, speed, steady_coast(params, cond, speed)).items():
        clearance = geometry(params, b)["radial_clearance_m"]
        ratio = float(np.hypot(*e)) / clearance
        if ratio > limit:
            raise error(
                f"static journal position of bearing {b} at the rated {speed / (2 * math.pi):.5g} Hz would be "
                f"({e[0] * 1e6:.1f}, {e[1] * 1e6:.1f}) um, {ratio:.3f} of the {clearance * 1e6:.0f} um radial "
                f"clearance; allowed <= {limit:g} (static.max_eccentricity_ratio)"
            )
