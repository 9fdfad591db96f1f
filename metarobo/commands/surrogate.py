"""``metarobo surrogate generate|train|eval``: the learned trajectory surrogate (docs/surrogate.md)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from metarobo.commands._args import add_cluster_argument
from metarobo.outputs import FORCE_HELP


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("surrogate", help="learned trajectory surrogate: generate data, train, evaluate")
    ssub = p.add_subparsers(dest="surrogate", metavar="STEP")
    ssub.required = True

    g = ssub.add_parser("generate", help="simulate a (shard of a) surrogate dataset; resumes where it stopped")
    g.add_argument("config", help="surrogate config, e.g. experiments/surrogate_multigait.yaml")
    g.add_argument("--out", required=True, help="dataset folder (an existing one of the same config is resumed)")
    g.add_argument("--shard", default=None, help="i/N: simulate only batches k with k %% N == i (default: all)")
    g.add_argument("--compile", action="store_true", help="torch.compile the steps; each new drive frequency changes the steps per output interval"
                                                          " and can compile anew (minutes), so with one frequency per batch the eager default is faster")
    g.add_argument("--force", action="store_true", help=FORCE_HELP)
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    add_cluster_argument(g)
    g.set_defaults(func=run_generate)

    t = ssub.add_parser("train", help="train the surrogate (PyTorch Lightning) on a dataset folder")
    t.add_argument("config", help="surrogate config (its training: section)")
    t.add_argument("--data", required=True, nargs="+", help="dataset folder(s) of 'metarobo surrogate generate' (same scene)")
    t.add_argument("--out", required=True, help="run folder: logs/, tensorboard/, checkpoints/, surrogate.ckpt, train.json")
    t.add_argument("--resume", action="store_true", help="continue from OUT/checkpoints/last.ckpt")
    t.add_argument("--force", action="store_true", help=FORCE_HELP)
    t.add_argument("--max-epochs", type=int, default=None, help="override training.max_epochs")
    t.add_argument("--accelerator", default="cpu", help="Lightning accelerator: cpu, gpu, auto (default %(default)s)")
    t.add_argument("--devices", default="1", help="Lightning devices: processes per node with --strategy ddp (CPU: gloo, GPU: nccl), a count"
                                                  " or 'auto' (default %(default)s); training.batch_size stays the global batch")
    t.add_argument("--strategy", default="auto", help="Lightning strategy, e.g. ddp (default %(default)s)")
    t.add_argument("--num-nodes", type=int, default=1, help="nodes for multi-node DDP: run the same command on each with MASTER_ADDR,"
                                                            " MASTER_PORT and NODE_RANK set (default %(default)s)")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=run_train)

    e = ssub.add_parser("eval", help="held-out error, speed, parity and work-precision plots of a checkpoint")
    e.add_argument("checkpoint", help="surrogate.ckpt (or a Lightning .ckpt) of 'metarobo surrogate train'")
    e.add_argument("--out", required=True, help="output folder: result.json, parity.png, work_precision.png, error_by_distance.png")
    e.add_argument("--config", default=None, help="surrogate config (default: the one the checkpoint was trained with)")
    e.add_argument("--data", default=None, nargs="+", help="dataset folder(s) (default: those the checkpoint was trained on)")
    e.add_argument("--ood", nargs="*", default=[], help="extra dataset folders evaluated whole (e.g. drawn beyond the training ranges)")
    e.add_argument("--sim-batch", type=int, default=8, help="test designs simulated again for the speed comparison (default %(default)s)")
    e.add_argument("--speed-repeats", type=int, default=5, help="alternating simulator/surrogate timings of those designs (default %(default)s)")
    e.add_argument("--reference-periods", type=int, default=0, help="also re-simulate those designs in float64 at the scene config's step for"
                                                                    " this many periods: the dataset's own error (default 0: skip)")
    e.add_argument("--noise-designs", type=int, default=32, help="walker-velocity surrogate: test designs re-simulated at a smaller step and"
                                                                 " alone for the simulator's noise floor (default %(default)s)")
    e.add_argument("--force", action="store_true", help=FORCE_HELP)
    e.set_defaults(func=run_eval)


def run_generate(args: argparse.Namespace) -> int:
    from metarobo.outputs import prepare_out_dir
    from metarobo.surrogate import load_experiment
    from training.dataset import MANIFEST, generate, parse_shard

    exp = load_experiment(args.config)
    shard = parse_shard(args.shard)
    out = Path(args.out)
    if args.force or not (out / MANIFEST).exists():  # a dataset folder without --force is resumed
        prepare_out_dir(out, force=args.force)
    res = generate(exp, out, shard, progress=not args.quiet, log=lambda m: None, compile=args.compile, cluster=args.cluster)
    print(f"shard {shard[0]}/{shard[1]}: simulated {res['simulated']} batches, {res['skipped']} already present;"
          f" {res['samples']} samples in this shard; {res['wall_s']:.1f} s; data in {out}")
    return 0


def run_train(args: argparse.Namespace) -> int:
    from metarobo.outputs import prepare_out_dir, write_json
    from metarobo.surrogate import load_experiment
    from training.surrogate import TrainSettings, export_weights, is_launching_process, monitored_metric, train

    exp = load_experiment(args.config)
    settings = TrainSettings.from_dict(exp.training, max_epochs=args.max_epochs)
    out = Path(args.out)
    resume = args.resume and (out / "checkpoints" / "last.ckpt").exists()
    if not resume and is_launching_process():  # DDP's other processes rerun this command line: the folder is the first one's
        prepare_out_dir(out, force=args.force)
    devices = int(args.devices) if args.devices.isdigit() else args.devices
    module, trainer = train(exp, args.data, out, settings, resume=resume, progress=not args.quiet, accelerator=args.accelerator,
                            devices=devices, strategy=args.strategy, num_nodes=args.num_nodes)
    if trainer.is_global_zero:
        metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
        best = trainer.checkpoint_callback.best_model_path
        from metarobo.surrogate import load_surrogate

        export_weights(load_surrogate(best) if best else module, out / "surrogate.ckpt")
        write_json(out / "train.json", {"epochs": trainer.current_epoch, "best_checkpoint": best, "metrics": metrics,
                                        "settings": settings.__dict__, "n_samples": module.hparams.provenance["n_samples"]})
        name = monitored_metric(module.layout)
        print(f"trained {trainer.current_epoch} epochs; {name} {metrics.get(name, float('nan')):.4g};"
              f" weights in {out / 'surrogate.ckpt'}")
    return 0


def run_eval(args: argparse.Namespace) -> int:
    from metarobo.outputs import prepare_out_dir
    from metarobo.surrogate import load_experiment, load_surrogate
    from training.surrogate_eval import evaluate, evaluate_walker

    module = load_surrogate(args.checkpoint)
    provenance = module.hparams.provenance or {}
    config = args.config or provenance.get("config")
    data = args.data or provenance.get("data_dirs")
    if not config or not data:
        from metarobo.errors import ConfigError

        raise ConfigError("the checkpoint does not record its config and data folder: pass --config and --data")
    exp = load_experiment(config)
    out = prepare_out_dir(args.out, force=args.force)
    if module.layout.outputs:  # a walker-velocity surrogate: scalar errors against the noise floor
        if args.noise_designs < 1:
            from metarobo.errors import ConfigError

            raise ConfigError("--noise-designs must be at least 1")
        res = evaluate_walker(args.checkpoint, exp, data, out, noise_designs=args.noise_designs)
        print(json.dumps({k: res[k] for k in ("n_test", *module.layout.outputs, "noise_floor")}))
        print(f"outputs in {out}")
        return 0
    if args.speed_repeats < 1 or args.reference_periods < 0 or args.reference_periods == 1 or args.sim_batch < 1:
        from metarobo.errors import ConfigError

        raise ConfigError("--sim-batch and --speed-repeats must be at least 1, --reference-periods 0 (skip) or at least 2")
    res = evaluate(args.checkpoint, exp, data, out, sim_batch=args.sim_batch, ood_dirs=tuple(args.ood), speed_repeats=args.speed_repeats,
                   reference_periods=args.reference_periods)
    keys = ("rmse_mm", "rmse_rel", "cost_abs_error_mm", "direction_accuracy", "speedup", "n_test")
    print(json.dumps({**{k: res[k] for k in keys}, "speed_alternating_median": res["speed_alternating"]["ratio_median"],
                      "by_drive": [{k: r[k] for k in ("frequency_hz", "rmse_mm", "rmse_rel")} for r in res["by_drive"]]}))
    print(f"outputs in {out}")
    return 0
