"""Scatter-add assembly of element matrices into global M, C, K and the unit-speed gyroscopic matrices."""

import numpy as np


class Assembly:
    """Global matrices over ``dof_names``. Elements expose ``dofs`` and any of mass/damping/stiffness/gyro()."""

    def __init__(self, dof_names):
        self.dof_names = tuple(dof_names)
        self.index = {n: i for i, n in enumerate(self.dof_names)}
        n = len(self.dof_names)
        self.M = np.zeros((n, n))
        self.C = np.zeros((n, n))
        self.K = np.zeros((n, n))
        self.G = np.zeros((n, n))

    def add(self, element, spin_rad_s: float = 0.0):
        """Add ``element``; its gyroscopic matrix (if any) is scaled by ``spin_rad_s`` (signed, about +z)."""
        idx = [self.index[d] for d in element.dofs]
        block = np.ix_(idx, idx)
        for attr, target, scale in (
            ("mass", self.M, 1.0),
            ("damping", self.C, 1.0),
            ("stiffness", self.K, 1.0),
            ("gyro", self.G, spin_rad_s),
        ):
            method = getattr(element, attr, None)
            if method is not None:
                target[block] += scale * method()
        return self

    def damping_with_gyro(self) -> np.ndarray:
        """C + G(Omega): the matrix multiplying q' in M q'' + (C + G) q' + K q = f."""
        return self.C + self.G
