"""``evennicer train-eventnet``: train the Event-Net U-Net on simulated events.

Example (the shipped weights; see docs/eventnet.md):
  evennicer train-eventnet --data scenes/a scenes/b --val scenes/c --out eventnet.pt \\
      --scale 0.15 --base 16 --heads 2 --steps 3000 --augment --seed 0
"""

from __future__ import annotations

import argparse

from .common import add_output_args, emit, finite_float, nonnegative_float, positive_float


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", nargs="+", required=True, metavar="DIR",
                   help="training scenes (Replica layout; events/event_images.h5 used if present)")
    p.add_argument("--out", required=True, help="weights file to write (a checkpoint goes to OUT.ckpt)")
    p.add_argument("--val", nargs="+", default=[], metavar="DIR", help="held-out scenes for validation")
    p.add_argument("--tau-max", type=int, default=5, help="frame gaps 1..TAU_MAX (default 5)")
    p.add_argument("--scale", type=finite_float, default=0.15,
                   help="event scale: inputs area-mean, targets area-sum down-sampled; 1 = full resolution")
    p.add_argument("--crop", type=int, default=None, help="random square crops of this size (pixels)")
    p.add_argument("--base", type=int, default=16, help="U-Net base width (paper 64)")
    p.add_argument("--heads", type=int, choices=(1, 2), default=2, help="2 = add the 'event exists' head")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--steps", type=int, default=None, help="optimiser steps")
    g.add_argument("--epochs", type=positive_float, default=None, help="epochs over all pairs (default 1)")
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--lr", type=positive_float, default=1e-3,
                   help="Adam learning rate (cosine decay to 0.1x)")
    p.add_argument("--bce-weight", type=nonnegative_float, default=0.1,
                   help="weight of the existence-head BCE")
    p.add_argument("--augment", action="store_true",
                   help="render-like current image (blur, noise, colour shift, point sampling), "
                        "flips, time reversal")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", action="store_true", help="continue from OUT.ckpt")
    p.add_argument("--stop-after", type=int, default=None, metavar="N",
                   help="stop after N steps of this call, keeping OUT.ckpt (continue with --resume)")
    p.add_argument("--ckpt-every", type=int, default=200, help="steps between checkpoints")
    p.add_argument("--val-every", type=int, default=200, help="steps between validations")
    p.add_argument("--val-pairs", type=int, default=256, help="validation pairs (fixed, seeded)")
    p.add_argument("--device", default="cpu", help="auto | cpu | cuda | cuda:N (default cpu)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    add_output_args(p)


def main(args: argparse.Namespace) -> int:
    import torch

    from ..device import select_device
    from ..errors import ConfigError
    from ..events.train import TrainOptions, train

    for name in ("tau_max", "batch", "ckpt_every", "val_every", "val_pairs", "base"):
        v = getattr(args, name)
        if v < 1:
            raise ConfigError(f"--{name.replace('_', '-')}: expected an integer >= 1, got {v}")
    if not 0 < args.scale <= 1:
        raise ConfigError(f"--scale: expected a value in (0, 1], got {args.scale}")
    if args.steps is not None and args.steps < 1:
        raise ConfigError(f"--steps: expected an integer >= 1, got {args.steps}")
    if args.epochs is not None and args.epochs <= 0:
        raise ConfigError(f"--epochs: expected a positive number, got {args.epochs}")
    if args.crop is not None and args.crop < 16:
        raise ConfigError(f"--crop: expected at least 16 pixels, got {args.crop}")
    from ..runs import check_output_path

    check_output_path(args.out, folder=False)  # before any training, not after it
    check_output_path(str(args.out) + ".ckpt", folder=False)
    if args.threads:
        torch.set_num_threads(args.threads)
    dev = select_device(args.device)
    opts = TrainOptions(data=list(args.data), out=args.out, val=list(args.val), tau_max=args.tau_max,
                        scale=args.scale, crop=args.crop, base=args.base, heads=args.heads,
                        steps=args.steps, epochs=args.epochs, batch=args.batch, lr=args.lr,
                        bce_weight=args.bce_weight, augment=args.augment, seed=args.seed,
                        resume=args.resume, stop_after=args.stop_after,
                        ckpt_every=args.ckpt_every, val_every=args.val_every,
                        val_pairs=args.val_pairs, device=str(dev), progress=not (args.quiet or args.json))

    def log(msg: str) -> None:
        if not (args.quiet or args.json):
            print(msg)

    summary = train(opts, log=log)
    if summary["stopped"]:
        emit(args, summary, f"stopped at step {summary['steps']} of {summary['total_steps']}; "
                            f"checkpoint {summary['checkpoint']} (continue with --resume)")
        return 0
    v = summary.get("val")
    text = (f"wrote {summary['out']} ({summary['steps']} steps, {summary['seconds']:.0f} s, "
            f"train MSE {summary['train_mse']:.3f}"
            + (f", val MSE {v['val_unet']:.3f} vs zero {v['val_zero']:.3f}, analytic {v['val_analytic']:.3f}"
               if v else "") + ")")
    emit(args, summary, text)
    return 0
