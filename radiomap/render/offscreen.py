"""Open3D's off-screen renderer: driver checks, the render of numpy primitives, and its child-process isolation.

:func:`run_render` is the one way radiomap renders in 3D. It checks for a driver
(:func:`check_renderer`: Vulkan, else EGL), then renders a list of :class:`Primitive` with
Open3D's ``OffscreenRenderer`` (Filament; headless, on the CPU through Mesa llvmpipe) in a fresh
Python child process, so that a driver crash or stall cannot take the caller down; the child is
stopped after ``RADIOMAP_RENDER_TIMEOUT`` seconds (default 180). ``RADIOMAP_RENDER_IN_PROCESS``
renders in the calling process instead; ``RADIOMAP_NO_3D`` disables 3D rendering.

The child process is ``python -m radiomap.render.child`` (:func:`child_main`). Parent and child
exchange ``.npz`` archives (no pickle, loaded with ``allow_pickle=False``): the request holds a
JSON manifest (size, camera, primitive names, kinds, shaders, widths) and the arrays; the answer
holds the image and camera matrices, or the error's type and message. Driver output on the
child's stdout is diverted to its stderr, so it cannot corrupt the answer.

Notes
-----
The first 3D render on a machine compiles Filament's shaders in Mesa (one to two minutes on a slow
CPU); Mesa caches them (``~/.cache/mesa_shader_cache``) and later renders take about a second.
"""
from __future__ import annotations

import ctypes
import glob
import io
import json
import os
import threading
from dataclasses import dataclass

import numpy as np

__all__ = ["RENDER_PACKAGES", "CHILD_MODULE", "RendererUnavailable", "check_renderer", "Primitive", "run_render",
           "child_main"]

RENDER_PACKAGES = "libvulkan1 mesa-vulkan-drivers (or libegl1 libgl1-mesa-dri for the EGL/OpenGL route)"
"""The Debian packages that provide a driver for Open3D's off-screen renderer."""

CHILD_MODULE = "radiomap.render.child"
"""The module the render child process runs (``python -m``)."""


class RendererUnavailable(RuntimeError):
    """Open3D's off-screen renderer cannot start (no Vulkan or EGL driver); names the packages to install."""


def _load_library(name: str) -> None:
    """Load a shared library by name (``OSError`` if missing); tests replace this to simulate a bare system."""
    ctypes.CDLL(name)


def _vulkan_icds() -> list[str]:
    env = os.environ.get("VK_ICD_FILENAMES") or os.environ.get("VK_DRIVER_FILES")
    if env:
        return [p for p in env.split(os.pathsep) if os.path.exists(p)]
    dirs = ["/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d"]
    return [p for d in dirs for p in glob.glob(os.path.join(d, "*.json"))]


def check_renderer() -> str:
    """Check that a driver for Open3D's off-screen renderer is present, without starting it.

    Returns
    -------
    str
        ``"vulkan"`` or ``"egl"``: the driver route found.

    Raises
    ------
    RendererUnavailable
        With the Debian packages to install, if neither a Vulkan driver (libvulkan + an ICD such
        as Mesa's llvmpipe) nor EGL is present, or if ``RADIOMAP_NO_3D`` is set.
    """
    if os.environ.get("RADIOMAP_NO_3D"):
        raise RendererUnavailable("3D rendering disabled by the RADIOMAP_NO_3D environment variable")
    missing = []
    try:
        _load_library("libvulkan.so.1")
        if _vulkan_icds():
            return "vulkan"
        missing.append("a Vulkan driver (no ICD file in /usr/share/vulkan/icd.d)")
    except OSError:
        missing.append("libvulkan.so.1")
    try:
        _load_library("libEGL.so.1")
        return "egl"
    except OSError:
        missing.append("libEGL.so.1")
    raise RendererUnavailable(f"Open3D's off-screen renderer cannot start: missing {', '.join(missing)}. "
                              f"Install the Debian packages {RENDER_PACKAGES}, e.g. "
                              "`sudo apt-get install libvulkan1 mesa-vulkan-drivers`.")


_RENDER_TIMEOUT_S = 180.0


def _render_timeout_s() -> float:
    v = os.environ.get("RADIOMAP_RENDER_TIMEOUT")
    try:
        return float(v) if v else _RENDER_TIMEOUT_S
    except ValueError:
        raise ValueError(f"RADIOMAP_RENDER_TIMEOUT must be a number of seconds; got {v!r}") from None


@dataclass
class Primitive:
    """One drawable: ``kind`` mesh / lines / points, pure numpy (what the renderer takes).

    Attributes
    ----------
    name : str
        Unique name in the render.
    kind : {"mesh", "lines", "points"}
    vertices : float64 array
        mesh: (V, 3) vertices; lines: (S, 2, 3) segment end points; points: (N, 3) [m], world frame.
    color : (3,) or (N, 3) float64
        RGB in [0, 1]: one colour, or one per triangle (mesh) or point.
    triangles : (F, 3) int64 or None
        Vertex indices (meshes only).
    shader : str
        Open3D material shader: ``defaultLit``, ``defaultUnlit``, ``unlitLine`` or ``defaultLitTransparency``.
    width : float
        Line width or point size [px].
    alpha : float
        Opacity (transparent shader).
    """

    name: str
    kind: str  # "mesh", "lines", "points"
    vertices: np.ndarray  # mesh: (V, 3); lines: (S, 2, 3); points: (N, 3)
    color: np.ndarray  # (3,) or (N, 3)
    triangles: np.ndarray | None = None
    shader: str = "defaultLit"  # defaultLit, defaultUnlit, unlitLine, defaultLitTransparency
    width: float = 1.0  # line width or point size [px]
    alpha: float = 1.0


def _o3d_geometry(p: Primitive):
    import open3d as o3d

    if p.kind == "mesh":
        f = np.concatenate([p.triangles, p.triangles[:, ::-1]])  # two-sided (walls, ground seen from below)
        v = p.vertices[f].reshape(-1, 3)  # unshared vertices: flat shading
        g = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v),
                                      o3d.utility.Vector3iVector(np.arange(len(v), dtype=np.int32).reshape(-1, 3)))
        g.compute_vertex_normals()
        if p.color.ndim == 2:  # per-triangle colours (baked shading), same on both sides
            g.vertex_colors = o3d.utility.Vector3dVector(np.repeat(np.concatenate([p.color, p.color]), 3, axis=0))
        else:
            g.paint_uniform_color(p.color[:3])
        return g
    if p.kind == "lines":
        seg = p.vertices.reshape(-1, 2, 3)
        g = o3d.geometry.LineSet(o3d.utility.Vector3dVector(seg.reshape(-1, 3)),
                                 o3d.utility.Vector2iVector(np.arange(2 * len(seg), dtype=np.int32).reshape(-1, 2)))
        g.paint_uniform_color(p.color[:3])
        return g
    g = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p.vertices))
    g.colors = o3d.utility.Vector3dVector(np.broadcast_to(p.color, p.vertices.shape).astype(np.float64))
    return g


def _render_here(size: tuple[int, int], prims: list[Primitive], camera: dict
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render primitives with Open3D in this process: (H, W, 3) uint8 image, view and projection matrices."""
    try:
        import open3d as o3d  # noqa: F401
        from open3d.visualization import rendering
    except ImportError as e:
        raise RendererUnavailable(f"Open3D's rendering module cannot be imported: {e}; install open3d (or "
                                  f"open3d-cpu) and the Debian packages {RENDER_PACKAGES}") from None
    w, h = size
    try:
        r = rendering.OffscreenRenderer(int(w), int(h))
    except Exception as e:  # Open3D raises RuntimeError or a plain Exception from C++
        raise RendererUnavailable(f"Open3D's off-screen renderer failed to start: {e}. Install the Debian packages "
                                  f"{RENDER_PACKAGES}") from None
    for p in prims:
        m = rendering.MaterialRecord()
        m.shader = p.shader
        m.base_color = [1.0, 1.0, 1.0, float(p.alpha)] if p.shader != "defaultLitTransparency" else \
            [*np.asarray(p.color, float)[:3].tolist(), float(p.alpha)]
        if p.shader == "defaultLit":
            m.base_roughness = 0.9
        if p.kind == "lines":
            # Filament's thick lines scale with the field of view (calibrated at 60 degrees vertical).
            fov = camera.get("fov_deg", 60.0)
            m.line_width = float(p.width) * float(np.tan(np.deg2rad(fov) / 2) / np.tan(np.deg2rad(30.0)))
        if p.kind == "points":
            m.point_size = float(p.width)
        r.scene.add_geometry(p.name, _o3d_geometry(p), m)
    r.scene.set_lighting(rendering.Open3DScene.LightingProfile.NO_SHADOWS, np.array([0.45, 0.75, -0.5]))
    r.scene.show_skybox(False)
    r.scene.set_background([1.0, 1.0, 1.0, 1.0])
    r.scene.view.set_post_processing(False)  # exact colours; tone mapping and AA passes are slow on llvmpipe
    cam = r.scene.camera
    if camera["projection"] == "ortho":
        cam.set_projection(rendering.Camera.Projection.Ortho, *camera["frustum"])
    else:
        cam.set_projection(camera["fov_deg"], w / h, camera["near"], camera["far"], rendering.Camera.FovType.Vertical)
    cam.look_at(camera["centre"], camera["eye"], camera["up"])
    img = np.asarray(r.render_to_image()).copy()
    view, proj = (np.asarray(cam.get_view_matrix(), np.float64).copy(),
                  np.asarray(cam.get_projection_matrix(), np.float64).copy())
    del r
    return img, view, proj


# ------------------------------------------------------------------------------------ child-process protocol
def _npz_bytes(manifest: dict, arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, manifest=np.frombuffer(json.dumps(manifest).encode(), dtype=np.uint8), **arrays)
    return buf.getvalue()


def _npz_load(data: bytes) -> tuple[dict, dict[str, np.ndarray]]:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    manifest = json.loads(arrays.pop("manifest").tobytes().decode())
    if not isinstance(manifest, dict):
        raise ValueError("the manifest of a render archive must be a JSON object")
    return manifest, arrays


def _encode_request(size: tuple[int, int], prims: list[Primitive], camera: dict) -> bytes:
    """The ``.npz`` bytes of a render request (what :func:`child_main` reads on stdin).

    Parameters
    ----------
    size : (width, height)
        Image size [px].
    prims : list of Primitive
    camera : dict
        ``projection`` (str) and numbers or arrays: ``fov_deg``, ``near``, ``far``, ``centre``,
        ``eye``, ``up`` (or ``frustum`` for ``"ortho"``). Strings travel in the JSON manifest,
        everything else as float64 arrays (bit-exact).
    """
    arrays: dict[str, np.ndarray] = {}
    cam: dict = {}
    for k, v in camera.items():
        if isinstance(v, str):
            cam[k] = {"str": v}
        else:
            arrays[f"camera.{k}"] = np.asarray(v, dtype=np.float64)
            cam[k] = {"array": f"camera.{k}"}
    items = []
    for i, p in enumerate(prims):
        arrays[f"prim{i}.vertices"] = np.asarray(p.vertices)
        arrays[f"prim{i}.color"] = np.asarray(p.color)
        if p.triangles is not None:
            arrays[f"prim{i}.triangles"] = np.asarray(p.triangles)
        items.append({"name": str(p.name), "kind": str(p.kind), "shader": str(p.shader), "width": float(p.width),
                      "alpha": float(p.alpha), "triangles": p.triangles is not None})
    return _npz_bytes({"size": [int(size[0]), int(size[1])], "camera": cam, "prims": items}, arrays)


def _decode_request(data: bytes) -> tuple[tuple[int, int], list[Primitive], dict]:
    """(size, primitives, camera) of :func:`_encode_request`'s bytes (0-d camera arrays become floats)."""
    manifest, arrays = _npz_load(data)
    w, h = (int(s) for s in manifest["size"])
    camera: dict = {}
    for k, v in manifest["camera"].items():
        if "str" in v:
            camera[k] = str(v["str"])
        else:
            a = arrays[v["array"]]
            camera[k] = float(a) if a.ndim == 0 else a
    prims = [Primitive(str(q["name"]), str(q["kind"]), arrays[f"prim{i}.vertices"], arrays[f"prim{i}.color"],
                       arrays[f"prim{i}.triangles"] if q["triangles"] else None, str(q["shader"]), float(q["width"]),
                       float(q["alpha"]))
             for i, q in enumerate(manifest["prims"])]
    return (w, h), prims, camera


def _encode_result(result: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
                   error: BaseException | None = None) -> bytes:
    """The ``.npz`` bytes of a child's answer: (image, view, projection) or the error's type name and message."""
    if error is not None:
        return _npz_bytes({"status": "error", "type": type(error).__name__, "message": str(error)}, {})
    img, view, proj = result
    return _npz_bytes({"status": "ok"}, {"image": img, "view": view, "projection": proj})


def _decode_result(data: bytes) -> tuple[str, tuple]:
    """``("ok", (image, view, projection))`` or ``("error", (type name, message))`` of :func:`_encode_result`'s bytes.

    Raises
    ------
    ValueError, KeyError, OSError, EOFError
        If ``data`` is not such an archive (a crashed child).
    """
    manifest, arrays = _npz_load(data)
    if manifest["status"] == "error":
        return "error", (str(manifest["type"]), str(manifest["message"]))
    if manifest["status"] != "ok":
        raise ValueError(f"unknown status in a render answer: {manifest['status']!r}")
    return "ok", (arrays["image"], arrays["view"], arrays["projection"])


def child_main() -> None:
    """Entry point of the render child process: a request on stdin, the answer on stdout (see the module notes)."""
    import sys

    data = sys.stdin.buffer.read()
    # Keep driver chatter (C-level writes to fd 1) out of the result stream: fd 1 -> stderr.
    sys.stdout.flush()
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    try:
        answer = _encode_result(_render_here(*_decode_request(data)))
    except BaseException as e:  # report everything; the parent decides
        answer = _encode_result(error=e)
    out.write(answer)
    out.close()


def _render_isolated(size, prims, camera, timeout_s: float):
    """Render in a fresh Python child process: a crash or a stall of the driver cannot take the caller down."""
    import subprocess
    import sys
    from pathlib import Path

    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    payload = _encode_request(size, prims, camera)
    try:
        cp = subprocess.run([sys.executable, "-m", CHILD_MODULE], input=payload, capture_output=True,
                            timeout=timeout_s, env=env)
    except subprocess.TimeoutExpired:
        raise RendererUnavailable(f"Open3D's off-screen renderer did not finish within {timeout_s:g} s (set "
                                  "RADIOMAP_RENDER_TIMEOUT to allow more; the first render on a machine compiles "
                                  "shaders)") from None
    try:
        status, result = _decode_result(cp.stdout)
    except Exception:
        tail = cp.stderr.decode(errors="replace").strip().splitlines()[-3:]
        raise RendererUnavailable(f"Open3D's off-screen renderer crashed (exit code {cp.returncode}: "
                                  f"{' | '.join(tail)}); install the Debian packages {RENDER_PACKAGES}") from None
    if status == "error":
        name, msg = result
        if name == "RendererUnavailable":
            raise RendererUnavailable(msg)
        raise RuntimeError(f"3D rendering failed: {name}: {msg}")
    return result


_RENDER_LOCK = threading.Lock()


def run_render(size: tuple[int, int], prims: list[Primitive], camera: dict, isolate: bool | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render primitives off-screen: in a child process (default), or here with ``isolate=False``.

    Parameters
    ----------
    size : (width, height)
        Image size [px].
    prims : list of Primitive
    camera : dict
        ``projection`` ``"perspective"`` (``fov_deg`` vertical, ``near``, ``far``) or ``"ortho"``
        (``frustum``), and ``centre``, ``eye``, ``up`` (3,) [m], world frame.
    isolate : bool, optional
        Render in a fresh child process, stopped after ``RADIOMAP_RENDER_TIMEOUT`` s (default 180);
        None: yes unless ``RADIOMAP_RENDER_IN_PROCESS`` is set.

    Returns
    -------
    image : (H, W, 3) uint8
    view_matrix, projection_matrix : (4, 4) float64
        World -> eye -> clip (OpenGL conventions).

    Raises
    ------
    RendererUnavailable
        If no driver is found, or the renderer cannot start, crashes or stalls.
    """
    check_renderer()
    if isolate is None:
        isolate = not os.environ.get("RADIOMAP_RENDER_IN_PROCESS")
    if not isolate:
        with _RENDER_LOCK:
            return _render_here(size, prims, camera)
    return _render_isolated(size, prims, camera, _render_timeout_s())
