#!/usr/bin/env python
"""Training throughput of the radio point cloud network per preset, and what a full training would cost.

For each preset (``cpu``, ``cpu-regress`` = the cpu preset before the range-bin head, ``paper``) builds the network, feeds random inputs of the preset's shape and
times full optimiser steps (forward, the head's loss (eqs. 16-18 or the range-bin loss), backward, gradient clip, AdamW step) with the
preset's batch size and torch threads. Prints, per preset: parameters, median seconds per step over
``--steps`` timed steps (after one warm-up step), examples per second, the implied time of one epoch
of ``--examples`` training examples and of the preset's whole schedule, and the ratio to ``cpu``
measured in the same run. This is the measurement behind "the paper preset cannot be trained here".

    .venv/bin/python tools/bench_learn.py [--steps 3] [--examples 21600] [--threads N] [--batch-size B]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402


def _time_preset(name: str, steps: int, threads: int | None, batch: int = 0) -> dict:
    import torch

    from radiomap.learning import LearnModelConfig, LearnTrainConfig, RangeNet, train_step

    mcfg = LearnModelConfig.preset(name)
    tcfg = LearnTrainConfig.preset(name, **({"batch_size": batch} if batch else {}))
    nthreads = threads if threads is not None else (tcfg.threads or torch.get_num_threads())
    torch.set_num_threads(max(1, nthreads))
    torch.manual_seed(0)
    model = RangeNet(mcfg)
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=tcfg.lr, weight_decay=tcfg.weight_decay)
    b = tcfg.batch_size
    g = torch.Generator().manual_seed(0)
    x = torch.randn(b, mcfg.n_tokens, mcfg.patch * mcfg.features_per_sample, generator=g)
    y = torch.rand(b, 2, mcfg.n_directions, generator=g) * 50.0
    mask = torch.rand(b, 2, mcfg.n_directions, generator=g) < 0.3
    times = []
    for i in range(steps + 1):
        t0 = time.perf_counter()
        train_step(model, opt, x, y, mask, mcfg, tcfg)
        if i:  # the first step allocates and is not counted
            times.append(time.perf_counter() - t0)
    s = float(np.median(times))
    return {"preset": name, "params": sum(p.numel() for p in model.parameters()), "batch": b, "threads": nthreads,
            "epochs": tcfg.epochs, "s_per_step": s, "examples_per_s": b / s}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3, help="timed optimiser steps per preset (median)")
    ap.add_argument("--examples", type=int, default=21600,
                    help="training examples per epoch (default: the cpu reproduction's 24000 minus 10 %% validation)")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: each preset's)")
    ap.add_argument("--presets", nargs="+", default=["cpu", "cpu-regress", "paper"])
    ap.add_argument("--batch-size", type=int, default=0, help="batch size for every preset (0: each preset's)")
    a = ap.parse_args(argv)
    if a.steps < 1 or a.examples < 1 or a.batch_size < 0:
        ap.error(f"--steps and --examples must be >= 1 and --batch-size >= 0; got {a.steps}, {a.examples} and "
                 f"{a.batch_size}")
    rows = [_time_preset(p, a.steps, a.threads, a.batch_size) for p in a.presets]
    ref = rows[0]["examples_per_s"]
    print(f"training throughput, {a.examples} examples per epoch, median of {a.steps} steps")
    print(f"{'preset':12} {'params':>10} {'batch':>5} {'thr':>3} {'s/step':>8} {'ex/s':>8} {'epoch':>10} "
          f"{'schedule':>12} {'x ' + rows[0]['preset']:>8}")
    for r in rows:
        epoch_s = a.examples / r["examples_per_s"]
        total_h = epoch_s * r["epochs"] / 3600
        print(f"{r['preset']:12} {r['params']:>10,} {r['batch']:>5} {r['threads']:>3} {r['s_per_step']:>8.3f} "
              f"{r['examples_per_s']:>8.1f} {epoch_s / 60:>8.1f} m {r['epochs']:>4} ep {total_h:>5.1f} h "
              f"{ref / r['examples_per_s']:>7.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
