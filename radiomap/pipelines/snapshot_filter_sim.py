"""Simulated counterpart of the snapshot-filter reproduction: a traced indoor scene with known landmarks.

``radiomap reproduce snapshot-filter --simulated --out DIR`` builds an indoor hall with radiomap's scene
builders (outer walls, an interior wall that blocks the BS for part of the walk, two square pillars, a
round pillar and a concave curved wall made of short segments; see :func:`build_indoor_scene`), all 4 m tall with the BS and UE at the
same height (2 m) and no floor or ceiling, so every path is horizontal and the 2D model holds exactly.
The exact image-method tracer (:func:`radiomap.trace`, ``max_order=2``) gives the LoS path (where not
blocked), the single-bounce reflections (whose reflection points are the true landmarks) and the
double-bounce reflections (outliers for the single-bounce model). Channel-parameter estimates are
simulated from them: Gaussian errors (``range_std_m``, ``angle_std_deg``), a random-walk clock bias as
in the Kampusareena evaluation, and Poisson false paths (``clutter_rate`` per step). The pipeline is the
same as on the real data; the map accuracy is measured per step against the true single-bounce
reflection points of that step: GOSPA (c = 1 m, p = 2) and the fraction recovered within 0.5 m.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..datasets.measurements import SlamMeasurements
from ..filters.gmphd import GMPHDConfig
from ..filters.nearest_neighbour import DetectorConfig, NNFilterConfig
from ..render import save_figure
from ..positioning.snapshot import SPEED_OF_LIGHT, SnapshotConfig

__all__ = ["build_indoor_scene", "simulate_measurements", "run_simulated"]

log = logging.getLogger(__name__)
HEIGHT_M = 2.0


def _segments_of_polyline(pts):
    pts = np.asarray(pts, dtype=np.float64)
    return np.stack([pts[:-1], pts[1:]], axis=1)


def build_indoor_scene(frequency_hz: float = 60e9):
    """The indoor hall (20 m x 14 m) with BS and a 0.5-m-spaced UE walk; returns (scene, wall_segments).

    Outer walls (concrete); a short interior wall (y = 7.5, x in [5, 8]) that blocks the BS's LoS for
    UE positions x < 6.2 of the last leg; 1 m square pillars at (17.5, 11.5) and (2, 12), a round
    pillar (radius 0.5 m, 16 facets) at (18, 6.5); a concave curved glass wall cutting the corner at
    (20, 0) (quarter circle of radius 3 m about (17, 3), 12 segments). BS at (10, 12.5), heading -pi/2;
    UE walk (11, 9.5) -> (16, 9) -> (16, 3) -> (2, 3) at 2 m height with a constant heading of 0.3 rad
    (the array held in one orientation, as in the Kampusareena measurements).
    """
    from ..scene import Scene

    sc = Scene("indoor_slam", frequency_hz=frequency_hz,
               description="indoor hall for snapshot + filtering SLAM: walls, pillars, curved wall")
    arc_t = np.linspace(-0.5 * np.pi, 0.0, 13)
    arc_pts = np.column_stack([17.0 + 3.0 * np.cos(arc_t), 3.0 + 3.0 * np.sin(arc_t)])   # (17, 0) .. (20, 3)
    outer = _segments_of_polyline(np.vstack([[[0, 0], [17, 0]], arc_pts[1:-1], [[20, 3], [20, 14], [0, 14], [0, 0]]]))
    outer = outer[np.linalg.norm(outer[:, 1] - outer[:, 0], axis=1) > 0]
    is_arc = np.zeros(len(outer), bool)
    is_arc[1:1 + 12] = True
    interior = np.array([[[5.0, 7.5], [8.0, 7.5]]])
    sc.add_walls("outer_walls", outer[~is_arc], 4.0, material="concrete")
    sc.add_walls("curved_wall", outer[is_arc], 4.0, material="glass")
    sc.add_walls("interior_wall", interior, 4.0, material="concrete")
    sc.add_box("pillar_a", (17.5, 11.5, 2.0), (1.0, 1.0, 4.0), material="concrete")
    sc.add_box("pillar_b", (2.0, 12.0, 2.0), (1.0, 1.0, 4.0), material="concrete")
    sc.add_cylinder("round_pillar", (18.0, 6.5), 0.5, 4.0, material="concrete", segments=16)
    sc.add_base_station((10.0, 12.5, HEIGHT_M), orientation=(-0.5 * np.pi, 0.0, 0.0))
    from ..builders import waypoints_trajectory

    way = np.array([[11.0, 9.5, HEIGHT_M], [16.0, 9.0, HEIGHT_M], [16.0, 3.0, HEIGHT_M], [2.0, 3.0, HEIGHT_M]])
    pos = waypoints_trajectory(way, spacing_m=0.5)
    sc.add_trajectory(pos, headings=np.full(len(pos), 0.3))
    segs = np.concatenate([outer, interior])
    return sc, segs


def simulate_measurements(paths, rng: np.random.Generator, range_std_m: float = 0.05, angle_std_deg: float = 0.5,
                          clutter_rate: float = 0.3, clock_start_m: float = 10.0, clock_step_var_m2: float = 1.0
                          ) -> SlamMeasurements:
    """Channel-parameter estimates from traced paths (one BS, one trajectory).

    Returns a :class:`SlamMeasurements` whose ``is_los`` / ``is_single_bounce`` / ``incidence_points``
    hold the truth (order 0, order 1 and its reflection point); false paths have neither label.
    """
    ue_pos, ue_rot = paths.ue_positions, paths.ue_rotations
    k_n = len(ue_pos)
    heading = np.arctan2(ue_rot[:, 1, 0], ue_rot[:, 0, 0])
    bs_rot = paths.bs_rotations[0]
    bs_pose = np.tile([paths.bs_positions[0, 0], paths.bs_positions[0, 1], np.arctan2(bs_rot[1, 0], bs_rot[0, 0])],
                      (k_n, 1))
    clock = clock_start_m + np.r_[np.cumsum(rng.standard_normal(k_n - 1) * np.sqrt(clock_step_var_m2)), 0.0]
    clock[-1] = clock[-2] if k_n > 1 else clock_start_m
    sel = (paths.bs == 0) & (paths.order >= 0)
    step = paths.ue[sel]
    n = int(sel.sum())
    rng_m = paths.delay_s[sel] * SPEED_OF_LIGHT + clock[step] + rng.normal(0, range_std_m, n)
    sd = np.deg2rad(angle_std_deg)
    aod = paths.aod[sel, 0] + rng.normal(0, sd, n)
    aoa = paths.aoa[sel, 0] + rng.normal(0, sd, n)
    power = 20 * np.log10(np.maximum(np.abs(paths.gain[sel]), 1e-30))
    order = paths.order[sel]
    ip = np.where((order == 1)[:, None], paths.points[sel, 0, :2], np.nan)
    # false paths: Poisson per step, range beyond the LoS distance, uniform angles, weak
    n_c = rng.poisson(clutter_rate, k_n)
    c_step = np.repeat(np.arange(k_n), n_c)
    nc = int(n_c.sum())
    d_los = np.linalg.norm(ue_pos[c_step, :2] - bs_pose[c_step, :2], axis=1)
    c_rng = d_los + rng.uniform(1.0, 15.0, nc) + clock[c_step]
    c_pow = (power.min() if n else -100.0) + rng.uniform(-5.0, 5.0, nc)
    wrap = lambda a: np.mod(a + np.pi, 2 * np.pi) - np.pi  # noqa: E731
    allstep = np.r_[step, c_step]
    order_k = np.argsort(allstep, kind="stable")
    return SlamMeasurements(
        bs_pose, allstep[order_k], np.r_[rng_m, c_rng][order_k],
        wrap(np.r_[aod, rng.uniform(-np.pi, np.pi, nc)])[order_k], wrap(np.r_[aoa, rng.uniform(-np.pi, np.pi, nc)])[order_k],
        np.r_[power, c_pow][order_k],
        ue_state=np.column_stack([ue_pos[:, :2], heading, clock]),
        is_los=np.r_[order == 0, np.zeros(nc, bool)][order_k],
        is_single_bounce=np.r_[order == 1, np.zeros(nc, bool)][order_k],
        incidence_points=np.vstack([ip, np.full((nc, 2), np.nan)])[order_k])


def _fig(path: Path, segs, meas, runs: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    truth = meas.ue_state
    ip = meas.incidence_points[np.all(np.isfinite(meas.incidence_points), axis=1)]
    fig, axes = plt.subplots(1, len(runs), figsize=(7.5 * len(runs), 6))
    for ax, (title, run) in zip(np.atleast_1d(axes), runs.items()):
        for s in segs:
            ax.plot(s[:, 0], s[:, 1], "k-", lw=2)
        for c, r in (((17.5, 11.5), 0.5), ((2.0, 12.0), 0.5)):
            ax.add_patch(plt.Rectangle((c[0] - r, c[1] - r), 2 * r, 2 * r, color="k"))
        ax.add_patch(plt.Circle((18.0, 6.5), 0.5, color="k"))
        ax.plot(ip[:, 0], ip[:, 1], ".", color="0.6", ms=4, label="true single-bounce IPs")
        lm = np.concatenate([np.asarray(x).reshape(-1, 2) for x in run.map_estimates])
        ax.plot(lm[:, 0], lm[:, 1], "r+", ms=6, label="GM-PHD landmarks (all steps)")
        ax.plot(truth[:, 0], truth[:, 1], "b-", lw=2, label="true UE track")
        ax.plot(run.filter_state[:, 0], run.filter_state[:, 1], "kx", ms=6, label="NN filter (RW+C)")
        ax.plot(*meas.bs_pose[0, :2], "bv", ms=11, label="BS")
        e = np.linalg.norm(run.filter_state[:, :2] - truth[:, :2], axis=1)
        ax.set_title(f"{title}: position RMSE {np.sqrt(np.nanmean(e ** 2)):.2f} m", fontsize=10)
        ax.set_xlim(-1, 21)
        ax.set_ylim(-1, 15)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    np.atleast_1d(axes)[0].legend(loc="upper right", fontsize=7)
    fig.suptitle("Simulated indoor hall (traced, max order 2): snapshot + NN + GM-PHD SLAM")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def run_simulated(out: Path, seed: int = 0, beta: float = 0.1, progress: bool = True) -> tuple[dict, str]:
    """Trace, simulate, run the paper's and the extended pipeline; write ``map_simulated.png``.

    Returns the flat results and the Markdown report.
    """
    from .. import trace
    from .snapshot_filter import (SnapshotFilterConfig, SnapshotFilterSLAM, _map_metrics,
                                  _summary)

    scene, segs = build_indoor_scene()
    paths = trace(scene, max_order=2)
    rng = np.random.default_rng(seed)
    meas = simulate_measurements(paths, rng)
    truth = meas.ue_state
    ctrl = np.vstack([np.zeros((1, 2)), np.diff(truth[:, :2], axis=0)])
    los_truth = np.array([meas.is_los[meas.indices(k)].any() for k in range(meas.n_steps)])
    lam = SPEED_OF_LIGHT / scene.frequency_hz
    # LoS test calibrated to free space at the carrier: power = 20 log10(lambda / 4 pi) - 20 log10(d)
    pl = (20 * np.log10(lam / (4 * np.pi)), -2.0, 1.8 ** 2)
    variants = {
        "paper": SnapshotFilterConfig(snapshot=SnapshotConfig(mode="nlos"), detector=DetectorConfig(beta=beta)),
        "extension": SnapshotFilterConfig(snapshot=SnapshotConfig(mode="auto", pathloss_theta=pl),
                                          detector=DetectorConfig(beta=beta, refine=True),
                                          phd=GMPHDConfig(average_covariance=False), map_on_filtered_state=True)}
    res = {"seed": seed, "beta": beta, "n_steps": meas.n_steps, "n_paths": meas.n_paths,
           "los_steps": int(los_truth.sum()), "single_bounce_paths": int(meas.is_single_bounce.sum()),
           "multi_bounce_paths": int(np.sum(paths.order == 2)),
           "false_paths": int(meas.n_paths - np.sum(paths.order >= 0))}
    runs = {}
    for name, cfg in variants.items():
        run = SnapshotFilterSLAM(cfg)(meas, ctrl, progress=progress)
        runs[name] = run
        res.update(_summary(f"{name}_snapshot", run.snapshot_state, truth, los_truth))
        res.update(_summary(f"{name}_filter_rwc", run.filter_state, truth, los_truth))
        cfg_rw = SnapshotFilterConfig(snapshot=cfg.snapshot, detector=cfg.detector, nn=NNFilterConfig.random_walk(),
                                      phd=cfg.phd, map_on_filtered_state=cfg.map_on_filtered_state)
        run_rw = SnapshotFilterSLAM(cfg_rw)(meas, None)
        res.update(_summary(f"{name}_filter_rw", run_rw.filter_state, truth, los_truth))
        for tag, maps in (("phd", run.map_estimates), ("snapshot_landmarks", run.snapshot_landmarks)):
            for k, v in _map_metrics(meas, maps).items():
                res[f"{name}_{tag}_{k}"] = v
        res[f"{name}_cpu_ms_per_step"] = run.cpu_ms_per_step["total"]
    _fig(Path(out) / "map_simulated.png", segs, meas, {"paper configuration": runs["paper"],
                                                       "radiomap extension": runs["extension"]})
    f = lambda v: "n/a" if v is None or not np.isfinite(v) else f"{v:.2f}"  # noqa: E731
    md = ["# Snapshot + filtering SLAM on a simulated indoor hall (traced, known landmarks)", "",
          f"{res['n_steps']} steps ({res['los_steps']} with a LoS path), {res['n_paths']} paths: "
          f"{res['single_bounce_paths']} single-bounce, {res['multi_bounce_paths']} double-bounce (outliers), "
          f"{res['false_paths']} false; errors 0.05 m range, 0.5 deg angles; clock random walk; seed {seed}.", "",
          "| configuration | snapshot pos. [m] | RW pos. [m] | RW+C pos. / head. [deg] / clk [ns] | "
          "map GOSPA [m] | IPs recovered | snapshot-landmark GOSPA [m] / recovered | CPU ms/step |",
          "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name in variants:
        md.append(f"| {name} | {f(res[f'{name}_snapshot_position_rmse_m'])} | {f(res[f'{name}_filter_rw_position_rmse_m'])} | "
                  f"{f(res[f'{name}_filter_rwc_position_rmse_m'])} / {f(res[f'{name}_filter_rwc_heading_rmse_deg'])} / "
                  f"{f(res[f'{name}_filter_rwc_clock_rmse_ns'])} | {f(res[f'{name}_phd_gospa_mean_m'])} | "
                  f"{100 * res[f'{name}_phd_ip_recovered_fraction']:.1f} % | "
                  f"{f(res[f'{name}_snapshot_landmarks_gospa_mean_m'])} / "
                  f"{100 * res[f'{name}_snapshot_landmarks_ip_recovered_fraction']:.1f} % | "
                  f"{f(res[f'{name}_cpu_ms_per_step'])} |")
    md += ["", "Map metrics per step against that step's true single-bounce reflection points (GOSPA c = 1 m, "
           "p = 2; recovered: an estimate within 0.5 m), averaged over the steps. Figure: `map_simulated.png`.", ""]
    return res, "\n".join(md)
