"""Rigid-rotor lateral element: translation x, y and tilts alpha, beta with gyroscopic coupling (paper Eqs. 10-21)."""

import numpy as np


def station_matrix(z_m: float) -> np.ndarray:
    """Map (x, y, alpha, beta) of a rigid rotor to the (x, y) displacement of the section at axial position z."""
    return np.array([[1.0, 0.0, z_m, 0.0], [0.0, 1.0, 0.0, -z_m]])


class RigidRotor:
    """Lumped rigid rotor at its gear: mass, transverse inertia I_T and polar inertia I_P (kg, kg m^2).

    The gyroscopic matrix is given per unit spin speed (rad/s, signed about +z):
    I_T beta'' + I_P Omega alpha' = M_x and I_T alpha'' - I_P Omega beta' = M_y.
    """

    def __init__(self, dofs, mass_kg: float, transverse_inertia_kg_m2: float, polar_inertia_kg_m2: float):
        self.dofs = list(dofs)
        self.mass_kg = mass_kg
        self.it = transverse_inertia_kg_m2
        self.ip = polar_inertia_kg_m2

    def mass(self) -> np.ndarray:
        return np.diag([self.mass_kg, self.mass_kg, self.it, self.it])

    def gyro(self) -> np.ndarray:
        g = np.zeros((4, 4))
        g[2, 3] = -self.ip
        g[3, 2] = self.ip
        return g
