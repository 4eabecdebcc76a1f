"""Fluid-film bearing element: full 2x2 stiffness and damping with cross-coupling (paper Eq. 23)."""

import numpy as np

from .rotor import station_matrix


class Bearing:
    """Bearing at axial position z (m) of a rigid rotor; ``coeffs`` holds kxx_N_m ... cyy_N_s_m.

    Force on the shaft: f = -K_brg u - C_brg u', u = (x, y) at the bearing, mapped to the rotor DOFs by T(z).
    """

    def __init__(self, dofs, z_m: float, coeffs: dict, stiffness_factor=1.0, damping_factor=1.0):
        self.dofs = list(dofs)
        t = station_matrix(z_m)
        kb = stiffness_factor * np.array(
            [[coeffs["kxx_N_m"], coeffs["kxy_N_m"]], [coeffs["kyx_N_m"], coeffs["kyy_N_m"]]]
        )
        cb = damping_factor * np.array(
            [[coeffs["cxx_N_s_m"], coeffs["cxy_N_s_m"]], [coeffs["cyx_N_s_m"], coeffs["cyy_N_s_m"]]]
        )
        self._k = t.T @ kb @ t
        self._c = t.T @ cb @ t

    def stiffness(self) -> np.ndarray:
        return self._k

    def damping(self) -> np.ndarray:
        return self._c
