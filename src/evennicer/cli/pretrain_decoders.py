"""``evennicer pretrain-decoders``: learn shared middle/fine geometry decoders on synthetic rooms.

Auto-decoder training on procedural scenes built in memory (no files), then
optionally a check on held-out scenes: fresh grids fitted with the decoders frozen, pretrained
against random decoders. Writes the weight file read by ``decoders.geometry: pretrained``.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
import time

from ..errors import ConfigError
from .common import add_config_args, add_output_args, emit, finite_float, load, positive_float


def _int_list(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if "-" in part[1:]:
            a, b = part.split("-", 1)
            out.extend(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    return out


def configure(p: argparse.ArgumentParser) -> None:
    add_config_args(p)
    p.add_argument("--out", default="decoders_nice.pt", help="weight file to write (default %(default)s)")
    p.add_argument("--presets", default="room0,room1,room2,office0,office1,office2,office3,office4",
                   help="comma-separated synthetic presets")
    p.add_argument("--seeds", default="1000", help="scene seeds, e.g. 1000,1001 or 1000-1003 "
                   "(keep them apart from the seeds you evaluate on)")
    p.add_argument("--views", type=int, default=10, help="GT depth views per scene")
    p.add_argument("--size", default="80x45", help="render size WxH of the GT views")
    p.add_argument("--iters-middle", type=int, default=1500)
    p.add_argument("--iters-fine", type=int, default=1000)
    p.add_argument("--batch", type=int, default=1024, help="points per scene per iteration")
    p.add_argument("--lr-grid", type=positive_float, default=0.02)
    p.add_argument("--lr-decoder", type=positive_float, default=0.002)
    p.add_argument("--fourier-scale", type=positive_float, default=None,
                   help="scale of the Fourier matrix B (default: decoders.fourier_scale of the config)")
    p.add_argument("--held-out", default="room0:2000,office2:2000",
                   help="PRESET:SEED scenes for the frozen-decoder check ('' = none)")
    p.add_argument("--fit-iters", type=int, default=300, help="grid-fitting iterations of the check")
    p.add_argument("--softness", type=finite_float, default=0.0,
                   help="tau (m) of soft labels sigmoid((z - depth) / tau) near surfaces; 0 = binary")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    add_output_args(p)


def main(args: argparse.Namespace) -> int:
    import torch
    from tqdm import tqdm

    from ..runs import check_output_path
    from ..slam.pretrain import PretrainOptions, options_dict, pretrain, save_weights

    cfg = load(args)
    check_output_path(args.out, folder=False)  # before the training, not after it
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        w, h = (int(x) for x in args.size.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size: expected WxH such as 80x45, got {args.size!r}") from None
    if w < 1 or h < 1:
        raise ConfigError(f"--size: expected a positive WxH such as 80x45, got {args.size!r}")
    try:
        seeds = _int_list(args.seeds)
    except ValueError:
        raise ConfigError(f"--seeds: expected integers such as 1000,1001 or 1000-1003, got "
                          f"{args.seeds!r}") from None
    held = []
    for part in (x.strip() for x in args.held_out.split(",")):
        if not part:
            continue
        name, _, seed = part.partition(":")
        try:
            held.append((name.strip(), int(seed)))
        except ValueError:
            raise ConfigError(f"--held-out: expected PRESET:SEED such as room0:2000, got {part!r}") from None
    presets = [x.strip() for x in args.presets.split(",") if x.strip()]
    from ..data.synth import PRESETS

    bad = [x for x in presets + [p for p, _ in held] if x not in PRESETS]
    if bad:
        raise ConfigError(f"--presets: unknown preset {bad[0]!r} (one of {', '.join(PRESETS)})")
    if not seeds:
        raise ConfigError("--seeds: expected at least one seed")
    overlap = {(p, s) for p, s in held} & {(p, s) for p in presets for s in seeds}
    if overlap:
        raise ConfigError(f"--held-out: {sorted(overlap)[0]} is also a training scene")
    if not 0.0 <= args.softness <= 0.5:
        raise ConfigError(f"--softness: expected metres in [0, 0.5], got {args.softness}")
    for name in ("views", "iters_middle", "iters_fine", "batch"):
        if getattr(args, name) < 1:
            raise ConfigError(f"--{name.replace('_', '-')}: expected a positive number")
    opts = PretrainOptions(presets=presets, seeds=seeds, views=args.views, width=w, height=h,
                           iters_middle=args.iters_middle, iters_fine=args.iters_fine, batch=args.batch,
                           lr_grid=args.lr_grid, lr_decoder=args.lr_decoder, seed=args.seed,
                           softness=args.softness)
    dec_cfg = cfg.decoders
    if args.fourier_scale is not None:
        dec_cfg = dataclasses.replace(dec_cfg, fourier_scale=args.fourier_scale)

    bars: dict[str, tqdm] = {}

    def progress(stage, it, total, loss, acc):
        if args.quiet or args.json:
            return
        if stage not in bars:
            bars[stage] = tqdm(total=total, desc=f"pretrain {stage}", unit="it", leave=True)
        bars[stage].update(1)
        if it % 20 == 0:
            bars[stage].set_postfix(loss=f"{loss:.4f}", acc=f"{acc:.3f}")
        if it == total - 1:
            bars[stage].close()

    dec, report = pretrain(opts, dec_cfg, cfg.grid.c_dim, progress=progress, held_out=held,
                           fit_iters=args.fit_iters)
    meta = {
        "command": "evennicer pretrain-decoders " + " ".join(shlex.quote(a) for a in sys.argv[2:])
        if len(sys.argv) > 1 and sys.argv[1] == "pretrain-decoders" else None,
        "args": {k: v for k, v in vars(args).items() if isinstance(v, (str, int, float, bool, list))},
        "date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
        "options": options_dict(opts),
        "decoders": dataclasses.asdict(dec_cfg),
        "c_dim": cfg.grid.c_dim,
        "torch_threads": torch.get_num_threads(),
        "report": report,
    }
    save_weights(dec, args.out, meta)
    text = (f"wrote {args.out}: {len(report['scenes'])} scenes, {report['samples']} samples, "
            f"middle acc {report['middle']['accuracy']:.3f}, fine acc {report['fine']['accuracy']:.3f}, "
            f"{report['seconds']:.0f} s wall / {report['cpu_seconds']:.0f} s CPU")
    if "held_out" in report:
        ho = report["held_out"]
        text += (f"\nheld-out {', '.join(ho['scenes'])} (grids fitted, decoders frozen): accuracy "
                 f"pretrained {ho['pretrained']['accuracy']:.3f} vs random {ho['random']['accuracy']:.3f}")
    emit(args, {"out": str(args.out), **report}, text)
    return 0
