"""Exact discretisation and cheap block stepping of x' = A x (+ inputs held per sample).

Phi = expm(A h) is exact for the autonomous system (all deterministic inputs are exosystem states), so it is
equivalent to ZOH and FOH discretisation of the input-driven form. Outputs of a block are computed chunk-wise: with
H_k = C Phi^k (k < chunk) precomputed, the outputs of chunk j are H x_j and x_{j+1} = Phi^chunk x_j.

Per-sample inputs (``gamma``): x[k+1] = Phi x[k] + Gamma u[k], y[k] = C x[k]. Gamma comes from one of the exact
discretisations below: ``zoh_gamma`` (u held over each step), ``foh_gammas`` (u linear between samples) or
``van_loan`` + ``noise_factor`` (continuous white process noise: Gamma = L with L L^T = Qd, u[k] standard normals).
The forced part of a chunk of m samples is one block-Toeplitz product with the Markov parameters C Phi^l Gamma
(l < m), batched over all chunks of a block, so the cost per sample grows with n_u * n_out * m.

Precision: the state recursion (chunk start states, end state) is always float64. The in-chunk Toeplitz product runs
in the precision of ``u``: float64 inputs give the exact float64 path; float32 inputs (the process-noise draws) run it
as a float32 product (1.7x cheaper here, measured side by side; it is the largest single cost of stepping with process
noise). Its error does not accumulate (each chunk's forced part is computed afresh from its own inputs): 6e-8 of the
forced response's peak-to-peak (tests/model/test_stepper_inputs.py bounds it at 1e-6), below the float32 the datasets
store. The chunk-to-chunk recursion of the forced part runs in modal coordinates (:class:`_ModalChunks`).
"""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import scipy.linalg

BATCH = 16  # chunks expanded per matrix product
INPUT_CHUNK = 16  # samples per chunk when per-sample inputs are present (the Toeplitz product is O(chunk) a sample)
FREE_STRIDE = 16  # with inputs: chunk starts of the free response are expanded from every FREE_STRIDE-th one
MAX_MODAL_COND = 1.0e8  # modal chunk recursion only for a well-conditioned eigenvector basis (else a plain loop)


def zoh_gamma(a: np.ndarray, b: np.ndarray, h: float) -> np.ndarray:
    """Gamma = int_0^h e^{A s} ds B: an input held constant over each step (Van Loan's block exponential)."""
    n, m = b.shape
    blk = np.zeros((n + m, n + m))
    blk[:n, :n], blk[:n, n:] = a * h, b * h
    return scipy.linalg.expm(blk)[:n, n:]


def foh_gammas(a: np.ndarray, b: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(Gamma0, Gamma1) for an input linear between samples: x[k+1] = Phi x[k] + Gamma0 u[k] + Gamma1 u[k+1].

    With u(t_k + s) = u[k] + (u[k+1] - u[k]) s/h: Gamma1 = int_0^h e^{A(h-s)} B s/h ds, Gamma0 = int_0^h e^{A(h-s)} B ds
    - Gamma1. Both from one block exponential [[A, B, 0], [0, 0, I/h], [0, 0, 0]] h.
    """
    n, m = b.shape
    blk = np.zeros((n + 2 * m, n + 2 * m))
    blk[:n, :n], blk[:n, n : n + m], blk[n : n + m, n + m :] = a * h, b * h, np.eye(m)
    e = scipy.linalg.expm(blk)
    g_hold, g_ramp = e[:n, n : n + m], e[:n, n + m :]  # int e^{A(h-s)} B ds, int e^{A(h-s)} B s/h ds
    return g_hold - g_ramp, g_ramp


def van_loan(a: np.ndarray, g: np.ndarray, w: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(Phi, Qd) for x' = A x + G w(t) with E[w(t) w(s)^T] = W delta(t - s) (Van Loan 1978, IEEE TAC 23(3)).

    Qd = int_0^h e^{A s} G W G^T e^{A^T s} ds is the exact covariance of the state increment over one step.
    """
    n = a.shape[0]
    blk = np.zeros((2 * n, 2 * n))
    blk[:n, :n], blk[:n, n:], blk[n:, n:] = -a * h, g @ w @ g.T * h, a.T * h
    e = scipy.linalg.expm(blk)
    phi = e[n:, n:].T
    qd = phi @ e[:n, n:]
    return phi, 0.5 * (qd + qd.T)


def noise_factor(qd: np.ndarray, rtol: float = 1e-12) -> tuple[np.ndarray, float]:
    """(L, dropped): L (n x r) with L L^T = Qd but for the eigenvalues below rtol * max, whose share of trace(Qd)
    is ``dropped``. Process noise then enters as Gamma = L with u[k] ~ N(0, I_r)."""
    lam, v = np.linalg.eigh(0.5 * (qd + qd.T))
    top = float(lam.max()) if lam.size else 0.0
    if top <= 0.0:
        return np.zeros((qd.shape[0], 0)), 0.0
    keep = lam > rtol * top
    total = float(np.sum(np.clip(lam, 0.0, None)))
    dropped = float(np.sum(np.clip(lam[~keep], 0.0, None))) / total
    order = np.argsort(lam[keep])[::-1]
    return v[:, keep][:, order] * np.sqrt(lam[keep][order]), dropped


class Discretization:
    """Exact discretisation of x' = A x at step ``h_s`` with outputs y = C x; ``chunk`` samples per table.

    With ``gamma`` (n_state x n_u), per-sample inputs are added: x[k+1] = Phi x[k] + gamma u[k]; the chunk is then
    INPUT_CHUNK (the forced-response product costs O(chunk) per sample).
    """

    def __init__(self, a: np.ndarray, c: np.ndarray, h_s: float, chunk: int = 256, gamma: np.ndarray | None = None):
        self.a = a
        self.c = np.ascontiguousarray(c)
        self.h = h_s
        self.gamma = None if gamma is None else np.ascontiguousarray(gamma, dtype=float)
        self.chunk = int(chunk) if self.gamma is None else min(int(chunk), INPUT_CHUNK)
        self.phi = scipy.linalg.expm(a * h_s)
        self.n_out, self.n_state = self.c.shape
        self.table = self._output_table()
        self.phi_chunk = np.linalg.matrix_power(self.phi, self.chunk)
        self._powers = {0: np.eye(self.n_state), 1: self.phi, self.chunk: self.phi_chunk}
        if self.gamma is not None:
            self.n_in = self.gamma.shape[1]
            self._drive, self._toeplitz = self._input_tables()
            self._splits: dict = {}  # per-input-block tables (_split_tables)
            self._modal = _ModalChunks.build(a, self.phi, self.gamma, self.chunk, self._drive)
            self._free_powers = np.concatenate(
                [np.linalg.matrix_power(self.phi_chunk, k).T for k in range(FREE_STRIDE)], axis=1
            )  # (n_state, FREE_STRIDE n_state): block k = (Phi^(m k))^T
            self._phi_stride = np.linalg.matrix_power(self.phi_chunk, FREE_STRIDE)

    def _output_table(self) -> np.ndarray:
        """(n_state, n_out * chunk): column o * chunk + k holds (C_o Phi^k)^T."""
        rows = np.empty((self.chunk, self.n_out, self.n_state))
        p = self.c
        for k in range(self.chunk):
            rows[k] = p
            p = p @ self.phi
        return np.ascontiguousarray(rows.transpose(2, 1, 0).reshape(self.n_state, self.n_out * self.chunk))

    def _input_tables(self) -> tuple[np.ndarray, np.ndarray]:
        """Drive (m n_u, n_state) and Toeplitz (m n_u, n_out m) tables for inputs flattened as row i * n_u + q.

        Chunk end state: x_m = Phi^m x_0 + sum_i Phi^(m-1-i) Gamma u_i, so row i*n_u+q of Drive is
        (Phi^(m-1-i) Gamma_q)^T. Outputs: y_k = C Phi^k x_0 + sum_{i<k} C Phi^(k-1-i) Gamma u_i, so
        Toeplitz[i*n_u+q, o*m+k] = (C Phi^(k-1-i) Gamma)_oq.
        """
        m, nu, no = self.chunk, self.n_in, self.n_out
        pg = np.empty((m, self.n_state, nu))  # Phi^l Gamma, l = 0..m-1
        p = self.gamma
        for ell in range(m):
            pg[ell] = p
            p = self.phi @ p
        drive = np.ascontiguousarray(pg[::-1].transpose(0, 2, 1).reshape(m * nu, self.n_state))
        markov = np.einsum("os,lsq->loq", self.c, pg)  # C Phi^l Gamma, (m, n_out, n_u)
        toep = np.zeros((m, nu, no, m))
        for i in range(m):
            for k in range(i + 1, m):
                toep[i, :, :, k] = markov[k - 1 - i].T
        return drive, np.ascontiguousarray(toep.reshape(m * nu, no * m))

    def _chunk_starts(self, x0: np.ndarray, flats: list, tables: list, chunks: int) -> np.ndarray:
        """(chunks + 1, n_state) states at the chunk starts: x_(j+1) = Phi^m x_j + Drive^T u_j, x_0 = x0 (u_j: the
        chunk's inputs, one row of ``flats`` per input block, with ``tables`` from :meth:`_split_tables`).

        Free part Phi^(m j) x0: every FREE_STRIDE-th start by a short loop, the others from it with one product
        against the stacked powers. Forced part: in modal coordinates (:class:`_ModalChunks`), one first-order
        recursion per mode, or, for an ill-conditioned eigenbasis, the plain loop.
        """
        ns, k = self.n_state, FREE_STRIDE
        coarse = np.empty((chunks // k + 1, ns))
        coarse[0] = x0
        for j in range(1, coarse.shape[0]):
            coarse[j] = self._phi_stride @ coarse[j - 1]
        starts = (coarse @ self._free_powers).reshape(-1, ns)[: chunks + 1]
        if self._modal is not None:
            self._modal.add_forced(starts, flats, [t[2] for t in tables])
            return starts
        forced_state = sum(flat @ drive for flat, (_, drive, _) in zip(flats, tables, strict=True))
        acc = np.zeros(ns)
        for j in range(chunks):
            acc = self.phi_chunk @ acc + forced_state[j]
            starts[j + 1] += acc
        return starts

    def power(self, k: int) -> np.ndarray:
        """Phi^k, cached."""
        if k not in self._powers:
            self._powers[k] = np.linalg.matrix_power(self.phi, k)
        return self._powers[k]

    def run(self, x0: np.ndarray, n: int, u: np.ndarray | None = None):
        """Outputs (n_out, n) for samples k = 0..n-1 (sample 0 is x0) and the state after n steps.

        The chunk start states are propagated with Phi^chunk, then BATCH chunks at a time are expanded with one
        matrix product against the output table (the table is read once per batch, not once per chunk).
        ``u``: the per-sample inputs (only with ``gamma``), (n_u, n) with u[:, k] acting between samples k and k+1; or
        a sequence of time-major blocks (n, n_g) whose widths add up to n_u, in gamma's column order (the process-noise
        draws as drawn: a time-major block is the chunked input layout itself, so nothing is copied).
        """
        if u is not None:
            return self._run_driven(x0, n, self._input_parts(n, u))
        m = self.chunk
        full, rest = divmod(n, m)
        starts = np.empty((full + 1, self.n_state))
        starts[0] = x0
        for j in range(full):
            starts[j + 1] = self.phi_chunk @ starts[j]
        y = np.empty((self.n_out, n))
        y_chunks = y[:, : full * m].reshape(self.n_out, full, m)  # a view: each batch is copied in once
        for j0 in range(0, full, BATCH):
            j1 = min(full, j0 + BATCH)
            y_chunks[:, j0:j1] = (starts[j0:j1] @ self.table).reshape(j1 - j0, self.n_out, m).transpose(1, 0, 2)
        if rest:
            cols = (np.arange(self.n_out)[:, None] * m + np.arange(rest)).ravel()
            y[:, full * m :] = (starts[full] @ self.table[:, cols]).reshape(self.n_out, rest)
        return y, self.power(rest) @ starts[full]

    def _input_parts(self, n: int, u) -> list[np.ndarray]:
        if self.gamma is None:
            raise ValueError("per-sample inputs need a Discretization built with gamma")
        if isinstance(u, np.ndarray):
            if u.shape != (self.n_in, n):
                raise ValueError(f"u must have shape ({self.n_in}, {n}), got {u.shape}")
            return [np.ascontiguousarray(u.T)]
        parts = [np.ascontiguousarray(p) for p in u]
        if any(p.ndim != 2 or p.shape[0] != n for p in parts) or sum(p.shape[1] for p in parts) != self.n_in:
            shapes = [p.shape for p in parts]
            raise ValueError(f"u blocks must have shapes ({n}, n_g) with n_g adding up to {self.n_in}, got {shapes}")
        return parts

    def _split_tables(self, widths: tuple[int, ...], dtype) -> list[tuple[np.ndarray, np.ndarray, np.ndarray | None]]:
        """Per input block of ``widths`` columns: (Toeplitz, Drive, modal drive) rows of its inputs, for the chunked
        layout of a time-major block (chunk j, row i * n_g + q); the Toeplitz table in the inputs' precision, the
        others float64 (the state recursion stays float64: float32 modal increments would save 1.1 ms CPU per simulated
        s but cost 1.5e-6 of the forced response's peak-to-peak, against 1.3e-7 now). Cached per (widths, dtype)."""
        key = (widths, np.dtype(dtype).char)
        if key not in self._splits:
            m, out, lo = self.chunk, [], 0
            for w in widths:

                def rows(table, w=w, lo=lo):
                    return np.ascontiguousarray(table.reshape(m, self.n_in, -1)[:, lo : lo + w].reshape(m * w, -1))

                modal = None if self._modal is None else rows(self._modal.drive_modal)
                out.append((rows(self._toeplitz).astype(dtype), rows(self._drive), modal))
                lo += w
            self._splits[key] = out
        return self._splits[key]

    def _run_driven(self, x0: np.ndarray, n: int, parts: list[np.ndarray]):
        m = self.chunk
        chunks = -(-n // m)
        dtype = np.float32 if all(p.dtype == np.float32 for p in parts) else np.float64
        inputs = [p.astype(dtype, copy=False) for p in parts]
        if chunks * m != n:  # zero inputs past n (a copy only for a partial last chunk)
            inputs = [np.concatenate([p, np.zeros((chunks * m - n, p.shape[1]), dtype)]) for p in inputs]
        flats = [p.reshape(chunks, m * p.shape[1]) for p in inputs]  # chunk j, row i n_g + q: input q, sample j m + i
        tables = self._split_tables(tuple(p.shape[1] for p in parts), dtype)
        starts = self._chunk_starts(x0, flats, tables, chunks)
        y_all = starts[:chunks] @ self.table
        for flat, (toeplitz, _, _) in zip(flats, tables, strict=True):
            y_all += flat @ toeplitz
        y = y_all.reshape(chunks, self.n_out, m).transpose(1, 0, 2).reshape(self.n_out, chunks * m)[:, :n]
        rest = n - (chunks - 1) * m if chunks else 0
        if rest == m or chunks == 0:
            return np.ascontiguousarray(y), starts[chunks]
        # the last chunk was padded with zero inputs: step its real part from its start state
        x = starts[chunks - 1]
        uu = np.concatenate([p[n - rest : n] for p in parts], axis=1)  # (rest, n_u): row i * n_u + q when flattened
        x_end = self.power(rest) @ x + self._drive[(m - rest) * self.n_in :].T @ uu.reshape(-1)
        return np.ascontiguousarray(y), x_end


class _ModalChunks:
    """Forced chunk-start states of x[k+1] = Phi x[k] + Gamma u[k] (zero initial state) in modal coordinates.

    Only the states the inputs reach matter (R: the rows of Gamma closed under A's coupling; the rest stay zero, and
    Phi restricted to R is exact because nothing outside R depends on R). With Phi_RR = V diag(lambda) V^-1 each mode
    obeys s_(j+1) = lambda^m s_j + g_j from chunk to chunk, g_j = (V^-1 Drive_R^T u_j): within a group of GROUP chunks
    one small Toeplitz product per mode, from group to group a short loop;
    one mode of each complex-conjugate pair is kept (its state counts twice). Exact up to the basis' conditioning
    (cond(V) ~1e5 for the compander; above MAX_MODAL_COND the plain loop runs): against the plain chunk loop 6e-10 of
    the noise response's peak-to-peak (tests/model/test_stepper_inputs.py).
    """

    GROUP = 16  # chunks per group of the chunk-to-chunk recursion (within a group: one product per mode)

    def __init__(self, reach, lam_m, drive_modal, back):
        self.reach, self.drive_modal, self.back = reach, drive_modal, back
        # R as runs of consecutive states: (columns of starts, columns of the back product), added slice by slice
        # (a fancy-indexed += gathers and scatters the whole block; the sums are the same)
        idx = np.arange(reach.start, reach.stop) if isinstance(reach, slice) else np.asarray(reach)
        cuts = [0, *(np.flatnonzero(np.diff(idx) != 1) + 1).tolist(), idx.size]
        self.runs = [(slice(int(idx[lo]), int(idx[lo]) + hi - lo), slice(lo, hi)) for lo, hi in pairwise(cuts)]
        g = self.GROUP
        expo = np.arange(g + 1)[None, :] - 1 - np.arange(g)[:, None]  # k - 1 - i
        # within[q, i, k] = lam_m^(k-1-i) for i < k: the start of chunk k of a group from the increments before it
        self.within = np.where(expo >= 0, lam_m[:, None, None] ** np.maximum(expo, 0), 0.0)
        self.lam_powers = lam_m[None, :] ** np.arange(g)[:, None]  # (GROUP, modes): lam_m^k
        self.lam_group = lam_m**g

    @classmethod
    def build(cls, a, phi, gamma, m: int, drive):
        reach = np.flatnonzero(np.any(gamma != 0.0, axis=1))
        while True:
            grown = np.union1d(reach, np.flatnonzero(np.any(a[:, reach] != 0.0, axis=1)))
            if grown.size == reach.size:
                break
            reach = grown
        if reach.size == 0:
            return None
        lam, vec = np.linalg.eig(phi[np.ix_(reach, reach)])
        if not np.all(np.isfinite(lam)) or np.linalg.cond(vec) > MAX_MODAL_COND:
            return None
        inv = np.linalg.inv(vec)
        keep = lam.imag >= 0.0
        weight = np.where(lam[keep].imag > 0.0, 2.0, 1.0)
        g = drive[:, reach] @ inv[keep].T  # (m n_u, modes) complex: modal increment per input sample
        drive_modal = np.empty((g.shape[0], g.shape[1], 2))
        drive_modal[:, :, 0], drive_modal[:, :, 1] = g.real, g.imag
        v = vec[:, keep] * weight
        back = np.empty((v.shape[1], 2, reach.size))  # state = Re(v s) = v.real s.real - v.imag s.imag
        back[:, 0], back[:, 1] = v.real.T, -v.imag.T
        lam_m = lam[keep] ** m
        rows = slice(reach[0], reach[-1] + 1) if reach[-1] - reach[0] + 1 == reach.size else reach  # a slice: no copy
        return cls(rows, lam_m, drive_modal.reshape(g.shape[0], -1), back.reshape(-1, reach.size))

    def add_forced(self, starts: np.ndarray, flats: list, drives: list) -> None:
        """starts[1:, R] += forced chunk-start states of the inputs ``flats`` (per input block (chunks, m n_g), with
        its rows of ``drive_modal`` in ``drives``)."""
        chunks, gsize = flats[0].shape[0], self.GROUP
        if chunks == 0:
            return
        groups = -(-chunks // gsize)
        acc = np.zeros((groups * gsize, 2 * self.lam_group.size))  # modal increment of each chunk (re, im)
        for flat, drive in zip(flats, drives, strict=True):
            acc[:chunks] += flat @ drive
        inc = acc.view(complex)
        # f[q, n, k]: chunk k of group n from the group's own increments (zero group start), k = 0..GROUP
        f = np.matmul(inc.reshape(groups, gsize, -1).transpose(2, 0, 1), self.within)
        # the group starts by the short recursion, then every chunk of every group from its group's start at once
        begin = np.empty((groups + 1, self.lam_group.size), complex)
        begin[0] = 0.0
        edge = f[:, :, gsize].T
        for n in range(groups):
            begin[n + 1] = self.lam_group * begin[n] + edge[n]
        sigma = self.lam_powers * begin[:groups, None, :]  # (groups, GROUP, modes), C order
        sigma += f[:, :, :gsize].transpose(1, 2, 0)
        flat_sigma = sigma.reshape(-1, begin.shape[1])  # sigma_0 .. sigma_(groups GROUP - 1), then begin[groups]
        last = min(chunks, flat_sigma.shape[0] - 1)
        forced = flat_sigma[1 : chunks + 1].view(float) @ self.back
        tail = begin[groups].view(float) @ self.back if chunks == flat_sigma.shape[0] else None
        for cols, part in self.runs:
            starts[1 : last + 1, cols] += forced[:, part]
            if tail is not None:
                starts[chunks, cols] += tail[part]
