"""Figures: a 2D top view (matplotlib) with traced paths and a cloud, and a 3D off-screen render (Open3D).

    python examples/render_figures.py --out out/examples/figures
    radiomap render scenes/t_junction --view 2d -o out/examples/figures/tj.png   # the same from the command line
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

import radiomap as rm
from radiomap.render import RendererUnavailable, figure_top_view, render_scene_3d, save_figure

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def main(out: Path, small: bool = False) -> list[Path]:
    scene = rm.Scene.load(SCENES / "t_junction")
    paths = rm.trace(scene, max_order=1)
    link = paths.select((paths.bs == 0) & (paths.ue == 5))
    points = paths.points[paths.order == 1, 0]  # first-order reflection points: a "cloud"
    fig = figure_top_view(scene, paths=link, clouds={"reflection points": points}, size=(960, 720))
    written = [save_figure(fig, out / "top_view.png")]
    if not small and os.environ.get("RADIOMAP_NO_3D") != "1":
        try:
            render_scene_3d(scene, link, view="oblique", out=out / "oblique.png")
            written.append(out / "oblique.png")
        except RendererUnavailable as e:  # no Vulkan/EGL libraries: say so, keep the 2D figure
            print(f"3D render skipped: {e}")
    print("wrote", ", ".join(str(p) for p in written), f"({len(link)} paths, {len(points)} points)")
    return written


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/examples/figures"))
    ap.add_argument("--small", action="store_true", help="2D only (the tests use this)")
    a = ap.parse_args()
    main(a.out, a.small)
