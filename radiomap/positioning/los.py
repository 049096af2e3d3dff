"""LoS maximum-likelihood positioning of a UE from one BS (the pilot-based paper's eq. 8).

The measurement of one BS-UE link is the LoS path's ``z = (delay_s, azimuth, elevation)``, the
angles taken at the BS in the BS's local frame (boresight +x, see :mod:`radiomap.geometry`) and
pointing from the BS towards the UE (uplink angle of arrival = downlink angle of departure). The
delay is the one-way propagation time ``|p_ue - p_bs| / c`` (round-trip-time protocol: the clock
offset cancels). The UE height is known, so only its horizontal coordinates (x, y) are estimated:

    (x, y) = argmin (z - h(x, y))^T R^-1 (z - h(x, y))

solved by Levenberg-Marquardt from a closed-form start (range and world azimuth of the measured
direction, with the range projected onto the horizontal plane through the known height
difference). Everything is vectorised over links: one batched 2 x 2 solve per iteration.

The returned covariance is ``(J^T R^-1 J)^-1`` at the estimate (the Cramer-Rao bound of the
linearised model, which the ML estimate attains at high SNR).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..config import register_config
from ..geometry import angles_to_directions, wrap_angle
from ..constants import SPEED_OF_LIGHT

__all__ = ["LosConfig", "LosResult", "LosPositioner", "los_measurement", "los_jacobian", "locate_los",
           "select_los", "SPEED_OF_LIGHT"]

log = logging.getLogger(__name__)



@register_config("los")
@dataclass
class LosConfig:
    """LoS positioning settings.

    Attributes
    ----------
    sigma_delay_s : float
        Standard deviation of the LoS delay measurement [s] (R's first diagonal entry).
    sigma_azimuth_rad, sigma_elevation_rad : float
        Standard deviations of the BS-side azimuth and elevation [rad].
    max_iterations : int
        Levenberg-Marquardt iterations (vectorised over links; converged links stop moving).
    tolerance_m : float
        A link counts as converged when its step is below this [m].
    """

    sigma_delay_s: float = 0.1e-9
    sigma_azimuth_rad: float = float(np.deg2rad(0.5))
    sigma_elevation_rad: float = float(np.deg2rad(0.5))
    max_iterations: int = 20
    tolerance_m: float = 1e-7

    def __post_init__(self) -> None:
        for name in ("sigma_delay_s", "sigma_azimuth_rad", "sigma_elevation_rad"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0; got {v}")
        if int(self.max_iterations) < 0:
            raise ValueError(f"max_iterations must be >= 0; got {self.max_iterations}")

    @property
    def sigmas(self) -> np.ndarray:
        """(3,) standard deviations (delay [s], azimuth [rad], elevation [rad])."""
        return np.array([self.sigma_delay_s, self.sigma_azimuth_rad, self.sigma_elevation_rad])


@dataclass
class LosResult:
    """LoS positioning of L links.

    Attributes
    ----------
    position : (L, 3) float64
        Estimated UE positions [m], world frame (z = the known height); NaN where the input was invalid.
    covariance : (L, 2, 2) float64
        Covariance of (x, y) [m^2], ``(J^T R^-1 J)^-1`` at the estimate.
    initial : (L, 3) float64
        Closed-form starting points [m].
    cost : (L,) float64
        Final whitened squared residual ``(z - h)^T R^-1 (z - h)``.
    iterations : int
        Iterations run.
    """

    position: np.ndarray
    covariance: np.ndarray
    initial: np.ndarray
    cost: np.ndarray
    iterations: int

    def __len__(self) -> int:
        return int(len(self.position))


def _links(bs_position: np.ndarray, bs_rotation: np.ndarray, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    b = np.asarray(bs_position, dtype=np.float64)
    r = np.asarray(bs_rotation, dtype=np.float64)
    if b.ndim == 1:
        b = b[None]
    if r.ndim == 2:
        r = r[None]
    if b.ndim != 2 or b.shape[1] != 3:
        raise ValueError(f"bs_position must be (3,) or (L, 3); got {np.shape(bs_position)}")
    if r.ndim != 3 or r.shape[1:] != (3, 3):
        raise ValueError(f"bs_rotation must be (3, 3) or (L, 3, 3); got {np.shape(bs_rotation)}")
    if n is not None:
        if len(b) == 1:
            b = np.broadcast_to(b, (n, 3))
        if len(r) == 1:
            r = np.broadcast_to(r, (n, 3, 3))
        if len(b) != n or len(r) != n:
            raise ValueError(f"bs_position and bs_rotation must have 1 or {n} rows; got {len(b)} and {len(r)}")
    return b, r


def los_measurement(ue_position: np.ndarray, bs_position: np.ndarray, bs_rotation: np.ndarray) -> np.ndarray:
    """The noise-free LoS measurement ``h`` of UE positions.

    Parameters
    ----------
    ue_position : (L, 3) float
        UE positions [m], world frame.
    bs_position : (3,) or (L, 3) float
        BS positions [m].
    bs_rotation : (3, 3) or (L, 3, 3) float
        BS rotations ``R_world_bs``.

    Returns
    -------
    (L, 3) float64
        (delay [s], azimuth [rad], elevation [rad]), angles in the BS local frame, towards the UE.
    """
    p = np.asarray(ue_position, dtype=np.float64).reshape(-1, 3)
    b, r = _links(bs_position, bs_rotation, len(p))
    d = p - b
    loc = np.einsum("nji,nj->ni", r, d)  # R^T d
    rng = np.linalg.norm(d, axis=1)
    az = np.arctan2(loc[:, 1], loc[:, 0])
    el = np.arctan2(loc[:, 2], np.hypot(loc[:, 0], loc[:, 1]))
    return np.stack([rng / SPEED_OF_LIGHT, az, el], axis=1)


def los_jacobian(ue_position: np.ndarray, bs_position: np.ndarray, bs_rotation: np.ndarray) -> np.ndarray:
    """Jacobian of :func:`los_measurement` with respect to the UE's (x, y).

    Returns
    -------
    (L, 3, 2) float64
        Rows (delay [s/m], azimuth [rad/m], elevation [rad/m]); columns (x, y).
    """
    p = np.asarray(ue_position, dtype=np.float64).reshape(-1, 3)
    b, r = _links(bs_position, bs_rotation, len(p))
    d = p - b
    rt = np.transpose(r, (0, 2, 1))  # d(local)/d(world) = R^T
    loc = np.einsum("nij,nj->ni", rt, d)
    lx, ly, lz = loc[:, 0], loc[:, 1], loc[:, 2]
    rho2 = lx ** 2 + ly ** 2
    rho = np.sqrt(rho2)
    n2 = rho2 + lz ** 2
    rng = np.sqrt(n2)
    j = np.empty((len(p), 3, 2))
    j[:, 0, :] = d[:, :2] / (rng[:, None] * SPEED_OF_LIGHT)
    daz = np.stack([-ly / rho2, lx / rho2, np.zeros_like(lx)], axis=1)
    dele = np.stack([-lx * lz / (rho * n2), -ly * lz / (rho * n2), rho / n2], axis=1)
    j[:, 1, :] = np.einsum("ni,nij->nj", daz, rt[:, :, :2])
    j[:, 2, :] = np.einsum("ni,nij->nj", dele, rt[:, :, :2])
    return j


def _residual(z: np.ndarray, h: np.ndarray, sig: np.ndarray) -> np.ndarray:
    e = z - h
    e[:, 1] = wrap_angle(e[:, 1])
    return e / sig


def locate_los(measurement: np.ndarray, bs_position: np.ndarray, bs_rotation: np.ndarray, ue_height_m,
               config: LosConfig | None = None) -> LosResult:
    """ML estimate of UE (x, y) from LoS (delay, azimuth, elevation) with the height known.

    Parameters
    ----------
    measurement : (L, 3) float
        Per link (delay [s], azimuth [rad], elevation [rad]); angles at the BS in its local frame.
    bs_position : (3,) or (L, 3) float
        BS positions [m], world frame.
    bs_rotation : (3, 3) or (L, 3, 3) float
        BS rotations ``R_world_bs``.
    ue_height_m : float or (L,) float
        Known UE z [m].
    config : LosConfig, optional
        Noise standard deviations (R = diag(sigmas^2)) and iteration settings.

    Returns
    -------
    LosResult
        Rows with non-finite measurements come back NaN.
    """
    cfg = config or LosConfig()
    z = np.asarray(measurement, dtype=np.float64)
    if z.ndim != 2 or z.shape[1] != 3:
        raise ValueError(f"measurement must be (L, 3) (delay_s, azimuth, elevation); got {z.shape}")
    n = len(z)
    b, r = _links(bs_position, bs_rotation, n)
    h_ue = np.broadcast_to(np.asarray(ue_height_m, dtype=np.float64), (n,)).copy()
    sig = cfg.sigmas
    ok = np.all(np.isfinite(z), axis=1) & np.isfinite(h_ue) & (z[:, 0] > 0)
    pos = np.full((n, 3), np.nan)
    cov = np.full((n, 2, 2), np.nan)
    cost = np.full(n, np.nan)
    if n == 0 or not ok.any():
        return LosResult(pos, cov, pos.copy(), cost, 0)
    zk, bk, rk, hk = z[ok], b[ok], r[ok], h_ue[ok]
    # closed-form start: world direction of the measured angles, range projected on the known height
    u = np.einsum("nij,nj->ni", rk, angles_to_directions(zk[:, 1], zk[:, 2]))
    rng = zk[:, 0] * SPEED_OF_LIGHT
    dz = hk - bk[:, 2]
    horiz = np.sqrt(np.maximum(rng ** 2 - dz ** 2, 0.0))
    uh = u[:, :2]
    uhn = np.linalg.norm(uh, axis=1)
    bad_dir = uhn < 1e-9
    uh = np.where(bad_dir[:, None], np.array([1.0, 0.0]), uh / np.where(bad_dir, 1.0, uhn)[:, None])
    horiz = np.where(rng > np.abs(dz), horiz, rng * uhn)  # range shorter than the height gap: use the ray
    x = np.column_stack([bk[:, :2] + horiz[:, None] * uh, hk])
    x0 = x.copy()
    lam = np.full(len(x), 1e-3)
    e = _residual(zk, los_measurement(x, bk, rk), sig)
    c = np.sum(e ** 2, axis=1)
    it = 0
    active = np.ones(len(x), dtype=bool)
    for it in range(1, int(cfg.max_iterations) + 1):
        if not active.any():
            it -= 1
            break
        j = los_jacobian(x, bk, rk) / sig[None, :, None]
        a = np.einsum("nki,nkj->nij", j, j)
        g = np.einsum("nki,nk->ni", j, e)
        damp = a + lam[:, None, None] * np.eye(2) * np.maximum(np.trace(a, axis1=1, axis2=2), 1e-300)[:, None, None] / 2
        step = np.linalg.solve(damp, g[..., None])[..., 0]
        step[~active] = 0.0
        xn = x.copy()
        xn[:, :2] += step
        en = _residual(zk, los_measurement(xn, bk, rk), sig)
        cn = np.sum(en ** 2, axis=1)
        better = (cn <= c) & active
        x[better], e[better], c[better] = xn[better], en[better], cn[better]
        lam = np.where(better, lam * 0.3, lam * 10.0)
        small = np.linalg.norm(step, axis=1) < cfg.tolerance_m
        active &= ~(small | (lam > 1e12))
    j = los_jacobian(x, bk, rk) / sig[None, :, None]
    fim = np.einsum("nki,nkj->nij", j, j)
    with np.errstate(all="ignore"):
        det = fim[:, 0, 0] * fim[:, 1, 1] - fim[:, 0, 1] * fim[:, 1, 0]
        inv = np.stack([np.stack([fim[:, 1, 1], -fim[:, 0, 1]], -1), np.stack([-fim[:, 1, 0], fim[:, 0, 0]], -1)], 1)
        inv = inv / det[:, None, None]
    pos[ok], cov[ok], cost[ok] = x, inv, c
    init = np.full((n, 3), np.nan)
    init[ok] = x0
    return LosResult(pos, cov, init, cost, it)


class LosPositioner:
    """Configured callable: ``LosPositioner(cfg)(measurement, bs_position, bs_rotation, ue_height_m)``."""

    def __init__(self, config: LosConfig | None = None) -> None:
        self.config = config or LosConfig()

    def __call__(self, measurement: np.ndarray, bs_position: np.ndarray, bs_rotation: np.ndarray,
                 ue_height_m) -> LosResult:
        return locate_los(measurement, bs_position, bs_rotation, ue_height_m, self.config)


def select_los(link: np.ndarray, delay_s: np.ndarray, n_links: int | None = None, power_db: np.ndarray | None = None,
               dynamic_range_db: float | None = None) -> np.ndarray:
    """Index of the LoS path of each link: the shortest delay (the paper's rule), optionally among strong paths.

    Parameters
    ----------
    link : (P,) int
        Link index of every path (0 .. n_links - 1).
    delay_s : (P,) float
        Path delays [s]; non-finite delays are never chosen.
    n_links : int, optional
        Number of links (default ``link.max() + 1``).
    power_db : (P,) float, optional
        Path powers [dB] (needed with ``dynamic_range_db``).
    dynamic_range_db : float, optional
        Only paths within this many dB of their link's strongest path are LoS candidates (a first-path
        detector's relative threshold: a false alarm at the noise level that happens to lie before the
        LoS is then not taken for it). None = the paper's rule, the shortest of all paths.

    Returns
    -------
    (n_links,) int64
        Path index of each link's LoS path, -1 for a link without a finite path.
    """
    link = np.asarray(link, dtype=np.int64).reshape(-1)
    d = np.asarray(delay_s, dtype=np.float64).reshape(-1)
    if link.shape != d.shape:
        raise ValueError(f"link and delay_s must have the same length; got {link.shape} and {d.shape}")
    n = int(n_links if n_links is not None else (link.max() + 1 if link.size else 0))
    if link.size and (link.min() < 0 or link.max() >= n):
        raise ValueError(f"link indices must lie in [0, {n}); got {link.min()}..{link.max()}")
    out = np.full(n, -1, dtype=np.int64)
    fin = np.isfinite(d)
    if dynamic_range_db is not None:
        if power_db is None:
            raise ValueError("select_los: dynamic_range_db needs power_db; got power_db=None")
        p = np.asarray(power_db, dtype=np.float64).reshape(-1)
        if p.shape != d.shape:
            raise ValueError(f"power_db must have the same length as delay_s; got {p.shape} and {d.shape}")
        if not dynamic_range_db >= 0:
            raise ValueError(f"dynamic_range_db must be >= 0; got {dynamic_range_db}")
        ok = fin & np.isfinite(p)
        strongest = np.full(n, -np.inf)
        np.maximum.at(strongest, link[ok], p[ok])
        fin = ok & (p >= strongest[link] - float(dynamic_range_db))
    idx = np.flatnonzero(fin)
    if idx.size == 0:
        return out
    order = idx[np.lexsort((d[idx], link[idx]))]
    first = np.ones(len(order), dtype=bool)
    first[1:] = link[order][1:] != link[order][:-1]
    out[link[order][first]] = order[first]
    return out
