"""Scenes: named triangle-mesh objects with materials, base stations, UE trajectories, scatterers.

A scene folder holds ``scene.toml`` and ``meshes/<object>.ply``; :meth:`Scene.save` and
:meth:`Scene.load` round-trip it exactly (vertices are stored as float64 PLY, every float in the
TOML file is written with Python's shortest round-trip representation).

Frames: world ENU, z up, metres; orientations are (yaw, pitch, roll) [rad] as in
:mod:`radiomap.geometry`.
"""
from __future__ import annotations

import logging
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from ..geometry.frames import pose_matrix, rotation_from_ypr
from ..constants import FREQUENCY_RANGE_HZ
from ..io import atomic_dir, atomic_write_bytes, preserve_entry, read_mesh_ply, write_mesh_ply
from .materials import ITU_MATERIALS, Material, get_material
from ..geometry.mesh import TriMesh
from .errors import SceneError
from .validation import check_array_description, check_scene_coordinates, mesh_path

__all__ = ["Scene", "SceneObject", "BaseStation", "Trajectory", "SceneError"]

log = logging.getLogger(__name__)

SCENE_FILE = "scene.toml"
FORMAT_VERSION = 1
def _vec(x: Any, n: int, what: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    if a.shape != (n,):
        raise SceneError(f"{what} must have {n} values; got shape {np.shape(x)}")
    if not np.all(np.isfinite(a)):
        raise SceneError(f"{what} must be finite; got {a.tolist()}")
    return a


@dataclass
class SceneObject:
    """A named mesh with a material name (resolved through :meth:`Scene.material`)."""

    name: str
    mesh: TriMesh
    material: str = "concrete"


@dataclass
class BaseStation:
    """A base station.

    Parameters
    ----------
    position : (3,) float
        Position [m] in the world frame.
    orientation : (3,) float
        (yaw, pitch, roll) [rad]; the array boresight is the local +x axis.
    array : dict
        Antenna array description, e.g. ``{"kind": "ura", "nx": 8, "nz": 8, "spacing_wl": 0.5}``
        (interpreted by :mod:`radiomap.channel.arrays`).
    name : str
        Label.
    """

    position: np.ndarray
    orientation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    array: dict = field(default_factory=lambda: {"kind": "ura", "nx": 1, "nz": 1, "spacing_wl": 0.5})
    name: str = ""

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) rotation ``R_world_bs``."""
        return rotation_from_ypr(*self.orientation)

    @property
    def pose(self) -> np.ndarray:
        """(4, 4) pose ``T_world_bs``."""
        return pose_matrix(self.position, tuple(self.orientation))


@dataclass
class Trajectory:
    """A UE trajectory.

    Parameters
    ----------
    positions : (T, 3) float
        UE positions [m] in the world frame.
    headings : (T,) float
        UE yaw [rad] (local +x axis = heading, pitch and roll zero).
    times_s : (T,) float
        Time stamps [s].
    array : dict
        UE antenna array description.
    name : str
        Label.
    """

    positions: np.ndarray
    headings: np.ndarray
    times_s: np.ndarray
    array: dict = field(default_factory=lambda: {"kind": "ura", "nx": 1, "nz": 1, "spacing_wl": 0.5})
    name: str = ""

    def __len__(self) -> int:
        return int(len(self.positions))

    @property
    def rotations(self) -> np.ndarray:
        """(T, 3, 3) rotations ``R_world_ue``."""
        c, s = np.cos(self.headings), np.sin(self.headings)
        r = np.zeros((len(self), 3, 3))
        r[:, 0, 0], r[:, 0, 1], r[:, 1, 0], r[:, 1, 1], r[:, 2, 2] = c, -s, s, c, 1.0
        return r


def headings_from_positions(positions: np.ndarray) -> np.ndarray:
    """Yaw [rad] of the direction of motion at each sample (last sample repeats the previous)."""
    p = np.asarray(positions, dtype=float)
    if len(p) < 2:
        return np.zeros(len(p))
    d = np.diff(p[:, :2], axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    return np.concatenate([h, h[-1:]])


class Scene:
    """A radio scene: objects (meshes + materials), base stations, UE trajectories, scatterers.

    Examples
    --------
    >>> import radiomap as rm
    >>> scene = rm.Scene(name="demo", frequency_hz=28e9)
    >>> scene.add_box("b1", center=(40, 0, 15), size=(50, 140, 30), material="brick")
    >>> scene.add_base_station((0, 0, 15))
    0
    >>> scene.add_trajectory([[2, -70, 1.5], [2, 70, 1.5]])
    0
    """

    def __init__(self, name: str = "scene", frequency_hz: float = 28e9, description: str = "") -> None:
        lo, hi = FREQUENCY_RANGE_HZ
        if isinstance(frequency_hz, bool) or not isinstance(frequency_hz, (int, float, np.integer, np.floating)) \
                or not lo <= float(frequency_hz) <= hi:
            raise SceneError(f"frequency_hz must be a number in [{lo:g}, {hi:g}] Hz; got {frequency_hz!r}")
        self.name = name
        self.frequency_hz = float(frequency_hz)
        self.description = description
        self.objects: list[SceneObject] = []
        self.materials: dict[str, Material] = {}  # custom materials (ITU ones are implicit)
        self.base_stations: list[BaseStation] = []
        self.trajectories: list[Trajectory] = []
        self.scatterers = np.zeros((0, 3))
        self.metadata: dict[str, Any] = {}

    # ------------------------------------------------------------------ objects
    def add_mesh(self, name: str, mesh: TriMesh | tuple[np.ndarray, np.ndarray], material: str = "concrete") -> int:
        """Add a named mesh object; returns its index.

        Parameters
        ----------
        name : str
            Unique object name (also its file name in a saved scene).
        mesh : TriMesh or (vertices (V, 3), triangles (F, 3))
            Geometry [m], world frame. Degenerate triangles are dropped with a warning.
        material : str
            An ITU-R P.2040 name (``concrete``, ``brick``, ``glass``, ``wood``, ``metal``, ...) or a custom
            material added with :meth:`add_material`.
        """
        if not isinstance(mesh, TriMesh):
            mesh = TriMesh(*mesh)
        if not name or any(c in name for c in "/\\\0") or name.startswith("."):
            raise SceneError(f"object name must be a non-empty file-safe string; got {name!r}")
        if any(o.name == name for o in self.objects):
            raise SceneError(f"object name {name!r} is already used")
        self.material(material)  # raises for unknown names
        mesh = mesh.validate(where=f"object {name!r}")
        self.objects.append(SceneObject(name, mesh, material))
        return len(self.objects) - 1

    def add_material(self, material: Material) -> None:
        """Register a custom material (overrides an ITU one of the same name)."""
        self.materials[material.name] = material

    def material(self, name: str) -> Material:
        """Resolve a material name (custom first, then the ITU table)."""
        try:
            return get_material(name, self.materials)
        except ValueError as e:
            raise SceneError(str(e)) from None

    def object_index(self, name: str) -> int:
        for i, o in enumerate(self.objects):
            if o.name == name:
                return i
        raise SceneError(f"no object named {name!r}; got {[o.name for o in self.objects]}")

    # Script builders (geometry from radiomap.scene.builders) --------------------------
    def add_box(self, name: str, center, size, material: str = "concrete", yaw: float = 0.0) -> int:
        """Add a box building centred at ``center`` (3,) [m] with ``size`` (dx, dy, dz) [m], turned by ``yaw``."""
        from . import builders

        return self.add_mesh(name, builders.box_mesh(center, size, yaw=yaw), material)

    def add_walls(self, name: str, segments, height: float, material: str = "concrete", base_z: float = 0.0,
                  thickness: float = 0.0) -> int:
        """Add walls from 2D segments (K, 2, 2) [m] with a height [m] (thin quads, or boxes if ``thickness`` > 0)."""
        from . import builders

        return self.add_mesh(name, builders.walls_mesh(segments, height, base_z=base_z, thickness=thickness), material)

    def add_extruded(self, name: str, footprint, height: float, material: str = "concrete", base_z: float = 0.0) -> int:
        """Add a building extruded from a shapely (Multi)Polygon footprint (holes allowed) or (N, 2) ring."""
        from . import builders

        return self.add_mesh(name, builders.extrude_mesh(footprint, height, base_z=base_z), material)

    def add_cylinder(self, name: str, center_xy, radius: float, height: float, material: str = "concrete",
                     base_z: float = 0.0, segments: int = 32) -> int:
        """Add a cylindrical (curved) building approximated by ``segments`` flat facets."""
        from . import builders

        return self.add_mesh(name, builders.cylinder_mesh(center_xy, radius, height, base_z=base_z, segments=segments),
                             material)

    def add_ground(self, extent, z: float = 0.0, material: str = "medium_dry_ground", name: str = "ground") -> int:
        """Add a horizontal ground rectangle ``extent = (xmin, xmax, ymin, ymax)`` [m] at height ``z``."""
        from . import builders

        return self.add_mesh(name, builders.ground_mesh(extent, z=z), material)

    def add_mesh_file(self, name: str, path: str | os.PathLike, material: str = "concrete", y_up: bool | None = None,
                      transform: np.ndarray | None = None) -> int:
        """Add a mesh read from PLY, OBJ, STL or glTF (glTF is y-up and is converted to z-up)."""
        from . import builders

        mesh = builders.load_mesh_file(path, y_up=y_up)
        if transform is not None:
            mesh = mesh.transformed(transform)
        return self.add_mesh(name, mesh, material)

    # ------------------------------------------------------------------ devices
    def add_base_station(self, position, orientation=(0.0, 0.0, 0.0), array: dict | None = None, name: str = "") -> int:
        """Add a base station; returns its index.

        Parameters
        ----------
        position : (3,) float
            Position [m], world frame.
        orientation : (yaw, pitch, roll) [rad]
            Array orientation; boresight is the local +x axis.
        array : dict, optional
            Array description (default a single element).
        """
        bs = BaseStation(_vec(position, 3, "base station position"), _vec(orientation, 3, "base station orientation"),
                         dict(array) if array else {"kind": "ura", "nx": 1, "nz": 1, "spacing_wl": 0.5},
                         name or f"bs{len(self.base_stations)}")
        self.base_stations.append(bs)
        return len(self.base_stations) - 1

    def add_trajectory(self, positions, headings=None, times_s=None, array: dict | None = None, name: str = "",
                       spacing_m: float | None = None, count: int | None = None) -> int:
        """Add a UE trajectory; returns its index.

        Parameters
        ----------
        positions : (T, 3) float
            UE samples [m], world frame. With ``spacing_m`` or ``count`` they are waypoints and the
            trajectory is resampled along them (see :func:`radiomap.scene.builders.waypoints_trajectory`).
        headings : (T,) float, optional
            UE yaw [rad]; default the direction of motion.
        times_s : (T,) float, optional
            Time stamps [s]; default 0, 1, 2, ...
        array : dict, optional
            UE array description (default a single element).
        """
        p = np.asarray(positions, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise SceneError(f"trajectory positions must be (T, 3); got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise SceneError("trajectory positions must be finite; got NaN or inf")
        if spacing_m is not None or count is not None:
            from . import builders

            p = builders.waypoints_trajectory(p, spacing_m=spacing_m, count=count)
        if len(p) == 0:
            raise SceneError("trajectory must have at least one sample; got 0")
        h = headings_from_positions(p) if headings is None else np.asarray(headings, dtype=np.float64).reshape(-1)
        t = np.arange(len(p), dtype=np.float64) if times_s is None else np.asarray(times_s, dtype=np.float64).reshape(-1)
        if h.shape != (len(p),) or t.shape != (len(p),):
            raise SceneError(f"headings and times_s must be ({len(p)},); got {h.shape} and {t.shape}")
        if not (np.all(np.isfinite(h)) and np.all(np.isfinite(t))):
            raise SceneError("headings and times_s must be finite")
        self.trajectories.append(Trajectory(p, h, t, dict(array) if array else
                                            {"kind": "ura", "nx": 1, "nz": 1, "spacing_wl": 0.5},
                                            name or f"ue{len(self.trajectories)}"))
        return len(self.trajectories) - 1

    def add_scatterers(self, points) -> None:
        """Add point scatterers (S, 3) [m] (single-bounce paths through each)."""
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
            raise SceneError(f"scatterers must be finite (S, 3); got {p.shape}")
        self.scatterers = np.concatenate([self.scatterers, p])

    # ------------------------------------------------------------------ views
    @property
    def ue_positions(self) -> np.ndarray:
        """(U, 3) all UE samples, trajectories concatenated in order (the ``Paths.ue`` index)."""
        if not self.trajectories:
            return np.zeros((0, 3))
        return np.concatenate([t.positions for t in self.trajectories])

    @property
    def ue_rotations(self) -> np.ndarray:
        """(U, 3, 3) UE rotations, same order as :attr:`ue_positions`."""
        if not self.trajectories:
            return np.zeros((0, 3, 3))
        return np.concatenate([t.rotations for t in self.trajectories])

    @property
    def ue_trajectory_index(self) -> np.ndarray:
        """(U,) trajectory index of each UE sample."""
        return np.concatenate([np.full(len(t), i) for i, t in enumerate(self.trajectories)]) if self.trajectories \
            else np.zeros(0, dtype=int)

    @property
    def ue_times_s(self) -> np.ndarray:
        """(U,) time stamp [s] of each UE sample."""
        return np.concatenate([t.times_s for t in self.trajectories]) if self.trajectories else np.zeros(0)

    @property
    def bs_positions(self) -> np.ndarray:
        """(B, 3) base-station positions [m]."""
        return np.array([b.position for b in self.base_stations]).reshape(-1, 3)

    def merged_mesh(self) -> tuple[TriMesh, np.ndarray]:
        """All objects in one mesh, and the (F,) object index of each triangle."""
        from ..geometry.mesh import merge_meshes

        return merge_meshes([o.mesh for o in self.objects])

    @property
    def n_triangles(self) -> int:
        return int(sum(o.mesh.n_triangles for o in self.objects))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (min (3,), max (3,)) of meshes, devices and scatterers."""
        pts = [o.mesh.vertices for o in self.objects] + [self.bs_positions, self.ue_positions, self.scatterers]
        pts = [p for p in pts if len(p)]
        if not pts:
            return np.zeros(3), np.zeros(3)
        allp = np.concatenate(pts)
        return allp.min(axis=0), allp.max(axis=0)

    def summary(self) -> str:
        """A few lines describing the scene."""
        lo, hi = self.bounds()
        mats = sorted({o.material for o in self.objects})
        lines = [
            f"scene {self.name!r}: {len(self.objects)} objects, {self.n_triangles} triangles, materials {mats}",
            f"  frequency {self.frequency_hz / 1e9:g} GHz, extent {np.round(lo, 2).tolist()} .. {np.round(hi, 2).tolist()} m",
            f"  {len(self.base_stations)} base stations, {len(self.trajectories)} trajectories "
            f"({len(self.ue_positions)} UE samples), {len(self.scatterers)} scatterers",
        ]
        if self.description:
            lines.append(f"  {self.description}")
        return "\n".join(lines)

    def __repr__(self) -> str:
        return (f"Scene({self.name!r}, objects={len(self.objects)}, triangles={self.n_triangles}, "
                f"bs={len(self.base_stations)}, ue_samples={len(self.ue_positions)})")

    # ------------------------------------------------------------------ checks
    def check_devices_outside(self) -> None:
        """Raise :class:`SceneError` if a BS or UE sample lies inside a building.

        Inside a closed (watertight) object by a parity test, or shut in by open surfaces seen from
        behind: walls and roofs of separate open meshes, as in OpenStreetMap-derived scenes
        (:func:`radiomap.geometry.raycast.points_enclosed`). A room whose surfaces face inwards, a
        street canyon and a ground plane do not count.
        """
        from ..geometry.raycast import points_enclosed, points_inside

        for label, pts in (("base station", self.bs_positions), ("UE sample", self.ue_positions)):
            if len(pts) == 0:
                continue
            inside, obj = points_inside(self, pts)
            if inside.any():
                i = int(np.argmax(inside))
                raise SceneError(f"{label} {i} at {pts[i].tolist()} lies inside object "
                                 f"{self.objects[obj[i]].name!r}")
            shut = points_enclosed(self, pts)
            if shut.any():
                i = int(np.argmax(shut))
                raise SceneError(f"{label} {i} at {pts[i].tolist()} lies inside a building: its surfaces "
                                 f"(seen from behind) enclose it")

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict:
        """The ``scene.toml`` content (meshes referenced by file name)."""
        d: dict[str, Any] = {
            "format_version": FORMAT_VERSION,
            "name": self.name,
            "frequency_hz": self.frequency_hz,
            "description": self.description,
            "objects": [{"name": o.name, "mesh": f"meshes/{o.name}.ply", "material": o.material} for o in self.objects],
            "materials": {k: m.to_dict() for k, m in self.materials.items()},
            "base_stations": [
                {"name": b.name, "position": b.position.tolist(), "orientation": b.orientation.tolist(),
                 "array": dict(b.array)} for b in self.base_stations
            ],
            "trajectories": [
                {"name": t.name, "positions": t.positions.tolist(), "headings": t.headings.tolist(),
                 "times_s": t.times_s.tolist(), "array": dict(t.array)} for t in self.trajectories
            ],
            "scatterers": self.scatterers.tolist(),
        }
        if self.metadata:
            d["metadata"] = self.metadata
        return d

    def save(self, folder: str | os.PathLike, overwrite: bool = True) -> Path:
        """Write ``folder/scene.toml`` and ``folder/meshes/*.ply`` atomically.

        Other files already in ``folder`` (e.g. the script that builds the scene) are kept; an old
        ``meshes/`` folder is replaced as a whole.

        The folder is built next to its destination and renamed into place, so an interrupted save
        never leaves a half-written scene and never replaces a good one with a broken one.
        """
        folder = Path(folder)
        if folder.exists() and not folder.is_dir():
            raise SceneError(f"{folder}: cannot save a scene there: it is a file, not a folder")
        with atomic_dir(folder, overwrite=overwrite) as tmp:
            (tmp / "meshes").mkdir()
            for o in self.objects:
                write_mesh_ply(tmp / "meshes" / f"{o.name}.ply", o.mesh.vertices, o.mesh.triangles)
            atomic_write_bytes(tmp / SCENE_FILE, tomli_w.dumps(self.to_dict()).encode())
            if folder.is_dir():
                # Keep whatever else lives in the folder (the script that builds the scene, notes, ...):
                # only scene.toml and meshes/ are replaced.
                for entry in folder.iterdir():
                    if entry.name not in (SCENE_FILE, "meshes"):
                        preserve_entry(entry, tmp / entry.name)
        return folder

    @classmethod
    def load(cls, folder: str | os.PathLike, allow_outside_paths: bool = False) -> "Scene":
        """Read a scene folder written by :meth:`save` (or by hand; see the README), checked by :meth:`from_dict`."""
        p = Path(folder)
        f = p if p.suffix == ".toml" else p / SCENE_FILE
        folder = f.parent
        if not f.exists():
            raise SceneError(f"{f}: scene file not found (expected a folder holding {SCENE_FILE})")
        if f.is_dir():
            raise SceneError(f"{f}: is a folder; expected the scene file {SCENE_FILE}")
        try:
            text = f.read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise SceneError(f"{f}: cannot read scene file: {' '.join(str(e).split())}") from None
        if not text.strip():
            raise SceneError(f"{f}: scene file is empty")
        try:
            d = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise SceneError(f"{f}: malformed TOML: {' '.join(str(e).split())}") from None
        return cls.from_dict(d, folder, source=str(f), allow_outside_paths=allow_outside_paths)

    @classmethod
    def from_dict(cls, d: dict, folder: str | os.PathLike = ".", source: str = "scene.toml",
                  allow_outside_paths: bool = False) -> "Scene":
        """Build a scene from a parsed ``scene.toml`` mapping (mesh paths relative to ``folder``).

        Checked: field types, the frequency range, coordinates (finite, within ``MAX_COORD_M``), array
        tables, mesh paths inside ``folder`` (absolute, ``..`` or links out refused unless ``allow_outside_paths``).
        """
        folder = Path(folder)

        def need(mapping: dict, key: str, where: str, types: tuple = ()):
            if key not in mapping:
                raise SceneError(f"{source}: {where} is missing field {key!r}")
            v = mapping[key]
            if types and not isinstance(v, types):
                raise SceneError(f"{source}: {where}.{key} must be {types[0].__name__}; got {type(v).__name__} {v!r}")
            return v

        def table_list(key: str) -> list:
            v = d.get(key, [])
            if not isinstance(v, list) or not all(isinstance(e, dict) for e in v):
                raise SceneError(f"{source}: {key} must be an array of tables; got {type(v).__name__} {v!r:.80}")
            return v

        def array_table(mapping: dict, where: str):
            a = mapping.get("array")
            if a is not None and not isinstance(a, dict):
                raise SceneError(f"{source}: {where}.array must be a table; got {type(a).__name__} {a!r:.80}")
            return a

        def points(value, where: str) -> np.ndarray:
            try:
                a = np.asarray(value, dtype=float)
            except (TypeError, ValueError) as e:
                raise SceneError(f"{source}: {where} must be numbers: {e}") from None
            if a.size == 0:
                return np.zeros((0, 3))
            if a.ndim != 2 or a.shape[1] != 3:
                raise SceneError(f"{source}: {where} must be (N, 3); got shape {a.shape}")
            return a

        if not isinstance(d, dict):
            raise SceneError(f"{source}: expected a TOML table")
        for key in ("materials", "metadata"):
            if not isinstance(d.get(key, {}), dict):
                raise SceneError(f"{source}: {key} must be a table; got {type(d[key]).__name__} {d[key]!r:.80}")
        version = d.get("format_version", FORMAT_VERSION)
        if version != FORMAT_VERSION:
            raise SceneError(f"{source}: format_version must be {FORMAT_VERSION}; got {version!r}")
        try:
            scene = cls(name=str(d.get("name", folder.name)), frequency_hz=float(d.get("frequency_hz", 28e9)),
                        description=str(d.get("description", "")))
        except (TypeError, ValueError) as e:
            raise SceneError(f"{source}: frequency_hz: {e}") from None
        for name, md in (d.get("materials") or {}).items():
            if not isinstance(md, dict):
                raise SceneError(f"{source}: materials.{name} must be a table; got {type(md).__name__} {md!r:.80}")
            try:
                scene.add_material(Material.from_dict({"name": name, **{k: v for k, v in md.items() if k != "name"}}))
            except (TypeError, ValueError) as e:
                raise SceneError(f"{source}: materials.{name}: {e}") from None
        for i, od in enumerate(table_list("objects")):
            where = f"objects[{i}]"
            name = need(od, "name", where, (str,))
            rel = need(od, "mesh", where, (str,))
            material = need(od, "material", where, (str,)) if "material" in od else "concrete"
            path = mesh_path(folder, rel, allow_outside_paths, f"{source}: {where}.mesh")
            try:
                vertices, triangles = read_mesh_ply(path)
                scene.add_mesh(name, TriMesh(vertices, triangles), material)
            except (SceneError, ValueError, OSError) as e:
                raise SceneError(f"{source}: {where} ({name!r}, {path}): {e}") from None
        for i, bd in enumerate(table_list("base_stations")):
            where = f"base_stations[{i}]"
            array = check_array_description(array_table(bd, where), f"{source}: {where}.array")
            try:
                scene.add_base_station(need(bd, "position", where), bd.get("orientation", (0.0, 0.0, 0.0)),
                                       array, str(bd.get("name", "")))
            except (SceneError, ValueError, TypeError) as e:
                raise SceneError(f"{source}: {where}: {e}") from None
        for i, td in enumerate(table_list("trajectories")):
            where = f"trajectories[{i}]"
            pos = points(need(td, "positions", where), f"{where}.positions")
            array = check_array_description(array_table(td, where), f"{source}: {where}.array")
            try:
                scene.add_trajectory(pos, td.get("headings"), td.get("times_s"), array, str(td.get("name", "")))
            except (SceneError, ValueError, TypeError) as e:
                raise SceneError(f"{source}: {where}: {e}") from None
        sc = points(d.get("scatterers", []), "scatterers")
        if len(sc):
            try:
                scene.add_scatterers(sc)
            except (SceneError, ValueError) as e:
                raise SceneError(f"{source}: scatterers: {e}") from None
        scene.metadata = dict(d.get("metadata", {}))
        check_scene_coordinates(scene, source)
        return scene

    # Interop (radiomap.scene.mitsuba) ------------------------------------------------
    @classmethod
    def from_mitsuba(cls, path: str | os.PathLike, frequency_hz: float = 28e9,
                     allow_outside_paths: bool = False) -> "Scene":
        """Import a Mitsuba XML scene (Sionna RT's format: ``<shape type="ply">`` + ``itu-radio-material``).

        Mesh file names must stay inside the XML file's folder unless ``allow_outside_paths``.
        """
        from .mitsuba import read_mitsuba

        return read_mitsuba(path, cls, frequency_hz=frequency_hz, allow_outside_paths=allow_outside_paths)

    def to_mitsuba(self, folder: str | os.PathLike) -> Path:
        """Export meshes and materials as Mitsuba XML + PLY (for cross-checks in Sionna RT)."""
        from .mitsuba import write_mitsuba

        return write_mitsuba(self, folder)

    def copy(self) -> "Scene":
        import copy

        return copy.deepcopy(self)


__all__ += ["headings_from_positions", "ITU_MATERIALS"]
