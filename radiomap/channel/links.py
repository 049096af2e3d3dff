"""Per-link path tables shared by the CIR and OFDM synthesis: links, steering, padded path arrays, chunks."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from ..constants import SPEED_OF_LIGHT
from ..tracing.paths import Paths
from .arrays import Array, array_from_dict

__all__ = ["links_of", "resolve_links", "resolve_arrays", "path_steering", "padded_links", "check_path_arrays",
           "as_generator", "link_chunks", "progress_bar", "paths_from_parameters"]


def check_path_arrays(delay_s, gain, steering) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Delays (P,) float, gains (P,) complex and steering (P, M) complex of one link, checked finite."""
    tau = np.asarray(delay_s, dtype=np.float64).reshape(-1)
    g = np.asarray(gain, dtype=np.complex128).reshape(-1)
    a = np.asarray(steering, dtype=np.complex128)
    if a.ndim != 2 or len(a) != len(tau) or len(g) != len(tau):
        raise ValueError(f"need delay_s (P,), gain (P,), steering (P, M) with the same P; got {tau.shape}, {g.shape}, "
                         f"{a.shape}")
    for name, v in (("delay_s", tau), ("gain", g), ("steering", a)):
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{name} must be finite; got non-finite values")
    return tau, g, a


def links_of(paths: Paths) -> np.ndarray:
    """(L, 2) int64 unique (bs, ue) pairs of a Paths set, sorted by (bs, ue)."""
    if len(paths) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    return np.unique(np.stack([paths.bs, paths.ue], axis=1), axis=0)


def resolve_arrays(array, n_devices: int) -> tuple[list[Array], np.ndarray]:
    """Unique arrays and, per device index, which of them it uses."""
    if isinstance(array, (Array, dict)) or array is None:
        return [array_from_dict(array)], np.zeros(max(n_devices, 1), dtype=np.int64)
    items = [array_from_dict(a) for a in array]
    if len(items) < n_devices:
        raise ValueError(f"need one array per device ({n_devices}); got {len(items)}")
    uniq: list[Array] = []
    which = np.zeros(len(items), dtype=np.int64)
    for i, a in enumerate(items):
        for j, u in enumerate(uniq):
            if u.positions_wl.shape == a.positions_wl.shape and np.array_equal(u.positions_wl, a.positions_wl) \
                    and u.orientation == a.orientation:
                which[i] = j
                break
        else:
            uniq.append(a)
            which[i] = len(uniq) - 1
    if len({u.n_elements for u in uniq}) > 1 or len({(u.nx, u.nz) for u in uniq}) > 1:
        raise ValueError(f"all devices must have arrays of the same size; got "
                         f"{sorted({(u.kind, u.n_elements) for u in uniq})}")
    return uniq, which


def path_steering(paths: Paths, side: str, array) -> tuple[np.ndarray, Array]:
    """(P, M) steering of each path at the receiving array (device-frame angles -> array frame)."""
    dev = paths.bs if side == "bs" else paths.ue
    ang = paths.aod if side == "bs" else paths.aoa
    n_dev = int(dev.max()) + 1 if len(dev) else 0
    uniq, which = resolve_arrays(array, n_dev)
    m = uniq[0].n_elements
    out = np.zeros((len(paths), m), dtype=np.complex128)
    if len(paths):
        if not np.all(np.isfinite(ang)):
            raise ValueError(f"Paths.{'aod' if side == 'bs' else 'aoa'} must be finite; got non-finite angles")
        idx = which[dev] if len(which) > 1 else np.zeros(len(dev), dtype=np.int64)
        for j, arr in enumerate(uniq):
            sel = idx == j
            az, el = arr.device_to_array_angles(ang[sel, 0], ang[sel, 1])
            out[sel] = arr.steering(az, el)
    return out, uniq[0]


def padded_links(paths: Paths, links: np.ndarray, steering: np.ndarray, clock_offset_s: float):
    """Per-link zero-padded (L, Pmax) delays, gains and (L, Pmax, M) steering."""
    L = len(links)
    n_ue = int(max(paths.ue.max() if len(paths) else 0, links[:, 1].max() if L else 0)) + 1
    lkey = links[:, 0] * n_ue + links[:, 1]
    order = np.argsort(lkey, kind="stable")
    pkey = paths.bs * n_ue + paths.ue
    pos = np.searchsorted(lkey[order], pkey)
    pos = np.clip(pos, 0, max(L - 1, 0))
    member = (L > 0) & (lkey[order][pos] == pkey) if L else np.zeros(len(paths), bool)
    li = order[pos[member]]
    pidx = np.flatnonzero(member)
    srt = np.argsort(li, kind="stable")
    li, pidx = li[srt], pidx[srt]
    counts = np.bincount(li, minlength=L)
    pmax = int(counts.max()) if L and len(li) else 0
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(len(li)) - starts[li]
    tau = np.zeros((L, max(pmax, 1)))
    g = np.zeros((L, max(pmax, 1)), dtype=np.complex128)
    a = np.zeros((L, max(pmax, 1), steering.shape[1]), dtype=np.complex128)
    tau[li, slot] = paths.delay_s[pidx] + clock_offset_s
    g[li, slot] = paths.gain[pidx]
    a[li, slot] = steering[pidx]
    if not np.all(np.isfinite(tau)) or not np.all(np.isfinite(g)):
        raise ValueError("Paths.delay_s and Paths.gain must be finite; got non-finite values")
    return tau, g, a, counts


def resolve_links(paths: Paths, links) -> np.ndarray:
    """(L, 2) int64 (bs, ue) pairs: ``links`` checked, or every link of ``paths`` when None."""
    if links is None:
        return links_of(paths)
    lk = np.asarray(links, dtype=np.int64)
    if lk.ndim == 1 and lk.shape == (2,):
        lk = lk[None]
    if lk.ndim != 2 or lk.shape[1] != 2:
        raise ValueError(f"links must be (L, 2) (bs, ue) pairs; got {lk.shape}")
    if np.any(lk < 0):
        raise ValueError("links must hold non-negative (bs, ue) indices; got negative ones")
    return lk


def as_generator(rng) -> np.random.Generator:
    """``rng`` itself when it is a Generator, else ``numpy.random.default_rng(rng)``."""
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def link_chunks(L: int, per_link: int, budget: int = 1 << 22):
    """Chunk starts over ``L`` links and the chunk size, so a chunk holds about ``budget`` values."""
    step = max(1, budget // max(per_link, 1))
    return range(0, L, step), step


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(progress: bool, total: int, desc: str):
    """A tqdm bar over links, or a do-nothing stand-in when ``progress`` is False."""
    if not progress:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="link")


def paths_from_parameters(delay_s: Sequence[float], azimuth: Sequence[float], elevation: Sequence[float],
                          gain: Sequence[complex], frequency_hz: float = 27.2e9) -> Paths:
    """A single-link Paths set (bs 0, ue 0) from hand-made path parameters (tests, benchmarks).

    Angles [rad] go into both ``aod`` and ``aoa`` (device frames).
    """
    tau = np.asarray(delay_s, dtype=np.float64).reshape(-1)
    ang = np.stack([np.asarray(azimuth, dtype=np.float64).reshape(-1),
                    np.asarray(elevation, dtype=np.float64).reshape(-1)], axis=1)
    g = np.asarray(gain, dtype=np.complex128).reshape(-1)
    if not (len(tau) == len(ang) == len(g)):
        raise ValueError(f"delay_s, azimuth, elevation, gain must have the same length; got {len(tau)}, {len(ang)}, {len(g)}")
    P = len(tau)
    return Paths(bs=np.zeros(P, np.int64), ue=np.zeros(P, np.int64), order=np.zeros(P, np.int64), delay_s=tau,
                 length_m=tau * SPEED_OF_LIGHT, aod=ang, aoa=ang, gain=g, frequency_hz=frequency_hz,
                 points=np.full((P, 2, 3), np.nan), facets=np.full((P, 2), -1), objects=np.full((P, 2), -1),
                 scatterer=np.full(P, -1), image=np.full((P, 3), np.nan))
