"""Per-sample inputs of the block stepper: against a plain recursion, solve_ivp and the continuous Lyapunov equation."""

import numpy as np
import pytest
import scipy.linalg
from compander_model.stepper import INPUT_CHUNK, Discretization, foh_gammas, noise_factor, van_loan, zoh_gamma
from scipy.integrate import solve_ivp

from compander_model import Simulator, load_parameters

H = 1.0 / 25600.0


@pytest.fixture(scope="module")
def plant():
    """The compander's augmented A and C at the rated point, and an input matrix: forces on two velocity rows."""
    # constant mesh stiffness: the state is then the LTI model's own steady state (no mesh-excitation orbit part)
    sim = Simulator(params=load_parameters().replace({"tvms.enabled": 0}), fs_hz=25600.0)
    a, c = sim.system_matrix(), sim.output_matrix()
    b = np.zeros((a.shape[0], 2))
    b[20 + 7, 0] = 1.0 / 120.0  # a lateral force on a pinion DOF (1 / mass)
    b[20 + 3, 1] = 1.0 / 2000.0
    return a, c, b, sim.state


def recursion(phi, gamma, c, x0, u):
    x, ys = x0.copy(), np.empty((c.shape[0], u.shape[1]))
    for k in range(u.shape[1]):
        ys[:, k] = c @ x
        x = phi @ x + gamma @ u[:, k]
    return ys, x


@pytest.mark.parametrize("n", [0, 1, 15, 16, 17, 333, 1024])
def test_driven_run_equals_plain_recursion(plant, n):
    a, c, b, x0 = plant
    gamma = zoh_gamma(a, b, H)
    disc = Discretization(a, c, H, gamma=gamma)
    u = np.random.default_rng(n).standard_normal((2, n)) * 50.0
    y, x = disc.run(x0, n, u)
    y_ref, x_ref = recursion(disc.phi, gamma, c, x0, u)
    assert y.shape == (c.shape[0], n)
    if n == 0:
        assert np.array_equal(x, x0)
        return
    scale = np.max(np.abs(y_ref), axis=1, keepdims=True) + 1e-30
    # 1e-8: the probes' DC is the journals' static position (um, issue 8), no longer the ~0.5 mm K^-1 F deflection,
    # so the same rounding is a larger fraction of the bull-gear probes' scale
    assert np.max(np.abs(y - y_ref) / scale) < 1e-8
    assert np.max(np.abs(x - x_ref)) <= 1e-9 * np.max(np.abs(x_ref))


def test_zero_input_equals_autonomous_run(plant):
    a, c, b, x0 = plant
    disc = Discretization(a, c, H, gamma=zoh_gamma(a, b, H))
    y_free, x_free = Discretization(a, c, H, chunk=INPUT_CHUNK).run(x0, 777)
    y, x = disc.run(x0, 777, np.zeros((2, 777)))
    scale = np.max(np.abs(y_free), axis=1, keepdims=True)
    # not bit for bit: with inputs the chunk starts of the free response are expanded from every FREE_STRIDE-th one
    # by stacked powers (other rounding than the chunk loop); both are ~7e-9 of a probe's scale from a plain recursion
    assert np.max(np.abs(y - y_free) / scale) < 1e-8
    assert np.max(np.abs(x - x_free)) <= 1e-11 * np.max(np.abs(x_free))


def assert_close(y, ref):
    """Within 1e-6 of each channel's peak-to-peak, plus a rounding floor of 1e-11 of the largest level in its group
    (probes, speeds, angles): static deflections and speeds are 1e3-1e12 times the forced response on some channels."""
    dev = np.max(np.abs(y - ref), axis=1)
    level = np.empty(len(ref))
    for rows in (slice(0, 12), slice(12, 20), slice(20, None)):
        level[rows] = np.max(np.abs(ref[rows]))
    tol = 1e-6 * np.ptp(ref, axis=1) + 1e-11 * level
    assert np.all(dev <= tol), (np.argmax(dev / tol), np.max(dev / tol))
    assert np.ptp(ref[:8], axis=1).min() > 1e-10  # the inputs do move the probes they act on


def test_zoh_and_foh_against_solve_ivp(plant):
    """A held and a linearly interpolated force, integrated by DOP853 at rtol 1e-12."""
    a, c, b, x0 = plant
    n = 128
    rng = np.random.default_rng(3)
    u = rng.standard_normal((2, n + 1)) * 40.0
    t = np.arange(n + 1) * H

    def rhs_zoh(tt, x):
        k = min(int(tt / H), n - 1)
        return a @ x + b @ u[:, k]

    def integrate(rhs):
        xs = [x0]
        for k in range(n):  # one solve per step so the input's kinks sit on step boundaries
            sol = solve_ivp(rhs, (t[k], t[k + 1]), xs[-1], method="DOP853", rtol=1e-12, atol=1e-18)
            xs.append(sol.y[:, -1])
        return np.array(xs).T

    xs_zoh = integrate(rhs_zoh)
    y, x_end = Discretization(a, c, H, gamma=zoh_gamma(a, b, H)).run(x0, n, u[:, :n])
    ref = c @ xs_zoh[:, :n]
    assert_close(y, ref)

    def rhs_foh(tt, x):
        k = min(int(tt / H), n - 1)
        s = (tt - t[k]) / H
        return a @ x + b @ (u[:, k] * (1 - s) + u[:, k + 1] * s)

    xs_foh = integrate(rhs_foh)
    g0, g1 = foh_gammas(a, b, H)
    stacked = np.vstack([u[:, :n], u[:, 1:]])
    y, _ = Discretization(a, c, H, gamma=np.hstack([g0, g1])).run(x0, n, stacked)
    assert_close(y, c @ xs_foh[:, :n])


def test_van_loan_covariance_solves_the_discrete_lyapunov_of_the_continuous_one():
    """For a stable A: P = Phi P Phi^T + Qd holds for the continuous steady covariance A P + P A^T + G W G^T = 0."""
    rng = np.random.default_rng(0)
    n = 6
    a = rng.standard_normal((n, n)) - 4.0 * np.eye(n)
    g = rng.standard_normal((n, 2))
    w = np.diag([2.0, 0.5])
    h = 0.05
    phi, qd = van_loan(a, g, w, h)
    assert np.allclose(phi, scipy.linalg.expm(a * h), rtol=1e-12)
    p = scipy.linalg.solve_continuous_lyapunov(a, -g @ w @ g.T)
    assert np.allclose(phi @ p @ phi.T + qd, p, rtol=1e-10, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(qd) > -1e-15)
    lfac, dropped = noise_factor(qd, rtol=0.0)
    assert dropped == 0.0
    assert np.allclose(lfac @ lfac.T, qd, rtol=1e-10, atol=1e-14)


def test_bad_input_shape_is_refused(plant):
    a, c, b, x0 = plant
    disc = Discretization(a, c, H, gamma=zoh_gamma(a, b, H))
    with pytest.raises(ValueError, match="shape"):
        disc.run(x0, 10, np.zeros((3, 10)))
    with pytest.raises(ValueError, match="gamma"):
        Discretization(a, c, H).run(x0, 10, np.zeros((2, 10)))


def test_process_noise_path_modal_and_float32_against_the_plain_loop():
    """The simulator's process-noise stepping: modal chunk recursion vs the plain chunk loop (float64), and the
    float32 in-chunk product vs float64 on the same (float32) draws, relative to the noise response's p-p."""
    sim = Simulator(fs_hz=25600.0)
    sim.advance(1)
    disc = sim._disc
    assert disc._modal is not None and disc.gamma.shape[1] >= 13
    x0, n = np.zeros(disc.n_state), 3000
    x0[: sim.state.size] = sim.state  # (the stepped state may extend the model's with sensor states)
    u32 = np.random.default_rng(5).standard_normal((n, disc.n_in), dtype=np.float32).T
    y32, x32 = disc.run(x0, n, u32)
    y64, x64 = disc.run(x0, n, u32.astype(np.float64))
    y_free, _ = disc.run(x0, n)
    modal, disc._modal = disc._modal, None  # the plain loop over chunks
    y_loop, x_loop = disc.run(x0, n, u32.astype(np.float64))
    disc._modal = modal
    forced = np.ptp(y_loop - y_free, axis=1)
    assert forced.min() > 0.0
    level = np.max(np.abs(y_loop), axis=1)
    assert np.all(np.max(np.abs(y64 - y_loop), axis=1) <= 1e-8 * forced + 1e-11 * level)  # measured 6e-10
    assert np.all(np.max(np.abs(y32 - y64), axis=1) <= 1e-6 * forced + 1e-11 * level)  # measured 6e-8
    assert np.max(np.abs(x32 - x64)) <= 1e-11 * np.max(np.abs(x64))  # the state recursion is float64 either way
    assert np.max(np.abs(x64 - x_loop)) <= 1e-11 * np.max(np.abs(x_loop))


@pytest.mark.parametrize("n", [16, 17, 333])
def test_time_major_input_blocks_equal_the_array_form(plant, n):
    """The process-noise draws go in as drawn, one time-major block per stream: the same samples and end state as the
    (n_u, n) array (up to the order of the sums), with a partial last chunk too; wrong block shapes are refused."""
    a, c, b, x0 = plant
    disc = Discretization(a, c, H, gamma=zoh_gamma(a, b, H))
    u = np.random.default_rng(n).standard_normal((2, n), dtype=np.float32)
    y, x = disc.run(x0, n, u)
    y_blocks, x_blocks = disc.run(x0, n, [u[:1].T.copy(), u[1:].T.copy()])
    scale = np.max(np.abs(y), axis=1, keepdims=True) + 1e-30
    assert np.max(np.abs(y_blocks - y) / scale) < 1e-12
    assert np.max(np.abs(x_blocks - x)) <= 1e-12 * np.max(np.abs(x))
    with pytest.raises(ValueError, match="blocks"):
        disc.run(x0, n, [u.T.copy(), u[:1].T.copy()])  # widths add up to 3, not 2
    with pytest.raises(ValueError, match="blocks"):
        disc.run(x0, n, [u[:, : n - 1].T.copy()])
