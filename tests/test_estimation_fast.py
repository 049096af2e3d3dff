"""The estimators' fast paths against naive references (the structured mode covariance is tested in
test_estimation.py): the beamspace grid against a double-precision padded FFT, CP-ALS compiled and in numpy, the tone search and
the Levenberg-Marquardt refinement against straightforward implementations of the same iterations."""
import numpy as np
import pytest
from scipy import fft as sfft

from radiomap.estimation.beamspace import _BeamGrid, _x_fft_tables
from radiomap.estimation.common import gains_ls, phasors, phasors_kernel, response_matrix, synthesize, tone_refine
from radiomap.estimation.ml_refine import refine_ml
from radiomap.estimation.cpd import _residual, cp_als
from radiomap.jit import jit_enabled


def _crandn(rng, *shape):
    return rng.standard_normal(shape) + 1j * rng.standard_normal(shape)


@pytest.mark.parametrize("nz, nx, S, Lz, Lx, Ls", [(8, 8, 417, 32, 32, 840), (1, 8, 50, 1, 32, 100),
                                                  (8, 1, 33, 32, 1, 66), (3, 5, 20, 12, 20, 40)])
def test_beam_grid_peak_equals_the_padded_fft(nz, nx, S, Lz, Lx, Ls):
    """Delay-blocked DFT-matrix products give the peak cell and power of the zero-padded 3-D FFT."""
    rng = np.random.default_rng(S)
    grid = _BeamGrid(nz, nx, S, Lz, Lx, Ls)
    for _ in range(3):  # reused buffers
        r = _crandn(rng, nz, nx, S)
        a = np.zeros((Lz, Lx, Ls), complex)
        a[:nz, :nx, :S] = r
        P = np.abs(sfft.fft(sfft.fft(sfft.ifft(a, axis=2), axis=0), axis=1)) ** 2 * Ls ** 2
        k, v = grid.peak(r)
        assert k == int(np.argmax(P))
        assert v == pytest.approx(P.max(), rel=1e-5)


@pytest.mark.parametrize("nz, nx, S, Lz, Lx, Ls", [(8, 8, 417, 32, 32, 840), (2, 4, 30, 8, 12, 60),
                                                  (1, 2, 17, 1, 8, 34), (3, 16, 40, 12, 64, 80)])
def test_beam_grid_peak_compiled_x_fft_equals_numpy(nz, nx, S, Lz, Lx, Ls, monkeypatch):
    """The compiled peak (x transform by radix-2 FFTs) finds the numpy path's cell and power: noise, a planted
    path on noise, a zero residual (cell 0) and tensors scaled by 1e-30 / 1e30 (its power-of-two prescaling)."""
    if not jit_enabled():
        pytest.skip("numba not installed: only the numpy path runs")
    rng = np.random.default_rng(nx + S)
    grid = _BeamGrid(nz, nx, S, Lz, Lx, Ls)
    assert grid.x_fft is not None
    cases = [_crandn(rng, nz, nx, S) for _ in range(4)]
    cases += [c + 20 * synthesize(*rng.uniform(-0.5, 0.5, (3, 1)), np.array([1.0]), (nz, nx, S)) for c in cases[:3]]
    cases += [np.zeros((nz, nx, S), complex), 1e-30 * cases[4], 1e30 * cases[5]]
    fast = [grid.peak(r) for r in cases]
    monkeypatch.setenv("RADIOMAP_JIT", "0")
    for r, (k, v) in zip(cases, fast):
        k0, v0 = grid.peak(r)
        assert k == k0
        assert v == pytest.approx(v0, rel=1e-5, abs=0.0)
    assert fast[7][0] == 0


def test_beam_grid_x_fft_tables_only_for_powers_of_two():
    assert _x_fft_tables(8, 32) is not None and _x_fft_tables(4, 12) is not None
    assert _x_fft_tables(5, 20) is None and _x_fft_tables(1, 1) is None and _x_fft_tables(8, 36) is None


def test_beam_grid_residual_peak_equals_the_residual_s_grid():
    """The residual's grid from y's whole grid minus the detected paths' separable grids (the SIC's update
    on small grids) gives the peak cell and power of the grid computed from the residual itself."""
    rng = np.random.default_rng(11)
    nz, nx, S, Lz, Lx, Ls = 8, 8, 60, 16, 16, 120
    grid = _BeamGrid(nz, nx, S, Lz, Lx, Ls)
    nus = [rng.uniform(-0.5, 0.5, 3) for _ in range(3)]
    g = np.array([3.0, 1.0 - 2.0j, 0.5j])
    y = synthesize(*nus, g, (nz, nx, S)) + 0.2 * _crandn(rng, nz, nx, S)
    Fy = grid.transform(y)
    k0, v0 = grid.peak(y)
    assert grid.residual_peak(Fy, grid.path_factors(*(n[:0] for n in nus)), np.zeros(0)) == (k0, pytest.approx(v0, rel=1e-5))
    for P in (1, 2, 3):  # after P detections, with the gains re-fitted (here: perturbed true ones)
        gp = g[:P] * 0.97
        k, v = grid.residual_peak(Fy, grid.path_factors(*(n[:P] for n in nus)), gp)
        kr, vr = grid.peak(y - synthesize(*(n[:P] for n in nus), gp, (nz, nx, S)))
        assert k == kr and v == pytest.approx(vr, rel=1e-4)


@pytest.mark.parametrize("rank", [1, 2, 4, 7])
def test_cp_als_compiled_equals_numpy(rank, monkeypatch):
    """The numba ALS loop and the numpy sweeps give the same factors (a well-posed noisy rank-R core)."""
    if not jit_enabled():
        pytest.skip("numba not installed: only the numpy path runs")
    rng = np.random.default_rng(rank)
    F = [_crandn(rng, rank, rank) for _ in range(3)]
    G = np.einsum("ir,jr,kr->ijk", *F) + 1e-3 * _crandn(rng, rank, rank, rank)
    fast = cp_als(G, rank)
    monkeypatch.setenv("RADIOMAP_JIT", "0")
    ref = cp_als(G, rank)
    for a, b in zip(fast, ref):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * np.abs(b).max())
    assert _residual(G, *fast) < 1e-2 * np.linalg.norm(G)


def _tone_refine_naive(x, nu0, iters=10):
    """The Newton ascent as first written: exponentials recomputed at every point, sums one by one."""
    nu = np.asarray(nu0, float).copy()
    N = x.shape[-1]
    n = np.arange(N)

    def power(v):
        return np.abs(np.sum(x * np.exp(-2j * np.pi * v[:, None] * n), axis=-1)) ** 2

    p_old = power(nu)
    for _ in range(iters):
        e = x * np.exp(-2j * np.pi * nu[:, None] * n)
        c, c1, c2 = e.sum(-1), (e * (-2j * np.pi * n)).sum(-1), (e * -(2 * np.pi * n) ** 2).sum(-1)
        g = 2 * np.real(np.conj(c) * c1)
        h = 2 * (np.abs(c1) ** 2 + np.real(np.conj(c) * c2))
        step = np.clip(np.where(h < 0, -g / np.where(h < 0, h, -1.0), np.sign(g) * 0.05 / N), -0.25 / N, 0.25 / N)
        p_new = power(nu + step)
        ok = p_new >= p_old
        nu, p_old = np.where(ok, nu + step, nu), np.where(ok, p_new, p_old)
        if np.all(np.abs(step) < 1e-13):
            break
    return nu


def test_tone_refine_equals_the_naive_newton_ascent():
    rng = np.random.default_rng(3)
    N = 64
    nu_true = rng.uniform(-0.5, 0.5, 6)
    x = np.exp(2j * np.pi * nu_true[:, None] * np.arange(N)) + 0.3 * _crandn(rng, 6, N)
    start = nu_true + rng.uniform(-0.3, 0.3, 6) / N
    np.testing.assert_allclose(tone_refine(x, start), _tone_refine_naive(x, start), rtol=0, atol=1e-11)


@pytest.mark.parametrize("N, R", [(8, 1), (64, 6), (417, 3)])
def test_tone_refine_compiled_equals_numpy(N, R, monkeypatch):
    """The numba Newton ascent takes the numpy iterations' steps (rows that stop early included): the same
    frequencies to rounding (at the maximum P is flat: its rounding, 1e-16 relative, moves the maximiser by
    about sqrt(1e-16) of the resolution 1 / N, and the last steps are taken or refused by it: 1e-7 / N)."""
    if not jit_enabled():
        pytest.skip("numba not installed: only the numpy path runs")
    rng = np.random.default_rng(N + R)
    nu_true = rng.uniform(-0.5, 0.5, R)
    x = np.exp(2j * np.pi * nu_true[:, None] * np.arange(N)) + 0.3 * _crandn(rng, R, N)
    start = nu_true + rng.uniform(-0.3, 0.3, R) / N
    fast = tone_refine(x, start)
    monkeypatch.setenv("RADIOMAP_JIT", "0")
    ref = tone_refine(x, start)
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-7 / N)
    np.testing.assert_allclose(ref, _tone_refine_naive(x, start), rtol=0, atol=1e-7 / N)


def _refine_ml_naive(Y, nu_z, nu_x, nu_d, gain, iters=8):
    """The Levenberg-Marquardt refinement with the residual formed explicitly (the reference)."""
    nz, nx, S = Y.shape
    nu, g, R = [np.array(nu_z, float), np.array(nu_x, float), np.array(nu_d, float)], np.array(gain, complex), len(gain)
    idx = [np.arange(nz), np.arange(nx), np.arange(S)]

    def cost(nu_, g_):
        r_ = Y - synthesize(*nu_, g_, Y.shape)
        return float(np.vdot(r_, r_).real), r_

    c, r = cost(nu, g)
    lam = 1e-3
    for _ in range(iters):
        f = [np.exp(2j * np.pi * np.outer(idx[k], nu[k])) for k in range(3)]
        d = [f[k] * (2j * np.pi * idx[k][:, None]) for k in range(3)]
        cols = [(d[0] * g, f[1], f[2]), (f[0] * g, d[1], f[2]), (f[0] * g, f[1], d[2]), (f[0], f[1], f[2]),
                (1j * f[0], f[1], f[2])]
        J = np.concatenate([np.einsum("ir,jr,kr->ijkr", *c_).reshape(-1, R) for c_ in cols], axis=1)  # formed
        H, grad = np.real(J.conj().T @ J), np.real(J.conj().T @ r.ravel())
        improved = False
        for _ in range(6):
            st = np.linalg.solve(H + lam * np.diag(np.maximum(np.diag(H), 1e-300)), grad).reshape(-1, R)
            nu_new = [nu[k] + st[k] for k in range(3)]
            g_new = g + st[3] + 1j * st[4]
            c_new, r_new = cost(nu_new, g_new)
            if c_new < c:
                drop = c - c_new
                nu, g, c, r, lam, improved = nu_new, g_new, c_new, r_new, max(lam / 10, 1e-9), True
                break
            lam *= 10
        if not improved or np.max(np.abs(st[:3])) < 1e-12 or drop <= 1e-10 * c + 1e-14 * np.vdot(Y, Y).real:
            break
    return (*nu, g)


def test_refine_ml_equals_the_reference_with_the_residual_formed():
    """The structured cost (mu never formed) takes the same Levenberg-Marquardt steps as the explicit one."""
    rng = np.random.default_rng(5)
    nz, nx, S, R = 4, 5, 40, 3
    nu_true = [rng.uniform(-0.4, 0.4, R) for _ in range(3)]
    g_true = np.array([1.0, 0.6j, -0.4])
    Y = synthesize(*nu_true, g_true, (nz, nx, S)) + 0.05 * _crandn(rng, nz, nx, S)
    start = [n + rng.uniform(-0.1, 0.1, R) / m for n, m in zip(nu_true, (nz, nx, S))]
    fast = refine_ml(Y, *start, g_true * 0.9)
    ref = _refine_ml_naive(Y, *start, g_true * 0.9)
    for a, b in zip(fast, ref):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-8)
    r_fast = Y - synthesize(*fast, (nz, nx, S))
    r_start = Y - synthesize(*start, g_true * 0.9, (nz, nx, S))
    assert np.vdot(r_fast, r_fast).real < np.vdot(r_start, r_start).real


@pytest.mark.parametrize("shape, R, fix", [((8, 8, 417), 10, (False, False)), ((4, 5, 40), 3, (False, False)),
                                           ((1, 8, 60), 4, (True, False)), ((6, 1, 50), 2, (False, True))])
def test_refine_ml_compiled_equals_numpy(shape, R, fix, monkeypatch):
    """The compiled Levenberg-Marquardt iterations take the numpy path's steps: the same refined parameters to
    rounding (well-posed noisy paths from a perturbed start; a dimension of length 1 keeps its frequency)."""
    if not jit_enabled():
        pytest.skip("numba not installed: only the numpy path runs")
    rng = np.random.default_rng(R)
    nu = [rng.uniform(-0.45, 0.45, R) * (n > 1) for n in shape]
    g = (1.0 + rng.uniform(size=R)) * np.exp(2j * np.pi * rng.uniform(size=R))
    Y = synthesize(*nu, g, shape) + 0.05 * _crandn(rng, *shape)
    start = [(n + rng.uniform(-0.2, 0.2, R) / m) * (m > 1) for n, m in zip(nu, shape)]
    fast = refine_ml(Y, *start, 0.9 * g, fix_z=fix[0], fix_x=fix[1])
    monkeypatch.setenv("RADIOMAP_JIT", "0")
    ref = refine_ml(Y, *start, 0.9 * g, fix_z=fix[0], fix_x=fix[1])
    for a, b in zip(fast, ref):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)
    if fix[0]:
        assert np.all(fast[0] == start[0])
    if fix[1]:
        assert np.all(fast[1] == start[1])
    r_fast, r_start = (Y - synthesize(*p, shape) for p in (fast, (*start, 0.9 * g)))
    assert np.vdot(r_fast, r_fast).real < np.vdot(r_start, r_start).real


@pytest.mark.parametrize("shape, R", [((8, 8, 417), 10), ((1, 8, 50), 3), ((4, 5, 40), 1), ((3, 3, 20), 0)])
def test_gains_ls_compiled_equals_numpy(shape, R, monkeypatch):
    """Compiled and numpy least-squares gains and inverse Grams agree to rounding, and the gains are the
    least-squares solution of the formed response matrix."""
    rng = np.random.default_rng(R)
    nu = [rng.uniform(-0.5, 0.5, R) for _ in shape]
    Y = synthesize(*nu, _crandn(rng, R), shape) + 0.05 * _crandn(rng, *shape) if R else _crandn(rng, *shape)
    fast = gains_ls(Y, *nu)
    monkeypatch.setenv("RADIOMAP_JIT", "0")
    ref = gains_ls(Y, *nu)
    assert fast[0].shape == (R,) and fast[1].shape == (R, R)
    for a, b in zip(fast, ref):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * max(1.0, np.abs(b).max(initial=0.0)))
    if R:
        B = response_matrix(*nu, shape)
        np.testing.assert_allclose(fast[0], np.linalg.lstsq(B, Y.ravel(), rcond=None)[0], rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("n", [1, 8, 32, 33, 417])
def test_phasors_kernel_equals_phasors(n):
    if not jit_enabled():
        pytest.skip("numba not installed: only the numpy path runs")
    nu = np.random.default_rng(n).uniform(-0.5, 0.5, 7)
    np.testing.assert_allclose(phasors_kernel(n, nu), phasors(n, nu), rtol=0, atol=1e-12)


@pytest.mark.parametrize("n", [1, 8, 32, 33, 417, 3333])
def test_phasors_equal_the_complex_exponential(n):
    """The two-table phasors equal exp(j 2 pi k nu) to the rounding of the argument (about 2 pi n eps, the
    error of np.exp itself), any length, no column too."""
    nu = np.array([-0.5, -0.123456789, 0.0, 1e-9, 0.3, 0.4999999])
    ref = np.exp(2j * np.pi * np.outer(np.arange(n), nu))
    out = phasors(n, nu)
    assert out.shape == (n, len(nu))
    np.testing.assert_allclose(out, ref, rtol=0, atol=2e-15 * max(n, 32))
    assert phasors(n, np.zeros(0)).shape == (n, 0)


def test_jit_switch_and_python_fallback(monkeypatch):
    """RADIOMAP_JIT=0 turns the compiled paths off; a kernel called anyway runs its Python source."""
    from radiomap.jit import njit

    @njit
    def twice(x):
        return 2 * x

    monkeypatch.setenv("RADIOMAP_JIT", "0")
    assert not jit_enabled()
    assert twice(np.arange(3)).tolist() == [0, 2, 4] and twice.py(4) == 8
