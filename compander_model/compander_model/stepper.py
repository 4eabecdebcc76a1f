"""Exact discretisation and cheap block stepping of the autonomous LTI system x' = A x.

Phi = expm(A h) is exact for this system (all inputs are exosystem states), so it is equivalent to ZOH and FOH
discretisation of the input-driven form. Outputs of a block are computed chunk-wise: with H_k = C Phi^k
(k < chunk) precomputed, the outputs of chunk j are H x_j and x_{j+1} = Phi^chunk x_j.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

BATCH = 16  # chunks expanded per matrix product


class Discretization:
    """Exact discretisation of x' = A x at step ``h_s`` with outputs y = C x; ``chunk`` samples per table."""

    def __init__(self, a: np.ndarray, c: np.ndarray, h_s: float, chunk: int = 256):
        self.a = a
        self.c = np.ascontiguousarray(c)
        self.h = h_s
        self.chunk = int(chunk)
        self.phi = scipy.linalg.expm(a * h_s)
        self.n_out, self.n_state = self.c.shape
        self.table = self._output_table()
        self.phi_chunk = np.linalg.matrix_power(self.phi, self.chunk)
        self._powers = {0: np.eye(self.n_state), 1: self.phi, self.chunk: self.phi_chunk}

    def _output_table(self) -> np.ndarray:
        """(n_state, n_out * chunk): column o * chunk + k holds (C_o Phi^k)^T."""
        rows = np.empty((self.chunk, self.n_out, self.n_state))
        p = self.c
        for k in range(self.chunk):
            rows[k] = p
            p = p @ self.phi
        return np.ascontiguousarray(rows.transpose(2, 1, 0).reshape(self.n_state, self.n_out * self.chunk))

    def power(self, k: int) -> np.ndarray:
        """Phi^k, cached."""
        if k not in self._powers:
            self._powers[k] = np.linalg.matrix_power(self.phi, k)
        return self._powers[k]

    def run(self, x0: np.ndarray, n: int):
        """Outputs (n_out, n) for samples k = 0..n-1 (sample 0 is x0) and the state after n steps.

        The chunk start states are propagated with Phi^chunk, then BATCH chunks at a time are expanded with one
        matrix product against the output table (the table is read once per batch, not once per chunk).
        """
        m = self.chunk
        full, rest = divmod(n, m)
        starts = np.empty((full + 1, self.n_state))
        starts[0] = x0
        for j in range(full):
            starts[j + 1] = self.phi_chunk @ starts[j]
        y = np.empty((self.n_out, n))
        for j0 in range(0, full, BATCH):
            j1 = min(full, j0 + BATCH)
            blk = (starts[j0:j1] @ self.table).reshape(j1 - j0, self.n_out, m)
            y[:, j0 * m : j1 * m] = blk.transpose(1, 0, 2).reshape(self.n_out, (j1 - j0) * m)
        if rest:
            cols = (np.arange(self.n_out)[:, None] * m + np.arange(rest)).ravel()
            y[:, full * m :] = (starts[full] @ self.table[:, cols]).reshape(self.n_out, rest)
        return y, self.power(rest) @ starts[full]
