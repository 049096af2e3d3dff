"""``radiomap scene``: build, inspect and convert scenes.

``build`` runs a Python scene script (a file defining ``build(**kwargs) -> Scene``), or re-saves a
scene folder or Mitsuba XML; ``city`` generates a synthetic city; ``info`` describes a scene;
``convert`` turns a scene folder into Mitsuba XML and back. Outputs are written atomically:
nothing is written when a command fails.
"""
from __future__ import annotations

import argparse
import importlib.util
import math
import os
import tomllib
from pathlib import Path

ORDER = 10


def _parse_kwargs(items: list[str]) -> dict:
    """``key=value`` pairs; values are parsed as TOML (numbers, booleans, strings, arrays), else strings."""
    out = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"--arg must look like key=value; got {item!r}")
        key, value = item.split("=", 1)
        key = key.strip()
        if not key.isidentifier():
            raise ValueError(f"--arg key must be a Python identifier; got {key!r}")
        try:
            out[key] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            out[key] = value
    return out


def _run_script(path: Path, kwargs: dict):
    from radiomap.scene import Scene

    spec = importlib.util.spec_from_file_location(f"_radiomap_scene_script_{abs(hash(str(path)))}", path)
    if spec is None or spec.loader is None:
        raise ValueError(f"{path}: cannot load as a Python script")
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except Exception as e:  # the script is user code: report anything it raises
        raise ValueError(f"{path}: the script failed while loading: {type(e).__name__}: {e}") from None
    build = getattr(module, "build", None)
    if not callable(build):
        raise ValueError(f"{path}: the script must define build(**kwargs) -> Scene; got no build function")
    try:
        scene = build(**kwargs)
    except Exception as e:
        raise ValueError(f"{path}: build({', '.join(kwargs)}) failed: {type(e).__name__}: {e}") from None
    if not isinstance(scene, Scene):
        raise ValueError(f"{path}: build() must return a radiomap.Scene; got {type(scene).__name__}")
    return scene


def _is_mitsuba(path: Path) -> bool:
    if path.suffix.lower() == ".xml":
        return True
    return path.is_dir() and not (path / "scene.toml").exists() and any(path.glob("*.xml"))


def load_any(path: str | os.PathLike, frequency_hz: float = 28e9):
    """A scene from a scene folder, a ``scene.toml`` file, a Mitsuba XML file/folder or a shipped scene's name
    (:func:`radiomap.scenes.load`)."""
    from radiomap import scenes

    return scenes.load(path, frequency_hz=frequency_hz)


def _list(args: argparse.Namespace) -> int:
    from radiomap import scenes
    from radiomap.scene import Scene

    for name in scenes.names():
        s = Scene.load(scenes.path(name))
        print(f"{name:16s} {s.frequency_hz / 1e9:5.1f} GHz, {len(s.objects)} objects, {s.n_triangles} triangles, "
              f"{len(s.base_stations)} BS, {len(s.ue_positions)} UE samples  {scenes.path(name)}")
    return 0


def _safe_output(out: str) -> Path:
    p = Path(out)
    if p.name.lower() == "scene.xml":
        p = p.parent
    elif p.suffix.lower() in (".xml", ".toml"):
        raise ValueError(f"the output is a folder (it receives scene.toml or scene.xml); got file name {out!r}")
    resolved = p.resolve()
    cwd = Path.cwd().resolve()
    if resolved == cwd or resolved in cwd.parents:
        raise ValueError(f"refusing to replace the current folder or one of its parents; got {out!r}")
    if resolved.exists() and not resolved.is_dir():
        raise ValueError(f"{out}: exists and is not a folder")
    return p


def _check(scene, enabled: bool) -> None:
    if not enabled:
        return
    try:
        import radiomap.geometry.raycast  # noqa: F401
    except ImportError:
        return
    scene.check_devices_outside()


def _save(scene, out: Path, mitsuba: bool) -> Path:
    return scene.to_mitsuba(out) if mitsuba else scene.save(out)


def _build(args: argparse.Namespace) -> int:
    src = Path(args.input)
    out = _safe_output(args.output)
    kwargs = _parse_kwargs(args.arg)
    if src.suffix == ".py":
        if not src.is_file():
            raise ValueError(f"{src}: scene script not found")
        scene = _run_script(src, kwargs)
    else:
        if kwargs:
            raise ValueError(f"--arg applies to scene scripts only; got input {src}")
        scene = load_any(src, frequency_hz=args.frequency_hz)
    _check(scene, not args.no_check)
    path = _save(scene, out, args.mitsuba)
    print(scene.summary())
    print(f"wrote {path}")
    return 0


def _city(args: argparse.Namespace) -> int:
    from radiomap.scene.citygen import city_with_triangles, irregular_city, synthetic_city

    out = _safe_output(args.output)
    kw = dict(seed=args.seed, block_m=args.block_m, street_m=args.street_m,
              height_range_m=(args.min_height_m, args.max_height_m), n_ue=args.ue, n_bs=args.bs,
              n_trajectories=args.trajectories, frequency_hz=args.frequency_hz, ground=not args.no_ground)
    if args.triangles:
        if args.buildings is not None:
            kw["n_buildings"] = args.buildings
        scene = city_with_triangles(args.triangles, irregular=args.irregular, **kw)
    else:
        make = irregular_city if args.irregular else synthetic_city
        scene = make(n_buildings=args.buildings or 16, facade_cell_m=args.facade_cell_m, **kw)
    _check(scene, not args.no_check)
    path = _save(scene, out, args.mitsuba)
    print(scene.summary())
    print(f"wrote {path}")
    return 0


def _fmt_vec(v, nd: int = 2) -> str:
    return "(" + ", ".join(f"{x:.{nd}f}" for x in v) + ")"


def describe(scene) -> str:
    """Multi-line description: summary, objects, materials, base stations, trajectories."""
    import numpy as np

    lines = [scene.summary(), "", "objects:"]
    f = scene.frequency_hz
    w = max([len(o.name) for o in scene.objects] + [4])
    for o in scene.objects:
        m = scene.material(o.material)
        lo, hi = o.mesh.vertices.min(axis=0), o.mesh.vertices.max(axis=0)
        lines.append(f"  {o.name:<{w}}  {o.mesh.n_triangles:>8} triangles  {o.material:<18} "
                     f"eps_r {m.relative_permittivity(f):.3f}  sigma {m.conductivity(f):.4g} S/m  "
                     f"bounds {_fmt_vec(lo, 1)} .. {_fmt_vec(hi, 1)} m")
    if not scene.objects:
        lines.append("  (none)")
    if scene.materials:
        lines.append("custom materials:")
        for name, m in scene.materials.items():
            lines.append(f"  {name}: eps_r = {m.a:g} f_GHz^{m.b:g}, sigma = {m.c:g} f_GHz^{m.d:g} S/m, "
                         f"valid {m.freq_range_ghz[0]:g}..{m.freq_range_ghz[1]:g} GHz")
    lines.append("base stations:")
    for b in scene.base_stations:
        ypr = np.rad2deg(b.orientation)
        arr = ", ".join(f"{k}={v}" for k, v in b.array.items())
        lines.append(f"  {b.name}: position {_fmt_vec(b.position)} m, yaw/pitch/roll {_fmt_vec(ypr, 1)} deg, "
                     f"array {{{arr}}}")
    if not scene.base_stations:
        lines.append("  (none)")
    lines.append("trajectories:")
    for t in scene.trajectories:
        p = t.positions
        length = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0
        step = length / (len(p) - 1) if len(p) > 1 else math.nan
        arr = ", ".join(f"{k}={v}" for k, v in t.array.items())
        lines.append(f"  {t.name}: {len(t)} samples, {_fmt_vec(p[0])} -> {_fmt_vec(p[-1])} m, "
                     f"polyline length {length:.2f} m (mean step {step:.3f} m), "
                     f"t {t.times_s[0]:g}..{t.times_s[-1]:g} s, array {{{arr}}}")
    if not scene.trajectories:
        lines.append("  (none)")
    if len(scene.scatterers):
        lines.append(f"scatterers: {len(scene.scatterers)}")
    return "\n".join(lines)


def _info(args: argparse.Namespace) -> int:
    scene = load_any(args.scene, frequency_hz=args.frequency_hz)
    print(describe(scene))
    return 0


def _convert(args: argparse.Namespace) -> int:
    src = Path(args.input)
    out = _safe_output(args.output)
    scene = load_any(src, frequency_hz=args.frequency_hz)
    to = args.to or ("scene" if _is_mitsuba(src) else "mitsuba")
    if Path(args.output).name.lower() == "scene.xml":
        to = "mitsuba"
    path = _save(scene, out, to == "mitsuba")
    print(f"wrote {path} ({len(scene.objects)} objects, {scene.n_triangles} triangles)")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from . import FORMATTER

    p = sub.add_parser("scene", help="build, inspect and convert scenes", formatter_class=FORMATTER,
                       description="Build, inspect and convert scenes. build runs a Python scene script (a file "
                                   "defining build(**kwargs) -> Scene) or re-saves a scene folder or Mitsuba XML; city "
                                   "generates a synthetic city; info describes a scene; convert turns a scene folder "
                                   "into Mitsuba XML (Sionna RT) and back. Outputs are written atomically: nothing is "
                                   "written when a command fails.",
                       epilog="examples:\n"
                              "  radiomap scene build scenes/t_junction/build.py -o scenes/t_junction\n"
                              "  radiomap scene city -o out/city --triangles 10000 --seed 3\n"
                              "  radiomap scene info scenes/two_buildings\n"
                              "  radiomap scene convert scenes/t_junction out/t_junction_mitsuba")
    s = p.add_subparsers(dest="scene_command", metavar="ACTION")

    b = s.add_parser("build", help="run a scene script (or re-save a scene) into a scene folder",
                     formatter_class=FORMATTER,
                     description="Run a Python scene script that defines build(**kwargs) -> radiomap.Scene and "
                                 "save the scene atomically (nothing is written if the script fails or a device "
                                 "lies inside a building). A scene folder or Mitsuba XML as input is re-saved.",
                     epilog="examples:\n"
                            "  radiomap scene build scenes/t_junction/build.py -o scenes/t_junction\n"
                            "  radiomap scene build scenes/t_junction/build.py -o out/tj --arg ground=false\n"
                            "  radiomap scene build city/scene.xml -o out/city\n"
                            "  radiomap scene build scenes/two_buildings/build.py -o out/tb_mitsuba --mitsuba")
    b.add_argument("input", help="scene script (.py), scene folder, or Mitsuba .xml")
    b.add_argument("-o", "--output", required=True, help="output scene folder")
    b.add_argument("--arg", action="append", metavar="KEY=VALUE",
                   help="keyword argument for build() (value parsed as TOML: 3, 2.5, true, \"text\", [1, 2])")
    b.add_argument("--mitsuba", action="store_true", help="write Mitsuba XML + PLY instead of a scene folder")
    b.add_argument("--no-check", action="store_true", help="skip the devices-outside-buildings check")
    b.add_argument("--frequency-hz", type=float, default=28e9, help="carrier for Mitsuba input without side file")
    b.set_defaults(func=_build)

    c = s.add_parser("city", help="generate a synthetic city", formatter_class=FORMATTER,
                     description="A seeded synthetic city on a street grid (radiomap.scene.citygen): random footprints "
                                 "(rectangles, L-shapes, convex polygons, courtyards) and heights, BSs at street "
                                 "corners, UE trajectories along the streets.",
                     epilog="examples:\n  radiomap scene city -o out/city\n"
                            "  radiomap scene city -o out/city40k --triangles 40000 --seed 1\n"
                            "  radiomap scene city -o out/c --buildings 25 --bs 4 --ue 200 --facade-cell-m 5\n"
                            "  radiomap scene city -o out/osm_like --irregular --triangles 100000 --seed 2")
    c.add_argument("-o", "--output", required=True, help="output scene folder")
    c.add_argument("--buildings", type=int, default=None, help="number of buildings (default 16, or automatic "
                                                               "with --triangles)")
    c.add_argument("--triangles", type=int, default=None, help="aim at this many triangles (facade subdivision)")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--block-m", type=float, default=40.0)
    c.add_argument("--street-m", type=float, default=15.0)
    c.add_argument("--min-height-m", type=float, default=10.0)
    c.add_argument("--max-height-m", type=float, default=40.0)
    c.add_argument("--facade-cell-m", type=float, default=None, help="facade grid cell size [m]")
    c.add_argument("--ue", type=int, default=100, help="UE samples per trajectory")
    c.add_argument("--trajectories", type=int, default=1)
    c.add_argument("--bs", type=int, default=1, help="base stations")
    c.add_argument("--frequency-hz", type=float, default=28e9)
    c.add_argument("--no-ground", action="store_true")
    c.add_argument("--irregular", action="store_true",
                   help="OpenStreetMap-like city (radiomap.scene.citygen.irregular_city): rotated, non-convex and "
                        "star-shaped footprints, jagged facades of many small facets, pitched roofs, triangulated "
                        "terrain")
    c.add_argument("--mitsuba", action="store_true", help="write Mitsuba XML + PLY instead of a scene folder")
    c.add_argument("--no-check", action="store_true", help="skip the devices-outside-buildings check")
    c.set_defaults(func=_city)

    i = s.add_parser("info", help="describe a scene", formatter_class=FORMATTER,
                     description="Print a scene's summary, its objects (triangles, materials, bounds), custom "
                                 "materials, base stations and trajectories.",
                     epilog="examples:\n  radiomap scene info scenes/t_junction\n  radiomap scene info city/scene.xml")
    i.add_argument("scene", help="scene folder, scene.toml, or Mitsuba .xml")
    i.add_argument("--frequency-hz", type=float, default=28e9, help="carrier for Mitsuba input without side file")
    i.set_defaults(func=_info)

    li = s.add_parser("list", help="list the shipped scenes", formatter_class=FORMATTER,
                      description="List the scenes installed with radiomap: every command that takes a scene "
                                  "accepts their names (e.g. radiomap trace t_junction -o paths.npz).")
    li.set_defaults(func=_list)

    v = s.add_parser("convert", help="scene folder <-> Mitsuba XML", formatter_class=FORMATTER,
                     description="Convert a scene folder to Mitsuba XML + PLY (Sionna RT) or back. Devices travel "
                                 "in radiomap_devices.toml next to the XML, so the round trip is exact.",
                     epilog="examples:\n  radiomap scene convert scenes/t_junction out/tj_mitsuba\n"
                            "  radiomap scene convert out/tj_mitsuba/scene.xml out/tj_again\n"
                            "  radiomap scene convert scenes/t_junction out/tj_copy --to scene")
    v.add_argument("input", help="scene folder, scene.toml, or Mitsuba .xml (or a folder holding one)")
    v.add_argument("output", help="output folder (or .../scene.xml for Mitsuba)")
    v.add_argument("--to", choices=["scene", "mitsuba"], default=None,
                   help="output format (default: the other one)")
    v.add_argument("--frequency-hz", type=float, default=28e9, help="carrier for Mitsuba input without side file")
    v.set_defaults(func=_convert)

    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])
