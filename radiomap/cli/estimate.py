"""``radiomap estimate``: channel-parameter estimation on every link of an observation file.

Input: an ``obs.npz`` of ``--kind ofdm`` from ``radiomap simulate`` (layout in
:mod:`radiomap.cli.simulate`). Output (``estimates.npz``, format tag ``radiomap.path_estimates``,
:meth:`radiomap.estimation.PathEstimates.save`): one row per estimated path, all links concatenated,
sorted by (bs, ue, decreasing power):

=================  ===============  ==============================================================
field              shape / dtype    meaning
=================  ===============  ==============================================================
``delay_s``        (K,) float64     delay [s] in [0, 1 / subcarrier_spacing_hz)
``azimuth``        (K,) float64     [rad] in the receiving array's frame (BS frame when not turned)
``elevation``      (K,) float64     [rad] in the same frame
``gain``           (K,) complex128  least-squares amplitude
``bs``, ``ue``     (K,) int64       link of the path
``noise_var``      () float64       median noise variance used
=================  ===============  ==============================================================
"""
from __future__ import annotations

import argparse
import json

ORDER = 26


def _estimate(args: argparse.Namespace) -> int:
    import dataclasses
    import time

    from tqdm import tqdm

    from radiomap.channel.arrays import array_from_dict
    from radiomap.config import load_config
    from radiomap.estimation import BeamspaceConfig, EspritConfig, PathEstimates, estimate_paths
    from radiomap.io import check_output_file

    check_output_file(args.output, [args.observations, getattr(args, "config", None)])
    from radiomap.io import load_npz

    d = load_npz(args.observations, "radiomap.observations", required=("kind", "links", "noise_var"))
    if str(d["kind"]) != "ofdm":
        raise ValueError(f"{args.observations}: estimation needs OFDM pilot tensors (--kind ofdm); got kind {str(d['kind'])!r}")
    for k in ("Y", "subcarrier_spacing_hz", "arrays_json", "link_array"):
        if k not in d:
            raise ValueError(f"{args.observations}: missing field {k!r}")
    Y = d["Y"]
    links = d["links"]
    arrays = [array_from_dict(a) for a in json.loads(str(d["arrays_json"]))]
    cls = EspritConfig if args.method == "esprit" else BeamspaceConfig
    cfg = load_config(cls, args.config)
    if args.max_paths is not None:
        cfg = dataclasses.replace(cfg, max_paths=args.max_paths)
    df = float(d["subcarrier_spacing_hz"])
    out = []
    t0 = time.perf_counter()
    for i in tqdm(range(len(links)), desc=f"{args.method} links", unit="link", disable=args.quiet):
        nv = None if args.unknown_noise else float(d["noise_var"][i])
        if nv is not None and nv <= 0:
            nv = None  # noise-free file: let the estimator find the floor
        e = estimate_paths(Y[i], df, arrays[int(d["link_array"][i])], method=args.method, noise_var=nv, config=cfg,
                           strict=False)
        out.append(e.with_link(int(links[i, 0]), int(links[i, 1])))
    dt = time.perf_counter() - t0
    est = PathEstimates.concatenate(out).sorted() if out else PathEstimates()
    est.save(args.output)
    print(f"{len(links)} links -> {len(est)} paths ({args.method}), {dt / max(len(links), 1) * 1e3:.1f} ms per link")
    print(f"wrote {args.output}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from . import FORMATTER

    p = sub.add_parser(
        "estimate", help="estimate path delays, angles, gains from OFDM observations", formatter_class=FORMATTER,
        description="Run a channel-parameter estimator on every link of an observation file: the pilot-based paper's "
                    "tensor ESPRIT (spatial augmentation + CPD, --method esprit) or the beamspace SIC reference "
                    "(--method beamspace). File layout: see `pydoc radiomap.cli.estimate`.",
        epilog="examples:\n  radiomap estimate obs.npz -o est.npz\n"
               "  radiomap estimate obs.npz -o est_bs.npz --method beamspace --max-paths 20\n"
               "  radiomap config dump esprit > e.toml; radiomap estimate obs.npz -o est.npz --config e.toml")
    p.add_argument("observations", help="observation file from `radiomap simulate --kind ofdm`")
    p.add_argument("-o", "--output", required=True, help="estimates file to write (.npz)")
    p.add_argument("--method", choices=("esprit", "beamspace"), default="esprit", help="estimator")
    p.add_argument("--max-paths", type=int, default=None, help="most paths per link (default: the config's, 50)")
    p.add_argument("--config", help="TOML file with an [esprit] or [beamspace] table")
    p.add_argument("--unknown-noise", action="store_true", help="estimate the noise level instead of using the file's")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_estimate)
