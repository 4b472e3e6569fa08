"""``evennicer events DATASET``: simulate a sequence's events (ESIM) and store them beside it
(``--set event_camera.*``: those of an offset event camera of its own lens and clock, as a raw
stream with its calibration, ``DATASET/events_rig/{events.h5,rig.yaml}``);
``evennicer events RECORDING``: a recording's events (and frames) into a dataset folder.

:func:`evennicer.events.simulate_dataset` and :func:`evennicer.events.recording.import_recording`
do the work (sources, output files); this module parses the flags, turns SIGTERM into a clean
exit and prints the summary.
"""

from __future__ import annotations

from .common import add_config_args, add_output_args, emit, load


def configure(p) -> None:
    p.add_argument("dataset", help="dataset folder (synthetic scene, Replica layout or TUM), or a "
                                   "recording to convert: a ROS 1 .bag, a ROS 2 bag (folder, .mcap, "
                                   ".db3) or an AEDAT4 file")
    p.add_argument("--out", default=None, help="output folder (default DATASET/events; a recording: "
                                               "NAME_dataset beside it)")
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
                   help="with --mode pairs on frame files: reproduce esim_py exactly (each file "
                        "decoded as 8-bit gray by OpenCV as esim_py does, its shared-buffer "
                        "refractory quirk) instead of the closed form")
    p.add_argument("--grid", choices=("sensor", "run"), default="sensor",
                   help="frame files: sensor = the files' own pixels (default); run = the frames "
                        "as a run with --config reads them (TUM association, undistortion, crop, "
                        "camera.resize), e.g. 320x240 for tum/cpu: a quarter of the events and "
                        "disk, and event images on the run's grid")
    p.add_argument("--png", action="store_true", help="also write the authors' PNG event images")
    p.add_argument("--bag", default=None, metavar="PATH",
                   help="also write a ROS bag: the events as dvs_msgs/EventArray on /dvs/events, the "
                        "frames as sensor_msgs/Image on /camera/image_raw (and, where known, camera "
                        "info, poses, depth); PATH.bag = ROS 1, else a ROS 2 bag folder")
    p.add_argument("--bag-storage", choices=("sqlite3", "mcap"), default="sqlite3",
                   help="storage of a ROS 2 --bag (default sqlite3)")
    g = p.add_argument_group("recordings (a bag or AEDAT4 file as DATASET)")
    g.add_argument("--events-topic", default=None,
                   help="the dvs_msgs/EventArray topic (default: the only one)")
    g.add_argument("--rgb-topic", default=None,
                   help="the colour sensor_msgs/Image topic (default: the only Image topic without "
                        "'depth' in its name)")
    g.add_argument("--depth-topic", default=None,
                   help="the depth sensor_msgs/Image topic (default: the only one with 'depth' in its name)")
    g.add_argument("--camera-info-topic", default=None, help="the sensor_msgs/CameraInfo topic")
    g.add_argument("--pose-topic", default=None, help="the geometry_msgs/PoseStamped topic (ground truth)")
    g.add_argument("--events-only", action="store_true", help="only the events (events/events.h5)")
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


def _recording_main(args) -> int:
    from ..errors import DataError
    from ..events.recording import import_recording

    sim_only = [flag for flag, used in (("--bag", args.bag is not None), ("--png", args.png),
                                        ("--esim-py", args.esim_py),
                                        ("--num-frames", args.num_frames is not None),
                                        ("--upsample", args.upsample is not None),
                                        ("--mode", args.mode != "stream"), ("--grid", args.grid != "sensor"),
                                        ("--source", args.source != "auto")) if used]
    if sim_only:
        raise DataError(f"{args.dataset}: a recording is converted, not simulated; "
                        f"{', '.join(sim_only)} apply to dataset folders")
    result = import_recording(args.dataset, args.out, events_topic=args.events_topic,
                              rgb_topic=args.rgb_topic, depth_topic=args.depth_topic,
                              camera_info_topic=args.camera_info_topic, pose_topic=args.pose_topic,
                              events_only=args.events_only, force=args.force)
    emit(args, result.as_dict(), result.summary())
    return 0


def main(args) -> int:
    from ..errors import DataError
    from ..events import simulate_dataset
    from ..events.raw_readers import is_recording

    _exit_on_sigterm()
    if is_recording(args.dataset):
        return _recording_main(args)
    topics = {"--events-topic": args.events_topic, "--rgb-topic": args.rgb_topic,
              "--depth-topic": args.depth_topic, "--camera-info-topic": args.camera_info_topic,
              "--pose-topic": args.pose_topic}
    used = [flag for flag, v in topics.items() if v is not None]
    used += ["--events-only"] if args.events_only else []
    if used:
        raise DataError(f"{args.dataset}: {', '.join(used)} apply to recordings (a ROS bag or AEDAT4 "
                        "file), not to dataset folders")
    cfg = load(args)
    result = simulate_dataset(
        args.dataset, cfg.simulator, out=args.out, mode=args.mode, upsample=args.upsample,
        source=args.source, num_frames=args.num_frames, esim_py=args.esim_py, grid=args.grid,
        run_config=cfg if args.config is not None else None, png=args.png, force=args.force,
        progress=not (args.quiet or args.json), bag=args.bag, bag_storage=args.bag_storage,
        rig=cfg.event_camera)
    emit(args, result.as_dict(), result.summary())
    return 0
