"""Time per snapshot and accuracy of the channel-parameter estimators at the t_junction defaults.

Usage::

    python tools/bench_estimation.py                       # traced t_junction links, strides 1 2 4 8
    python tools/bench_estimation.py --links 8 --strides 4 8
    python tools/bench_estimation.py --strides --pilot 4 --baseline bb912c2   # link-panel A/B only
    python tools/bench_estimation.py --strides --pilot 4 --ground both --baseline 36915d1

Setup: 8x8 URA, 400 MHz, 120 kHz (S = 3333 subcarriers), 12 symbols, 10 dBm, -174 dBm/Hz, 8 dB
(the OFDMConfig defaults), noise from the link budget. Links: a seeded sample of the links of
``scenes/t_junction`` traced with ``radiomap.tracing`` (or ``--paths FILE``), plus one hand-built
50-path link (LoS + 9 single- + 40 double-bounce-like weaker paths, as many as the paper keeps).

For every subcarrier stride k (S/k subcarriers, unambiguous delay 1/(k df)) and both estimators it
prints the median CPU time per snapshot (one thread; ``time.process_time``) and its ratio to the
beamspace reference measured in the same run, and the accuracy: the share of true paths recovered
(within 0.3 m in range and 1 degree in angle) among the detectable ones (coherent SNR
``|g|^2 N / sigma^2`` above the detection threshold) and among all, the number of spurious
estimates per link, and the LoS range and angle RMSE of the matched paths.

``--pilot K`` (default 4) adds the pilot-based reproduction's workload: the link-panel tensors of its
first run (scenes/t_junction, two back-to-back 8x8 panels per BS, every 8th subcarrier, up to 50 paths,
complex64 synthesis as the pipeline), every K-th of them, with the ground kept (the reproduction's
default: about 8 paths per link) and / or dropped (``--ground drop``: the paper's scene, 5 per link),
estimated by ESPRIT per tensor with the current code and, interleaved tensor by tensor in the same
process, with its numpy paths (``RADIOMAP_JIT=0``) and, with ``--baseline REV``, with the code of git revision REV (its ``radiomap``
package extracted by ``git archive`` into a temporary folder and imported as ``radiomap_base``). It
prints the median and mean CPU time per tensor, the ratios and whether the estimates agree (path
counts and the largest parameter difference).
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from radiomap import Paths  # noqa: E402
from radiomap.channel.arrays import ura  # noqa: E402
from radiomap.channel import OFDMConfig, paths_from_parameters, synthesise_ofdm  # noqa: E402
from radiomap.estimation import estimate_paths  # noqa: E402
from radiomap.estimation.common import detection_threshold  # noqa: E402
from radiomap.estimation.evaluate import match_paths  # noqa: E402

C = 299_792_458.0


def t_junction_paths(paths_file: str | None) -> tuple[Paths, str]:
    if paths_file:
        return Paths.load(paths_file), paths_file
    from radiomap import Scene
    from radiomap.tracing import trace

    scene = Scene.load(ROOT / "scenes" / "t_junction")
    return trace(scene, max_order=2), "scenes/t_junction traced (max_order 2)"


def fifty_path_link(seed: int = 7) -> Paths:
    """LoS at 60 m + 9 single-bounce-like (-6..-20 dB) + 40 double-bounce-like (-15..-35 dB) paths."""
    rng = np.random.default_rng(seed)
    lam = C / 27.2e9
    d0 = 60.0
    n1, n2 = 9, 40
    dist = np.concatenate([[d0], d0 + rng.uniform(5, 80, n1), d0 + rng.uniform(20, 150, n2)])
    rel_db = np.concatenate([[0.0], -rng.uniform(6, 20, n1), -rng.uniform(15, 35, n2)])
    amp = lam / (4 * np.pi * dist) * 10 ** (rel_db / 20)
    g = amp * np.exp(2j * np.pi * rng.uniform(size=len(dist)))
    az = np.concatenate([[0.4], rng.uniform(-1.3, 1.3, n1 + n2)])
    el = np.concatenate([[-0.22], rng.uniform(-0.5, 0.3, n1 + n2)])
    return paths_from_parameters(dist / C, az, el, g)


def run(paths: Paths, links: np.ndarray, stride: int, method: str, seed: int):
    arr = ura(8, 8)
    cfg = OFDMConfig(subcarrier_stride=stride)
    obs = synthesise_ofdm(paths, arr, cfg, rng=seed, links=links)
    eta = detection_threshold(obs.Y.shape[1:], 1e-2)
    times, rec_det, n_det, rec_all, n_all, spurious, los_r, los_a = [], 0, 0, 0, 0, [], [], []
    for i, (b, u) in enumerate(obs.links):
        t0 = time.process_time()
        est = estimate_paths(obs.Y[i], obs.subcarrier_spacing_hz, arr, method=method, noise_var=obs.noise_var[i],
                             strict=False)
        times.append(time.process_time() - t0)
        tp = paths.link(int(b), int(u))
        m = match_paths(est, tp.delay_s % cfg.unambiguous_delay_s, tp.aod[:, 0], tp.aod[:, 1])
        det = np.abs(tp.gain) ** 2 * obs.Y[i].size / obs.noise_var[i] > eta
        rec_det += int(np.sum(m.recovered & det))
        n_det += int(det.sum())
        rec_all += int(m.recovered.sum())
        n_all += len(tp)
        spurious.append(len(est) - int(m.recovered.sum()))
        los = np.flatnonzero(tp.order == 0)
        if len(los) and m.recovered[los[0]]:
            los_r.append(m.range_err_m[los[0]])
            los_a.append(m.angle_err_rad[los[0]])
    return dict(S=obs.Y.shape[-1], t=statistics.median(times), rec_det=rec_det / max(n_det, 1), n_det=n_det,
                rec_all=rec_all / max(n_all, 1), n_all=n_all, spurious=float(np.mean(spurious)),
                los_r=float(np.sqrt(np.mean(np.square(los_r)))) if los_r else np.nan,
                los_a=float(np.rad2deg(np.sqrt(np.mean(np.square(los_a))))) if los_a else np.nan)


def pilot_tensors(every: int, seed: int, ground: str = "keep"):
    """Every ``every``-th link-panel tensor of the pilot-based reproduction's first run (its defaults; ``ground``
    ``"drop"``: without the ground plane, the paper's scene)."""
    from radiomap.channel import array_from_dict
    from radiomap.channel.panels import panel_paths
    from radiomap.pipelines.pilot_based import PilotBasedConfig, prepare

    cfg = PilotBasedConfig(runs=1, drop_objects=("ground",) if ground == "drop" else ())
    setup = prepare(cfg)
    rng = np.random.default_rng(seed)
    ocfg = OFDMConfig(subcarrier_stride=int(cfg.subcarrier_stride))
    Y, nv, arrays = [], [], []
    for b in np.unique(setup.links[:, 0]):
        lk = setup.links[setup.links[:, 0] == b]
        pb = setup.paths.select(setup.paths.bs == b)
        for panel in range(int(cfg.n_panels)):
            obs = synthesise_ofdm(panel_paths(pb, panel, int(cfg.n_panels)), array_from_dict(setup.bs_arrays[b]), ocfg,
                                  rng=rng, links=lk, dtype=np.complex64)
            Y.extend(obs.Y)
            nv.extend(obs.noise_var)
            arrays.extend([dict(setup.bs_arrays[b])] * len(lk))
    n_all = len(Y)
    idx = np.arange(0, n_all, max(1, every))
    return [Y[i].astype(np.complex128) for i in idx], [float(nv[i]) for i in idx], [arrays[i] for i in idx], \
        obs.subcarrier_spacing_hz, int(cfg.max_paths), n_all


_BASELINES: dict = {}  # one import per revision: its package is always named radiomap_base


def import_baseline(rev: str):
    """``radiomap`` of git revision ``rev`` imported as ``radiomap_base`` (its imports are relative)."""
    import importlib
    import subprocess
    import tarfile
    import tempfile

    tmp = Path(tempfile.mkdtemp(prefix="radiomap_base_"))
    tar = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "radiomap"], check=True, capture_output=True).stdout
    tar_path = tmp / "src.tar"
    tar_path.write_bytes(tar)
    with tarfile.open(tar_path) as t:
        t.extractall(tmp, filter="data")
    (tmp / "radiomap").rename(tmp / "radiomap_base")
    sys.path.insert(0, str(tmp))
    return importlib.import_module("radiomap_base.estimation")


def pilot_ab(every: int, seed: int, baseline: str | None, ground: str = "keep") -> None:
    """Time ESPRIT per pilot-based link-panel tensor: current code vs its numpy paths (and a git revision)."""
    import radiomap.estimation as current

    Y, nv, arrays, df, max_paths, n_all = pilot_tensors(every, seed, ground)
    variants = {"current": (current, "1"), "numpy paths": (current, "0")}
    if baseline:
        variants[f"rev {baseline}"] = (_BASELINES.get(baseline) or import_baseline(baseline), "1")
        _BASELINES[baseline] = variants[f"rev {baseline}"][0]
    times = {k: [] for k in variants}
    ests = {k: [] for k in variants}

    def one(name, i):
        mod, jit = variants[name]
        os.environ["RADIOMAP_JIT"] = jit
        t0 = time.process_time()
        e = mod.estimate_paths(Y[i], df, arrays[i], max_paths=max_paths, noise_var=nv[i])
        return time.process_time() - t0, e

    for name in variants:  # warm-up: imports, numba's compiled kernels
        one(name, 0)
    names = list(variants)
    for i in range(len(Y)):
        for name in (names if i % 2 == 0 else names[::-1]):  # alternate the order: the same load for all
            t, e = one(name, i)
            times[name].append(t)
            ests[name].append(e)
    os.environ.pop("RADIOMAP_JIT", None)
    print()
    scene = "ground kept (the default)" if ground == "keep" else "ground dropped (the paper's scene)"
    print(f"pilot-based link-panel tensors, {scene}: {len(Y)} of the {n_all} of one run (every {every}-th), 8x8 "
          f"URA, {Y[0].shape[-1]} subcarriers, max_paths {max_paths}; CPU time per tensor, one thread")
    hdr = f"{'code':<22} {'median ms':>10} {'mean ms':>9} {'ratio (mean)':>13} {'same counts':>12} {'max diff':>10}"
    print(hdr)
    print("-" * len(hdr))
    ref = np.mean(times["current"])
    for name in names:
        same, dmax = 0, 0.0
        for a, b in zip(ests[name], ests["current"]):
            if len(a) == len(b):
                same += 1
                if len(a):
                    dmax = max(dmax, float(np.max(np.abs(a.delay_s - b.delay_s))) * C,
                               float(np.max(np.abs(a.azimuth - b.azimuth))), float(np.max(np.abs(a.elevation - b.elevation))))
        print(f"{name:<22} {1e3 * np.median(times[name]):>10.1f} {1e3 * np.mean(times[name]):>9.1f} "
              f"{np.mean(times[name]) / ref:>12.2f}x {same:>5d}/{len(Y):<6d} {dmax:>10.1e}")
    print("ratio: mean time over the current code's in the same run; same counts: tensors with as many paths as "
          "the current code's; max diff: largest range [m] / angle [rad] difference of those tensors' paths.")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--links", type=int, default=12, help="traced links sampled (seeded)")
    ap.add_argument("--strides", type=int, nargs="*", default=[1, 2, 4, 8], help="none: only the link-panel A/B")
    ap.add_argument("--methods", nargs="+", default=["esprit", "beamspace"])
    ap.add_argument("--paths", default=None, help="paths file instead of tracing scenes/t_junction")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pilot", type=int, default=4, help="every K-th pilot-based link-panel tensor (0 = skip)")
    ap.add_argument("--baseline", default=None, help="git revision to time on the link-panel tensors as well")
    ap.add_argument("--ground", choices=("keep", "drop", "both"), default="keep",
                    help="link-panel tensors with the ground kept (default, the reproduction's default), dropped "
                         "(the paper's scene) or both")
    args = ap.parse_args()
    grounds = ("keep", "drop") if args.ground == "both" else (args.ground,)
    if not args.strides:
        if args.pilot > 0:
            for gr in grounds:
                pilot_ab(args.pilot, args.seed, args.baseline, gr)
        return

    paths, src = t_junction_paths(args.paths)
    all_links = np.unique(np.stack([paths.bs, paths.ue], 1), axis=0)
    rng = np.random.default_rng(args.seed)
    links = all_links[np.sort(rng.choice(len(all_links), min(args.links, len(all_links)), replace=False))]
    n_per = [len(paths.link(int(b), int(u))) for b, u in links]
    print("t_junction defaults: 8x8 URA, 400 MHz, 120 kHz (3333 subcarriers), link-budget noise; one thread")
    print(f"traced links: {len(links)} of {len(all_links)} from {src}, {min(n_per)}..{max(n_per)} paths per link; "
          f"plus one hand-built 50-path link")
    syn = fifty_path_link()
    header = (f"{'set':<10} {'k':>2} {'S':>5} {'range_m':>8} {'method':<10} {'ms/snap':>8} {'ratio':>6} "
              f"{'rec/det':>8} {'rec/all':>8} {'spur':>5} {'LoS cm':>7} {'LoS deg':>8}")
    print(header)
    print("-" * len(header))
    for name, P, lk in (("traced", paths, links), ("50-path", syn, np.array([[0, 0]]))):
        for k in args.strides:
            res = {m: run(P, lk, k, m, args.seed) for m in args.methods}
            base = res.get("beamspace", next(iter(res.values())))["t"]
            for m, r in res.items():
                print(f"{name:<10} {k:>2} {r['S']:>5} {C / (k * 120e3):>8.0f} {m:<10} {r['t'] * 1e3:>8.1f} "
                      f"{r['t'] / base:>6.2f} {100 * r['rec_det']:>7.1f}% {100 * r['rec_all']:>7.1f}% "
                      f"{r['spurious']:>5.1f} {100 * r['los_r']:>7.2f} {r['los_a']:>8.3f}")
            sys.stdout.flush()
    print("ms/snap: median CPU time per snapshot; ratio: vs beamspace in the same row group; rec/det: true paths "
          "recovered (0.3 m, 1 deg) among the detectable ones (n = "
          "coherent SNR above ln(N/0.01)); rec/all: among all true paths; spur: unmatched estimates per link; "
          "LoS cm / deg: RMSE of the matched LoS range / angle. range_m: unambiguous range c/(k df).")
    if args.pilot > 0:
        for gr in grounds:
            pilot_ab(args.pilot, args.seed, args.baseline, gr)


if __name__ == "__main__":
    main()
