"""Mesh excitation: the periodic forced response to the TVMS ripple and tooth defects, split off the stepped state.

Representation (what the stepper does, and what it neglects). The mesh force is F = k(theta) delta - E(theta) with
k = k_bar + dk(theta) (E: force lost to spall dips). k_bar (the revolution mean: tooth-width law plus the mean of any
defect) stays in the LTI system A. The rest is solved as a periodic steady state by harmonic balance: the forcing
dk (delta_bar + delta~) - E with delta_bar the quasi-static mesh deflection at the operating point and delta~ the
periodic part's own mesh deflection (the parametric term), iterated to a fixed point (Hill's method; the first
iterate is the classic additive loaded-transmission-error excitation at the mean stiffness, Randall, Vibration-based
Condition Monitoring, 2011, Sec. 2.2.3, which alone misses the modulation of the ripple by the defect's quasi-static
deflection: 20-43 % on the first sidebands). Neglected: the ripple's products with the transient part x_tr (start-up
and fault-switch transients, the imbalance response), products between defects on two different gears, harmonics at
or above the acquisition stopband. tests/model/test_gear_accuracy.py measures the result against solve_ivp with the
angle-dependent stiffness in the loop.

Exactness. The excitation is periodic in a gear's angle theta_g = ratio_g * Theta (Theta the bull-gear angle in
turns, advanced at the operating speed like the imbalance exosystem and re-synchronised to the actual angle when the
operating point changes). Its steady-state response is a Fourier series x_ss(theta_g) = Re sum_m X_m exp(i m theta_g)
with X_m = (i m omega_g - A_dd)^-1 B F_m, solved per harmonic. The stepper then advances only the rest
x_tr = x - x_ss, which obeys x_tr' = A x_tr exactly (no input), and the outputs are C x_tr + Y(theta_g,k) with
Y_m = C X_m multiplied by the measurement chain's gain at m omega_g. At a fault change the physical state x is kept
(no jump), x_tr is re-split, and the difference rings out through the model's own modes. Harmonics at or above the
acquisition stopband are dropped (they would be removed before sampling), so nothing aliases.

Evaluation: sources with few harmonics (the regular mesh ripple: one or a few GMF harmonics) are summed directly;
defect sources (hundreds of harmonics of a gear's speed) are tabulated over one revolution (>= 128 points per period
of the highest harmonic) and interpolated linearly: relative error < 3e-4 at the highest harmonic kept.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg.blas import dgemm as _dgemm

from . import measurement_chain, tooth_defects, tvms
from .contact import mesh_vectors, static_deflections
from .dofs import N_DOF
from .errors import ParameterError
from .model import build_assembly
from .params import SHAFTS

DIRECT_MAX = 8  # harmonics summed directly; more are tabulated
MAX_ITERATIONS = 60  # of the harmonic-balance fixed point (5 at the defaults)


def check_parameters(params) -> None:
    """Raise ParameterError for gear-mesh, measurement-chain or casing parameters the model cannot use."""
    from .gear_mesh import width_law_reading

    tvms.enabled(params)
    width_law_reading(params)
    for pinion in SHAFTS[1:]:
        tvms.pair_stiffnesses(params, pinion, 1.0)  # contact ratio in (1, 2), stiffness ratio in [1, 2]
    measurement_chain.anti_alias_gain(params, 0.0, 1.0)
    for key in ("casing.damping_ratio", "measurement.accelerometer_damping_ratio"):
        if not params[key] < 1.0:
            raise ParameterError(f"{key} = {params[key]:g}; allowed (0, 1)")


def bull_turns_period(params) -> int:
    """Bull-gear turns after which every gear is back at its start angle (3 for 224/32/24 teeth)."""
    period = 1
    n_b = tooth_defects.teeth(params, "bull_gear")
    for pinion in SHAFTS[1:]:
        n_p = tooth_defects.teeth(params, pinion)
        period = math.lcm(period, n_p // math.gcd(n_b, n_p))
    return period


def bull_turns(params, theta_bull_rad: float) -> float:
    """The bull-gear angle in turns, reduced modulo the common period of all gears (exact phases for every gear)."""
    period = bull_turns_period(params)
    return math.fmod(theta_bull_rad / (2.0 * math.pi), period) % period


class _Source:
    """Excitation periodic in one variable u = frac(ratio * Theta): harmonics m, state and output amplitudes."""

    def __init__(self, ratio, m, x_amp, y_amp):
        self.ratio, self.m, self.x_amp, self.y_amp = ratio, m, x_amp, y_amp
        self.table = None
        self._zero = int(m.size > 0 and m[0] == 0)  # harmonic 0 (the mean) comes first when present
        self._ramp_kept = (-1, 0.0, None)  # (n, dturns, ramp) of the last block
        self.direct = np.hstack([y_amp.real, -y_amp.imag])  # y = direct @ [cos(m 2 pi u); sin(m 2 pi u)]
        if m.size > DIRECT_MAX:
            g = 1 << max(8, math.ceil(math.log2(128 * int(m.max()))))
            coef = np.zeros((y_amp.shape[0], g // 2 + 1), dtype=complex)
            coef[:, m] = y_amp * np.where(m == 0, 1.0, 0.5) * g
            tab = np.fft.irfft(coef, g, axis=1)
            self.table = np.ascontiguousarray(np.concatenate([tab, tab[:, :1]], axis=1))

    def phase(self, turns: float) -> float:
        return (self.ratio * turns) % 1.0

    def state(self, turns: float) -> np.ndarray:
        return (self.x_amp @ np.exp(2j * math.pi * self.m * self.phase(turns))).real

    def _ramp(self, n: int, dturns: float) -> np.ndarray:
        """(ratio dturns) k, k = 0..n-1: the same for every block of n samples at one operating point (kept)."""
        kept = self._ramp_kept
        if kept[0] != n or kept[1] != dturns:
            kept = self._ramp_kept = (n, dturns, (self.ratio * dturns) * np.arange(n))  # one atomic replacement
        return kept[2]

    def add_outputs(self, y: np.ndarray, turns: float, dturns: float) -> None:
        n = y.shape[1]
        u = self.phase(turns) + self._ramp(n, dturns)
        u -= np.floor(u)  # = u % 1.0 bit for bit (floor and the difference are exact), 4x cheaper than np.remainder
        if self.table is None:
            k, z = self.m.size, self._zero
            basis = np.empty((2 * k, n))
            basis[:z], basis[k : k + z] = 1.0, 0.0  # harmonic 0: cos 0 = 1, sin 0 = 0 exactly, nothing to evaluate
            arg = np.multiply.outer(self.m[z:], u)
            arg *= 2.0 * math.pi
            np.cos(arg, out=basis[z:k])
            np.sin(arg, out=basis[k + z :])
            if y.flags.c_contiguous and y.dtype == np.float64:  # y^T += basis^T direct^T in place: no temporary
                _dgemm(1.0, basis.T, self.direct.T, 1.0, y.T, overwrite_c=True)
            else:
                y += self.direct @ basis
            return
        g = self.table.shape[1] - 1
        pos = u * g
        i = np.minimum(pos.astype(np.intp), g - 1)
        f = pos - i
        left = np.take(self.table, i, axis=1)
        right = np.take(self.table, i + 1, axis=1)
        y += left
        y += (right - left) * f


class MeshExcitation:
    """Periodic steady-state response to the mesh excitation at one operating point and fault condition.

    ``a``: system matrix, ``c``: output matrix (rows in ``groups``, measurement_chain.GROUPS), ``dyn``: indices of the
    states that respond (plant q, q', controller integral, and any appended sensor states).
    """

    def __init__(self, params, cond, op, a, c, dyn, groups, fs_hz: float):
        self.sources = []
        self.iterations = {}
        w_bull = op.speed_rad_s
        self.turns_per_sample = w_bull / (2.0 * math.pi * fs_hz)
        self._period = bull_turns_period(params)
        if w_bull <= 0.0:
            return
        self._params, self._dyn, self._w = params, np.asarray(dyn), w_bull
        self.deflections = static_deflections(params, cond, op)
        h = mesh_vectors(params, cond, op)
        self._coast = op.coast
        self._meshes = SHAFTS[1:]
        self._means = {p: tooth_defects.width_law_stiffness(params, cond, p) for p in self._meshes}
        f_stop = measurement_chain.stopband_hz(params, fs_hz)
        minv = np.linalg.inv(build_assembly(params, cond, op).M)
        self._a_dd = a[np.ix_(dyn, dyn)]
        self._b = np.zeros((len(dyn), len(self._meshes)))  # B h_i: the mesh force directions in the dynamic states
        v_rows = np.searchsorted(dyn, N_DOF + np.arange(N_DOF))
        q_rows = np.searchsorted(dyn, np.arange(N_DOF))
        self._h = np.zeros((len(self._meshes), len(dyn)))  # delta_i = h_i . x
        for i, p in enumerate(self._meshes):
            self._b[v_rows, i] = minv @ h[p]
            self._h[i, q_rows] = h[p]
        self._c_dd, self._groups, self._fs, self._n_state = c[:, dyn], groups, fs_hz, a.shape[0]
        n_b = tooth_defects.teeth(params, "bull_gear")
        ripple = tvms.enabled(params)
        if ripple:
            self._add(float(n_b), self._harmonics(n_b, f_stop), {})
        for gear in SHAFTS:
            defects = [d for d in cond.tooth_defects if d[1] == gear]
            if defects:
                self._add(params.ratio(gear), self._harmonics(params.ratio(gear), f_stop), {gear: defects}, ripple)

    def _harmonics(self, ratio: float, f_stop: float) -> np.ndarray:
        """Harmonics 0, 1, ... of the source variable below the acquisition stopband."""
        f_rot = ratio * self._w / (2.0 * math.pi)
        m = np.arange(0, int(f_stop / f_rot) + 2)
        return m[m * f_rot < f_stop]

    def _ripple(self, ratio: float, m: np.ndarray, gear_defects: dict, regular: bool) -> tuple:
        """(dk, te): one-sided amplitudes per mesh (n_mesh, len(m)) of the stiffness ripple and lost spall force."""
        params = self._params
        n_b = tooth_defects.teeth(params, "bull_gear")
        dk = np.zeros((len(self._meshes), m.size), dtype=complex)
        te = np.zeros_like(dk)
        teeth_per_turn = n_b / ratio  # mesh cycles per turn of the source variable
        if regular:
            step = int(round(teeth_per_turn))
            sel = (m % step == 0) & (m > 0)
            n = m[sel] // step
            for i, p in enumerate(self._meshes):
                if n.size:
                    amp = tvms.mesh_harmonics(params, p, self._means[p], int(n.max()))[n - 1]
                    offset = tooth_defects.mesh_offset_pitches(params, p, p in self._coast)
                    dk[i, sel] = amp * np.exp(-2j * math.pi * n * offset)
                    # unloaded static TE e cos(mesh angle) (profile / manufacturing error): lost force k_bar e
                    first = sel & (m == step)
                    te[i, first] += self._means[p] * params["tvms.static_te_m"] * np.exp(-2j * math.pi * offset)
        for gear, defects in gear_defects.items():
            coeffs = tooth_defects.gear_coefficients(
                params, gear, defects, self._means, self.deflections, m, self._coast
            )
            for i, p in enumerate(self._meshes):
                if p in coeffs:
                    d, t = coeffs[p]
                    dk[i] += np.where(m > 0, d, 0.0)
                    te[i] += t
        return dk, te

    def _response(self, ratio: float, m: np.ndarray, dk: np.ndarray, te: np.ndarray):
        """Periodic solution with the parametric term: per harmonic X_m for F_i = dk_i (delta_bar_i + delta~_i) - te_i.

        Fixed-point (Hill) iteration on the mesh deflections delta~ = h . x_ss; products in the angle domain on a grid
        4x oversampled (no aliasing of the products), truncated to the harmonics kept. The first iterate is the
        additive model dk delta_bar - te.
        """
        omega = m * ratio * self._w
        nd = len(self._dyn)
        cols = np.empty((m.size, nd, len(self._meshes)), dtype=complex)
        for k, w in enumerate(omega):
            if w == 0.0:  # static shift (the rigid rotation is a null direction: least squares gives one solution)
                cols[k] = np.linalg.lstsq(-self._a_dd, self._b, rcond=None)[0]
            else:
                cols[k] = np.linalg.solve(1j * w * np.eye(nd) - self._a_dd, self._b)
        trans = np.einsum("id,mdj->mij", self._h, cols)  # delta_i per unit force on mesh j, per harmonic
        grid = 1 << max(4, math.ceil(math.log2(4 * int(m.max()) + 4)))

        def to_grid(amp):  # one-sided amplitudes at harmonics m -> values on the grid
            coef = np.zeros((amp.shape[0], grid // 2 + 1), dtype=complex)
            coef[:, m] = amp * np.where(m == 0, 1.0, 0.5) * grid
            return np.fft.irfft(coef, grid, axis=1)

        def from_grid(vals):
            coef = np.fft.rfft(vals, axis=1)[:, m] / grid
            return coef * np.where(m == 0, 1.0, 2.0)

        dbar = np.array([self.deflections[p] for p in self._meshes])
        dk_grid = to_grid(dk)
        base = dk * dbar[:, None] - te
        force = base
        delta = np.zeros_like(base)
        self.iterations[ratio] = None  # not converged: the additive first iterate is used
        for it in range(1, MAX_ITERATIONS + 1):
            new_delta = -np.einsum("mij,jm->im", trans, force)
            change = np.max(np.abs(new_delta - delta))
            delta = new_delta
            force = base + from_grid(dk_grid * to_grid(delta))
            if not np.all(np.isfinite(force)):
                break
            if change <= 1e-9 * max(np.max(np.abs(delta)), 1e-30):
                self.iterations[ratio] = it
                return -np.einsum("mdj,jm->dm", cols, force)
        return -np.einsum("mdj,jm->dm", cols, base)

    def _add(self, ratio: float, m: np.ndarray, gear_defects: dict, regular: bool = True) -> None:
        if m.size == 0:
            return
        dk, te = self._ripple(ratio, m, gear_defects, regular)
        x_amp = self._response(ratio, m, dk, te)
        if gear_defects and regular:  # the regular ripple alone is the mesh source: keep only what the defects add
            dk0, te0 = self._ripple(ratio, m, {}, True)
            x_amp = x_amp - self._response(ratio, m, dk0, te0)
        gains = measurement_chain.row_gains(self._params, self._groups, m * ratio * self._w / (2 * math.pi), self._fs)
        full = np.zeros((self._n_state, m.size), dtype=complex)
        full[self._dyn] = x_amp
        self.sources.append(_Source(ratio, m, full, (self._c_dd @ x_amp) * gains))

    def wrap(self, turns: float) -> float:
        return turns % self._period

    @property
    def active(self) -> bool:
        return bool(self.sources)

    def state(self, turns: float) -> np.ndarray:
        """The periodic steady-state part of the full state at bull-gear angle ``turns``."""
        return sum(s.state(turns) for s in self.sources)

    def add_outputs(self, y: np.ndarray, turns: float, dturns: float) -> None:
        """Add the excitation's outputs for samples k = 0..n-1 at bull-gear angle turns + k dturns."""
        for s in self.sources:
            s.add_outputs(y, turns, dturns)
