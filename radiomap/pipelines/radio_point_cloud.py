"""Radio point cloud positioning and mapping (Cha et al.): reproduce Figs. 2-3 and the 0.4 m / 0.25 m figures.

Pipeline (``radiomap reproduce radio-point-cloud -o DIR [--preset cpu|cpu-mix|cpu-mix-1m|cpu-path|cpu-peaks|cpu-regress|paper]
[--train-geometry two_buildings|randomised] [--checkpoint F | --pretrained] [--device D]``):

1. training set from ``scenes/two_buildings`` (:mod:`radiomap.learning.data`): UE samples
   uniform in x in [-40, 35] m, y in [5, 95] m except the strip |x| < 2 m around the evaluation
   trajectory (the y axis), headings +-90 degrees +- 15 degrees (``--train-geometry randomised``: half of
   them on 16 :func:`randomised_scene` variants, random walls and cylinders); traced with the directional point
   scatterers (36 UE-frame rays, 10 degrees apart); 2x2 CIRs (Z = 400, 245.76 MHz, 100 MHz) at 30 dB;
2. train the range network (:mod:`radiomap.learning`, preset ``cpu`` or ``paper``) or
   load ``--checkpoint``;
3. the 40-step evaluation trajectory (0, 50) -> (0, 10) (its own noise seed); ranges -> UE positions
   by alignment to the known BS with the heading known (eqs. 11-14) -> radio point cloud (eq. 15);
   the same with the heading unknown (ICP against the BS and the map so far, heading RMSE);
4. post-steps beyond the paper, each reported in its own column: the CIR refinement
   (:func:`radiomap.learning.snap.refine_ranges`), the RP snap (joint parametric CIR
   fit of the RP ranges within 3 m of the network's, :func:`~radiomap.learning.snap.snap_rp_ranges`)
   and the snap with an SNR cut chosen on 120 examples of the training run's validation split
   (``--snap-val-examples``; never on the evaluation trajectory); and the CLEAN + beamforming
   baseline on the same CIRs (what the network adds);
5. generalisation: the same model on a scene with a curved (cylindrical) Building 2 and on one with
   both buildings moved (x = -50 m and x = 35 m instead of -45 m and 40 m).

Metrics (:mod:`radiomap.learning.evaluate`): UE RMSE over the 40 steps; Chamfer distance
(:func:`radiomap.metrics.chamfer_distance`: 0.5 x (mean NN distance est -> true + mean NN distance
true -> est), not squared) of the map accumulated up to step t against the reference set = all true
RPs of the 40 evaluation steps (the generated scatterer points, ground truth of eq. 19's M). The paper's eq. 19 as printed is the sum
of the two means (twice ours); ``results.json`` also lists that (``*_sum_m``).

Outputs in DIR: ``results.json``, ``results.md`` (table beside the paper's numbers),
``fig2_errors.png`` (UE error and Chamfer per step; ``*_curved``, ``*_moved`` for the variants), ``fig3_map.png`` (buildings, true and estimated
trajectory, RPs), ``cloud.ply`` (the radio point cloud), ``model.pt`` (unless ``--checkpoint``),
``train.npz`` (training set, reused when its configuration matches).
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import time
from pathlib import Path

import numpy as np

from ..io import jsonable
from ..learning import evaluate_sequence, range_accuracy, validation_split

log = logging.getLogger(__name__)

CLI_NAME = "radio-point-cloud"
CLI_HELP = "radio point cloud paper: learned ranges, BS alignment, point cloud map (Figs. 2-3)"
CLI_EPILOG = ("examples:\n  radiomap reproduce radio-point-cloud -o out/rpc --preset cpu\n"
              "  radiomap reproduce radio-point-cloud -o out/rpc --pretrained        # the shipped model, under a minute\n"
              "  radiomap reproduce radio-point-cloud -o out/rpc --checkpoint out/rpc/model.pt\n"
              "  radiomap reproduce radio-point-cloud -o out/rpc --train-examples 2000 --epochs 2 --no-extras")

PAPER = {"ue_rmse_m": 0.4, "chamfer_final_m": 0.25, "chamfer_first_m": 1.3}


# --------------------------------------------------------------------------- scenes
def load_scene(where: str | Path):
    """A scene folder (``scene.toml``), a Mitsuba XML file, or the name of a shipped one (``two_buildings``)
    (:func:`radiomap.scenes.load`).

    Scene scripts (``build.py``) are Python code: they are never run from a data folder; build the
    folder first with ``radiomap scene build DIR/build.py -o DIR``.
    """
    from .. import scenes

    p = Path(where)
    if p.is_dir() and not (p / "scene.toml").exists() and (p / "build.py").exists():
        raise ValueError(f"{p}: not a scene folder (no scene.toml); {p / 'build.py'} is a scene script (Python "
                         f"code, never run implicitly): build the folder with `radiomap scene build "
                         f"{p / 'build.py'} -o {p}` if you trust it")
    return scenes.load(where)


def variant_scene(base, kind: str):
    """``curved``: Building 2 replaced by a cylinder (radius 20 m, centre (60, 50): its face touches x = 40 at
    y = 50); ``moved``: Building 1 at x = -50 m and Building 2 at x = 35 m (5 m from where they were trained)."""
    sc = base.copy()
    sc.objects = []
    y0, y1, h = 0.0, 110.0, 30.0
    if kind == "curved":
        sc.add_walls("building1", [[[-45.0, y0], [-45.0, y1]]], h, material="concrete")
        sc.add_cylinder("building2", (60.0, 50.0), 20.0, h, material="concrete", segments=64)
    elif kind == "moved":
        sc.add_walls("building1", [[[-50.0, y0], [-50.0, y1]]], h, material="concrete")
        sc.add_walls("building2", [[[35.0, y1], [35.0, y0]]], h, material="concrete")
    else:
        raise ValueError(f"variant must be 'curved' or 'moved'; got {kind!r}")
    sc.name = f"{base.name}_{kind}"
    return sc


TRAIN_GEOMETRIES = ("two_buildings", "randomised")
"""Training geometries of the reproduction (``--train-geometry``): the scene alone, or half the examples on
:func:`randomised_scene` variants of it."""


def randomised_scene(base, rng: np.random.Generator):
    """A random variant of ``two_buildings`` for training (same BS, same trajectory, 30 m concrete buildings).

    Building 1's face at ``x1 ~ U(-56, -38)`` m, Building 2's at ``x2 ~ U(32, 52)`` m; each is, independently with
    probability 0.4, a cylinder (64 facets) of radius ``U(10, 40)`` m whose face touches that x at
    ``y_c ~ U(20, 80)`` m, else a wall over y = 0..110 m. The evaluation variants (:func:`variant_scene`) are
    members of this family with probability zero.

    Returns
    -------
    scene : radiomap.Scene
    x_range_m : (float, float)
        The training box in x [m] that stays 3 m clear of both faces (within two_buildings' [-40, 35]).
    """
    sc = base.copy()
    sc.objects = []
    y0, y1, h = 0.0, 110.0, 30.0
    x1, x2 = float(rng.uniform(-56.0, -38.0)), float(rng.uniform(32.0, 52.0))
    for name, x, side in (("building1", x1, -1.0), ("building2", x2, 1.0)):
        if rng.random() < 0.4:
            r, yc = float(rng.uniform(10.0, 40.0)), float(rng.uniform(20.0, 80.0))
            sc.add_cylinder(name, (x + side * r, yc), r, h, material="concrete", segments=64)
        else:
            seg = [[x, y0], [x, y1]] if side < 0 else [[x, y1], [x, y0]]
            sc.add_walls(name, [seg], h, material="concrete")
    sc.name = f"{base.name}_randomised"
    return sc, (max(-40.0, x1 + 3.0), min(35.0, x2 - 3.0))


def training_dataset(scene, dcfg, geometry: str = "two_buildings", n_scenes: int = 16, random_share: float = 0.5,
                     progress: bool = True):
    """The reproduction's training set: ``dcfg.n_examples`` examples on ``scene`` (``geometry =
    "two_buildings"``), or (``"randomised"``) a ``random_share`` of them spread over ``n_scenes``
    :func:`randomised_scene` variants (geometry seeded by ``[dcfg.seed, 14]``, scene ``i``'s poses and noise
    by ``dcfg.seed + 1 + i``) and the rest on ``scene`` itself (seed ``dcfg.seed``).

    Returns
    -------
    LearnDataset
        Its ``config`` is ``dcfg`` (with the total ``n_examples``).
    """
    from ..learning import concatenate_datasets, generate_dataset
    from ..learning.data import with_config

    if geometry not in TRAIN_GEOMETRIES:
        raise ValueError(f"train geometry must be one of {TRAIN_GEOMETRIES}; got {geometry!r}")
    if geometry == "two_buildings":
        return generate_dataset(scene, dcfg, progress=progress)
    n = int(dcfg.n_examples)
    n_rand = int(round(n * random_share))
    if n - n_rand < 1 or n_rand < n_scenes:
        raise ValueError(f"--train-examples must be at least {n_scenes + 1} for the randomised geometry; got {n}")
    parts = [generate_dataset(scene, with_config(dcfg, n_examples=n - n_rand), progress=progress)]
    rng = np.random.default_rng([int(dcfg.seed), 14])
    per = np.full(n_scenes, n_rand // n_scenes)
    per[: n_rand % n_scenes] += 1
    for i, k in enumerate(per):
        sc, xr = randomised_scene(scene, rng)
        parts.append(generate_dataset(sc, with_config(dcfg, n_examples=int(k), seed=int(dcfg.seed) + 1 + i,
                                                      x_range_m=xr), progress=progress))
    return concatenate_datasets(parts, dcfg)


def _jsonable(d):
    return jsonable(d, drop=("alignment",))


# --------------------------------------------------------------------------- figures
def _building_outlines(scene):
    import shapely

    out = []
    for o in scene.objects:
        xy = o.mesh.vertices[:, :2]
        hull = shapely.MultiPoint([tuple(p) for p in xy]).convex_hull
        if hull.geom_type == "Polygon":
            out.append(np.asarray(hull.exterior.coords))
        else:
            out.append(np.asarray(hull.coords))
    return out


def plot_errors(path: Path, res: dict, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..render import save_figure

    t = np.arange(1, len(res["ue_errors_m"]) + 1)
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    series = [(None, "o-", {}, "learned, heading known"), ("icp", "s--", {"ms": 3}, "learned, heading by ICP"),
              ("refined", "d-", {"ms": 3}, "learned + CIR refinement"),
              ("snapped_cut", "^-", {"ms": 3}, "learned + RP snap + SNR cut"), ("baseline", "x:", {}, "CLEAN baseline")]
    for axis, key in zip(ax, ("ue_errors_m", "chamfer_m")):
        for variant, style, kw, label in series:
            if variant is None or variant in res:
                axis.plot(t, (res if variant is None else res[variant])[key], style, label=label, **kw)
    ax[0].axhline(PAPER["ue_rmse_m"], color="gray", lw=0.8, ls="--", label="paper RMSE 0.4 m")
    ax[0].set(xlabel="time step", ylabel="UE position error [m]", title="UE positioning error")
    ax[0].set_yscale("log")
    ax[0].legend(fontsize=7, loc="upper left")
    ax[1].axhline(PAPER["chamfer_final_m"], color="gray", lw=0.8, ls="--", label="paper final 0.25 m")
    ax[1].set(xlabel="time step", ylabel="Chamfer distance [m]", title="RP map Chamfer distance (map up to t)")
    ax[1].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def plot_map(path: Path, scene, ds, res: dict, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..render import save_figure

    fig, ax = plt.subplots(figsize=(7, 7))
    for i, ol in enumerate(_building_outlines(scene)):
        ax.plot(ol[:, 0], ol[:, 1], "k-", lw=3, label="buildings" if i == 0 else None)
    ref = ds.true_map
    ax.plot(ref[:, 0], ref[:, 1], ".", color="0.6", ms=3, label=f"true RPs ({len(ref)})")
    m = res["alignment"].map_points()
    ax.plot(m[:, 0], m[:, 1], "r.", ms=4, label=f"estimated RPs ({len(m)})")
    ax.plot(ds.ue_positions[:, 0], ds.ue_positions[:, 1], "g-", lw=2, label="true trajectory")
    e = res["alignment"].ue_positions
    ax.plot(e[:, 0], e[:, 1], "b.", ms=5, label="estimated UE")
    ax.plot(*ds.bs_position[:2], "k^", ms=10, label="BS")
    ax.set(xlabel="x [m]", ylabel="y [m]", title=title)
    ax.set_aspect("equal")
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


# --------------------------------------------------------------------------- runner
def _train_or_load(args, scene, out: Path):
    from ..config import config_from_dict, config_to_dict
    from ..learning import (LearnDataConfig, LearnDataset, LearnModelConfig, LearnTrainConfig, RangeEstimator,
                            generate_dataset, load_checkpoint, model_config_from_checkpoint, train)

    device = getattr(args, "device", "auto")
    if getattr(args, "pretrained", False):
        if args.checkpoint or args.resume:
            raise ValueError("--pretrained uses the shipped model; it cannot be combined with --checkpoint or --resume")
        est = RangeEstimator.pretrained(threads=args.threads, device=device)
        log.info("the shipped pretrained model (trained by %r)", est.checkpoint["provenance"].get("command"))
        return est, float(est.checkpoint["train_seconds"]), est.checkpoint.get("data_info", {}), None
    dcfg = LearnDataConfig(n_examples=args.train_examples, seed=args.seed, snr_db=args.snr_db, workers=args.workers)
    ck = Path(args.checkpoint) if args.checkpoint else out / "model.pt"
    if args.checkpoint and ck.exists() and not args.resume:
        if args.preset:
            load_checkpoint(ck, LearnModelConfig.preset(args.preset))  # clear error if it was another config
        ckd = load_checkpoint(ck)
        info = ckd.get("data_info", {})
        log.info("loaded %s (model %s)", ck, model_config_from_checkpoint(ck))
        val = None
        data_file = ck.parent / "train.npz"
        if data_file.exists():  # the validation split of the data it was trained on, for the snap cut
            ds = LearnDataset.load(data_file)
            if len(ds) == int(info.get("n_examples", -1)):
                tc = config_from_dict(LearnTrainConfig, ckd["train_config"], f"{ck} train_config")
                val = (ds, _val_indices(len(ds), tc))
        return (RangeEstimator.from_checkpoint(ck, threads=args.threads, device=device), float(ckd["train_seconds"]),
                info, val)
    preset = args.preset or "cpu"
    mcfg = LearnModelConfig.preset(preset)
    tcfg = train_config(args)
    geometry = getattr(args, "train_geometry", "two_buildings")
    data_file = out / ("train.npz" if geometry == "two_buildings" else f"train_{geometry}.npz")
    ds = None
    if data_file.exists():
        ds = LearnDataset.load(data_file)
        if config_to_dict(dataclasses.replace(ds.config, workers=dcfg.workers)) != config_to_dict(dcfg):
            ds = None
    if ds is None:
        ds = training_dataset(scene, dcfg, geometry, progress=args.progress)
        ds.save(data_file)
    info = {"learn_data": config_to_dict(dcfg), "n_examples": len(ds), "train_geometry": geometry}
    res = train(ds, mcfg, tcfg, ck, resume=args.resume, progress=args.progress, data_info=info, device=device)
    return (RangeEstimator.from_result(res, threads=args.threads, device=device), res.train_seconds,
            info, (ds, _val_indices(len(ds), tcfg)))


def train_config(args):
    """The :class:`~radiomap.learning.LearnTrainConfig` of the command's preset (default ``cpu``) with its
    overrides: ``threads``, and where given ``epochs``, ``max_train_seconds``, ``batch_size`` and ``lr`` (0 or
    absent: the preset's; out-of-range values raise the configuration's ``ValueError``)."""
    from ..learning import LearnTrainConfig

    over = {"threads": args.threads}
    if getattr(args, "epochs", 0):
        over["epochs"] = args.epochs
    if getattr(args, "max_train_seconds", None) is not None:
        over["max_seconds"] = args.max_train_seconds
    if getattr(args, "batch_size", 0):
        over["batch_size"] = args.batch_size
    if getattr(args, "lr", 0.0):
        over["lr"] = args.lr
    return LearnTrainConfig.preset(args.preset or "cpu", **over)


def trajectory_config(data_info: dict, seed: int = 0, snr_db: float = 30.0):
    """The evaluation trajectory's :class:`~radiomap.learning.LearnDataConfig`: the scene's 40 steps with noise
    seed ``seed + 1000``, and the SNR, RP cross section and UE array of the training data (``data_info``'s
    ``learn_data``, as stored in a checkpoint; ``snr_db`` and the defaults when absent)."""
    from ..learning import LearnDataConfig

    dd = data_info.get("learn_data", {})
    return LearnDataConfig(sampling="trajectory", seed=seed + 1000, snr_db=float(dd.get("snr_db", snr_db)), workers=1,
                           scatter_rcs_m2=float(dd.get("scatter_rcs_m2", 1000.0)),
                           ue_array=dict(dd.get("ue_array", {"kind": "ue2x2", "spacing_wl": 0.25})))


def network_figures(res: dict) -> dict:
    """The figures recorded in a checkpoint's ``evaluation`` from one scene's results (:func:`run`'s per-scene
    dict): the network alone with the heading known and by ICP, and the CLEAN baseline."""
    f = {k: float(res[k]) for k in ("ue_rmse_m", "chamfer_first_m", "chamfer_final_m")}
    f["rp_range_mae_m"] = float(res["ranges"]["rp_range_mae_m"])
    if "icp" in res:
        f.update({f"icp_{k}": float(res["icp"][k]) for k in ("ue_rmse_m", "chamfer_final_m", "heading_rmse_deg")})
    if "baseline" in res:
        f.update({f"baseline_{k}": float(res["baseline"][k]) for k in ("ue_rmse_m", "chamfer_final_m")})
    return f


def _val_indices(n: int, tcfg) -> np.ndarray:
    """The validation split :func:`radiomap.learning.train` held out, sorted."""
    return np.sort(validation_split(n, tcfg)[0])


def choose_snap_cut(est, val, n_max: int, snap_cfg) -> tuple[float, dict]:
    """SNR cut of the snap post-step chosen on (at most ``n_max`` of) the validation split, never the
    evaluation trajectory; the default of ``snap_cfg`` when no validation data is at hand."""
    from ..learning import choose_snr_cut, snap_rp_ranges

    if val is None or len(val[1]) == 0 or n_max <= 0:
        return float(snap_cfg.min_snr_db), {"source": "default (no validation data)"}
    ds, idx = val
    v = ds.subset(idx[:n_max])
    r = est(v.cir)
    sr = snap_rp_ranges(r, v.cir, v.config.ue_array, dataclasses.replace(snap_cfg, min_snr_db=float("-inf")))
    cut, table = choose_snr_cut(sr, v.rp_range_m, v.rp_mask)
    table.update({"source": f"validation split ({len(v)} examples)", "cut_db": cut})
    return cut, table


def run(args) -> dict:
    """Run the reproduction (see the module docstring); returns the results dict written to results.json."""
    import torch

    from ..learning import (CleanConfig, CleanEstimator, RangeEstimates, RefineConfig, SnapConfig,
                            generate_dataset, refine_ranges, snap_rp_ranges)
    from ..positioning.alignment import AlignConfig

    t0 = time.perf_counter()
    torch.set_num_threads(max(1, args.threads))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scene = load_scene(args.scene)
    est, train_seconds, info, val = _train_or_load(args, scene, out)
    ecfg = trajectory_config(info, args.seed, args.snr_db)
    acfg = AlignConfig()
    snap_cfg = SnapConfig()
    cut, cut_table = choose_snap_cut(est, val, args.snap_val_examples, snap_cfg)
    snap_cfg = dataclasses.replace(snap_cfg, min_snr_db=cut)
    log.info("snap SNR cut %.1f dB (%s)", cut, cut_table.get("source"))
    baseline = CleanEstimator(ecfg.ue_array, CleanConfig())
    scenes = {"two_buildings": scene}
    if not args.no_extras:
        scenes["curved"] = variant_scene(scene, "curved")
        scenes["moved"] = variant_scene(scene, "moved")
    results: dict = {"preset": "pretrained" if getattr(args, "pretrained", False) else (args.preset or "cpu"),
                     "device": str(est.device), "train_seconds": train_seconds, "scenes": {},
                     "snap": {"config": dataclasses.asdict(snap_cfg), "cut": cut_table}}
    for name, sc in scenes.items():
        ds = generate_dataset(sc, ecfg, progress=False)
        r = est(ds.cir)
        res = evaluate_sequence(r, ds, acfg)
        res["ranges"] = range_accuracy(r, ds)
        rr = refine_ranges(r, ds.cir, ecfg.ue_array, RefineConfig())
        res["refined"] = evaluate_sequence(rr, ds, acfg)
        res["refined"]["ranges"] = range_accuracy(rr, ds)
        snap0 = snap_rp_ranges(r, ds.cir, ecfg.ue_array, dataclasses.replace(snap_cfg, min_snr_db=float("-inf")))
        res["snapped"] = evaluate_sequence(snap0.estimates, ds, acfg)
        res["snapped"]["ranges"] = range_accuracy(snap0.estimates, ds)
        sc_est = snap0.estimates
        sc_est = type(sc_est)(sc_est.bs_range_m, sc_est.rp_range_m, sc_est.bs_valid,
                              sc_est.rp_valid & (snap0.rp_snr_db >= cut), sc_est.directions_rad, sc_est.threshold_m)
        res["snapped_cut"] = evaluate_sequence(sc_est, ds, acfg)
        res["snapped_cut"]["ranges"] = range_accuracy(sc_est, ds)
        rb = baseline(ds.cir)
        res["baseline"] = evaluate_sequence(rb, ds, acfg, with_icp=False)
        res["baseline"]["ranges"] = range_accuracy(rb, ds)
        res["reference_points"] = int(len(ds.true_map))
        ora = evaluate_sequence(RangeEstimates.from_ranges(ds.bs_range_m, ds.rp_range_m, 0.5), ds, acfg, with_icp=False)
        res["oracle"] = {k: ora[k] for k in ("ue_rmse_m", "chamfer_first_m", "chamfer_final_m")}
        tag = "" if name == "two_buildings" else f"_{name}"
        plot_errors(out / f"fig2_errors{tag}.png", res, f"Radio point cloud: {name} (preset {results['preset']})")
        plot_map(out / f"fig3_map{tag}.png", sc, ds, res, f"UE positioning and radio point cloud: {name}")
        res["alignment"].cloud(np.arange(len(ds), dtype=float)).save(out / f"cloud{tag}.ply")
        results["scenes"][name] = _jsonable(res)
    main = results["scenes"]["two_buildings"]
    results.update({"ue_rmse_m": main["ue_rmse_m"], "chamfer_first_m": main["chamfer_first_m"],
                    "chamfer_final_m": main["chamfer_final_m"], "heading_rmse_deg": main["icp"]["heading_rmse_deg"],
                    "refined_ue_rmse_m": main["refined"]["ue_rmse_m"],
                    "refined_chamfer_final_m": main["refined"]["chamfer_final_m"],
                    "snapped_ue_rmse_m": main["snapped"]["ue_rmse_m"],
                    "snapped_chamfer_first_m": main["snapped"]["chamfer_first_m"],
                    "snapped_chamfer_final_m": main["snapped"]["chamfer_final_m"],
                    "snapped_cut_ue_rmse_m": main["snapped_cut"]["ue_rmse_m"],
                    "snapped_cut_chamfer_first_m": main["snapped_cut"]["chamfer_first_m"],
                    "snapped_cut_chamfer_final_m": main["snapped_cut"]["chamfer_final_m"],
                    "chamfer_final_filtered_m": main.get("chamfer_final_filtered_m"),
                    "baseline_ue_rmse_m": main["baseline"]["ue_rmse_m"],
                    "baseline_chamfer_final_m": main["baseline"]["chamfer_final_m"],
                    "seconds": time.perf_counter() - t0, "paper": PAPER,
                    "chamfer_reference": "all true RPs (generated scatterer points) of the 40 evaluation steps; "
                                         "chamfer = 0.5 x (mean NN est->true + mean NN true->est); *_sum_m = eq. 19 "
                                         "as printed (the sum)"})
    from ..io import atomic_write_bytes, strict_json_bytes

    trained_here = out / "model.pt"
    if not getattr(args, "pretrained", False) and not args.checkpoint and trained_here.exists():
        from ..learning import record_evaluation

        record_evaluation(trained_here, {"trajectory": "two_buildings, 40 steps, noise seed "
                                                       f"{ecfg.seed}, network alone (no post-step)",
                                         **{name: network_figures(r) for name, r in results["scenes"].items()}})
    atomic_write_bytes(out / "results.json", strict_json_bytes(results, indent=1))
    atomic_write_bytes(out / "results.md", results_markdown(results).encode())
    return results


def _f(x, nd=2) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{nd}f}"


def results_markdown(r: dict) -> str:
    """The reproduction table (Markdown)."""
    m = r["scenes"]["two_buildings"]
    lines = [f"# Radio point cloud positioning and mapping (preset `{r['preset']}`)", "",
             f"Training time {r['train_seconds']:.0f} s; whole run {r['seconds']:.0f} s.", "",
             "Columns: the network alone (the paper's method; heading known or by ICP); + CIR refinement (LoS "
             "delay, RPs matched to CLEAN paths); + RP snap (joint parametric CIR fit of the RP ranges around the "
             "network's); + snap + SNR cut (snapped bins below an SNR cut chosen on the validation split, "
             f"{_f(r.get('snap', {}).get('config', {}).get('min_snr_db'), 1)} dB, dropped); the CLEAN baseline.", "",
             "| metric | paper | learned (heading known) | learned (heading by ICP) | learned + CIR refinement "
             "| refined, heading by ICP | learned + RP snap | learned + snap + SNR cut | snap + cut, heading by ICP "
             "| CLEAN baseline |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    cols = [m, m["icp"], m["refined"], m["refined"]["icp"], m["snapped"], m["snapped_cut"], m["snapped_cut"]["icp"],
            m["baseline"]]

    def row(label: str, paper: str, key: str, nd: int = 2, sub: str | None = None) -> str:
        vals = []
        for c in cols:
            v = (c.get(sub) or {}).get(key) if sub else c.get(key)
            vals.append(_f(v, nd) if v is not None else "")
        return f"| {label} | {paper} | " + " | ".join(vals) + " |"

    lines += [row("UE RMSE over 40 steps [m]", "0.4", "ue_rmse_m"),
              row("Chamfer after step 1 [m]", "about 1.3", "chamfer_first_m"),
              row("Chamfer after step 40 [m]", "0.25", "chamfer_final_m"),
              row("Chamfer after step 40, eq. 19 as printed (sum) [m]", "", "chamfer_final_sum_m"),
              row("Chamfer after step 40, statistical outlier removal [m]", "", "chamfer_final_filtered_m"),
              row("heading RMSE, steps 2-40 [deg] (ICP columns)", "", "heading_rmse_deg"),
              row("map points (reference " + str(m["reference_points"]) + ")", "", "n_points", 0),
              row("RP range MAE on detected bins [m]", "", "rp_range_mae_m", 2, "ranges"),
              row("RP bins detected (true bins: the reference count)", "", "rp_detected", 0, "ranges"),
              row("RP false alarms (bins)", "", "rp_false_alarms", 0, "ranges"),
              row("BS range MAE [m]", "", "bs_range_mae_m", 2, "ranges"), ""]
    extra = [k for k in r["scenes"] if k != "two_buildings"]
    if extra:
        lines += ["Generalisation (same model, scenes it was not trained on; heading known):", "",
                  "| scene | UE RMSE [m] | Chamfer first [m] | Chamfer final [m] | refined UE RMSE [m] | "
                  "refined Chamfer final [m] | snap + cut UE RMSE [m] | snap + cut Chamfer final [m] | "
                  "baseline UE RMSE [m] | baseline Chamfer final [m] |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for k in extra:
            s = r["scenes"][k]
            lines.append(f"| {k} | {_f(s['ue_rmse_m'])} | {_f(s['chamfer_first_m'])} | {_f(s['chamfer_final_m'])} | "
                         f"{_f(s['refined']['ue_rmse_m'])} | {_f(s['refined']['chamfer_final_m'])} | "
                         f"{_f(s['snapped_cut']['ue_rmse_m'])} | {_f(s['snapped_cut']['chamfer_final_m'])} | "
                         f"{_f(s['baseline']['ue_rmse_m'])} | {_f(s['baseline']['chamfer_final_m'])} |")
        lines.append("")
    o = m.get("oracle")
    if o:
        lines += [f"With the true ranges (labels) in place of the network the same alignment gives UE RMSE "
                  f"{_f(o['ue_rmse_m'], 3)} m and Chamfer {_f(o['chamfer_first_m'])} m after step 1, "
                  f"{_f(o['chamfer_final_m'], 3)} m after step 40 (the paper's curve starts at about 1.3 m).", ""]
    lines += ["Chamfer reference set: " + r["chamfer_reference"] + ".", ""]
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--output", "--out", dest="out", metavar="DIR", required=True, help="output folder")
    p.add_argument("--preset", choices=["cpu", "cpu-mix", "cpu-mix-1m", "cpu-path", "cpu-peaks", "cpu-regress", "paper"], default=None,
                   help="model and training preset (default cpu; with --checkpoint the checkpoint's own)")
    p.add_argument("--checkpoint", help="load this checkpoint if it exists, else train and save it here")
    p.add_argument("--pretrained", action="store_true",
                   help="evaluate the model shipped with radiomap (no training; the snap SNR cut takes its default)")
    p.add_argument("--resume", action="store_true", help="continue training from --checkpoint (or DIR/model.pt)")
    p.add_argument("--scene", default="two_buildings", help="scene folder or name under scenes/")
    p.add_argument("--train-examples", type=int, default=48000, help="training samples (the cpu preset: 48000)")
    p.add_argument("--train-geometry", choices=list(TRAIN_GEOMETRIES), default="two_buildings",
                   help="training scenes: the scene alone, or half the examples on 16 random variants of it (walls "
                        "and cylinders at random positions; see randomised_scene)")
    p.add_argument("--epochs", type=int, default=0, help="override the preset's epochs (0 = preset)")
    p.add_argument("--max-train-seconds", type=float, default=None, help="override the preset's time limit")
    p.add_argument("--batch-size", type=int, default=0, help="override the preset's batch size (0 = preset)")
    p.add_argument("--lr", type=float, default=0.0, help="override the preset's peak learning rate (0 = preset)")
    p.add_argument("--snr-db", type=float, default=30.0, help="CIR SNR [dB]")
    p.add_argument("--seed", type=int, default=0, help="data seed (evaluation noise uses seed + 1000)")
    p.add_argument("--threads", type=int, default=2, help="torch threads on the CPU (the cpu preset was timed with 2)")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"],
                   help="where the network trains and runs (auto: a CUDA GPU when torch sees one; cuda without one "
                        "falls back to the CPU with a warning)")
    p.add_argument("--workers", type=int, default=2, help="dataset generation processes")
    p.add_argument("--snap-val-examples", type=int, default=120,
                   help="validation examples used to choose the snap SNR cut (0 = the SnapConfig default)")
    p.add_argument("--no-extras", action="store_true", help="skip the curved / moved generalisation scenes")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bars")


def run_cli(args: argparse.Namespace) -> int:
    r = run(args)
    print(results_markdown(r))
    print(f"wrote {Path(args.out) / 'results.json'}")
    return 0
