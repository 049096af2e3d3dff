"""Accuracy of the channel-parameter estimators against the CRLB, and path recovery on t_junction.

Usage::

    python tools/estimation_accuracy.py -o out/estimation            # both figures
    python tools/estimation_accuracy.py -o out/est --trials 10 --skip-recovery

Writes and prints:

1. ``rmse_vs_snr.png``: range, azimuth and elevation RMSE versus SNR (total path power per element over
   the noise variance per tensor entry) for (a) a single path and (b) the LoS path of a t_junction link
   with several paths (traced from scenes/t_junction with radiomap.tracing, or ``--paths FILE``), for
   both estimators, with the signal-level CRLB (:mod:`radiomap.bounds.signal`, all the link's paths in
   the FIM) on the same axes. 8x8 URA, 400 MHz at 120 kHz, every ``--stride``-th subcarrier. The RMSE
   uses the estimate nearest the true path (no gate: outliers count). The table gives RMSE / CRLB.
2. ``recovery_vs_power.png``: t_junction, every link of one run (link-budget noise, the OFDMConfig
   defaults with ``--stride``): the fraction of true paths recovered (an estimate within 0.3 m in range
   and 1 degree in angle, one-to-one) versus the path power, for both estimators.
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from radiomap import Paths  # noqa: E402
from radiomap.channel.arrays import ura  # noqa: E402
from radiomap.bounds import ofdm_crlb  # noqa: E402
from radiomap.channel import OFDMConfig, paths_from_parameters, synthesise_ofdm  # noqa: E402
from radiomap.estimation import estimate_paths  # noqa: E402
from radiomap.estimation.evaluate import fold_front, match_paths  # noqa: E402
from radiomap.io import atomic_path  # noqa: E402

C = 299_792_458.0
METHODS = ("esprit", "beamspace")


def traced_paths(paths_file: str | None) -> Paths:
    if paths_file:
        return Paths.load(paths_file)
    from radiomap import Scene
    from radiomap.tracing import trace

    return trace(Scene.load(ROOT / "scenes" / "t_junction"), max_order=2)


def nearest_errors(est, tau, az, el):
    """Errors (range m, az rad, el rad) of the estimate nearest (normalised) to one true path; NaN if none."""
    if len(est) == 0:
        return np.array([np.nan, np.nan, np.nan])
    d = ((est.delay_s - tau) * C / 0.75) ** 2 + ((est.azimuth - az) / 0.2) ** 2 + ((est.elevation - el) / 0.2) ** 2
    i = int(np.argmin(d))
    return np.array([(est.delay_s[i] - tau) * C, est.azimuth[i] - az, est.elevation[i] - el])


def rmse_curve(link: Paths, target: int, snrs_db, trials: int, stride: int, seed: int):
    arr = ura(8, 8)
    tau = link.delay_s
    az, el = fold_front(link.aod[:, 0]), link.aod[:, 1]
    p = paths_from_parameters(tau, az, el, link.gain)
    power = float(np.sum(np.abs(link.gain) ** 2))
    rm = {m: [] for m in METHODS}
    bound = []
    for snr in snrs_db:
        cfg = OFDMConfig(subcarrier_stride=stride, noise="snr", snr_db=float(snr))
        errs = {m: [] for m in METHODS}
        for t in range(trials):
            obs = synthesise_ofdm(p, arr, cfg, rng=[seed, t, int(round(snr * 10)) + 10_000])
            for m in METHODS:
                e = estimate_paths(obs.Y[0], obs.subcarrier_spacing_hz, arr, method=m, noise_var=obs.noise_var[0])
                errs[m].append(nearest_errors(e, tau[target], az[target], el[target]))
        for m in METHODS:
            a = np.array(errs[m])
            rm[m].append(np.sqrt(np.nanmean(a ** 2, axis=0)))
        nv = power / 10 ** (snr / 10)
        cr = ofdm_crlb(tau, az, el, link.gain, arr, cfg.subcarrier_spacing_hz, nv,
                       subcarrier_indices=cfg.subcarrier_indices)
        bound.append([cr.range_std_m[target], cr.azimuth_std[target], cr.elevation_std[target]])
    return {m: np.array(v) for m, v in rm.items()}, np.array(bound)


def pick_link(paths: Paths) -> Paths:
    """A link with a LoS path and the most paths (ties: the lowest (bs, ue))."""
    links = np.unique(np.stack([paths.bs, paths.ue], 1), axis=0)
    best, n_best = None, -1
    for b, u in links:
        lk = paths.link(int(b), int(u))
        if np.any(lk.order == 0) and len(lk) > n_best:
            best, n_best = lk, len(lk)
    return best


def figure_rmse(out: Path, trials: int, stride: int, seed: int, paths: Paths) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    single = paths_from_parameters([60.0 / C], [0.4], [-0.2], [1e-5])
    link = pick_link(paths)
    los = int(np.flatnonzero(link.order == 0)[0])
    snrs = np.arange(-40, 1, 5.0)
    cases = [("single path", single, 0), (f"t_junction link bs {link.bs[0]} ue {link.ue[0]} ({len(link)} paths): LoS",
                                          link, los)]
    fig, axes = plt.subplots(3, 2, figsize=(11, 10), sharex=True)
    names = [("range RMSE [m]", 1.0), ("azimuth RMSE [deg]", np.rad2deg(1.0)), ("elevation RMSE [deg]", np.rad2deg(1.0))]
    print(f"RMSE / CRLB (std) at each SNR; 8x8 URA, stride {stride} ({len(OFDMConfig(subcarrier_stride=stride).subcarrier_indices)}"
          f" subcarriers), {trials} trials")
    for col, (title, lk, target) in enumerate(cases):
        rm, bound = rmse_curve(lk, target, snrs, trials, stride, seed)
        print(f"\n{title}")
        print(f"{'SNR dB':>7} " + " ".join(f"{m[:6]}:{q:<4}" for m in METHODS for q in ("rng", "az", "el")))
        for i, s in enumerate(snrs):
            print(f"{s:>7.0f} " + " ".join(f"{rm[m][i, k] / bound[i, k]:>11.2f}" for m in METHODS for k in range(3)))
        for row, (lab, sc) in enumerate(names):
            ax = axes[row, col]
            for m, st in zip(METHODS, ("o-", "s--")):
                ax.semilogy(snrs, rm[m][:, row] * sc, st, label=m)
            ax.semilogy(snrs, bound[:, row] * sc, "k-", lw=2, label="CRLB")
            ax.set_ylabel(lab)
            ax.grid(True, which="both", alpha=0.3)
            if row == 0:
                ax.set_title(title, fontsize=9)
            if row == 2:
                ax.set_xlabel("SNR per entry [dB] (total path power / noise variance)")
            ax.legend(fontsize=8)
    fig.suptitle(f"Channel-parameter RMSE vs SNR with the CRLB (8x8 URA, 400 MHz, stride {stride}, {trials} trials)")
    fig.tight_layout()
    with atomic_path(out / "rmse_vs_snr.png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    print(f"wrote {out / 'rmse_vs_snr.png'}")


def figure_recovery(out: Path, stride: int, seed: int, paths: Paths, max_links: int | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from tqdm import tqdm

    arr = ura(8, 8)
    cfg = OFDMConfig(subcarrier_stride=stride)
    links = np.unique(np.stack([paths.bs, paths.ue], 1), axis=0)
    if max_links:
        links = links[:: max(1, len(links) // max_links)][:max_links]
    obs = synthesise_ofdm(paths, arr, cfg, rng=seed, links=links)
    power, rec = [], {m: [] for m in METHODS}
    n_est = {m: 0 for m in METHODS}
    for i, (b, u) in enumerate(tqdm(obs.links, desc="links", unit="link")):
        tp = paths.link(int(b), int(u))
        power.append(tp.power_db)
        for m in METHODS:
            e = estimate_paths(obs.Y[i], obs.subcarrier_spacing_hz, arr, method=m, noise_var=obs.noise_var[i])
            n_est[m] += len(e)
            rec[m].append(match_paths(e, tp.delay_s % cfg.unambiguous_delay_s, tp.aod[:, 0], tp.aod[:, 1]).recovered)
    power = np.concatenate(power)
    edges = np.arange(np.floor(power.min() / 5) * 5, np.ceil(power.max() / 5) * 5 + 5, 5.0)
    centres = 0.5 * (edges[:-1] + edges[1:])
    which = np.clip(np.digitize(power, edges) - 1, 0, len(centres) - 1)
    counts = np.bincount(which, minlength=len(centres))
    print(f"\nt_junction: {len(obs)} links, {len(power)} true paths, stride {stride}, link-budget noise "
          f"(noise variance {np.median(obs.noise_var):.3g})")
    print(f"{'power dB':>9} {'paths':>6} " + " ".join(f"{m:>10}" for m in METHODS))
    frac = {}
    for m in METHODS:
        r = np.concatenate(rec[m]).astype(float)
        frac[m] = np.bincount(which, weights=r, minlength=len(centres)) / np.maximum(counts, 1)
    for j, c in enumerate(centres):
        if counts[j]:
            print(f"{c:>9.1f} {counts[j]:>6d} " + " ".join(f"{100 * frac[m][j]:>9.1f}%" for m in METHODS))
    for m in METHODS:
        r = np.concatenate(rec[m])
        print(f"{m}: {100 * r.mean():.1f}% of all true paths recovered, {n_est[m]} estimates "
              f"({n_est[m] - int(r.sum())} unmatched)")
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ok = counts > 0
    for m, st in zip(METHODS, ("o-", "s--")):
        ax.plot(centres[ok], 100 * frac[m][ok], st, label=m)
    ax2 = ax.twinx()
    ax2.bar(centres[ok], counts[ok], width=4, alpha=0.15, color="gray", label="true paths per bin")
    ax2.set_ylabel("true paths per bin")
    ax.set_xlabel("path power 20 log10 |gain| [dB]")
    ax.set_ylabel("recovered [%] (0.3 m, 1 deg)")
    ax.set_ylim(-2, 102)
    ax.set_zorder(ax2.get_zorder() + 1)
    ax.patch.set_visible(False)
    ax.legend(loc="center left")
    ax.set_title(f"t_junction, {len(obs)} links: true paths recovered vs power (stride {stride})")
    fig.tight_layout()
    with atomic_path(out / "recovery_vs_power.png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    print(f"wrote {out / 'recovery_vs_power.png'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-o", "--output", default="out/estimation", help="folder for the PNGs")
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--stride", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--paths", default=None, help="t_junction paths file (default: trace scenes/t_junction)")
    ap.add_argument("--max-links", type=int, default=None, help="recovery figure: at most this many links")
    ap.add_argument("--skip-rmse", action="store_true")
    ap.add_argument("--skip-recovery", action="store_true")
    args = ap.parse_args()
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    paths = traced_paths(args.paths)
    if not args.skip_rmse:
        figure_rmse(out, args.trials, args.stride, args.seed, paths)
    if not args.skip_recovery:
        figure_recovery(out, args.stride, args.seed, paths, args.max_links)


if __name__ == "__main__":
    main()
