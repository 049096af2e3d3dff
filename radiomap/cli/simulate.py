"""``radiomap simulate``: synthesise observations (OFDM pilot tensors or CIRs) from a paths file.

``--paths`` takes radiomap's own paths npz (``radiomap trace``) or a tracer-neutral path file (CSV or
npz, :mod:`radiomap.tracing.pathfile`, e.g. converted from Sionna RT): its world-frame angles are turned
into the device frames of the file's rotations, or of the scene's devices when the file has none.

Observation file (``obs.npz``, uncompressed, format tag ``radiomap.observations``; ``numpy.load``
reads it without radiomap):

============================  ===============  =====================================================
field                         shape / dtype    meaning
============================  ===============  =====================================================
``kind``                      () str           ``"ofdm"`` or ``"cir"``
``links``                     (L, 2) int64     (bs, ue) of each link (UE sample index)
``noise_var``                 (L,) float64     noise variance per entry of Y / h
``n_paths``                   (L,) int64       paths synthesised per link
``Y`` (ofdm)                  (L, N_z, N_x, S) complex pilot tensor after pilot removal, averaged over the
                                               OFDM symbols (:mod:`radiomap.channel`)
``subcarrier_spacing_hz``     () float64       spacing of Y's subcarriers, ``k df`` (ofdm)
``base_spacing_hz``           () float64       df (ofdm)
``subcarrier_indices``        (S,) int64       used subcarriers (multiples of the stride k) (ofdm)
``h`` (cir)                   (L, M, Z)        multi-antenna CIR per link (cir)
``sampling_rate_hz``          () float64       1/T_s (cir)
``bandwidth_hz``              () float64       B (cir; also the total bandwidth for ofdm)
``arrays_json``               () str           JSON list of the receiving arrays' descriptions
``link_array``                (L,) int64       index into ``arrays_json`` of each link's array
``frequency_hz``              () float64       carrier [Hz] (from the paths file)
``config_json``               () str           the [ofdm] / [cir] configuration used (JSON)
``seed``                      () int64         noise seed
============================  ===============  =====================================================

Angles are not stored: Y and h carry them through the array phases of the receiving side (the BS's
URA for ofdm = uplink, the UE's array for cir).
"""
from __future__ import annotations

import argparse
import json

ORDER = 25


def receiving_arrays(scene, paths, side: str) -> list[dict]:
    """Array description per device index of the receiving side (BS index, or UE sample index)."""
    if side == "bs":
        return [dict(b.array) for b in scene.base_stations]
    traj = paths.ue_trajectory if len(paths.ue_trajectory) else scene.ue_trajectory_index()
    return [dict(scene.trajectories[int(t)].array) for t in traj]


def _simulate(args: argparse.Namespace) -> int:
    import dataclasses

    import numpy as np

    from radiomap import scenes
    from radiomap.channel import CIRConfig, OFDMConfig, synthesise_cir, synthesise_ofdm
    from radiomap.config import config_to_dict, load_config
    from radiomap.io import check_output_file, save_npz

    check_output_file(args.output, [args.paths, args.scene, getattr(args, "config", None)])
    scene = scenes.load(args.scene)
    from radiomap.tracing.pathfile import load_paths

    paths = load_paths(args.paths, devices=scene)  # radiomap's paths npz, or a path file (CSV / npz) of any tracer
    if not np.isfinite(paths.frequency_hz):
        raise ValueError(f"{args.paths}: no carrier frequency (frequency_hz) in the file or the scene; synthesis needs it")
    unknown = ~(np.isfinite(paths.aod).all(axis=1) & np.isfinite(paths.aoa).all(axis=1))
    if unknown.any():
        raise ValueError(f"{args.paths}: {int(unknown.sum())} of {len(paths)} paths have no departure or arrival "
                         f"angles (NaN; first at row {int(np.flatnonzero(unknown)[0])}): synthesis needs both")
    if paths.n_bs and paths.n_bs != len(scene.base_stations):
        raise ValueError(f"{args.paths} was traced with {paths.n_bs} BSs but {args.scene} has "
                         f"{len(scene.base_stations)}; got mismatching files")
    cls = OFDMConfig if args.kind == "ofdm" else CIRConfig
    cfg = load_config(cls, args.config)
    changes = {}
    if args.snr_db is not None:
        changes.update(noise="snr", snr_db=float(args.snr_db))
    if args.noise_free:
        changes["noise"] = "none"
    if args.stride is not None:
        if args.kind != "ofdm":
            raise ValueError(f"--stride applies to --kind ofdm; got --kind {args.kind}")
        changes["subcarrier_stride"] = args.stride
    cfg = dataclasses.replace(cfg, **changes)
    arrays = receiving_arrays(scene, paths, cfg.side)
    dtype = np.complex64 if args.dtype == "complex64" else np.complex128
    rng = np.random.default_rng(args.seed)
    out = {"kind": np.array(args.kind), "frequency_hz": np.float64(paths.frequency_hz),
           "config_json": np.array(json.dumps(config_to_dict(cfg))), "seed": np.int64(args.seed)}
    uniq: list[dict] = []
    for a in arrays:
        if a not in uniq:
            uniq.append(a)
    if args.kind == "ofdm":
        obs = synthesise_ofdm(paths, arrays, cfg, rng, progress=not args.quiet, dtype=dtype)
        out.update(Y=obs.Y, subcarrier_spacing_hz=np.float64(obs.subcarrier_spacing_hz),
                   base_spacing_hz=np.float64(obs.base_spacing_hz), subcarrier_indices=obs.subcarrier_indices,
                   bandwidth_hz=np.float64(cfg.bandwidth_hz))
        data_shape = obs.Y.shape
    else:
        obs = synthesise_cir(paths, arrays, cfg, rng, progress=not args.quiet, dtype=dtype)
        out.update(h=obs.h, sampling_rate_hz=np.float64(obs.sampling_rate_hz), bandwidth_hz=np.float64(obs.bandwidth_hz))
        data_shape = obs.h.shape
    dev = obs.links[:, 0] if cfg.side == "bs" else obs.links[:, 1]
    out.update(links=obs.links, noise_var=obs.noise_var, n_paths=obs.n_paths,
               arrays_json=np.array(json.dumps(uniq)),
               link_array=np.array([uniq.index(arrays[int(d)]) for d in dev], dtype=np.int64))
    save_npz(args.output, "radiomap.observations", out)
    print(f"{len(obs)} links, {int(obs.n_paths.sum())} paths -> {args.kind} {data_shape} {np.dtype(dtype).name}")
    if args.kind == "ofdm":
        print(f"  {len(obs.subcarrier_indices)} of {cfg.n_subcarriers_total} subcarriers (stride {cfg.subcarrier_stride}), "
              f"spacing {obs.subcarrier_spacing_hz / 1e3:g} kHz, unambiguous delay {cfg.unambiguous_delay_s * 1e9:.0f} ns")
    if cfg.noise != "none" and len(obs):
        print(f"  noise ({cfg.noise}): variance {np.median(obs.noise_var):.3g} per entry (median over links)")
    print(f"wrote {args.output}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from . import FORMATTER

    p = sub.add_parser(
        "simulate", help="synthesise OFDM pilot tensors or CIRs from a paths file", formatter_class=FORMATTER,
        description="Synthesise the observations of every link of a paths file: OFDM pilot tensors (N_z, N_x, S) at "
                    "the BS arrays (uplink, --kind ofdm) or multi-antenna CIRs at the UE arrays (--kind cir), with "
                    "noise from the link budget of the config or at a given SNR. Arrays come from the scene. "
                    "File layout: see `pydoc radiomap.cli.simulate`.",
        epilog="examples:\n  radiomap simulate scenes/t_junction --paths tj.npz --kind ofdm --stride 8 -o obs.npz\n"
               "  radiomap simulate scenes/two_buildings --paths tb.npz --kind cir --snr-db 20 -o cir.npz\n"
               "  radiomap config dump ofdm > ofdm.toml; radiomap simulate S --paths p.npz --config ofdm.toml -o o.npz")
    p.add_argument("scene", help="scene (for the arrays): a folder, a Mitsuba .xml file or a shipped name")
    p.add_argument("--paths", required=True, help="paths file from `radiomap trace`, or a path file of another tracer "
                                                  "(.csv / radiomap.pathfile .npz: `pydoc radiomap.tracing.pathfile`)")
    p.add_argument("--kind", choices=("ofdm", "cir"), default="ofdm", help="what to synthesise")
    p.add_argument("-o", "--output", required=True, help="observation file to write (.npz)")
    p.add_argument("--snr-db", type=float, default=None,
                   help="noise at this SNR (total path power per element over the noise per entry) instead of the "
                        "link budget")
    p.add_argument("--noise-free", action="store_true", help="no noise")
    p.add_argument("--stride", type=int, default=None, help="ofdm: keep every k-th subcarrier")
    p.add_argument("--seed", type=int, default=0, help="noise seed")
    p.add_argument("--config", help="TOML file with an [ofdm] or [cir] table")
    p.add_argument("--dtype", choices=("complex64", "complex128"), default="complex64", help="stored dtype")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_simulate)
