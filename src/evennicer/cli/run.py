"""``evennicer run CONFIG [--out DIR] [--force] [--resume]``: NICE-SLAM / EvenNICER-SLAM on a
dataset, writing a run directory (config.yaml, log.txt, traj_est.txt, traj_gt.txt, traj.npz,
summary.json, mesh.ply, ckpt/). ``--viz`` / ``--viz-save FILE.rrd`` stream it into rerun as it
goes (:class:`evennicer.eval.viewer.LiveViewer`). ``--resume`` continues from the last checkpoint
in DIR and gives the same trajectory as an uninterrupted run (same machine, same seed)."""

from __future__ import annotations

import shutil
from pathlib import Path

from .common import add_config_args, add_output_args, emit, load

RUN_FILES = ("config.yaml", "log.txt", "traj_est.txt", "traj_gt.txt", "traj.npz", "summary.json",
             "mesh.ply", "metrics.json", "report.md")  # what a run and its `evennicer eval` write


def configure(p):
    add_config_args(p, config_positional=True)
    p.add_argument("--out", default=None, help="run directory (default: output.dir of the config)")
    p.add_argument("--force", action="store_true", help="overwrite an existing run directory")
    p.add_argument("--resume", action="store_true", help="continue from the last checkpoint in --out")
    p.add_argument("--device", default=None, help="override the config's device (auto, cpu, cuda:N)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--viz", action="store_true", help="stream the run into the rerun viewer as it goes")
    g.add_argument("--viz-save", default=None, metavar="FILE.rrd",
                   help="stream the run into a rerun recording FILE.rrd (no display)")
    add_output_args(p)


def main(args) -> int:
    import dataclasses

    from ..data import open_dataset
    from ..device import select_device
    from ..errors import RunError
    from ..runs import RunDir
    from ..slam.system import run_slam

    if args.force and args.resume:
        raise RunError("--force and --resume exclude each other")
    cfg = load(args, args.config)
    out = Path(args.out) if args.out else Path(cfg.output.dir)
    cfg = dataclasses.replace(cfg, output=dataclasses.replace(cfg.output, dir=str(out)))
    if args.device:
        cfg = dataclasses.replace(cfg, device=args.device)
    viewer = None
    if args.viz or args.viz_save:  # before any work: the install hint, a viewer that cannot start
        from ..eval.viewer import LiveViewer, Sink

        viewer = LiveViewer(Sink(save=args.viz_save), out.name)
    if args.force and out.is_dir():
        for name in RUN_FILES:
            (out / name).unlink(missing_ok=True)
        shutil.rmtree(out / "ckpt", ignore_errors=True)
        shutil.rmtree(out / "plots", ignore_errors=True)
    run_dir = RunDir.create(out, force=args.force, resume=args.resume)
    device = select_device(cfg.device)
    dataset = open_dataset(cfg.camera, cfg.data)
    if cfg.events.enabled:
        from ..events.io import attach_events

        attach_events(dataset, cfg.data.events_path)
    summary = run_slam(cfg, dataset, device, run_dir, resume=args.resume,
                       progress=cfg.output.progress and not args.quiet,
                       on_frame=viewer.on_frame if viewer is not None else None)
    if viewer is not None:
        viewer.finish(out, summary)
    text = (f"{summary['status']}: {summary['frames_processed']}/{summary['frames_total']} frames, "
            f"{summary['seconds']:.1f} s ({summary['seconds_per_frame']:.2f} s/frame) -> {out}")
    emit(args, summary, text)
    return 0
