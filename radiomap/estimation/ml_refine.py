"""Joint maximum-likelihood refinement of all paths of a link: Levenberg-Marquardt on ``||Y - mu||^2`` with the
Jacobian's Kronecker structure (the model tensor is never formed), in numpy and compiled.

The model and the frequencies ``nu`` are :mod:`radiomap.estimation.common`'s. The numpy iterations
(:func:`refine_ml` with ``RADIOMAP_JIT=0``, built from :class:`_LMLayout`, :func:`_ml_cost` and
:func:`_lm_system`) are the twin the compiled ones (:func:`_refine_ml_kernel`) are tested against.
"""
from __future__ import annotations

import numpy as np

from ..jit import jit_enabled, njit
from .common import phasors, phasors_kernel

__all__ = ["refine_ml"]


class _LMLayout:
    """Index tables of :func:`refine_ml`'s normal equations for R paths: the Jacobian's column blocks are one
    per free frequency (its mode's factor is df, the coefficient g), then Re rho and Im rho (all factors f,
    coefficients 1 and j); ``sel[k]`` indexes mode k's [f, df] columns per block, ``flat[k]`` the (KR, KR)
    entries in its (2R, 2R) Gram."""

    def __init__(self, dims: tuple[int, int, int], R: int, fix_z: bool, fix_x: bool) -> None:
        self.free = [k for k, fixed in enumerate((fix_z, fix_x, False)) if not fixed]
        blocks = [*self.free, -1, -1]
        r_ = np.arange(R)
        self.R = R
        self.sel = [np.concatenate([r_ + R * (b == k) for b in blocks]) for k in range(3)]
        self.flat = [(self.sel[k][:, None] * (2 * R) + self.sel[k][None, :]).ravel() for k in range(3)]
        self.KR = len(blocks) * R
        self.ramp = [2j * np.pi * np.arange(n)[:, None] for n in dims]


def _ml_cost(y2, y_energy, dims, nu_, g_):
    """``||Y - mu||^2 = ||Y||^2 - 2 Re g^H B^H y + g^H (B^H B) g`` from the Kronecker factors (mu never formed),
    and the state the next normal equations reuse: (steering factors, (nz nx, R) spatial products, y2 f_d^*)."""
    nz, nx, _ = dims
    f_ = [phasors(dims[k], nu_[k]) for k in range(3)]  # (n_k, R) steering factors
    sp = (f_[0][:, None, :] * f_[1][None, :, :]).reshape(nz * nx, len(g_))
    yd = y2 @ f_[2].conj()  # (nz nx, R), kept for the next gradient
    proj = np.einsum("nr,nr->r", sp.conj(), yd)
    gram = (f_[0].conj().T @ f_[0]) * (f_[1].conj().T @ f_[1]) * (f_[2].conj().T @ f_[2])
    c_ = y_energy - 2 * float(np.vdot(g_, proj).real) + float(np.real(g_.conj() @ gram @ g_))
    return c_, (f_, sp, yd)


def _lm_system(y2, dims, state, g, lm: _LMLayout):
    """Gauss-Newton normal equations ``(H, grad)`` (real (KR, KR), (KR,)) at the point of ``state``
    (:func:`_ml_cost`) with gains g: ``H = Re D^H D`` and ``grad = Re D^H r`` of the Jacobian D (see
    :func:`refine_ml`)."""
    nz, nx, _ = dims
    f, sp, yd = state
    R, KR, sel, flat, ramp = lm.R, lm.KR, lm.sel, lm.flat, lm.ramp
    D = [np.concatenate([f[k], f[k] * ramp[k]], axis=1) for k in range(3)]  # (n_k, 2R): [f, df]
    G = [D[k].conj().T @ D[k] for k in range(3)]  # (2R, 2R)
    coef = np.concatenate([g] * len(lm.free) + [np.ones(R), np.full(R, 1j)])  # (K R,)
    H = (np.outer(coef.conj(), coef) * (G[0].take(flat[0]) * G[1].take(flat[1]) * G[2].take(flat[2])
                                         ).reshape(KR, KR)).real
    # r @ conj([f_d, df_d]) = y2 conj(D_d) - (sp g) (f_d^T conj(D_d)), and f_d^T conj(D_d) = conj(G_d[:R])
    t = (np.concatenate([yd, y2 @ D[2][:, R:].conj()], axis=1) - (sp * g) @ G[2][:R].conj()).reshape(nz, nx, 2 * R)
    grad = np.real(coef.conj() * np.einsum("ijc,ic,jc->c", t[:, :, sel[2]], D[0][:, sel[0]].conj(),
                                           D[1][:, sel[1]].conj()))
    return H, grad


@njit
def _ml_cost_kernel(y2, y2c, y_energy, nz, nx, nu, g):
    """:func:`_ml_cost` compiled: the cost and its state (f_z, f_x, f_d, sp, yd)."""
    S = y2.shape[1]
    R = g.shape[0]
    f0 = phasors_kernel(nz, nu[0])
    f1 = phasors_kernel(nx, nu[1])
    f2 = phasors_kernel(S, nu[2])
    sp = np.empty((nz * nx, R), np.complex128)
    for i in range(nz):
        for j in range(nx):
            for r in range(R):
                sp[i * nx + j, r] = f0[i, r] * f1[j, r]
    yd = np.conj(y2c @ f2)  # y2 conj(f2)
    proj = np.zeros(R, np.complex128)
    for n in range(nz * nx):
        for r in range(R):
            proj[r] += np.conj(sp[n, r]) * yd[n, r]
    gram = (np.conj(f0.T) @ f0) * (np.conj(f1.T) @ f1) * (np.conj(f2.T) @ f2)
    gp = 0.0
    quad = 0.0
    for r in range(R):
        gp += (np.conj(g[r]) * proj[r]).real
        acc = 0j
        for q in range(R):
            acc += gram[r, q] * g[q]
        quad += (np.conj(g[r]) * acc).real
    return y_energy - 2 * gp + quad, f0, f1, f2, sp, yd


@njit
def _refine_ml_kernel(y2, nz, nx, nu, g, iters, free, sel, flat):
    """:func:`refine_ml`'s iterations compiled (the same steps and tests; numpy's are its twin): y2 (nz nx, S)
    complex, nu (3, R), g (R,), free (the free frequencies' modes), sel (3, KR) and flat (3, KR KR) the
    :class:`_LMLayout` tables. Returns (nu (3, R), g)."""
    S = y2.shape[1]
    R = g.shape[0]
    KR = sel.shape[1]
    nf = free.shape[0]
    y2c = np.ascontiguousarray(np.conj(y2))
    y_energy = 0.0
    for n in range(y2.shape[0]):
        for s in range(S):
            y_energy += y2[n, s].real ** 2 + y2[n, s].imag ** 2
    nu = nu.copy()
    g = g.copy()
    c, f0, f1, f2, sp, yd = _ml_cost_kernel(y2, y2c, y_energy, nz, nx, nu, g)
    lam = 1e-3
    dims = (nz, nx, S)
    for _ in range(iters):
        fs = (f0, f1, f2)
        G = []
        Ds = []
        for k in range(3):
            f = fs[k]
            D = np.empty((dims[k], 2 * R), np.complex128)
            for i in range(dims[k]):
                for r in range(R):
                    D[i, r] = f[i, r]
                    D[i, R + r] = f[i, r] * (2j * np.pi * i)
            Ds.append(D)
            G.append(np.conj(D.T) @ D)
        coef = np.empty(KR, np.complex128)
        for b in range(nf):
            coef[b * R:(b + 1) * R] = g
        coef[nf * R:(nf + 1) * R] = 1.0
        coef[(nf + 1) * R:] = 1j
        G0 = G[0].ravel()
        G1 = G[1].ravel()
        G2 = G[2].ravel()
        H = np.empty((KR, KR))
        for a in range(KR):
            for b in range(KR):
                e = a * KR + b
                H[a, b] = (np.conj(coef[a]) * coef[b] * (G0[flat[0, e]] * G1[flat[1, e]] * G2[flat[2, e]])).real
        # t = [yd, y2 conj(df_d)] - (sp g) conj(G_d[:R]): (nz nx, 2R)
        t = np.empty((nz * nx, 2 * R), np.complex128)
        t[:, :R] = yd
        t[:, R:] = np.conj(y2c @ np.ascontiguousarray(Ds[2][:, R:]))
        spg = sp * g
        t -= spg @ np.conj(G[2][:R])
        grad = np.empty(KR)
        D0 = Ds[0]
        D1 = Ds[1]
        for cc in range(KR):
            acc = 0j
            c0 = sel[0, cc]
            c1 = sel[1, cc]
            c2 = sel[2, cc]
            for i in range(nz):
                for j in range(nx):
                    acc += t[i * nx + j, c2] * np.conj(D0[i, c0]) * np.conj(D1[j, c1])
            grad[cc] = (np.conj(coef[cc]) * acc).real
        dH = np.empty(KR)
        for a in range(KR):
            dH[a] = max(H[a, a], 1e-300)
        tol = 1e-10 * c + 1e-14 * y_energy
        improved = False
        maxst = 0.0
        gain_ = 0.0
        for _t in range(6):
            A = H.copy()
            for a in range(KR):
                A[a, a] += lam * dH[a]
            try:
                step = np.linalg.solve(A, grad)
            except Exception:  # noqa: BLE001 - singular: numpy's path raises LinAlgError there
                lam *= 10
                continue
            if 2 * (grad @ step) - step @ (H @ step) <= tol:
                return nu, g
            nu_new = nu.copy()
            maxst = 0.0
            for b in range(nf):
                for r in range(R):
                    nu_new[free[b], r] = nu[free[b], r] + step[b * R + r]
                    maxst = max(maxst, abs(step[b * R + r]))
            g_new = g + step[nf * R:(nf + 1) * R] + 1j * step[(nf + 1) * R:]
            c_new, f0n, f1n, f2n, spn, ydn = _ml_cost_kernel(y2, y2c, y_energy, nz, nx, nu_new, g_new)
            if c_new < c:
                gain_ = c - c_new
                nu, g, c = nu_new, g_new, c_new
                f0, f1, f2, sp, yd = f0n, f1n, f2n, spn, ydn
                lam = max(lam / 10, 1e-9)
                improved = True
                break
            lam *= 10
        if not improved or maxst < 1e-12 or gain_ <= tol:
            break
    return nu, g


def refine_ml(Y: np.ndarray, nu_z, nu_x, nu_d, gain, iters: int = 8, fix_z: bool = False, fix_x: bool = False):
    """Joint maximum-likelihood refinement (Levenberg-Marquardt on ``||Y - mu||^2``) of all paths at once.

    Parameters per path: (nu_z, nu_x, nu_d, Re rho, Im rho); ``fix_z`` / ``fix_x`` keep a spatial frequency
    (a dimension of length 1). Each column of the Jacobian is a Kronecker product of three factors, each
    factor a path's steering vector ``f`` or its derivative ``df``, so ``D^H D`` is a Hadamard product of
    three Grams of ``[f, df]`` (2R columns per mode, indexed out to the K R columns of the Jacobian) and
    ``D^H r`` a contraction of ``Y [f_d, df_d]^*``: O(N R) per iteration, the residual never formed. A step
    is taken only when it lowers the cost, so the result is never worse than the start. Compiled where numba
    is available (:func:`_refine_ml_kernel`: the same steps without numpy's per-call overhead, about 1.7x
    faster at 10 paths; the products stay BLAS calls), else numpy; the two agree to rounding (~1e-13 here; on
    the pilot-based tensors the estimates agree to 1e-7 m / rad with the same path counts).

    Returns
    -------
    nu_z, nu_x, nu_d : (R,) float
    gain : (R,) complex
    """
    nz, nx, S = Y.shape
    dims = (nz, nx, S)
    nu = [np.array(nu_z, dtype=float), np.array(nu_x, dtype=float), np.array(nu_d, dtype=float)]
    g = np.array(gain, dtype=complex)
    R = len(g)
    if R == 0 or iters <= 0:
        return (*nu, g)
    lm = _LMLayout(dims, R, fix_z, fix_x)
    free = lm.free
    y2 = Y.reshape(nz * nx, S)
    if jit_enabled():
        nu_o, g_o = _refine_ml_kernel(np.ascontiguousarray(y2, dtype=np.complex128), nz, nx, np.stack(nu), g,
                                      int(iters), np.array(free, np.int64), np.stack(lm.sel), np.stack(lm.flat))
        return nu_o[0], nu_o[1], nu_o[2], g_o
    y_energy = float(np.vdot(y2, y2).real)
    c, state = _ml_cost(y2, y_energy, dims, nu, g)
    lam = 1e-3
    for _ in range(iters):
        H, grad = _lm_system(y2, dims, state, g, lm)
        dH = np.diag(H).copy()
        tol = 1e-10 * c + 1e-14 * y_energy
        improved = False
        for _ in range(6):
            try:
                step = np.linalg.solve(H + lam * np.diag(np.maximum(dH, 1e-300)), grad)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            st = step.reshape(-1, R)
            # the Gauss-Newton model's decrease of the cost for this step: below the stopping tolerance
            # (see below) the step, taken or not, would end the iterations; stop without trying it
            if 2 * float(grad @ step) - float(step @ H @ step) <= tol:
                return (*nu, g)
            j = 0
            nu_new = [n.copy() for n in nu]
            for k in free:
                nu_new[k] = nu[k] + st[j]
                j += 1
            g_new = g + st[j] + 1j * st[j + 1]
            c_new, state_new = _ml_cost(y2, y_energy, dims, nu_new, g_new)
            if c_new < c:
                gain_ = c - c_new
                nu, g, c, state = nu_new, g_new, c_new, state_new
                lam = max(lam / 10, 1e-9)
                improved = True
                break
            lam *= 10
        # converged: the last step lowered the cost by under 1e-10 of itself (about 1e-6 noise units per
        # entry: parameters within ~1e-3 of their CRLB of the optimum) or by its rounding (the structured
        # cost is a difference of terms as large as the data energy); further iterations would only
        # fail their trials
        if not improved or np.max(np.abs(st[:j])) < 1e-12 or gain_ <= tol:
            break
    return (*nu, g)
