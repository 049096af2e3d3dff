"""``Paths``: the traced multipath of every BS x UE-sample link (the simulator's ground truth).

File layout (``paths.save(f)``, an uncompressed ``.npz`` tagged ``__format__ = "radiomap.paths"``):
every per-path field below as an array whose first axis is P (``kinds`` since diffuse scattering: files
without it load with the kinds their ``order`` implies, every interaction specular or, for order -1,
a point scatterer), plus the per-device metadata
``frequency_hz`` (), ``bs_positions`` (B, 3), ``bs_rotations`` (B, 3, 3), ``ue_positions`` (U, 3),
``ue_rotations`` (U, 3, 3), ``ue_trajectory`` (U,), ``ue_times_s`` (U,). ``numpy.load`` reads it
without radiomap.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from ..constants import SPEED_OF_LIGHT
from ..io import load_npz, save_npz

__all__ = ["Paths", "PATH_FIELDS", "INTERACTION_FIELDS", "ORDER_LOS", "ORDER_SCATTER", "SPEED_OF_LIGHT",
           "KIND_SPECULAR", "KIND_DIFFUSE", "KIND_SCATTER", "kinds_from_order", "strongest_mask"]

ORDER_LOS = 0
ORDER_SCATTER = -1
KIND_SPECULAR = 0  # interaction kinds (Paths.kinds)
KIND_DIFFUSE = 1
KIND_SCATTER = 2

# name: (trailing shape, dtype, fill)
PATH_FIELDS: dict[str, tuple[tuple[int, ...], str, object]] = {
    "bs": ((), "int64", -1),
    "ue": ((), "int64", -1),
    "order": ((), "int64", 0),
    "delay_s": ((), "float64", np.nan),
    "length_m": ((), "float64", np.nan),
    "points": ((2, 3), "float64", np.nan),
    "facets": ((2,), "int64", -1),
    "objects": ((2,), "int64", -1),
    "scatterer": ((), "int64", -1),
    "aod": ((2,), "float64", np.nan),
    "aoa": ((2,), "float64", np.nan),
    "image": ((3,), "float64", np.nan),
    "gain": ((), "complex128", 0j),
    "kinds": ((2,), "int64", -1),
}
# per-interaction fields: axis 1 holds one entry per interaction, at least 2 wide (PATH_FIELDS gives that default
# width); traces of order 3 widen it to 3, the same for all three fields (files written with width 2 load unchanged)
INTERACTION_FIELDS = ("points", "facets", "objects", "kinds")
META_FIELDS = ("frequency_hz", "bs_positions", "bs_rotations", "ue_positions", "ue_rotations", "ue_trajectory",
               "ue_times_s")


def _empty(name: str, n: int = 0, width: int | None = None) -> np.ndarray:
    shape, dtype, fill = PATH_FIELDS[name]
    if width is not None and name in INTERACTION_FIELDS:
        shape = (int(width), *shape[1:])
    return np.full((n, *shape), fill, dtype=dtype)


def kinds_from_order(order: np.ndarray, width: int) -> np.ndarray:
    """(P, width) int64 interaction kinds implied by ``order`` alone (paths without diffuse interactions).

    Order n >= 1: n specular interactions (0); order -1: one point scatterer (2); -1 pads the rest.
    """
    order = np.asarray(order, dtype=np.int64).reshape(-1)
    col = np.arange(int(width))[None, :]
    out = np.where(col < order[:, None], KIND_SPECULAR, -1)
    out[:, 0] = np.where(order == ORDER_SCATTER, KIND_SCATTER, out[:, 0])
    return out.astype(np.int64)


def strongest_mask(link: np.ndarray, magnitude: np.ndarray, k: int) -> np.ndarray:
    """(N,) bool: the ``k`` rows of largest ``magnitude`` among the rows of each ``link`` id (ties: the earlier row)."""
    o = np.lexsort((np.arange(len(link)), -np.asarray(magnitude), np.asarray(link)))
    first = np.r_[0, np.flatnonzero(np.diff(link[o])) + 1] if len(o) else np.zeros(0, np.int64)
    rank = np.arange(len(o)) - np.repeat(first, np.diff(np.r_[first, len(o)]))
    keep = np.zeros(len(o), dtype=bool)
    keep[o[rank < k]] = True
    return keep


def _pad_width(a: np.ndarray, name: str, width: int) -> np.ndarray:
    """A per-interaction field widened to ``width`` interactions with its fill value."""
    if a.shape[1] >= width:
        return a
    out = _empty(name, len(a), width)
    out[:, :a.shape[1]] = a
    return out


@dataclass
class Paths:
    """Propagation paths, one row per path, flattened over links.

    Attributes
    ----------
    bs, ue : (P,) int64
        BS index and UE sample index (UE samples of all trajectories concatenated in order).
    order : (P,) int64
        0 = LoS, 1, 2 or 3 = number of surface interactions (specular reflections and diffuse
        scatterings, see ``kinds``), -1 = single point scattering.
    delay_s : (P,) float64
        Propagation delay [s] (length / c).
    length_m : (P,) float64
        Path length [m].
    points : (P, M, 3) float64
        Interaction points [m] in the world frame in order from the BS, NaN-padded. ``M`` (the
        interaction width, the same for ``points``, ``facets`` and ``objects``) is 2 for traces of
        order <= 2 and 3 for order 3.
    facets : (P, M) int64
        Planar-facet id of each reflection (-1 pad), see ``radiomap.tracing.Facets``.
    objects : (P, M) int64
        Scene object index of each interaction (-1 pad).
    scatterer : (P,) int64
        Index of the scatterer (explicit scatterers first, then generated ones) or -1.
    aod : (P, 2) float64
        Departure azimuth, elevation [rad] in the BS's local frame.
    aoa : (P, 2) float64
        Arrival azimuth, elevation [rad] in the UE's local frame (direction the wave comes from).
    image : (P, 3) float64
        Virtual anchor [m]: the BS mirrored through the reflecting planes (the BS itself for LoS,
        the scatterer for scattering). Path length = |image - UE| for specular paths.
    gain : (P,) complex128
        Complex amplitude: free-space loss (lambda / 4 pi d) times the reflection coefficients and
        the carrier phase exp(-j 2 pi f tau) (diffuse paths: :mod:`radiomap.tracing.diffuse`).
    kinds : (P, M) int64
        Kind of each interaction: 0 specular (:data:`KIND_SPECULAR`), 1 diffuse (a surface tile,
        :data:`KIND_DIFFUSE`), 2 point scatterer (:data:`KIND_SCATTER`), -1 pad. Left out (None), it is
        derived from ``order`` (:func:`kinds_from_order`).
    frequency_hz : float
        Carrier frequency [Hz].
    bs_positions, bs_rotations : (B, 3), (B, 3, 3)
        Device poses used for the angles.
    ue_positions, ue_rotations : (U, 3), (U, 3, 3)
        UE sample poses.
    ue_trajectory, ue_times_s : (U,)
        Trajectory index and time stamp [s] of each UE sample.
    """

    bs: np.ndarray = field(default_factory=lambda: _empty("bs"))
    ue: np.ndarray = field(default_factory=lambda: _empty("ue"))
    order: np.ndarray = field(default_factory=lambda: _empty("order"))
    delay_s: np.ndarray = field(default_factory=lambda: _empty("delay_s"))
    length_m: np.ndarray = field(default_factory=lambda: _empty("length_m"))
    points: np.ndarray = field(default_factory=lambda: _empty("points"))
    facets: np.ndarray = field(default_factory=lambda: _empty("facets"))
    objects: np.ndarray = field(default_factory=lambda: _empty("objects"))
    scatterer: np.ndarray = field(default_factory=lambda: _empty("scatterer"))
    aod: np.ndarray = field(default_factory=lambda: _empty("aod"))
    aoa: np.ndarray = field(default_factory=lambda: _empty("aoa"))
    image: np.ndarray = field(default_factory=lambda: _empty("image"))
    gain: np.ndarray = field(default_factory=lambda: _empty("gain"))
    frequency_hz: float = 28e9
    bs_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    bs_rotations: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    ue_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    ue_rotations: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    ue_trajectory: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    ue_times_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    kinds: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = None
        pts = np.asarray(self.points)
        width = int(pts.shape[1]) if pts.ndim == 3 and pts.shape[1] >= 2 else 2
        if self.kinds is None:
            self.kinds = kinds_from_order(self.order, width)
        for name, (shape, dtype, _) in PATH_FIELDS.items():
            a = np.asarray(getattr(self, name), dtype=dtype)
            if n is None:
                n = len(a)
            if name in INTERACTION_FIELDS:
                shape = (width, *shape[1:])
            if a.shape != (n, *shape):
                raise ValueError(f"Paths.{name} must be ({n}, {', '.join(map(str, shape))}); got {a.shape}".replace(", )", ")"))
            setattr(self, name, a)
        self.frequency_hz = float(self.frequency_hz)
        self.bs_positions = np.asarray(self.bs_positions, dtype=np.float64).reshape(-1, 3)
        self.bs_rotations = np.asarray(self.bs_rotations, dtype=np.float64).reshape(-1, 3, 3)
        self.ue_positions = np.asarray(self.ue_positions, dtype=np.float64).reshape(-1, 3)
        self.ue_rotations = np.asarray(self.ue_rotations, dtype=np.float64).reshape(-1, 3, 3)
        self.ue_trajectory = np.asarray(self.ue_trajectory, dtype=np.int64).reshape(-1)
        self.ue_times_s = np.asarray(self.ue_times_s, dtype=np.float64).reshape(-1)

    def __len__(self) -> int:
        return int(len(self.delay_s))

    @property
    def width(self) -> int:
        """Interaction width ``M`` of ``points`` / ``facets`` / ``objects`` (2, or 3 for order-3 traces)."""
        return int(self.points.shape[1])

    @property
    def n_bs(self) -> int:
        return int(len(self.bs_positions))

    @property
    def n_ue(self) -> int:
        return int(len(self.ue_positions))

    @property
    def power_db(self) -> np.ndarray:
        """(P,) path power 20 log10 |gain| [dB]."""
        with np.errstate(divide="ignore"):
            return 20.0 * np.log10(np.abs(self.gain))

    def meta(self) -> dict:
        return {k: getattr(self, k) for k in META_FIELDS}

    def select(self, mask: np.ndarray) -> "Paths":
        """Subset of paths by boolean mask or index array (device metadata kept)."""
        return Paths(**{k: getattr(self, k)[mask] for k in PATH_FIELDS}, **self.meta())

    def link(self, bs: int, ue: int) -> "Paths":
        """Paths of one link, sorted by delay."""
        idx = np.flatnonzero((self.bs == bs) & (self.ue == ue))
        return self.select(idx[np.argsort(self.delay_s[idx], kind="stable")])

    def sorted(self) -> "Paths":
        """Paths sorted by (bs, ue, delay)."""
        return self.select(np.lexsort((self.delay_s, self.ue, self.bs)))

    @classmethod
    def concatenate(cls, items: list["Paths"]) -> "Paths":
        """Join path sets traced on the same devices."""
        if not items:
            return cls()
        w = max(p.width for p in items)
        return cls(**{k: np.concatenate([_pad_width(getattr(p, k), k, w) if k in INTERACTION_FIELDS else getattr(p, k)
                                         for p in items]) for k in PATH_FIELDS}, **items[0].meta())

    def save(self, path: str | os.PathLike) -> Path:
        """Write the documented ``.npz`` atomically."""
        arrays = {k: getattr(self, k) for k in PATH_FIELDS}
        arrays.update({k: np.asarray(getattr(self, k)) for k in META_FIELDS})
        return save_npz(path, "radiomap.paths", arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Paths":
        """Read a file written by :meth:`save`."""
        d = load_npz(path, "radiomap.paths", required=tuple(k for k in PATH_FIELDS if k != "kinds") + META_FIELDS)
        from .checks import check_paths_arrays

        if "kinds" not in d:  # files written before diffuse scattering
            o, pts = np.asarray(d["order"]), np.asarray(d["points"])
            if o.dtype.kind in "iu" and o.ndim == 1 and pts.ndim == 3 and len(pts) == len(o):
                d = dict(d, kinds=kinds_from_order(o, pts.shape[1]))
            else:  # let the checks name the broken field
                d = dict(d, kinds=np.full((len(o) if o.ndim else 0, 2), -1, np.int64))

        check_paths_arrays(d, path, PATH_FIELDS, INTERACTION_FIELDS, META_FIELDS)
        try:
            return cls(**{k: d[k] for k in PATH_FIELDS}, **{k: d[k] for k in META_FIELDS})
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None

    def summary(self) -> str:
        """Counts per order and delay range, a few lines."""
        lines = [f"{len(self)} paths over {self.n_bs} BS x {self.n_ue} UE samples at {self.frequency_hz / 1e9:g} GHz"]
        names = {0: "LoS", 1: "1 bounce", 2: "2 bounces", 3: "3 bounces", -1: "scatter"}
        for o in sorted(set(self.order.tolist())):
            m = self.order == o
            lines.append(f"  {names.get(o, str(o)):>9}: {int(m.sum()):7d} paths, delay "
                         f"{self.delay_s[m].min() * 1e9:.2f}..{self.delay_s[m].max() * 1e9:.2f} ns, "
                         f"power {self.power_db[m].max():.1f} dB max")
        n_diffuse = int(np.any(self.kinds == KIND_DIFFUSE, axis=1).sum())
        if n_diffuse:
            lines.append(f"  {n_diffuse} of them with a diffuse interaction")
        return "\n".join(lines)

    def strongest(self, k: int) -> "Paths":
        """The ``k`` strongest paths of every link (by ``|gain|``; ties keep the earlier path), sorted by
        (bs, ue, delay). Wireless InSite keeps 50."""
        if isinstance(k, bool) or int(k) != k or k < 1:
            raise ValueError(f"k (paths kept per link) must be an integer >= 1; got {k!r}")
        link = self.bs * max(self.n_ue, int(self.ue.max(initial=-1)) + 1) + self.ue
        return self.select(strongest_mask(link, np.abs(self.gain), int(k))).sorted()

    def __eq__(self, other: object) -> bool:  # exact equality, NaN == NaN
        if not isinstance(other, Paths):
            return NotImplemented
        return all(np.array_equal(getattr(self, f.name), getattr(other, f.name), equal_nan=True)
                   if isinstance(getattr(self, f.name), np.ndarray) else getattr(self, f.name) == getattr(other, f.name)
                   for f in fields(self))
