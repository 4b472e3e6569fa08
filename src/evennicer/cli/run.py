"""``evennicer run CONFIG [--out DIR] [--force] [--resume]``: NICE-SLAM / EvenNICER-SLAM on a
dataset, writing a run directory (config.yaml, log.txt, traj_est.txt, traj_gt.txt, traj.npz,
summary.json, mesh.ply, ckpt/). ``--viz`` / ``--viz-save FILE.rrd`` stream it into rerun as it
goes (:class:`evennicer.eval.viewer.LiveViewer`). ``--resume`` continues from the last checkpoint
in DIR and gives the same trajectory as an uninterrupted run (same machine, same seed)."""

from __future__ import annotations

from pathlib import Path

from .common import add_config_args, add_output_args, emit, load

EXIT_CODES = ("exit codes: 0 completed; 1 tracking lost or failed (summary.json's status and "
              "fail_reason say why); 2 bad input (config, dataset, events, output path: one line "
              "on stderr, nothing left behind that blocks the corrected rerun)")


def configure(p):
    p.epilog = EXIT_CODES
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

    from ..config.loader import inherit_chain
    from ..data import open_dataset
    from ..data.validate import validate_dataset
    from ..device import select_device
    from ..errors import RunError
    from ..runs import RunDir, check_output_path
    from ..slam.system import run_slam

    if args.force and args.resume:
        raise RunError("--force and --resume exclude each other")
    cfg = load(args, args.config)
    out = Path(args.out) if args.out else Path(cfg.output.dir)
    cfg = dataclasses.replace(cfg, output=dataclasses.replace(cfg.output, dir=str(out)))
    if args.device:
        cfg = dataclasses.replace(cfg, device=args.device)
    # everything is checked before the run directory is made: a failed start leaves nothing
    RunDir.check(out, force=args.force, resume=args.resume)
    if args.viz_save:
        check_output_path(args.viz_save, folder=False)
    device = select_device(cfg.device)
    if cfg.decoders.geometry == "nice":  # NICE-SLAM's weights: the file a Replica preset meets first
        from ..slam.model import nice_weight_files

        nice_weight_files(cfg.decoders, cfg.grid.use_coarse)
    dataset = open_dataset(cfg.camera, cfg.data)
    notes = validate_dataset(dataset)
    if cfg.events.enabled:
        from ..events.attach import attach_events, check_event_source

        attach_events(dataset, cfg.data.events_path, topic=cfg.data.events_topic,
                      rig=cfg.event_camera, rgbd_every=cfg.events.rgbd_every)
        notes += check_event_source(dataset)
    dataset.notes = notes
    viewer = None
    if args.viz or args.viz_save:  # before any work: the install hint, a viewer that cannot start
        from ..eval.viewer import LiveViewer, Sink

        viewer = LiveViewer(Sink(save=args.viz_save), out.name)
    run_dir = RunDir.create(out, force=args.force, resume=args.resume)
    try:
        summary = run_slam(cfg, dataset, device, run_dir, resume=args.resume,
                           progress=cfg.output.progress and not args.quiet,
                           on_frame=viewer.on_frame if viewer is not None else None,
                           sources=[str(p) for p in inherit_chain(args.config)]
                           if args.config else None)
    except BaseException:
        if not run_dir.started:  # failed before its first file: leave nothing behind
            run_dir.discard()
        raise
    if viewer is not None:
        viewer.finish(out, summary)
    text = (f"{summary['status']}: {summary['frames_processed']}/{summary['frames_total']} frames, "
            f"{summary['seconds']:.1f} s ({summary['seconds_per_frame']:.2f} s/frame) -> {out}")
    if summary.get("fail_reason"):
        text += f"\n{summary['status']}: {summary['fail_reason']}"
    emit(args, summary, text)
    return 0 if summary["status"] == "completed" else 1
