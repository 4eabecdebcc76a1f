"""The per-block path made cheaper must give the numbers of the code it replaced, bit for bit.

Each test holds the replaced code as it was (``_old_*``: main before the change) and compares on the simulator's own
tables and data: the modal chunk recursion, the free (noise-free) stepping, the mesh-excitation outputs, the keyphasor
detector and the finite check.
"""

import copy
import math

import numpy as np
import pytest
from compander_model.faults import FaultSpec
from compander_model.noise import NoiseConfig
from compander_model.simulator import _all_finite
from compander_model.stepper import BATCH
from scipy.linalg.blas import dgemm as _dgemm

from compander_model import Simulator, load_parameters


def _old_add_forced(mo, starts, flats, drives):
    """_ModalChunks.add_forced before: one Python iteration per group for every chunk, a fancy-indexed add."""
    chunks, gsize = flats[0].shape[0], mo.GROUP
    if chunks == 0:
        return
    groups = -(-chunks // gsize)
    acc = np.zeros((groups * gsize, 2 * mo.lam_group.size))
    for flat, drive in zip(flats, drives, strict=True):
        acc[:chunks] += flat @ drive
    inc = acc.view(complex)
    f = np.matmul(inc.reshape(groups, gsize, -1).transpose(2, 0, 1), mo.within)
    sigma = np.empty((groups, gsize, mo.lam_group.size), complex)
    start = np.zeros(mo.lam_group.size, complex)
    for n in range(groups):
        sigma[n] = mo.lam_powers * start + f[:, n, :gsize].T
        start = mo.lam_group * start + f[:, n, gsize]
    flat_sigma = sigma.reshape(-1, start.size)
    starts[1 : min(chunks, flat_sigma.shape[0] - 1) + 1, mo.reach] += flat_sigma[1 : chunks + 1].view(float) @ mo.back
    if chunks == flat_sigma.shape[0]:
        starts[chunks, mo.reach] += start.view(float) @ mo.back


def _old_add_outputs(src, y, turns, dturns):
    """mesh_excitation._Source.add_outputs before: np.remainder, every harmonic's cos and sin evaluated."""
    n = y.shape[1]
    u = (src.phase(turns) + (src.ratio * dturns) * np.arange(n)) % 1.0
    if src.table is None:
        k = src.m.size
        arg = np.multiply.outer(src.m, u)
        arg *= 2.0 * math.pi
        basis = np.empty((2 * k, n))
        np.cos(arg, out=basis[:k])
        np.sin(arg, out=basis[k:])
        if y.flags.c_contiguous and y.dtype == np.float64:
            _dgemm(1.0, basis.T, src.direct.T, 1.0, y.T, overwrite_c=True)
        else:
            y += src.direct @ basis
        return
    g = src.table.shape[1] - 1
    pos = u * g
    i = np.minimum(pos.astype(np.intp), g - 1)
    f = pos - i
    left = np.take(src.table, i, axis=1)
    right = np.take(src.table, i + 1, axis=1)
    y += left
    y += (right - left) * f


def _old_keyphasor(det, angles, first_index):
    """KeyphasorDetector.process before (events as (rows, index, frac) arrays, and the pulse)."""
    rel = (angles - det.angle) * (1.0 / (2.0 * math.pi))
    turns = np.floor(rel)
    pulse = ((rel - turns) < det.width / (2.0 * math.pi)).astype(np.float64)
    if rel.shape[1] == 0:
        return det._events(np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros(0)), pulse
    rows, cols = np.nonzero(turns[:, 1:] > turns[:, :-1])
    cols += 1
    prev_rel = rel[rows, cols - 1]
    if det._last is not None:
        first = np.flatnonzero(turns[:, 0] > det._last[1])
        rows, cols = np.concatenate([first, rows]), np.concatenate([np.zeros(first.size, np.intp), cols])
        prev_rel = np.concatenate([det._last[0][first], prev_rel])
    det._last = (rel[:, -1].copy(), turns[:, -1].copy())
    frac = (turns[rows, cols] - prev_rel) / (rel[rows, cols] - prev_rel)
    frac = np.clip(frac, 0.0, np.nextafter(1.0, 0.0))
    return det._events(rows, first_index - 1 + cols, frac), pulse


def _old_run_free(disc, x0, n):
    """Discretization.run without inputs before: each batch transposed into a temporary, then copied into y."""
    m = disc.chunk
    full, rest = divmod(n, m)
    starts = np.empty((full + 1, disc.n_state))
    starts[0] = x0
    for j in range(full):
        starts[j + 1] = disc.phi_chunk @ starts[j]
    y = np.empty((disc.n_out, n))
    for j0 in range(0, full, BATCH):
        j1 = min(full, j0 + BATCH)
        blk = (starts[j0:j1] @ disc.table).reshape(j1 - j0, disc.n_out, m)
        y[:, j0 * m : j1 * m] = blk.transpose(1, 0, 2).reshape(disc.n_out, (j1 - j0) * m)
    if rest:
        cols = (np.arange(disc.n_out)[:, None] * m + np.arange(rest)).ravel()
        y[:, full * m :] = (starts[full] @ disc.table[:, cols]).reshape(disc.n_out, rest)
    return y, disc.power(rest) @ starts[full]


SPALL = {"severity": 0.5, "tooth": 3.0}


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.fixture(scope="module")
def driven():
    """A simulator stepping with process noise (its modal chunk recursion) and a spall (a tabulated mesh source)."""
    sim = Simulator(faults=[FaultSpec("tooth_spall", "pinion1", {"severity": 0.5, "tooth": 5.0})], seed=3)
    sim.advance(64)
    assert sim._disc._modal is not None and sim._excitation is not None
    return sim


@pytest.mark.parametrize("chunks", [1, 15, 16, 17, 37, 160])
def test_modal_recursion_equals_the_group_loop(driven, chunks):
    disc = driven._disc
    m, widths = disc.chunk, (driven._ranks[0], driven._ranks[1] - driven._ranks[0])
    rng = np.random.default_rng(chunks)
    flats = [rng.standard_normal((chunks, m * w), dtype=np.float32) for w in widths]
    drives = [t[2] for t in disc._split_tables(widths, np.float32)]
    base = rng.standard_normal((chunks + 1, disc.n_state))
    new, old = base.copy(), base.copy()
    disc._modal.add_forced(new, flats, drives)
    _old_add_forced(disc._modal, old, flats, drives)
    assert not np.array_equal(new, base)
    assert _same(new, old)


@pytest.mark.parametrize("n", [0, 1, 255, 256, 257, 2560, 3000, 4096])
def test_free_run_equals_the_batch_copy(n):
    """Stepping without process noise (chunk 256): the batches written straight into the output."""
    sim = Simulator(process_excitation=0.0)
    sim.advance(300)
    disc = sim._disc
    assert disc.gamma is None
    x0 = np.random.default_rng(n).standard_normal(disc.n_state)
    y, x = disc.run(x0, n)
    y_old, x_old = _old_run_free(disc, x0, n)
    assert _same(y, y_old) and _same(x, x_old)


def test_mesh_outputs_equal_the_full_basis_and_remainder(driven):
    sources = driven._excitation.sources
    assert {s.table is None for s in sources} == {True, False}  # the direct (ripple) and the tabulated (spall) path
    rng = np.random.default_rng(1)
    dturns = driven._excitation.turns_per_sample
    for n, turns in ((2560, 0.0), (2560, 1.7), (1, 2.99), (777, 0.25)):
        for s in sources:
            y = rng.standard_normal((29, n))
            if n == 777:
                y = np.asfortranarray(y)  # the other branch: not C-contiguous
            y_old = y.copy(order="A")
            s.add_outputs(y, turns, dturns)
            _old_add_outputs(s, y_old, turns, dturns)
            assert _same(y, y_old), (n, turns, s.ratio)


def test_floor_difference_is_the_remainder_bit_for_bit():
    """add_outputs' u - floor(u) for u % 1.0: the same double for every finite u, signs of zero included."""
    rng = np.random.default_rng(2)
    specials = [0.0, -0.0, 1.0, -1.0, 3.0, -3.0, 1e-20, -1e-20, 5e-324, -5e-324, 0.5, 2.0**52 + 0.5, 1e300, -1e300]
    for u in (rng.uniform(-1e6, 1e6, 10000), rng.standard_normal(10000) * 1e-3, np.array(specials)):
        assert _same(u - np.floor(u), u % 1.0)


def test_keyphasor_equals_the_old_detector_block_by_block():
    """Angles through 0, 2 pi k at several speeds (one shaft backwards), in blocks of 0, 1, 2, 700 samples."""
    params = load_parameters()
    sim = Simulator(params=params)
    det_new = copy.deepcopy(sim._keyphasor)
    det_old = copy.deepcopy(sim._keyphasor)
    n = 5000
    k = np.arange(n)
    angles = np.vstack([0.37 * k - 3.0, 0.05 * k + 1e-9 * k**2, 9.0 - 0.11 * k]) + 1e-3 * np.sin(0.01 * k)
    first = 0
    for size in [0, 1, 2, 700, 1, 0, 2296, 1000, 1000]:
        block = angles[:, first : first + size].copy()
        ev_new, pulse_new = det_new.process(block.copy(), first)
        ev_old, pulse_old = _old_keyphasor(det_old, block.copy(), first)
        assert _same(pulse_new, pulse_old)
        for f in ("row", "sample_index", "fraction", "time_s"):
            assert _same(getattr(ev_new, f), getattr(ev_old, f)), (first, size, f)
        first += size
    assert first == n


def test_all_finite():
    assert _all_finite(np.zeros((29, 0)))
    assert _all_finite(np.array([[1e308, -1e308], [5e-324, 0.0]]))  # finite extremes: no overflow, unlike a sum
    for bad in (np.nan, np.inf, -np.inf):
        y = np.ones((29, 100))
        y[17, 42] = bad
        assert not _all_finite(y)


def test_noisy_run_is_independent_of_the_blocks():
    """All noise sources and process excitation on, volts, a fault: one block or many give the same samples up to the
    stepper's rounding (its chunks start at each block: float32 in-chunk products), the same keyphasor events."""
    noise = NoiseConfig(probe_white_m=2e-7, probe_ar_m=3e-7, speed_white_rad_s=0.01, accel_white_m_s2=0.05)
    kw = dict(noise=noise, seed=11, probe_output="volts", faults=[FaultSpec("tooth_spall", "pinion2", SPALL)])
    one, many = Simulator(**kw), Simulator(**kw)
    a = one.advance(6000)
    parts = [many.advance(n) for n in (1, 2559, 17, 3423)]
    for field in ("probes", "speeds", "accelerations"):
        whole, joined = getattr(a, field), np.concatenate([getattr(p, field) for p in parts], axis=1)
        err = np.max(np.abs(whole - joined), axis=1) / np.ptp(whole, axis=1)
        assert err.max() < 1e-6  # measured 6e-8 (speeds)
    assert _same(a.keyphasor_pulse, np.concatenate([p.keyphasor_pulse for p in parts], axis=1))
    assert [(e.shaft, e.sample_index) for e in a.keyphasor_events] == [
        (e.shaft, e.sample_index) for p in parts for e in p.keyphasor_events
    ]
