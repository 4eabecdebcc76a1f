"""Torsional elements: lumped inertia, shaft (stiffness + damping) and hydrodynamic damping B_t (paper Eqs. 1-9)."""

import numpy as np


class Inertia:
    """Lumped polar inertia J (kg m^2) on one angle DOF."""

    def __init__(self, dof, inertia_kg_m2: float):
        self.dofs = [dof]
        self.j = inertia_kg_m2

    def mass(self) -> np.ndarray:
        return np.array([[self.j]])


class TorsionalShaft:
    """Shaft between two angle DOFs: torque k (theta_a - theta_b) + c (theta_a' - theta_b')."""

    def __init__(self, dof_a, dof_b, stiffness_N_m_rad: float, damping_N_m_s_rad: float):
        self.dofs = [dof_a, dof_b]
        self.k = stiffness_N_m_rad
        self.c = damping_N_m_s_rad

    @staticmethod
    def _pair(value: float) -> np.ndarray:
        return value * np.array([[1.0, -1.0], [-1.0, 1.0]])

    def stiffness(self) -> np.ndarray:
        return self._pair(self.k)

    def damping(self) -> np.ndarray:
        return self._pair(self.c)


class RotationalDamper:
    """Damping torque -B theta' to ground (hydrodynamic bearing drag, windage, linearised load)."""

    def __init__(self, dof, damping_N_m_s_rad: float):
        self.dofs = [dof]
        self.b = damping_N_m_s_rad

    def damping(self) -> np.ndarray:
        return np.array([[self.b]])
