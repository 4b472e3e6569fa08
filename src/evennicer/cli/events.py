"""``evennicer events DATASET``: simulate a sequence's events (ESIM) and store them beside it.

Writes into ``--out`` (default ``DATASET/events``): ``events.h5`` (raw events, DSEC layout; stream
mode only), ``event_images.h5`` (per-frame (2, H, W) int32 counts) and ``preview.png`` (a few
intervals: positive red, negative blue); with ``--png`` also the authors' PNG event images.

Sources: a synthetic scene (``meta.json`` from ``evennicer synth``) is re-rendered at the frame
times and at sub-frame times (adaptive, or ``--upsample K``); a Replica-layout folder
(``results/frame*.jpg``) or a TUM folder (``rgb.txt``) is read frame by frame, with log intensity
linear in time between frames. ``--source frames`` forces the frame files for a synthetic scene.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..errors import DataError, RunError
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


def _frame_list(root: Path) -> tuple[list[Path], np.ndarray, str]:
    """Frame files and timestamps of a Replica-layout / synthetic / TUM folder."""
    res = root / "results"
    if res.is_dir():
        files = sorted(res.glob("frame*.jpg")) or sorted(res.glob("frame*.png"))
        if not files:
            raise DataError(f"{res}: no frame*.jpg or frame*.png images")
        ts = None
        if (root / "meta.json").is_file():
            from ..data.replica import read_meta

            meta = read_meta(root)
            if len(meta.get("timestamps", [])) >= len(files):
                ts = np.asarray(meta["timestamps"][: len(files)], dtype=np.float64)
            else:
                ts = np.arange(len(files)) / float(meta.get("fps", 30.0))
        if ts is None:
            from ..data.replica import REPLICA_FPS

            ts = np.arange(len(files)) / REPLICA_FPS
        return files, ts, "synthetic" if (root / "meta.json").is_file() else "replica"
    if (root / "rgb.txt").is_file():
        from ..data.io import read_list_file

        rows = read_list_file(root / "rgb.txt")
        if not rows:
            raise DataError(f"{root / 'rgb.txt'}: no frames listed")
        return [root / f for _, f in rows], np.array([t for t, _ in rows]), "tum"
    raise DataError(f"{root}: not a dataset folder (expected results/frame*.jpg, meta.json or rgb.txt)")


def _preview(counts: list[np.ndarray], labels: list[str], path: Path) -> None:
    """Tiles of event images: positive red, negative blue, on black; atomic PNG."""
    import cv2

    from ..runs import atomic_path

    tiles = []
    for c in counts:
        scale = max(1.0, float(np.percentile(c[c > 0], 99)) if (c > 0).any() else 1.0)
        pos = np.clip(c[1] / scale, 0, 1)
        neg = np.clip(c[0] / scale, 0, 1)
        bgr = np.stack([neg, np.zeros_like(pos), pos], -1)
        img = (bgr * 255).astype(np.uint8)
        f = max(1, int(np.ceil(240 / img.shape[1])))
        img = np.repeat(np.repeat(img, f, 0), f, 1)
        tiles.append(img)
    h = max(t.shape[0] for t in tiles)
    pad = [np.pad(t, ((0, h - t.shape[0]), (0, 4), (0, 0)), constant_values=96) for t in tiles]
    sheet = np.concatenate(pad, 1)
    bar = np.full((18, sheet.shape[1], 3), 32, np.uint8)
    x = 0
    for t, lab in zip(pad, labels):
        cv2.putText(bar, lab, (x + 3, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (230, 230, 230), 1, cv2.LINE_AA)
        x += t.shape[1]
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.concatenate([bar, sheet], 0)):
            raise DataError(f"{path}: cannot write preview")


def _exit_on_sigterm() -> None:
    """Turn SIGTERM into SystemExit so the atomic writers remove their temporary files."""
    import signal
    import sys
    import threading

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))


def main(args) -> int:
    from tqdm import tqdm

    from ..data.io import read_rgb
    from ..events.io import EventImageWriter, EventStreamWriter, event_png_name, write_event_png
    from ..events.simulator import iter_frames_events, iter_scene_events, sampling_attrs

    cfg = load(args)
    _exit_on_sigterm()
    sim = cfg.simulator
    if args.upsample is not None:
        if args.upsample < 0:
            raise DataError(f"--upsample: expected K >= 0, got {args.upsample}")
        sim.upsample = int(args.upsample)
    if args.num_frames is not None and args.num_frames < 1:
        raise DataError(f"--num-frames: expected N >= 1, got {args.num_frames}")
    if args.esim_py and args.mode != "pairs":
        raise DataError("--esim-py: only with --mode pairs (it reproduces the authors' per-pair use)")
    root = Path(args.dataset)
    if not root.is_dir():
        raise DataError(f"{root}: dataset folder is missing")
    out = Path(args.out) if args.out else root / "events"
    from ..runs import check_output_path

    check_output_path(out, folder=True)
    if args.png:
        check_output_path(out / "png", folder=True)
    names = ["event_images.h5", "preview.png"] + (["events.h5"] if args.mode == "stream" else [])
    existing = [n for n in names if (out / n).exists()] + (["png/"] if args.png and (out / "png").exists()
                                                            else [])
    if existing and not args.force:
        raise RunError(f"{out}: {', '.join(existing)} exist already (use --force to overwrite)")

    scene = None
    if args.esim_py and args.source == "scene":
        raise DataError("--esim-py: works on the frame files (--source frames), not on renders")
    if args.source in ("auto", "scene") and (root / "meta.json").is_file() and not args.esim_py:
        try:
            from ..data.synth import load_scene

            scene = load_scene(root)
        except (ImportError, DataError) as e:
            if args.source == "scene":
                raise DataError(f"{root}: cannot rebuild the synthetic scene ({e})") from None
            scene = None
    elif args.source == "scene":
        raise DataError(f"{root}: --source scene needs a synthetic scene (meta.json)")

    if scene is not None:
        from ..data.replica import read_meta

        meta = read_meta(root)
        ts = np.asarray(scene.timestamps, dtype=np.float64)[: args.num_frames]
        cam = scene.camera
        h, w = cam.height, cam.width
        it = iter_scene_events(scene, cam, ts, sim, args.mode, supersample=int(meta.get("supersample", 2)))
        kind, source = "synthetic", "scene"
    elif args.grid == "run":
        if args.config is None:
            raise DataError("--grid run: needs --config (the run's config: its camera and data "
                            "sections say how the frames are read)")
        import dataclasses

        from ..data import open_dataset

        ds = open_dataset(cfg.camera, dataclasses.replace(cfg.data, path=str(root), start=0,
                                                          stride=1, num_frames=args.num_frames))
        ts = np.asarray(ds.timestamps, dtype=np.float64)
        h, w = ds.camera.height, ds.camera.width
        kind = cfg.data.dataset

        def frame(i: int) -> np.ndarray:  # the reader's float RGB is uint8 / 255: undo it exactly
            return np.rint(ds[i].rgb * 255.0).astype(np.uint8)

        it = iter_frames_events(frame, ts, sim, args.mode, esim_py=args.esim_py)
        source = "frames"
    else:
        files, ts, kind = _frame_list(root)
        files, ts = files[: args.num_frames], ts[: args.num_frames]
        first = read_rgb(files[0])
        h, w = first.shape[:2]

        def frame(i: int) -> np.ndarray:
            img = first if i == 0 else read_rgb(files[i])
            if img.shape[:2] != (h, w):
                raise DataError(f"{files[i]}: image is {img.shape[1]}x{img.shape[0]}, the first frame "
                                f"is {w}x{h}")
            return img

        it = iter_frames_events(frame, ts, sim, args.mode, esim_py=args.esim_py)
        source = "frames"
    n = len(ts)
    attrs = sampling_attrs(sim, args.mode, source, esim_py=args.esim_py)
    attrs["dataset"] = str(root)
    if args.grid == "run" and scene is None:
        attrs["frame_grid"] = "prepared"  # attach_events uses these images as they are
    preview_ids = [0]
    if n > 1:
        preview_ids = sorted({int(round(k)) for k in np.linspace(1, n - 1, min(4, n - 1))})
    prev_counts, prev_labels = [], []
    total_events = total_samples = 0
    png_dir = out / "png"
    t_start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    if args.png and png_dir.is_dir():  # --force: no stale files from a longer earlier run
        for old in png_dir.glob("*frame*.png"):
            old.unlink()
    quiet = args.quiet or args.json
    with EventImageWriter(out / "event_images.h5", ts, h, w, attrs=attrs) as imgs:
        stream = EventStreamWriter(out / "events.h5", h, w, attrs=attrs) if args.mode == "stream" else None
        try:
            for r in tqdm(it, total=n, desc=f"events {root.name}", unit="frame", disable=quiet):
                imgs.write(r.index, r.counts)
                total_samples += r.samples
                if stream is not None and r.events is not None:
                    stream.append(r.events)
                    total_events += len(r.events)
                elif r.events is None:
                    total_events += int(r.counts.sum())
                if r.index in preview_ids:
                    prev_counts.append(r.counts)
                    prev_labels.append(f"({r.index - 1},{r.index}]" if r.index else "frame 0")
                if args.png and r.index > 0:
                    write_event_png(png_dir / event_png_name(root.name, r.index - 1), r.counts)
            imgs.f.attrs["samples"] = total_samples
            if stream is not None:
                stream.f.attrs["samples"] = total_samples
                stream.close()
        except BaseException:
            if stream is not None:
                stream.abort()
            raise
    _preview(prev_counts, prev_labels, out / "preview.png")
    secs = time.perf_counter() - t_start
    files_out = [str(out / nm) for nm in names]
    result = {
        "dataset": str(root), "kind": kind, "source": source, "mode": args.mode, "frames": n,
        "height": h, "width": w, "events": total_events, "samples": total_samples,
        "sampling": attrs["sampling"], "seconds": round(secs, 3),
        "events_per_s": round(total_events / secs) if secs > 0 else None, "out": str(out),
        "files": files_out + ([str(png_dir)] if args.png else []),
    }
    emit(args, result, f"{n} frames, {total_events} events ({args.mode}, {attrs['sampling']}) "
                       f"in {secs:.1f} s -> {out}")
    return 0
