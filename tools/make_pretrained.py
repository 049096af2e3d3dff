#!/usr/bin/env python
"""Make the shipped pretrained model from a radio point cloud reproduction's output folder.

Reads ``DIR/model.pt`` (the network ``radiomap reproduce radio-point-cloud --out DIR`` trained; its
provenance holds that command and seed) and ``DIR/results.json``, and writes an inference-only copy
(optimiser state dropped, same weights and SHA-256) with the network-alone figures of every scene of that
run (two_buildings heading known and by ICP, curved, moved, each beside the CLEAN baseline) in its
``evaluation`` header, to ``radiomap/learning/pretrained/two_buildings.npz`` (or ``-o``). The file is
read back and checked. ``tests/test_learning_pretrained.py`` checks that the shipped file still gives
the recorded two_buildings figures.

    .venv/bin/python tools/make_pretrained.py out/rpc [-o radiomap/learning/pretrained/two_buildings.npz]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv: list[str] | None = None) -> int:
    from radiomap.learning import PRETRAINED_CHECKPOINT, export_checkpoint, load_checkpoint
    from radiomap.pipelines.radio_point_cloud import network_figures

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[1])
    ap.add_argument("run", help="a reproduction output folder (model.pt, results.json)")
    ap.add_argument("-o", "--output", default=str(PRETRAINED_CHECKPOINT))
    a = ap.parse_args(argv)
    run = Path(a.run)
    res = json.loads((run / "results.json").read_text())
    ck = load_checkpoint(run / "model.pt")
    ev = {"trajectory": "the scene's 40 steps, noise seed 1000 (radiomap reproduce radio-point-cloud), network "
                        "alone (no post-step)",
          "train_seconds": float(ck["train_seconds"]),
          "train_machine": "2 shared CPU cores (loaded by other jobs: wall time longer than on an idle machine)",
          **{name: network_figures(r) for name, r in res["scenes"].items()}}
    Path(a.output).parent.mkdir(parents=True, exist_ok=True)
    export_checkpoint(run / "model.pt", a.output, ev)
    out = load_checkpoint(a.output)
    print(f"{a.output}: {Path(a.output).stat().st_size / 1e6:.2f} MB, trained by {out['provenance']['command']!r} "
          f"(seed {out['provenance']['seed']}), SHA-256 {out['provenance']['weights_sha256']}")
    print(json.dumps(out["evaluation"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
