"""``evennicer events DATASET``: simulate a sequence's events (ESIM) and store them beside it.

:func:`evennicer.events.simulate_dataset` does the work (sources, output files); this module
parses the flags, turns SIGTERM into a clean exit and prints the summary.
"""

from __future__ import annotations

from .common import add_config_args, add_output_args, emit, load


def configure(p) -> None:
    p.add_argument("dataset", help="dataset folder (synthetic scene, Replica layout or TUM)")
    p.add_argument("--out", default=None, help="output folder (default DATASET/events)")
    p.add_argument("--mode", choices=("stream", "pairs"), default="stream",
                   help="stream: ESIM over the whole sequence (default); pairs: the authors' "
                        "per-pair counts floor(relu(+-dL)/C), no raw events")
    p.add_argument("--upsample", type=int, default=None, metavar="K",
                   help="synthetic scenes: K samples per frame interval (0 = adaptive; "
                        "sets simulator.upsample)")
    p.add_argument("--source", choices=("auto", "scene", "frames"), default="auto",
                   help="auto: re-render a synthetic scene, else read the frames")
    p.add_argument("--num-frames", type=int, default=None, metavar="N",
                   help="only the first N frames (default: all)")
    p.add_argument("--esim-py", action="store_true",
                   help="with --mode pairs on frame files: reproduce esim_py exactly (uint8 OpenCV "
                        "gray, its shared-buffer refractory quirk) instead of the closed form")
    p.add_argument("--grid", choices=("sensor", "run"), default="sensor",
                   help="frame files: sensor = the files' own pixels (default); run = the frames "
                        "as a run with --config reads them (TUM association, undistortion, crop, "
                        "camera.resize), e.g. 320x240 for tum/cpu: a quarter of the events and "
                        "disk, and event images on the run's grid")
    p.add_argument("--png", action="store_true", help="also write the authors' PNG event images")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    add_config_args(p)
    add_output_args(p)


def _exit_on_sigterm() -> None:
    """Turn SIGTERM into SystemExit so the atomic writers remove their temporary files."""
    import signal
    import sys
    import threading

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))


def main(args) -> int:
    from ..events import simulate_dataset

    cfg = load(args)
    _exit_on_sigterm()
    result = simulate_dataset(
        args.dataset, cfg.simulator, out=args.out, mode=args.mode, upsample=args.upsample,
        source=args.source, num_frames=args.num_frames, esim_py=args.esim_py, grid=args.grid,
        run_config=cfg if args.config is not None else None, png=args.png, force=args.force,
        progress=not (args.quiet or args.json))
    emit(args, result.as_dict(), result.summary())
    return 0
