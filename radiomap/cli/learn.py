"""``radiomap learn dataset|train|eval``: datasets, training and evaluation of the learned range network."""
from __future__ import annotations

import argparse
import json

ORDER = 45


def _data_cfg(args):
    import dataclasses

    from radiomap.config import load_config
    from radiomap.learning import LearnDataConfig

    cfg = load_config(LearnDataConfig, args.config)
    over = {k: v for k, v in (("n_examples", args.n), ("seed", args.seed), ("workers", args.workers),
                              ("snr_db", args.snr_db)) if v is not None}
    if args.trajectory:
        over["sampling"] = "trajectory"
    return dataclasses.replace(cfg, **over)


def _dataset(args: argparse.Namespace) -> int:
    from radiomap.io import check_output_file
    from radiomap.learning import generate_dataset
    from radiomap.pipelines.radio_point_cloud import load_scene

    check_output_file(args.output, [args.scene, args.config])
    cfg = _data_cfg(args)
    ds = generate_dataset(load_scene(args.scene), cfg, progress=not args.quiet)
    ds.save(args.output)
    print(f"{len(ds)} examples ({cfg.sampling}), {ds.rp_mask.sum(1).mean():.1f} RP directions per example, "
          f"CIRs {ds.cir.shape} -> {args.output}")
    return 0


def _train(args: argparse.Namespace) -> int:
    import dataclasses

    from radiomap.config import config_to_dict
    from radiomap.learning import LearnDataset, LearnModelConfig, LearnTrainConfig, train

    mcfg = LearnModelConfig.preset(args.preset) if args.preset else LearnModelConfig()
    tcfg = LearnTrainConfig.preset(args.preset) if args.preset else LearnTrainConfig()
    if args.config:  # the TOML tables override the preset field by field
        import tomllib
        from pathlib import Path

        from radiomap.config import config_from_dict

        try:
            d = tomllib.loads(Path(args.config).read_text())
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
            raise ValueError(f"{args.config}: malformed or unreadable TOML: {' '.join(str(e).split())}") from None
        for sec in ("learn_model", "learn_train"):
            if not isinstance(d.get(sec, {}), dict):
                raise ValueError(f"{args.config}: [{sec}] must be a table; got {type(d[sec]).__name__}")
        mcfg = config_from_dict(LearnModelConfig, {**config_to_dict(mcfg), **d.get("learn_model", {})},
                                f"{args.config} [learn_model]")
        tcfg = config_from_dict(LearnTrainConfig, {**config_to_dict(tcfg), **d.get("learn_train", {})},
                                f"{args.config} [learn_train]")
    if args.epochs:
        tcfg = dataclasses.replace(tcfg, epochs=args.epochs)
    if args.threads is not None:
        tcfg = dataclasses.replace(tcfg, threads=args.threads)
    from radiomap.io import check_output_file

    check_output_file(args.output, [args.data, args.config])
    ds = LearnDataset.load(args.data)
    res = train(ds, mcfg, tcfg, args.output, resume=args.resume, progress=not args.quiet,
                data_info={"learn_data": config_to_dict(ds.config), "n_examples": len(ds)}, device=args.device)
    last = res.history[-1] if res.history else {}
    print(f"trained {len(res.history)} epochs in {res.train_seconds:.0f} s: train loss {last.get('train_loss', float('nan')):.4g}, "
          f"val loss {last.get('val_loss', float('nan')):.4g}, detection threshold {res.valid_threshold_m:.1f} m "
          f"-> {args.output}")
    return 0


def _eval(args: argparse.Namespace) -> int:
    from radiomap.io import jsonable
    from radiomap.learning import LearnDataset, RangeEstimator, evaluate_sequence, range_accuracy

    from radiomap.io import check_output_file

    if len(args.paths) > 2:
        raise ValueError(f"learn eval takes [CHECKPOINT] DATA; got {len(args.paths)} paths: {args.paths}")
    checkpoint, data = (None, args.paths[0]) if len(args.paths) == 1 else args.paths
    if args.output:
        check_output_file(args.output, [p for p in (checkpoint, data) if p])
    if checkpoint is None:
        est = RangeEstimator.pretrained(threads=args.threads or 1, device=args.device)
    else:
        est = RangeEstimator.from_checkpoint(checkpoint, threads=args.threads or 1, device=args.device)
    ds = LearnDataset.load(data)
    r = est(ds.cir)
    prov = est.checkpoint.get("provenance", {})
    out = {"checkpoint": "shipped pretrained model" if checkpoint is None else checkpoint,
           "trained_by": prov.get("command"), "weights_sha256": prov.get("weights_sha256"),
           "ranges": range_accuracy(r, ds)}
    if ds.config.sampling == "trajectory":
        res = evaluate_sequence(r, ds)
        out.update({"ue_rmse_m": res["ue_rmse_m"], "chamfer_first_m": res["chamfer_first_m"],
                    "chamfer_final_m": res["chamfer_final_m"], "icp_heading_rmse_deg": res["icp"]["heading_rmse_deg"],
                    "icp_ue_rmse_m": res["icp"]["ue_rmse_m"]})
    if args.output:
        r.save(args.output)
    print(json.dumps(jsonable(out, drop=("alignment",)), indent=1))
    return 0


def _convert(args: argparse.Namespace) -> int:
    from radiomap.io import check_output_file
    from radiomap.learning.checkpoint import convert_trusted_checkpoint

    if not args.trust_pickle:
        raise ValueError(f"{args.old}: converting unpickles the old file, which runs any code it holds; pass "
                         "--trust-pickle if you made it yourself")
    check_output_file(args.new, [args.old])
    convert_trusted_checkpoint(args.old, args.new)
    print(f"converted {args.old} -> {args.new} (pickle-free checkpoint, checked)")
    return 0


def _device_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"],
                   help="where the network runs: auto = a CUDA GPU when torch sees one, else the CPU; cuda without a "
                        "GPU falls back to the CPU with a warning; on a GPU training uses mixed precision")


def register(sub: argparse._SubParsersAction) -> None:
    from . import FORMATTER

    p = sub.add_parser("learn", help="learned range network: datasets, training, evaluation", formatter_class=FORMATTER,
                       description="Datasets, training and evaluation of the Transformer range network of the radio "
                                   "point cloud paper (radiomap.learning).",
                       epilog="examples:\n"
                              "  radiomap learn dataset scenes/two_buildings -o train.npz -n 24000\n"
                              "  radiomap learn dataset scenes/two_buildings -o eval.npz --trajectory --seed 1000\n"
                              "  radiomap learn train train.npz -o model.pt --preset cpu\n"
                              "  radiomap learn train train.npz -o model.pt --resume --epochs 30\n"
                              "  radiomap learn eval model.pt eval.npz\n"
                              "  radiomap learn eval eval.npz                 # the shipped pretrained model")
    s = p.add_subparsers(dest="learn_command", metavar="ACTION")
    d = s.add_parser("dataset", help="generate a training or trajectory dataset (npz)", formatter_class=FORMATTER,
                     epilog="examples:\n  radiomap learn dataset scenes/two_buildings -o train.npz -n 24000 --workers 2\n"
                            "  radiomap learn dataset scenes/two_buildings -o eval.npz --trajectory\n"
                            "  radiomap learn dataset scenes/two_buildings -o d.npz --config learn.toml  # [learn_data]")
    d.add_argument("scene", help="scene folder (scene.toml); scene scripts are built first with `radiomap scene build`")
    d.add_argument("-o", "--output", required=True, help="dataset file (.npz)")
    d.add_argument("--config", help="TOML file with a [learn_data] table")
    d.add_argument("-n", type=int, default=None, help="number of training examples")
    d.add_argument("--trajectory", action="store_true", help="the scene's own trajectory samples (evaluation set)")
    d.add_argument("--seed", type=int, default=None)
    d.add_argument("--snr-db", type=float, default=None)
    d.add_argument("--workers", type=int, default=None, help="processes")
    d.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=_dataset)
    t = s.add_parser("train", help="train (or resume) the network", formatter_class=FORMATTER,
                     epilog="examples:\n  radiomap learn train train.npz -o model.pt --preset cpu\n"
                            "  radiomap learn train train.npz -o model.pt --config learn.toml  # [learn_model], [learn_train]\n"
                            "  radiomap learn train train.npz -o model.pt --resume")
    t.add_argument("data", help="training dataset (.npz)")
    t.add_argument("-o", "--output", required=True, help="checkpoint file (.pt), written after every epoch")
    t.add_argument("--preset", choices=["cpu", "cpu-mix", "cpu-mix-1m", "cpu-path", "cpu-peaks", "cpu-regress", "paper", "tiny"], help="start from this preset (default: Table I)")
    t.add_argument("--config", help="TOML file with [learn_model] and [learn_train] tables (override the preset)")
    t.add_argument("--epochs", type=int, default=0, help="override the number of epochs")
    t.add_argument("--threads", type=int, default=None, help="torch threads on the CPU (default: the preset's)")
    _device_argument(t)
    t.add_argument("--resume", action="store_true", help="continue from --output if it exists")
    t.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=_train)
    e = s.add_parser("eval", help="range accuracy (and, on a trajectory set, positioning and mapping)",
                     formatter_class=FORMATTER,
                     epilog="examples:\n  radiomap learn eval model.pt eval.npz\n  radiomap learn eval model.pt eval.npz -o ranges.npz\n"
                            "  radiomap learn eval eval.npz --device cuda   # the shipped pretrained model")
    e.add_argument("paths", nargs="+", metavar="PATH",
                   help="[CHECKPOINT] DATA: a checkpoint (.pt; default: the shipped pretrained model) and a dataset "
                        "(.npz)")
    e.add_argument("-o", "--output", help="write the range estimates (.npz)")
    e.add_argument("--threads", type=int, default=None, help="torch threads on the CPU (default 1)")
    _device_argument(e)
    e.set_defaults(func=_eval)
    c = s.add_parser("convert", help="convert an old pickled checkpoint you trust into the pickle-free format",
                     formatter_class=FORMATTER,
                     epilog="examples:\n  radiomap learn convert old.pt model.pt --trust-pickle")
    c.add_argument("old", help="old checkpoint (torch.save pickle): unpickling it runs any code it holds")
    c.add_argument("new", help="new checkpoint file")
    c.add_argument("--trust-pickle", action="store_true", help="required: you made the old file yourself")
    c.set_defaults(func=_convert)
