"""Complex CP decomposition of a small tensor (the CANDELINC core of :mod:`radiomap.estimation.esprit`):
ALS sweeps initialised by generalised eigenvalue decompositions of random slice mixtures.

The ALS loop runs compiled where numba is installed (:mod:`radiomap.jit`: the cores are at most
``max_paths`` wide, mostly under 10, where numpy spends its time in call overhead) and as numpy sweeps
otherwise; the tests compare the two.
"""
from __future__ import annotations

import math

import numpy as np

from ..jit import jit_enabled, njit

__all__ = ["cp_als"]


def _khatri_rao(b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Column-wise Kronecker (J K, R), row index j K + k."""
    return (b[:, None, :] * c[None, :, :]).reshape(-1, b.shape[1])


def _unfoldings(G: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The three mode unfoldings of G (I, J, K): (I, J K), (J, I K), (K, I J)."""
    I, J, K = G.shape
    return (G.reshape(I, J * K), np.ascontiguousarray(G.transpose(1, 0, 2)).reshape(J, I * K),
            np.ascontiguousarray(G.transpose(2, 0, 1)).reshape(K, I * J))


def _als_sweep(G: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray, ridge: float = 1e-12,
               gnorm2: float | None = None, unfolded: tuple | None = None):
    """One ALS sweep (A, B, C in turn); returns the new factors and the residual norm ||G - [[A, B, C]]||.

    ``unfolded`` : the :func:`_unfoldings` of G, when the caller sweeps many times.
    """
    g1, g2, g3 = unfolded if unfolded is not None else _unfoldings(G)

    def upd(gm, X, Y_):
        gram = (X.conj().T @ X) * (Y_.conj().T @ Y_)
        rhs = gm @ _khatri_rao(X, Y_).conj()
        gram_r = gram + ridge * np.real(np.trace(gram)) / len(gram) * np.eye(len(gram))
        return np.linalg.solve(gram_r, rhs.T).T, gram, rhs  # (gm conj(M)) (M^T conj M)^-1

    A, _, _ = upd(g1, B, C)
    B, _, _ = upd(g2, A, C)
    C, gram, rhs = upd(g3, A, B)
    # residual^2 = ||G||^2 - 2 Re <C, rhs> + c^T gram c  (no reconstruction)
    if gnorm2 is None:
        gnorm2 = float(np.vdot(G, G).real)
    fit = float(np.real(np.sum(C.conj() * rhs)))
    model = float(np.real(np.einsum("kr,rs,ks->", C.conj(), gram.T, C)))
    res = math.sqrt(max(gnorm2 - 2 * fit + model, 0.0))
    # balance the column norms (scaling indeterminacy) into C
    na, nb = np.linalg.norm(A, axis=0), np.linalg.norm(B, axis=0)
    na, nb = np.where(na > 0, na, 1.0), np.where(nb > 0, nb, 1.0)
    return A / na, B / nb, C * (na * nb), res


@njit
def _als_update_kernel(gm, X, Y_, ridge):
    """numba twin of ``_als_sweep``'s ``upd``: (new factor, gram, rhs) of one ALS least-squares update."""
    nX, R = X.shape
    nY = Y_.shape[0]
    rows = gm.shape[0]
    cX, cY = np.conj(X), np.conj(Y_)
    gram = np.zeros((R, R), np.complex128)
    for r in range(R):
        for s in range(R):
            gx = 0j
            for j in range(nX):
                gx += cX[j, r] * X[j, s]
            gy = 0j
            for k in range(nY):
                gy += cY[k, r] * Y_[k, s]
            gram[r, s] = gx * gy
    rhs = np.zeros((rows, R), np.complex128)
    for i in range(rows):
        for j in range(nX):
            base = j * nY
            for k in range(nY):
                v = gm[i, base + k]
                for r in range(R):
                    rhs[i, r] += v * cX[j, r] * cY[k, r]
    tr = 0.0
    for r in range(R):
        tr += gram[r, r].real
    gram_r = gram.copy()
    for r in range(R):
        gram_r[r, r] += ridge * tr / R
    return _solve_right_kernel(gram_r, rhs), gram, rhs


@njit
def _solve_right_kernel(M, rhs):
    """``rhs M^-T`` (``np.linalg.solve(M, rhs.T).T``) by Gaussian elimination with partial pivoting: LAPACK
    through numba costs more than the elimination at these sizes (R <= a few dozen)."""
    R = M.shape[0]
    a = M.copy()  # M x = rhs^T, column by column
    b = np.ascontiguousarray(rhs.T).copy()  # (R, rows)
    for c in range(R):
        p = c
        best = abs(a[c, c])
        for i in range(c + 1, R):
            if abs(a[i, c]) > best:
                best, p = abs(a[i, c]), i
        if p != c:
            for j in range(R):
                a[c, j], a[p, j] = a[p, j], a[c, j]
            for j in range(b.shape[1]):
                b[c, j], b[p, j] = b[p, j], b[c, j]
        piv = a[c, c]
        if piv == 0:
            raise np.linalg.LinAlgError("singular ALS normal equations")
        for i in range(c + 1, R):
            f = a[i, c] / piv
            if f != 0:
                for j in range(c, R):
                    a[i, j] -= f * a[c, j]
                for j in range(b.shape[1]):
                    b[i, j] -= f * b[c, j]
    for c in range(R - 1, -1, -1):
        for j in range(b.shape[1]):
            v = b[c, j]
            for k in range(c + 1, R):
                v -= a[c, k] * b[k, j]
            b[c, j] = v / a[c, c]
    return np.ascontiguousarray(b.T)


@njit
def _als_loop_kernel(g1, g2, g3, A, B, C, iters, tol, gnorm, gnorm2, prev, check, ridge):
    """numba twin of ``iters`` calls of :func:`_als_sweep` (with ``cp_als``'s stopping rule when ``check``):
    returns (A, B, C, residual of the last sweep)."""
    R = A.shape[1]
    res = prev
    for _ in range(iters):
        A = _als_update_kernel(g1, B, C, ridge)[0]
        B = _als_update_kernel(g2, A, C, ridge)[0]
        C, gram, rhs = _als_update_kernel(g3, A, B, ridge)
        fit = 0.0
        model = 0.0
        for k in range(C.shape[0]):
            for r in range(R):
                fit += (np.conj(C[k, r]) * rhs[k, r]).real
                for s in range(R):
                    model += (np.conj(C[k, r]) * gram[s, r] * C[k, s]).real
        res = math.sqrt(max(gnorm2 - 2 * fit + model, 0.0))
        for r in range(R):
            na = 0.0
            for i in range(A.shape[0]):
                na += A[i, r].real ** 2 + A[i, r].imag ** 2
            nb = 0.0
            for j in range(B.shape[0]):
                nb += B[j, r].real ** 2 + B[j, r].imag ** 2
            na = math.sqrt(na) if na > 0 else 1.0
            nb = math.sqrt(nb) if nb > 0 else 1.0
            A[:, r] /= na
            B[:, r] /= nb
            C[:, r] *= na * nb
        if check:
            if abs(prev - res) <= tol * max(prev, 1e-30 * gnorm) or res <= 1e-9 * gnorm:
                break
            prev = res
    return A, B, C, res


def _als_run(G, A, B, C, unf, g2, iters, tol, check, prev=np.inf):
    """``iters`` ALS sweeps (stopping early by ``cp_als``'s rule when ``check``): compiled where numba is
    available (:mod:`radiomap.jit`), else the numpy :func:`_als_sweep`. Returns (A, B, C, residual)."""
    gnorm = math.sqrt(g2) or 1.0
    if jit_enabled():
        cast = [np.ascontiguousarray(x, dtype=np.complex128) for x in (A, B, C)]
        return _als_loop_kernel(*unf, *cast, int(iters), float(tol), gnorm, float(g2), float(prev), bool(check),
                                1e-12)
    r = prev
    for _ in range(iters):
        A, B, C, r = _als_sweep(G, A, B, C, gnorm2=g2, unfolded=unf)
        if check:
            if abs(prev - r) <= tol * max(prev, 1e-30 * gnorm) or r <= 1e-9 * gnorm:
                break
            prev = r
    return A, B, C, r


def _residual(G, A, B, C) -> float:
    return float(np.linalg.norm(G - np.einsum("ir,jr,kr->ijk", A, B, C)))


def _gevd_init(G: np.ndarray, mode: int, rng: np.random.Generator):
    """GEVD initialisation slicing along ``mode``; returns (A, B, C) or None when singular."""
    Gm = np.moveaxis(G, mode, 2)  # slices along the last axis
    w = rng.standard_normal((2, Gm.shape[2])) + 1j * rng.standard_normal((2, Gm.shape[2]))
    S1, S2 = Gm @ w[0], Gm @ w[1]
    try:
        E = np.linalg.solve(S2.T, S1.T).T  # S1 S2^-1 = X diag X^-1
        _, X = np.linalg.eig(E)
        Xi = np.linalg.inv(X)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(Xi)):
        return None
    H = np.einsum("ri,ijk->rjk", Xi, Gm)  # H_r = y_r z_r^T
    u, s, vh = np.linalg.svd(H)
    Y_ = u[:, :, 0].T * s[:, 0]
    Z_ = vh[:, 0, :].T
    fac = [X, Y_, Z_]  # factors of the moved tensor (modes: other0, other1, mode)
    others = [m for m in range(3) if m != mode]
    out = [None, None, None]
    out[others[0]], out[others[1]], out[mode] = fac
    return tuple(out)


def cp_als(G: np.ndarray, rank: int, iters: int = 200, tol: float = 1e-10, seed: int = 0):
    """Complex CP decomposition of a (small) tensor by ALS, GEVD-initialised along each mode.

    Parameters
    ----------
    G : (I, J, K) complex
        Tensor (I, J >= rank for the GEVD initialisation; otherwise a seeded random start).
    rank : int
        Number of rank-1 terms.
    iters, tol : int, float
        ALS sweeps and relative-change stopping rule.
    seed : int
        Seed of the slice mixtures / random start.

    Returns
    -------
    A, B, C : (I, R), (J, R), (K, R) complex
        ``G ~ sum_r A[:, r] o B[:, r] o C[:, r]``.
    """
    rng = np.random.default_rng(seed)
    cands = []
    if rank == 1:
        u, s, vh = np.linalg.svd(G.reshape(G.shape[0], -1), full_matrices=False)
        cands.append((u[:, :1], np.ones((G.shape[1], 1), complex), np.ones((G.shape[2], 1), complex)))
    for mode in range(3):
        dims = [G.shape[m] for m in range(3) if m != mode]
        if rank > 1 and min(dims) == rank and G.shape[mode] >= 2:
            init = _gevd_init(G, mode, rng)
            if init is not None:
                cands.append(init)
    if not cands:
        cands.append(tuple(rng.standard_normal((n, rank)) + 1j * rng.standard_normal((n, rank)) for n in G.shape))
    best, best_res = None, np.inf
    g2 = float(np.vdot(G, G).real)
    unf = tuple(np.ascontiguousarray(u, dtype=np.complex128) for u in _unfoldings(G))
    for A, B, C in cands:
        A, B, C, r = _als_run(G, A, B, C, unf, g2, 5, tol, check=False)
        if r < best_res:
            best, best_res = (A, B, C), r
    A, B, C = best
    A, B, C, _ = _als_run(G, A, B, C, unf, g2, iters, tol, check=True, prev=best_res)
    return A, B, C
