"""Natural frequencies, damping ratios and mode shapes of the mechanical system at a speed (Campbell data)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .dofs import DOF_NAMES, N_DOF
from .faults import FaultRecord, condition_from, fault_defaults, validate_fault
from .model import OperatingPoint, build_assembly
from .statespace import mechanical_matrix


@dataclass(frozen=True)
class ModalResult:
    """Modes sorted by damped natural frequency. ``shapes``: (20, n_modes) complex displacement eigenvectors."""

    speed_hz: float
    freq_hz: np.ndarray
    natural_hz: np.ndarray
    damping_ratio: np.ndarray
    shapes: np.ndarray
    dof_names: tuple


def modes(params, speed_hz: float, faults=(), min_hz: float = 0.01) -> ModalResult:
    """Modes of M q'' + (C + G(Omega)) q' + K q = 0 at bull-gear speed ``speed_hz`` (rigid-body modes dropped).

    The aerodynamic loads enter linearised (their damping); the speed controller is not part of the mechanical system.
    """
    records = [
        FaultRecord(k, f.kind, f.target, validate_fault(f, fault_defaults(params, f), params), 0)
        for k, f in enumerate(faults)
    ]
    cond = condition_from(records, params)
    omega = 2.0 * math.pi * speed_hz
    asm = build_assembly(params, cond, OperatingPoint(omega, omega, 0))
    lam, vec = scipy.linalg.eig(mechanical_matrix(asm))
    keep = (lam.imag > 2.0 * math.pi * min_hz) & (np.abs(lam) > 1e-6)
    lam, vec = lam[keep], vec[:N_DOF, keep]
    order = np.argsort(lam.imag)
    lam, vec = lam[order], vec[:, order]
    vec = vec / vec[np.argmax(np.abs(vec), axis=0), np.arange(vec.shape[1])]
    return ModalResult(
        speed_hz,
        lam.imag / (2 * math.pi),
        np.abs(lam) / (2 * math.pi),
        -lam.real / np.abs(lam),
        vec,
        DOF_NAMES,
    )


def dominant_dofs(result: ModalResult, mode: int, count: int = 3) -> list:
    """Names of the ``count`` DOFs with the largest participation in ``mode`` (by |shape|)."""
    amp = np.abs(result.shapes[:, mode])
    return [result.dof_names[i] for i in np.argsort(amp)[::-1][:count]]
