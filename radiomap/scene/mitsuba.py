"""Mitsuba XML scenes as used by Sionna RT: import and export.

Import (:func:`read_mitsuba`, called by :meth:`radiomap.Scene.from_mitsuba`) understands

* materials: ``<bsdf type="itu-radio-material">`` with ``<string name="type" value="concrete"/>``
  (Sionna RT 1.x), ``<bsdf type="radio-material">`` with ``relative_permittivity`` and
  ``conductivity`` floats (a custom material, frequency-independent), and any other bsdf
  (e.g. Sionna 0.x / Blender's ``<bsdf type="twosided"><bsdf type="diffuse">``) whose id names the
  material: ``mat-itu_brick`` -> ``brick`` (the ``mat-`` and ``itu_`` prefixes and a Blender
  duplicate suffix such as ``.001`` are dropped);
* shapes: ``<shape type="ply">`` and ``type="obj"`` (plus ``stl``) with ``<string name="filename">``
  relative to the XML file, the ``rectangle`` and ``cube`` primitives, a material by
  ``<ref id="..."/>`` or a nested ``<bsdf>``, ``<boolean name="flip_normals">``, and a
  ``<transform name="to_world">`` made of ``<matrix value="16 numbers"/>`` (row-major),
  ``<translate>``, ``<rotate>`` (axis and angle in degrees), ``<scale>`` and ``<lookat>``, composed
  in document order (each later one is applied after the earlier ones), as Mitsuba does;
* ``<default name=".." value=".."/>`` and ``$name`` substitution in attribute values.

Mitsuba has no base stations or UEs. Export (:func:`write_mitsuba`) writes ``scene.xml`` and
``meshes/<object>.ply`` (float64 vertices) plus a side file ``radiomap_devices.toml`` with what
the XML cannot hold (scene name, frequency, description, custom material coefficients, object
material names, base stations, trajectories, scatterers, metadata); import reads it back when it
sits next to the XML, so ``Scene -> Mitsuba -> Scene`` round-trips triangles, materials and
devices exactly. When the side file is present its frequency wins over the ``frequency_hz``
argument.

Frames: Sionna RT scenes are z-up like radiomap; no axis conversion is applied. Angles in the XML
are degrees (Mitsuba's convention); everything else in radiomap is radians.
"""
from __future__ import annotations

import logging
import os
import re
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from ..geometry.mesh import TriMesh
from ..io import atomic_dir, atomic_write_bytes, contained_path, preserve_entry, write_mesh_ply
from .builders import box_mesh, load_mesh_file
from .errors import SceneError
from .materials import ITU_MATERIALS, Material

__all__ = ["read_mitsuba", "write_mitsuba", "parse_transform", "DEVICES_FILE", "SIONNA_EXTRA_ITU"]

log = logging.getLogger(__name__)

DEVICES_FILE = "radiomap_devices.toml"
XML_FILE = "scene.xml"

# ITU-R P.2040-2 Table 3 materials that Sionna RT knows and radiomap.scene.materials does not.
SIONNA_EXTRA_ITU: dict[str, Material] = {
    "marble": Material("marble", 7.074, 0.0, 0.0055, 0.9262, (1.0, 60.0)),
    "plywood": Material("plywood", 2.71, 0.0, 0.33, 0.0, (1.0, 40.0)),
}

_NUM = re.compile(r"[,\s]+")


# ----------------------------------------------------------------------------- transforms
def _floats(text: str, where: str) -> np.ndarray:
    try:
        return np.array([float(x) for x in _NUM.split(text.strip()) if x], dtype=np.float64)
    except ValueError:
        raise SceneError(f"{where}: expected numbers; got {text!r}") from None


def _rotation(axis: np.ndarray, angle_deg: float) -> np.ndarray:
    """(4, 4) right-handed rotation by ``angle_deg`` degrees about ``axis``."""
    n = np.linalg.norm(axis)
    if not n > 0:
        raise ValueError(f"rotation axis must be non-zero; got {axis.tolist()}")
    x, y, z = axis / n
    a = np.deg2rad(angle_deg)
    c, s, t = np.cos(a), np.sin(a), 1.0 - np.cos(a)
    m = np.eye(4)
    m[:3, :3] = [[t * x * x + c, t * x * y - s * z, t * x * z + s * y],
                 [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
                 [t * x * z - s * y, t * y * z + s * x, t * z * z + c]]
    return m


def _vector(el: ET.Element, default: float, where: str) -> np.ndarray:
    """(x, y, z) from ``value="x y z"`` (or a single number) or from x=, y=, z= attributes."""
    if "value" in el.attrib:
        v = _floats(el.attrib["value"], where)
        if v.size == 1:
            return np.full(3, v[0])
        if v.size != 3:
            raise SceneError(f"{where}: value must hold 1 or 3 numbers; got {el.attrib['value']!r}")
        return v
    try:
        return np.array([float(el.attrib.get(k, default)) for k in "xyz"])
    except ValueError:
        raise SceneError(f"{where}: x, y, z must be numbers; got {dict(el.attrib)}") from None


def parse_transform(el: ET.Element, where: str = "transform") -> np.ndarray:
    """The (4, 4) matrix of a Mitsuba ``<transform>`` element.

    Child operations are composed in document order: ``M = op_k @ ... @ op_1``.

    Parameters
    ----------
    el : xml.etree.ElementTree.Element
        The ``<transform>`` element.
    where : str
        Label for error messages.

    Returns
    -------
    (4, 4) float64
        Homogeneous transform acting on column vectors.
    """
    m = np.eye(4)
    for op in el:
        tag = op.tag
        w = f"{where} <{tag}>"
        if tag == "translate":
            t = np.eye(4)
            t[:3, 3] = _vector(op, 0.0, w)
        elif tag == "scale":
            t = np.diag([*_vector(op, 1.0, w), 1.0])
        elif tag == "rotate":
            try:
                angle = float(op.attrib["angle"])
            except (KeyError, ValueError):
                raise SceneError(f"{w}: needs a numeric angle (degrees); got {dict(op.attrib)}") from None
            axis = _vector(op, 0.0, w)
            try:
                t = _rotation(axis, angle)
            except ValueError as e:
                raise SceneError(f"{w}: {e}") from None
        elif tag == "matrix":
            v = _floats(op.attrib.get("value", ""), w)
            if v.size == 16:
                t = v.reshape(4, 4)
            elif v.size == 9:
                t = np.eye(4)
                t[:3, :3] = v.reshape(3, 3)
            else:
                raise SceneError(f"{w}: value must hold 16 (or 9) numbers; got {v.size}")
        elif tag == "lookat":
            try:
                origin = _floats(op.attrib["origin"], w)
                target = _floats(op.attrib["target"], w)
                up = _floats(op.attrib.get("up", "0 0 1"), w)
            except KeyError:
                raise SceneError(f"{w}: needs origin and target; got {dict(op.attrib)}") from None
            d = target - origin
            d = d / np.linalg.norm(d)
            left = np.cross(up, d)
            left = left / np.linalg.norm(left)
            t = np.eye(4)
            t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = left, np.cross(d, left), d, origin
        else:
            raise SceneError(f"{where}: unsupported transform operation <{tag}>")
        if not np.all(np.isfinite(t)):
            raise SceneError(f"{w}: transform is not finite")
        m = t @ m
    return m


# ----------------------------------------------------------------------------- import
def _substitute(root: ET.Element) -> None:
    defaults = {d.attrib.get("name", ""): d.attrib.get("value", "") for d in root.iter("default")}
    if not defaults:
        return
    pattern = re.compile(r"\$([A-Za-z_][A-Za-z0-9_]*)")
    for el in root.iter():
        for k, v in el.attrib.items():
            if "$" in v:
                el.attrib[k] = pattern.sub(lambda m: defaults.get(m.group(1), m.group(0)), v)


def _props(el: ET.Element) -> dict[str, str]:
    return {c.attrib["name"]: c.attrib.get("value", "") for c in el if "name" in c.attrib and "value" in c.attrib}


def _name_from_id(bsdf_id: str) -> str:
    n = bsdf_id
    if n.startswith("mat-"):
        n = n[4:]
    return n


def _resolve_xml(path: Path) -> Path:
    if path.is_dir():
        cand = path / XML_FILE
        if cand.exists():
            return cand
        xmls = sorted(path.glob("*.xml"))
        if len(xmls) != 1:
            raise SceneError(f"{path}: expected one Mitsuba .xml file in the folder; got {[p.name for p in xmls]}")
        return xmls[0]
    return path


MAX_XML_BYTES = 256 * 2**20
"""Largest Mitsuba XML file the reader parses [bytes]."""


def _parse_root(src: Path) -> ET.Element:
    """The ``<scene>`` root of ``src`` with ``$name`` defaults substituted.

    Parsed with ``defusedxml`` (no entity expansion, no external entities or DTDs).
    """
    import defusedxml.ElementTree as DET
    from defusedxml import DefusedXmlException

    if not src.exists():
        raise SceneError(f"{src}: Mitsuba XML file not found")
    if src.is_dir():
        raise SceneError(f"{src}: is a folder; expected a Mitsuba XML file")
    if src.stat().st_size > MAX_XML_BYTES:
        raise SceneError(f"{src}: Mitsuba XML file of {src.stat().st_size} bytes; the limit is {MAX_XML_BYTES}")
    try:
        root = DET.parse(src, forbid_dtd=True).getroot()
    except DefusedXmlException as e:
        raise SceneError(f"{src}: refused XML ({type(e).__name__}: DTDs and entities are not allowed)") from None
    except (ET.ParseError, OSError, UnicodeError, LookupError, ValueError, RecursionError) as e:
        raise SceneError(f"{src}: malformed XML: {' '.join(str(e).split()) or type(e).__name__}") from None
    if root.tag != "scene":
        raise SceneError(f"{src}: root element must be <scene>; got <{root.tag}>")
    _substitute(root)
    return root


def _new_scene(scene_type: type, src: Path, frequency_hz: float) -> tuple[Any, dict[str, Any]]:
    """An empty scene from the device side file beside ``src`` (or named after the file), and the side
    file's object-name -> material-name table."""
    folder = src.parent
    side_path = folder / DEVICES_FILE
    if side_path.exists():
        try:
            side = tomllib.loads(side_path.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError, OSError) as e:
            raise SceneError(f"{side_path}: malformed TOML: {' '.join(str(e).split())}") from None
        side_objects = side.pop("objects", [])
        if not isinstance(side_objects, list):
            raise SceneError(f"{side_path}: objects must be an array of tables; got {type(side_objects).__name__}")
        scene = scene_type.from_dict({"objects": [], **side, "format_version": side.get("format_version", 1)},
                                     folder, source=str(side_path))
    else:
        side_objects = []
        stem = src.stem if src.name != XML_FILE else folder.name
        scene = scene_type(name=stem or "scene", frequency_hz=frequency_hz, description=f"imported from {src.name}")
    return scene, {o.get("name"): o.get("material") for o in side_objects if isinstance(o, dict)}


def _bsdf_material(scene, bsdf: ET.Element, src: Path, where: str) -> str:
    """The scene material a bsdf names (custom and Sionna-only ITU materials are added to ``scene``)."""
    kind = bsdf.attrib.get("type", "")
    bid = bsdf.attrib.get("id", "")
    props = _props(bsdf)
    if kind == "itu-radio-material":
        name = props.get("type")
        if not name:
            raise SceneError(f"{src}: {where}: itu-radio-material {bid!r} lacks <string name=\"type\">")
    elif kind == "radio-material":
        name = _name_from_id(bid) or f"material_{len(scene.materials)}"
        if name not in scene.materials:  # the side file has the exact ITU-style coefficients
            try:
                eps = float(props.get("relative_permittivity", props.get("eta_r", "1.0")))
                sigma = float(props.get("conductivity", props.get("sigma", "0.0")))
                scene.add_material(Material(name, a=eps, c=sigma))
            except ValueError as e:
                raise SceneError(f"{src}: {where}: radio-material {bid!r}: {e}") from None
    else:
        name = _name_from_id(bid)
        if not name:
            raise SceneError(f"{src}: {where}: a <bsdf type={kind!r}> without an id names no material")
        base = re.sub(r"\.\d+$", "", name)  # Blender's duplicate suffix: itu_brick.001
        if base != name and name not in scene.materials:
            name = base
    key = name.lower()[4:] if name.lower().startswith("itu_") else name.lower()
    if key in SIONNA_EXTRA_ITU and name not in scene.materials and key not in ITU_MATERIALS:
        scene.add_material(SIONNA_EXTRA_ITU[key])
        name = key
    try:
        return scene.material(name).name if name not in scene.materials else name
    except SceneError as e:
        raise SceneError(f"{src}: {where}: bsdf {bid!r}: {e}") from None


def _shape_mesh(shape: ET.Element, props: dict[str, str], src: Path, where: str,
                allow_outside_paths: bool = False) -> TriMesh:
    """A shape's triangles in the world frame (its file or primitive, its transform, flipped normals)."""
    kind = shape.attrib.get("type", "")
    if kind in ("ply", "obj", "stl"):
        fname = props.get("filename")
        if not fname:
            raise SceneError(f"{src}: {where}: missing <string name=\"filename\">")
        try:
            path = contained_path(src.parent, fname, allow_outside_paths, f"{src}: {where}")
        except ValueError as e:
            raise SceneError(str(e)) from None
        try:
            mesh = load_mesh_file(path, y_up=False)
        except ValueError as e:
            raise SceneError(f"{src}: {where}: {e}") from None
    elif kind == "rectangle":
        mesh = TriMesh([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], [[0, 1, 2], [0, 2, 3]])
    elif kind == "cube":
        mesh = box_mesh((0, 0, 0), (2, 2, 2))
    else:
        raise SceneError(f"{src}: {where}: unsupported shape type {kind!r} (expected ply, obj, stl, "
                         f"rectangle or cube)")
    tr = shape.find("transform")
    if tr is not None:
        mesh = mesh.transformed(parse_transform(tr, f"{src}: {where}"))
    if props.get("flip_normals", "false").lower() == "true":
        mesh = TriMesh(mesh.vertices, mesh.triangles[:, [0, 2, 1]])
    return mesh


def read_mitsuba(path: str | os.PathLike, scene_type: type, frequency_hz: float = 28e9,
                 allow_outside_paths: bool = False) -> Any:
    """Import a Mitsuba XML scene (Sionna RT format) with its PLY/OBJ meshes.

    Users call :meth:`radiomap.Scene.from_mitsuba`, which passes itself as ``scene_type`` (this module
    does not import the scene model, so the two never import each other).

    Parameters
    ----------
    path : str or PathLike
        The XML file, or a folder holding ``scene.xml`` (or exactly one ``.xml`` file).
    scene_type : type
        The scene class to build (:class:`radiomap.scene.Scene`).
    frequency_hz : float
        Carrier [Hz] of the new scene (a ``radiomap_devices.toml`` side file overrides it).
    allow_outside_paths : bool
        Accept mesh file names that leave the XML file's folder (absolute, ``..``, links out).

    Returns
    -------
    Scene
        One object per shape, named by its id without the ``mesh-`` prefix, in document order.
        Base stations, trajectories, scatterers and custom material coefficients come from the
        side file when present.

    Raises
    ------
    SceneError
        Naming the file and element for a missing or malformed XML file, a missing, empty or
        non-triangle mesh file, an unknown material, an unsupported shape type or transform.
    """
    src = _resolve_xml(Path(path))
    root = _parse_root(src)
    scene, side_material = _new_scene(scene_type, src, frequency_hz)
    bsdfs = {b.attrib["id"]: b for b in root.findall("bsdf") if "id" in b.attrib}
    resolved: dict[str, str] = {}
    for k, shape in enumerate(root.findall("shape")):
        sid = shape.attrib.get("id") or shape.attrib.get("name") or f"shape_{k}"
        name = sid[5:] if sid.startswith("mesh-") and len(sid) > 5 else sid
        where = f"shape {sid!r}"
        mesh = _shape_mesh(shape, _props(shape), src, where, allow_outside_paths)
        ref = shape.find("ref")
        inline = shape.find("bsdf")
        if ref is not None:
            rid = ref.attrib.get("id", "")
            if rid not in bsdfs:
                raise SceneError(f"{src}: {where}: refers to unknown bsdf id {rid!r}; got {sorted(bsdfs)}")
            if rid not in resolved:
                resolved[rid] = _bsdf_material(scene, bsdfs[rid], src, f"bsdf {rid!r}")
            material = resolved[rid]
        elif inline is not None:
            material = _bsdf_material(scene, inline, src, where)
        else:
            raise SceneError(f"{src}: {where}: has no material (<ref id=...> or a nested <bsdf>)")
        alt = side_material.get(name)
        if isinstance(alt, str) and alt != material:
            try:
                if scene.material(alt) == scene.material(material):
                    material = alt  # keep the original spelling (e.g. "itu_brick")
            except SceneError:
                pass
        try:
            scene.add_mesh(name, mesh, material)
        except (SceneError, ValueError) as e:
            raise SceneError(f"{src}: {where}: {e}") from None
    return scene


# ----------------------------------------------------------------------------- export
def _mat_id(name: str, custom: bool) -> str:
    return f"mat-{name}" if custom else f"mat-itu_{name}"


def _fmt(x: float) -> str:
    return repr(float(x))


def write_mitsuba(scene: Any, folder: str | os.PathLike) -> Path:
    """Export a scene as Sionna RT / Mitsuba XML, PLY meshes and a device side file, atomically.

    Parameters
    ----------
    scene : Scene
        The scene.
    folder : str or PathLike
        Output folder; it receives ``scene.xml``, ``meshes/<object>.ply`` and
        ``radiomap_devices.toml`` (other files already there are kept).

    Returns
    -------
    Path
        The written ``scene.xml``.

    Notes
    -----
    ITU materials (an ITU name with the ITU coefficients, ``marble`` and ``plywood`` of
    :data:`SIONNA_EXTRA_ITU` included, whatever its thickness and scattering
    coefficient) become ``itu-radio-material`` bsdfs (id ``mat-itu_<name>``); other materials become
    ``radio-material`` bsdfs (id ``mat-<name>``) with ``relative_permittivity`` and ``conductivity``
    evaluated at the scene frequency (their frequency laws go to the side file). Every bsdf carries
    ``thickness`` (the material's ``thickness_m``, default 10 m: a half-space like radiomap's tracer;
    Sionna RT would otherwise model a 0.1 m slab) and ``scattering_coefficient``. Shapes get id
    ``mesh-<object>``.
    """

    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise SceneError(f"{folder}: cannot export there: it is a file, not a folder")
    root = ET.Element("scene", version="2.1.0")
    ids: dict[str, str] = {}
    for o in scene.objects:
        mat = scene.material(o.material)
        if mat.name in ids:
            continue
        itu = ITU_MATERIALS.get(mat.name, SIONNA_EXTRA_ITU.get(mat.name))  # an ITU name Sionna RT knows
        custom = itu is None or (mat.a, mat.b, mat.c, mat.d) != (itu.a, itu.b, itu.c, itu.d)
        mid = _mat_id(mat.name, custom)
        ids[mat.name] = mid
        if custom:
            b = ET.SubElement(root, "bsdf", type="radio-material", id=mid)
            ET.SubElement(b, "float", name="relative_permittivity",
                          value=_fmt(mat.relative_permittivity(scene.frequency_hz)))
            ET.SubElement(b, "float", name="conductivity", value=_fmt(mat.conductivity(scene.frequency_hz)))
        else:
            b = ET.SubElement(root, "bsdf", type="itu-radio-material", id=mid)
            ET.SubElement(b, "string", name="type", value=mat.name)
        ET.SubElement(b, "float", name="thickness", value=_fmt(mat.thickness_m))
        ET.SubElement(b, "float", name="scattering_coefficient", value=_fmt(mat.scattering_coefficient))
    for o in scene.objects:
        sid = f"mesh-{o.name}"
        s = ET.SubElement(root, "shape", type="ply", id=sid, name=sid)
        ET.SubElement(s, "string", name="filename", value=f"meshes/{o.name}.ply")
        ET.SubElement(s, "boolean", name="face_normals", value="true")
        ET.SubElement(s, "ref", id=ids[scene.material(o.material).name], name="bsdf")
    ET.indent(root, space="\t")
    xml = (b'<?xml version="1.0" encoding="utf-8"?>\n<!-- written by radiomap; devices in ' + DEVICES_FILE.encode()
           + b" -->\n" + ET.tostring(root, encoding="utf-8") + b"\n")
    side = scene.to_dict()
    side["objects"] = [{"name": o.name, "material": o.material} for o in scene.objects]
    with atomic_dir(folder, overwrite=True) as tmp:
        (tmp / "meshes").mkdir()
        for o in scene.objects:
            write_mesh_ply(tmp / "meshes" / f"{o.name}.ply", o.mesh.vertices, o.mesh.triangles)
        atomic_write_bytes(tmp / XML_FILE, xml)
        atomic_write_bytes(tmp / DEVICES_FILE, tomli_w.dumps(side).encode())
        if folder.is_dir():
            for entry in folder.iterdir():
                if entry.name not in (XML_FILE, "meshes", DEVICES_FILE):
                    preserve_entry(entry, tmp / entry.name)
    return folder / XML_FILE
