"""Synthetic cities: seeded street grids of random buildings for tests, examples and scale benchmarks.

:func:`synthetic_city` lays out ``n_buildings`` blocks on a square street grid; each block holds
one building with a random footprint (rectangle, L-shape, random convex polygon, or a rectangle
with a courtyard hole) and a random height. Base stations stand at street intersections (the
grid's outer corners first) above street level; UE trajectories follow the street centre lines,
so no device is ever inside a building. :func:`city_with_triangles` picks the facade subdivision
that brings a city to a target triangle count (~1k, 10k, 40k ... for scale tests): facades are
split into grids of coplanar triangles, which also exercises the tracer's coplanar-facet merging.

The same arguments and seed give an identical scene (bit-identical vertices and devices).

Frame: world ENU, z up, metres. The grid's first block starts at (0, 0); streets run along
x and y between blocks, their centre lines at ``i * (block_m + street_m) - street_m / 2``.
"""
from __future__ import annotations

import logging
import math

import numpy as np

from .scene import Scene

__all__ = ["synthetic_city", "city_with_triangles", "FOOTPRINT_KINDS"]

log = logging.getLogger(__name__)

FOOTPRINT_KINDS = ("rectangle", "l_shape", "convex", "courtyard")


def _footprint(kind: str, x0: float, y0: float, size: float, rng: np.random.Generator):
    """A random footprint of ``kind`` inside the square [x0, x0 + size] x [y0, y0 + size]."""
    import shapely
    from shapely.geometry import MultiPoint, Polygon, box

    if kind == "rectangle":
        w, h = rng.uniform(0.55, 1.0, 2) * size
        ox, oy = rng.uniform(0.0, 1.0, 2) * (size - np.array([w, h]))
        return box(x0 + ox, y0 + oy, x0 + ox + w, y0 + oy + h)
    if kind == "l_shape":
        w, h = rng.uniform(0.75, 1.0, 2) * size
        cw, ch = rng.uniform(0.35, 0.6, 2) * np.array([w, h])
        corner = int(rng.integers(4))
        outer = box(x0, y0, x0 + w, y0 + h)
        cx = x0 + (w - cw if corner in (1, 2) else 0.0)
        cy = y0 + (h - ch if corner in (2, 3) else 0.0)
        return shapely.normalize(outer.difference(box(cx, cy, cx + cw, cy + ch)))
    if kind == "convex":
        for _ in range(100):
            pts = rng.uniform(0.0, size, (int(rng.integers(5, 10)), 2)) + [x0, y0]
            hull = MultiPoint([tuple(p) for p in pts]).convex_hull
            if isinstance(hull, Polygon) and hull.area > 0.3 * size * size:
                return shapely.normalize(hull)
        return box(x0, y0, x0 + size, y0 + size)
    if kind == "courtyard":
        w, h = rng.uniform(0.8, 1.0, 2) * size
        hw, hh = rng.uniform(0.3, 0.5, 2) * np.array([w, h])
        hx = x0 + rng.uniform(0.25, 0.75) * (w - hw)
        hy = y0 + rng.uniform(0.25, 0.75) * (h - hh)
        return Polygon(box(x0, y0, x0 + w, y0 + h).exterior.coords,
                       [box(hx, hy, hx + hw, hy + hh).exterior.coords])
    raise ValueError(f"footprint kind must be one of {FOOTPRINT_KINDS}; got {kind!r}")


_GRID_M = 2.0 ** -10  # footprint vertices are snapped to this dyadic grid


def _densify(poly, cell_m: float):
    """Split every footprint edge into a power of two of equal parts at most ``cell_m`` long.

    Vertices are on a dyadic grid and the parts are powers of two, so the inserted points are
    exactly collinear with their edge in floating point: the cap triangulation then has no slivers.
    """
    from shapely.geometry import Polygon

    def ring(coords):
        xy = np.asarray(coords, dtype=np.float64)[:-1, :2]
        d = np.roll(xy, -1, axis=0) - xy
        length = np.hypot(d[:, 0], d[:, 1])
        parts = 2 ** np.clip(np.ceil(np.log2(np.maximum(length / cell_m, 1.0))), 0, 6).astype(int)
        out = [xy[k] + d[k] * (np.arange(parts[k])[:, None] / parts[k]) for k in range(len(xy))]
        return np.concatenate(out)

    return Polygon(ring(poly.exterior.coords), [ring(r.coords) for r in poly.interiors])


def _street_walk(rng: np.random.Generator, cols: int, rows: int, length_m: float, pitch: float,
                 offset: float) -> np.ndarray:
    """Waypoints (K, 2) of a random walk on street intersections, no immediate U-turns."""
    node = np.array([int(rng.integers(cols + 1)), int(rng.integers(rows + 1))])
    prev = None
    nodes = [node.copy()]
    moves = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]])
    walked = 0.0
    while walked < length_m:
        nxt = node + moves
        ok = (nxt[:, 0] >= 0) & (nxt[:, 0] <= cols) & (nxt[:, 1] >= 0) & (nxt[:, 1] <= rows)
        if prev is not None and ok.sum() > 1:
            ok &= ~np.all(nxt == prev, axis=1)
        cand = nxt[ok]
        prev, node = node, cand[int(rng.integers(len(cand)))]
        nodes.append(node.copy())
        walked += pitch
    return np.asarray(nodes, dtype=np.float64) * pitch - offset


def synthetic_city(n_buildings: int = 16, seed: int | np.random.Generator = 0, block_m: float = 40.0,
                   street_m: float = 15.0, height_range_m: tuple[float, float] = (10.0, 40.0),
                   facade_cell_m: float | None = None, n_ue: int = 100, n_bs: int = 1,
                   n_trajectories: int = 1, bs_height_m: float = 12.0, ue_height_m: float = 1.5,
                   ue_spacing_m: float = 1.0, kinds: tuple[str, ...] = FOOTPRINT_KINDS,
                   materials: tuple[str, ...] = ("concrete", "brick", "glass"), ground: bool = True,
                   ground_material: str = "concrete", frequency_hz: float = 28e9,
                   bs_array: dict | None = None, ue_array: dict | None = None, name: str = "") -> Scene:
    """A seeded synthetic city on a street grid.

    Parameters
    ----------
    n_buildings : int
        Number of buildings (>= 1), one per block, on a grid of ``ceil(sqrt(n))`` columns.
    seed : int or numpy.random.Generator
        Randomness for footprints, heights, materials, BS placement and UE routes.
    block_m : float
        Block edge [m]; each footprint stays 1 m inside its block.
    street_m : float
        Street width [m] between blocks (also around the grid).
    height_range_m : (float, float)
        Building heights [m] are uniform in this range.
    facade_cell_m : float, optional
        Split every facade into a grid of coplanar quads at most this wide and tall [m] (2 triangles
        each; footprint edges are densified so the buildings stay watertight). ``None``: one quad per
        footprint edge.
    n_ue : int
        UE samples per trajectory, evenly spaced by arc length along the route.
    n_bs : int
        Base stations, at distinct street intersections (the four outer corners first, then random
        ones), ``bs_height_m`` above the street, looking (yaw) at the city centre.
    n_trajectories : int
        UE trajectories (independent random street routes).
    ue_height_m, bs_height_m : float
        Device heights [m].
    ue_spacing_m : float
        Route length per UE sample [m] (a route is ``n_ue * ue_spacing_m`` long at least).
    kinds : tuple of str
        Footprint kinds to draw from (``FOOTPRINT_KINDS``).
    materials : tuple of str
        Building materials to draw from.
    ground : bool
        Add a ground rectangle (object ``ground``) covering the grid and its outer streets.
    frequency_hz : float
        Scene carrier [Hz].
    bs_array, ue_array : dict, optional
        Array descriptions (default single elements).

    Returns
    -------
    Scene
        Objects ``building_000`` ... (and ``ground``), ``n_bs`` BSs, ``n_trajectories`` trajectories;
        ``scene.metadata["citygen"]`` records the arguments and each building's footprint kind.
    """
    _check_city_args(n_buildings, block_m, street_m, bs_height_m, ue_height_m, ue_spacing_m, height_range_m,
                     facade_cell_m, n_ue, n_bs, n_trajectories, kinds, materials)
    lo, hi = (float(x) for x in height_range_m)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    n = int(n_buildings)
    cols = int(math.ceil(math.sqrt(n)))
    rows = int(math.ceil(n / cols))
    pitch = block_m + street_m
    scene = Scene(name=name or f"city_{n}", frequency_hz=frequency_hz,
                  description=(f"synthetic city: {n} buildings on a {cols} x {rows} grid of {block_m:g} m blocks, "
                               f"{street_m:g} m streets"))
    for mat in materials:
        scene.material(mat)  # unknown names fail before any work
    drawn_kinds = _add_buildings(scene, rng, n, cols, pitch, block_m, (lo, hi), facade_cell_m, kinds, materials)
    half = street_m / 2.0
    if ground:
        scene.add_ground((-street_m, cols * pitch, -street_m, rows * pitch), z=0.0, material=ground_material)
    _add_base_stations(scene, rng, int(n_bs), cols, rows, pitch, street_m, bs_height_m, bs_array)
    for k in range(int(n_trajectories)):
        wp = _street_walk(rng, cols, rows, max(int(n_ue) * ue_spacing_m, pitch), pitch, half)
        wp3 = np.column_stack([wp, np.full(len(wp), ue_height_m)])
        scene.add_trajectory(wp3, count=int(n_ue), array=ue_array, name=f"ue{k}")
    scene.metadata = {"citygen": {
        "n_buildings": n, "block_m": float(block_m), "street_m": float(street_m),
        "height_range_m": [lo, hi], "facade_cell_m": facade_cell_m if facade_cell_m is None else float(facade_cell_m),
        "kinds": drawn_kinds, "grid": [cols, rows],
    }}
    if facade_cell_m is None:
        del scene.metadata["citygen"]["facade_cell_m"]  # TOML has no null
    return scene


def _check_city_args(n_buildings, block_m, street_m, bs_height_m, ue_height_m, ue_spacing_m, height_range_m,
                     facade_cell_m, n_ue, n_bs, n_trajectories, kinds, materials) -> None:
    """Raise ValueError for an argument of :func:`synthetic_city` out of range."""
    if int(n_buildings) != n_buildings or n_buildings < 1:
        raise ValueError(f"n_buildings must be an integer >= 1; got {n_buildings}")
    for what, v in (("block_m", block_m), ("street_m", street_m), ("bs_height_m", bs_height_m),
                    ("ue_height_m", ue_height_m), ("ue_spacing_m", ue_spacing_m)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{what} must be > 0; got {v}")
    if block_m <= 4.0:
        raise ValueError(f"block_m must be > 4 m (footprints keep 1 m from the block edge); got {block_m}")
    lo, hi = (float(x) for x in height_range_m)
    if not (0 < lo <= hi and np.isfinite(hi)):
        raise ValueError(f"height_range_m must satisfy 0 < low <= high; got {height_range_m}")
    if facade_cell_m is not None and not (np.isfinite(facade_cell_m) and facade_cell_m > 0):
        raise ValueError(f"facade_cell_m must be > 0 or None; got {facade_cell_m}")
    if int(n_ue) != n_ue or n_ue < 1 or int(n_bs) != n_bs or n_bs < 0 or n_trajectories < 0:
        raise ValueError(f"n_ue must be >= 1, n_bs and n_trajectories >= 0; got {n_ue}, {n_bs}, {n_trajectories}")
    if not kinds or any(k not in FOOTPRINT_KINDS for k in kinds):
        raise ValueError(f"kinds must be a non-empty subset of {FOOTPRINT_KINDS}; got {kinds}")
    if not materials:
        raise ValueError("materials must not be empty")


def _add_buildings(scene: Scene, rng: np.random.Generator, n: int, cols: int, pitch: float, block_m: float,
                   heights_m: tuple[float, float], facade_cell_m: float | None, kinds: tuple[str, ...],
                   materials: tuple[str, ...]) -> list[str]:
    """One extruded building per block (objects ``building_000`` ...); returns each one's footprint kind."""
    import shapely

    from .builders import extrude_mesh

    lo, hi = heights_m
    drawn_kinds = []
    for b in range(n):
        i, j = b % cols, b // cols
        kind = str(kinds[int(rng.integers(len(kinds)))])
        fp = shapely.set_precision(_footprint(kind, i * pitch + 1.0, j * pitch + 1.0, block_m - 2.0, rng), _GRID_M)
        fp = shapely.geometry.polygon.orient(fp, 1.0)
        height = float(rng.uniform(lo, hi))
        material = str(materials[int(rng.integers(len(materials)))])
        levels = 1
        if facade_cell_m is not None:
            fp = _densify(fp, float(facade_cell_m))
            levels = max(1, int(math.ceil(height / facade_cell_m)))
        scene.add_mesh(f"building_{b:03d}", extrude_mesh(fp, height, levels=levels), material)
        drawn_kinds.append(kind)
    return drawn_kinds


def _add_base_stations(scene: Scene, rng: np.random.Generator, n_bs: int, cols: int, rows: int, pitch: float,
                       street_m: float, bs_height_m: float, bs_array: dict | None) -> None:
    """Base stations at street intersections, outer corners first, then random distinct ones, each looking (yaw)
    at the city centre."""
    half = street_m / 2.0
    inter = [(0, 0), (cols, rows), (cols, 0), (0, rows)]
    inter = list(dict.fromkeys(inter))
    others = [(a, c) for a in range(cols + 1) for c in range(rows + 1) if (a, c) not in inter]
    others = [others[k] for k in rng.permutation(len(others))]
    chosen = (inter + others)[:n_bs]
    if len(chosen) < n_bs:
        raise ValueError(f"n_bs must be at most the {len(inter) + len(others)} street intersections; got {n_bs}")
    centre = np.array([cols * pitch - street_m, rows * pitch - street_m]) / 2.0
    for k, (a, c) in enumerate(chosen):
        xy = np.array([a * pitch - half, c * pitch - half])
        yaw = float(np.arctan2(*(centre - xy)[::-1]))
        scene.add_base_station((xy[0], xy[1], bs_height_m), orientation=(yaw, 0.0, 0.0), array=bs_array,
                               name=f"bs{k}")


def city_with_triangles(target: int, seed: int = 0, tolerance: float = 0.1, **kwargs) -> Scene:
    """A synthetic city with about ``target`` triangles (within ``tolerance`` when reachable).

    The building count grows with the target (about one building per 250 triangles, at least 4)
    and the facade cell size is then found by bisection so that the total triangle count is close
    to ``target``. Deterministic for a given ``(target, seed, kwargs)``.

    Parameters
    ----------
    target : int
        Wanted number of triangles (>= 100).
    seed : int
        Seed passed to :func:`synthetic_city`.
    tolerance : float
        Accepted relative deviation from ``target``.
    **kwargs
        Further :func:`synthetic_city` arguments (``n_buildings`` overrides the automatic choice).

    Returns
    -------
    Scene
        ``scene.metadata["citygen"]["target_triangles"]`` records the target.
    """
    if int(target) != target or target < 100:
        raise ValueError(f"target must be an integer >= 100 triangles; got {target}")
    kwargs.setdefault("n_buildings", int(np.clip(round(target / 250), 4, 400)))
    if "facade_cell_m" in kwargs:
        raise ValueError("city_with_triangles chooses facade_cell_m itself; do not pass it")

    def make(cell):
        return synthetic_city(seed=seed, facade_cell_m=cell, **kwargs)

    best = make(None)
    if best.n_triangles >= target * (1 - tolerance):
        best.metadata["citygen"]["target_triangles"] = int(target)
        return best
    lo_cell, hi_cell = 0.05, 2.0 * float(kwargs.get("block_m", 40.0))  # small cell -> many triangles
    for _ in range(40):
        cell = math.sqrt(lo_cell * hi_cell)
        s = make(cell)
        if abs(s.n_triangles - target) < abs(best.n_triangles - target):
            best = s
        if abs(s.n_triangles - target) <= tolerance * target:
            break
        if s.n_triangles > target:
            lo_cell = cell
        else:
            hi_cell = cell
    if abs(best.n_triangles - target) > tolerance * target:
        log.warning("city_with_triangles: reached %d triangles for a target of %d", best.n_triangles, target)
    best.metadata["citygen"]["target_triangles"] = int(target)
    return best
