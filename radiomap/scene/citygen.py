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

__all__ = ["synthetic_city", "irregular_city", "city_with_triangles", "terrain_height", "FOOTPRINT_KINDS",
           "IRREGULAR_KINDS"]

log = logging.getLogger(__name__)

FOOTPRINT_KINDS = ("rectangle", "l_shape", "convex", "courtyard")
IRREGULAR_KINDS = FOOTPRINT_KINDS + ("star",)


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
    if kind == "star":  # a star-shaped, non-convex polygon of 7 to 14 vertices
        k = int(rng.integers(7, 15))
        ang = np.sort(rng.uniform(0.0, 2.0 * np.pi, k))
        rad = rng.uniform(0.55, 1.0, k) * size / 2.0
        return Polygon(np.column_stack([x0 + size / 2 + rad * np.cos(ang), y0 + size / 2 + rad * np.sin(ang)]))
    if kind == "courtyard":
        w, h = rng.uniform(0.8, 1.0, 2) * size
        hw, hh = rng.uniform(0.3, 0.5, 2) * np.array([w, h])
        hx = x0 + rng.uniform(0.25, 0.75) * (w - hw)
        hy = y0 + rng.uniform(0.25, 0.75) * (h - hh)
        return Polygon(box(x0, y0, x0 + w, y0 + h).exterior.coords,
                       [box(hx, hy, hx + hw, hy + hh).exterior.coords])
    raise ValueError(f"footprint kind must be one of {IRREGULAR_KINDS}; got {kind!r}")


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
    rng, n, cols, rows, pitch = _grid(seed, n_buildings, block_m, street_m)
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


def _grid(seed, n_buildings: int, block_m: float, street_m: float):
    """The generator, building count, grid columns and rows, and block pitch [m] of a city."""
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    n = int(n_buildings)
    cols = int(math.ceil(math.sqrt(n)))
    return rng, n, cols, int(math.ceil(n / cols)), block_m + street_m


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


def city_with_triangles(target: int, seed: int = 0, tolerance: float = 0.1, irregular: bool = False,
                        **kwargs) -> Scene:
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
    irregular : bool
        Build with :func:`irregular_city` instead of :func:`synthetic_city`.
    **kwargs
        Further :func:`synthetic_city` (or :func:`irregular_city`) arguments (``n_buildings`` overrides
        the automatic choice).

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
        return (irregular_city if irregular else synthetic_city)(seed=seed, facade_cell_m=cell, **kwargs)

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


def terrain_height(xy: np.ndarray, amplitude_m: float, wavelength_m: float = 160.0) -> np.ndarray:
    """Smooth terrain height [m] of :func:`irregular_city` at points ``xy`` (N, 2): ``a sin(k x) cos(k y)``."""
    k = 2.0 * np.pi / float(wavelength_m)
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return float(amplitude_m) * np.sin(k * xy[:, 0]) * np.cos(k * xy[:, 1])


def _jagged(poly, rng: np.random.Generator, step_m: float, jitter_m: float):
    """The footprint with every edge split about every ``step_m`` and the new points moved up to ``jitter_m``
    across the edge (many small, slightly non-coplanar facade facets, as in imported city meshes)."""
    from shapely.geometry import Polygon
    from shapely.validation import make_valid

    def ring(coords):
        xy = np.asarray(coords, dtype=np.float64)[:-1, :2]
        d = np.roll(xy, -1, axis=0) - xy
        length = np.hypot(d[:, 0], d[:, 1])
        out = []
        for k in range(len(xy)):
            parts = max(1, int(length[k] // step_m))
            t = np.arange(parts) / parts
            pts = xy[k] + t[:, None] * d[k]
            nrm = np.array([-d[k, 1], d[k, 0]]) / max(length[k], 1e-12)
            off = rng.uniform(-jitter_m, jitter_m, parts)
            off[0] = 0.0  # corners stay
            out.append(pts + off[:, None] * nrm)
        return np.concatenate(out)

    out = Polygon(ring(poly.exterior.coords), [ring(r.coords) for r in poly.interiors])
    if not out.is_valid:
        out = make_valid(out)
        if out.geom_type != "Polygon":
            return poly
    return out


def _snapped(poly):
    """A footprint on the dyadic grid, valid, one polygon (the largest part if snapping splits it)."""
    import shapely

    try:
        out = shapely.set_precision(poly, _GRID_M)
    except shapely.errors.GEOSException:
        out = shapely.set_precision(shapely.make_valid(poly).buffer(0), _GRID_M)
    if out.geom_type != "Polygon":
        out = max(getattr(out, "geoms", [out]), key=lambda g: g.area)
    return out


def _pitched(mesh, footprint, height: float, base_z: float, pitch: float, ridge_yaw: float):
    """Raise the top of an extruded prism into a gable roof: ``z = top + tan(pitch) (w / 2 - |v|)`` with ``v``
    across the ridge (through the footprint's centroid, along ``ridge_yaw``) and ``w`` the footprint's width
    across it. Only vertex heights change: the mesh stays closed, outward, and its side walls vertical."""
    from ..geometry.mesh import TriMesh

    v = mesh.vertices.copy()
    top = np.isclose(v[:, 2], base_z + height, rtol=0.0, atol=1e-9)
    c = np.asarray(footprint.centroid.coords[0])
    across = np.array([-np.sin(ridge_yaw), np.cos(ridge_yaw)])
    w = (v[top, :2] - c) @ across
    half = float(np.max(np.abs((np.asarray(footprint.exterior.coords)[:, :2] - c) @ across)))
    v[top, 2] += np.tan(pitch) * np.maximum(half - np.abs(w), 0.0)
    return TriMesh(v, mesh.triangles)


def irregular_city(n_buildings: int = 16, seed: int | np.random.Generator = 0, block_m: float = 40.0,
                   street_m: float = 15.0, height_range_m: tuple[float, float] = (10.0, 40.0),
                   facade_cell_m: float | None = None, jitter_m: float = 0.3, jagged_fraction: float = 0.5,
                   max_pitch_deg: float = 35.0, pitched_fraction: float = 0.5, ground_cell_m: float = 10.0,
                   terrain_m: float = 0.5, n_ue: int = 100, n_bs: int = 1, n_trajectories: int = 1,
                   bs_height_m: float = 12.0, ue_height_m: float = 1.5, ue_spacing_m: float = 1.0,
                   kinds: tuple[str, ...] = IRREGULAR_KINDS, materials: tuple[str, ...] = ("concrete", "brick", "glass"),
                   ground: bool = True, ground_material: str = "medium_dry_ground", frequency_hz: float = 28e9,
                   name: str = "", **_unused) -> Scene:
    """A seeded city that looks like an OpenStreetMap import rather than a set of boxes.

    On the street grid of :func:`synthetic_city`, each block holds one building whose footprint (any
    of ``IRREGULAR_KINDS``: rectangles, L-shapes, courtyards, convex and star-shaped non-convex
    polygons) is rotated by a random yaw and scaled to stay 1 m inside its block; a fraction
    ``jagged_fraction`` of the footprints get edges split every ~3 m with points moved up to
    ``jitter_m`` across (many small, slightly non-coplanar facade facets); a fraction
    ``pitched_fraction`` gets a gable roof of a random pitch up to ``max_pitch_deg`` (only vertex
    heights change: the building stays closed). Buildings start 1 m below the terrain. The ground is
    a Delaunay triangulation of a jittered grid of ``ground_cell_m`` with the smooth height
    :func:`terrain_height` (amplitude ``terrain_m``), so it is made of many non-coplanar triangles.
    Devices stand ``ue_height_m`` / ``bs_height_m`` above the terrain. Same arguments and seed,
    same scene.

    Parameters are those of :func:`synthetic_city` plus the ones named above (metres, degrees at
    this boundary only). ``facade_cell_m`` subdivides facades into grids (``None``: one quad per edge).

    Returns
    -------
    Scene
        Objects ``building_000`` ... and ``ground``; ``scene.metadata["citygen"]`` records the
        arguments, each building's kind, yaw [rad] and roof pitch [rad].
    """
    import shapely
    from shapely import affinity
    from shapely.geometry import Polygon, box

    from ..geometry.mesh import TriMesh
    from .builders import extrude_mesh

    _check_city_args(n_buildings, block_m, street_m, bs_height_m, ue_height_m, ue_spacing_m, height_range_m,
                     facade_cell_m, n_ue, n_bs, n_trajectories, tuple(k for k in kinds if k != "star") or ("rectangle",),
                     materials)
    if any(k not in IRREGULAR_KINDS for k in kinds) or not kinds:
        raise ValueError(f"kinds must be a non-empty subset of {IRREGULAR_KINDS}; got {kinds}")
    for what, v, lo_v, hi_v in (("jitter_m", jitter_m, 0.0, 2.0), ("jagged_fraction", jagged_fraction, 0.0, 1.0),
                                ("max_pitch_deg", max_pitch_deg, 0.0, 60.0),
                                ("pitched_fraction", pitched_fraction, 0.0, 1.0), ("terrain_m", terrain_m, 0.0, 5.0)):
        if not (np.isfinite(v) and lo_v <= v <= hi_v):
            raise ValueError(f"{what} must be in [{lo_v}, {hi_v}]; got {v}")
    if not (np.isfinite(ground_cell_m) and ground_cell_m > 0):
        raise ValueError(f"ground_cell_m must be > 0; got {ground_cell_m}")
    lo, hi = (float(x) for x in height_range_m)
    rng, n, cols, rows, pitch_m = _grid(seed, n_buildings, block_m, street_m)
    scene = Scene(name=name or f"irregular_city_{n}", frequency_hz=frequency_hz,
                  description=(f"irregular synthetic city: {n} rotated, non-convex buildings on a {cols} x {rows} "
                               f"grid of {block_m:g} m blocks, {street_m:g} m streets, triangulated terrain"))
    for mat in materials:
        scene.material(mat)
    info = {"kinds": [], "yaw_rad": [], "roof_pitch_rad": []}
    base_z = -1.0 - float(terrain_m)
    for b in range(n):
        i, j = b % cols, b // cols
        kind = str(kinds[int(rng.integers(len(kinds)))])
        x0, y0 = i * pitch_m + 1.0, j * pitch_m + 1.0
        inner = block_m - 2.0
        fp = _footprint(kind, x0, y0, inner, rng)
        yaw = float(rng.uniform(0.0, np.pi))
        fp = affinity.rotate(fp, yaw, origin=(x0 + inner / 2, y0 + inner / 2), use_radians=True)
        blk = box(x0, y0, x0 + inner, y0 + inner)
        minx, miny, maxx, maxy = fp.bounds
        scale = min(1.0, inner / max(maxx - minx, 1e-9), inner / max(maxy - miny, 1e-9))
        fp = affinity.scale(fp, scale, scale, origin=(x0 + inner / 2, y0 + inner / 2))
        minx, miny, maxx, maxy = fp.bounds
        fp = affinity.translate(fp, x0 - minx + 0.5 * (inner - (maxx - minx)), y0 - miny + 0.5 * (inner - (maxy - miny)))
        plain = _snapped(fp)
        if rng.random() < jagged_fraction and jitter_m > 0:
            fp = _jagged(fp, rng, 3.0, float(jitter_m))
            try:
                fp = fp.intersection(blk) if not blk.contains(fp) else fp
                if fp.geom_type != "Polygon":
                    fp = max(getattr(fp, "geoms", [fp]), key=lambda g: g.area)
                fp = _snapped(fp)
                if fp.geom_type != "Polygon" or not fp.is_valid or fp.area < 0.5 * plain.area:
                    fp = plain
            except shapely.errors.GEOSException:  # a self-touching jagged ring: keep the plain footprint
                fp = plain
        else:
            fp = plain
        fp = shapely.geometry.polygon.orient(fp, 1.0)
        height = float(rng.uniform(lo, hi)) - base_z
        levels = 1
        if facade_cell_m is not None:
            fp = _densify(fp, float(facade_cell_m))
            levels = max(1, int(math.ceil(height / facade_cell_m)))
        mesh = extrude_mesh(fp, height, base_z=base_z, levels=levels)
        roof = 0.0
        if rng.random() < pitched_fraction and max_pitch_deg > 0:
            roof = float(np.deg2rad(rng.uniform(10.0, max_pitch_deg) if max_pitch_deg > 10 else max_pitch_deg))
            mesh = _pitched(mesh, fp, height, base_z, roof, yaw + float(rng.uniform(-0.2, 0.2)))
        scene.add_mesh(f"building_{b:03d}", mesh, str(materials[int(rng.integers(len(materials)))]))
        info["kinds"].append(kind)
        info["yaw_rad"].append(yaw)
        info["roof_pitch_rad"].append(roof)
    if ground:
        from scipy.spatial import Delaunay

        e0, e1 = -street_m, cols * pitch_m
        f0, f1 = -street_m, rows * pitch_m
        gx = np.linspace(e0, e1, max(2, int(math.ceil((e1 - e0) / ground_cell_m)) + 1))
        gy = np.linspace(f0, f1, max(2, int(math.ceil((f1 - f0) / ground_cell_m)) + 1))
        xx, yy = np.meshgrid(gx, gy, indexing="ij")
        xy = np.column_stack([xx.ravel(), yy.ravel()])
        inner_pt = (xy[:, 0] > e0) & (xy[:, 0] < e1) & (xy[:, 1] > f0) & (xy[:, 1] < f1)
        xy[inner_pt] += rng.uniform(-0.3, 0.3, (int(inner_pt.sum()), 2)) * ground_cell_m
        tri = Delaunay(xy).simplices.astype(np.int64)
        a, b_, c = xy[tri[:, 0]], xy[tri[:, 1]], xy[tri[:, 2]]
        ccw = (b_[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b_[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]) > 0
        tri[~ccw] = tri[~ccw][:, [0, 2, 1]]  # normals up
        verts = np.column_stack([xy, terrain_height(xy, terrain_m)])
        scene.add_mesh("ground", TriMesh(verts, tri), ground_material)
    _add_base_stations(scene, rng, int(n_bs), cols, rows, pitch_m, street_m, bs_height_m, None)
    for bst in scene.base_stations:
        bst.position = bst.position + [0.0, 0.0, float(terrain_height(bst.position[None, :2], terrain_m)[0])]
    half = street_m / 2.0
    for k in range(int(n_trajectories)):
        wp = _street_walk(rng, cols, rows, max(int(n_ue) * ue_spacing_m, pitch_m), pitch_m, half)
        wp3 = np.column_stack([wp, np.zeros(len(wp))])
        scene.add_trajectory(wp3, count=int(n_ue), name=f"ue{k}")
        tr = scene.trajectories[-1]
        tr.positions[:, 2] = terrain_height(tr.positions[:, :2], terrain_m) + ue_height_m
    scene.metadata = {"citygen": {"irregular": True, "n_buildings": n, "block_m": float(block_m),
                                  "street_m": float(street_m), "height_range_m": [lo, hi], "grid": [cols, rows],
                                  "jitter_m": float(jitter_m), "terrain_m": float(terrain_m),
                                  "ground_cell_m": float(ground_cell_m), **info}}
    if facade_cell_m is not None:
        scene.metadata["citygen"]["facade_cell_m"] = float(facade_cell_m)
    return scene
