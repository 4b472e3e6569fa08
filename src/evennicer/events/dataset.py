"""Simulate a dataset's events (ESIM) and store them beside it: :func:`simulate_dataset`.

Writes into ``out`` (default ``DATASET/events``): ``events.h5`` (raw events, DSEC layout; stream
mode only), ``event_images.h5`` (per-frame (2, H, W) int32 counts) and ``preview.png`` (a few
intervals: positive red, negative blue); with ``png=True`` also the authors' PNG event images.

Sources: a synthetic scene (``meta.json`` from ``evennicer synth``) is re-rendered at the frame
times and at sub-frame times (adaptive, or ``upsample=K``); a Replica-layout folder
(``results/frame*.jpg``) or a TUM folder (``rgb.txt``) is read frame by frame, with log intensity
linear in time between frames. ``source="frames"`` forces the frame files for a synthetic scene.

The keyword arguments are the options of ``evennicer events`` (same names), and the errors name
them as its flags.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Config, EventCameraConfig, SimulatorConfig
from ..errors import DataError, RunError
from .bags import BAG_STORAGES, ros_version
from .eventset import Events

BAG_EVENTS = "/dvs/events"
BAG_RGB = "/camera/image_raw"
BAG_DEPTH = "/camera/depth/image_raw"
BAG_CAMERA_INFO = "/camera/camera_info"
BAG_POSE = "/camera/pose"

MODES = ("stream", "pairs")
SOURCES = ("auto", "scene", "frames")
GRIDS = ("sensor", "run")


@dataclass
class DatasetEvents:
    """What :func:`simulate_dataset` wrote. ``seconds`` is the wall time of the simulation
    and the writing (not of the checks before it); ``files`` lists the output files (and the PNG
    folder with ``png=True``)."""

    dataset: str
    kind: str  # "synthetic", "replica", "tum" or the run config's data.dataset
    source: str  # "scene" (re-rendered) or "frames" (the frame files)
    mode: str
    frames: int
    height: int
    width: int
    events: int
    samples: int
    sampling: str
    seconds: float
    out: str
    files: list[str]

    @property
    def events_per_s(self) -> int | None:
        return round(self.events / self.seconds) if self.seconds > 0 else None

    def as_dict(self) -> dict[str, Any]:
        """The JSON summary of ``evennicer events --json``."""
        return {"dataset": self.dataset, "kind": self.kind, "source": self.source, "mode": self.mode,
                "frames": self.frames, "height": self.height, "width": self.width,
                "events": self.events, "samples": self.samples, "sampling": self.sampling,
                "seconds": round(self.seconds, 3), "events_per_s": self.events_per_s,
                "out": self.out, "files": list(self.files)}

    def summary(self) -> str:
        """One line: frames, events, mode and sampling, time, output folder."""
        return (f"{self.frames} frames, {self.events} events ({self.mode}, {self.sampling}) "
                f"in {self.seconds:.1f} s -> {self.out}")


def frame_list(root: Path) -> tuple[list[Path], np.ndarray, str]:
    """Frame files and timestamps of a Replica-layout / synthetic / TUM folder, and its kind."""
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


def write_preview(counts: list[np.ndarray], labels: list[str], path: Path) -> None:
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


def _bag_frame(bagw: Any, i: int, t: float, events: Any, h: int, w: int, bag_frame: Any,
               camera: Any) -> None:
    """Frame i into the bag: the events of (t_{i-1}, t_i], then (camera info with frame 0) the
    colour image, depth and pose at t_i."""
    if events is not None and len(events):
        bagw.events(BAG_EVENTS, events, h, w)
    rgb, depth, c2w = bag_frame(i)
    if i == 0 and camera is not None:
        bagw.camera_info(BAG_CAMERA_INFO, t, int(camera.height), int(camera.width), camera.K,
                         tuple(camera.distortion))
    bagw.image(BAG_RGB, t, rgb)
    if depth is not None:
        bagw.image(BAG_DEPTH, t, np.asarray(depth, np.float32))
    if c2w is not None:
        bagw.pose(BAG_POSE, t, c2w)


def simulate_dataset(dataset: str | Path, simulator: SimulatorConfig, *, out: str | Path | None = None,
                     mode: str = "stream", upsample: int | None = None, source: str = "auto",
                     num_frames: int | None = None, esim_py: bool = False, grid: str = "sensor",
                     run_config: Config | None = None, png: bool = False, force: bool = False,
                     progress: bool = True, bag: str | Path | None = None,
                     bag_storage: str = "sqlite3", rig: EventCameraConfig | None = None) -> DatasetEvents:
    """Simulate the events of the dataset folder ``dataset`` and write them to ``out``.

    simulator: the ESIM settings (``upsample`` replaces its ``upsample`` on a copy; the caller's
    object is not changed). mode: ``stream`` (ESIM over the whole sequence) or ``pairs`` (the
    authors' per-pair counts, no raw events). source: ``auto`` re-renders a synthetic scene, else
    reads the frames; ``scene`` / ``frames`` force one. num_frames: only the first N frames.
    esim_py: with ``pairs`` on frame files, esim_py exactly (each file decoded as 8-bit gray by
    OpenCV as esim_py reads it, :func:`~evennicer.data.io.read_gray`; its shared-buffer refractory
    quirk; with ``grid="run"``, the gray of the run's decoded colour frames instead). grid: frame
    files on the ``sensor``'s own pixels, or as a ``run`` with ``run_config`` reads them (its
    camera and data sections: TUM association, undistortion, crop, ``camera.resize``). png: also
    the authors' PNG event images. force: overwrite existing output files. progress: a progress
    bar on stderr. bag: also write a ROS bag (``.bag``: ROS 1, else
    a ROS 2 bag folder of ``bag_storage`` sqlite3 or mcap; stream mode only) with the events
    (``dvs_msgs/EventArray`` on :data:`BAG_EVENTS`, one or more messages per frame interval) and
    the frames (``sensor_msgs/Image`` rgb8 on :data:`BAG_RGB`), and where known the camera
    (``sensor_msgs/CameraInfo``, :data:`BAG_CAMERA_INFO`, with the first frame), the poses
    (``geometry_msgs/PoseStamped``, :data:`BAG_POSE`: a synthetic scene's, or the run grid's
    ground truth) and depth (32FC1 m on :data:`BAG_DEPTH`, run grid only).

    rig: the event camera (the ``event_camera`` config section). The defaults, or only its
    read-side keys (hot pixels, warp), are the co-located camera above. Otherwise (a synthetic
    scene, stream mode) the event camera itself is simulated: its views rendered at
    c2w_rgb(t) @ T_rgb_event through its lens (each sub-pixel ray undistorted), ESIM on them, the
    event times put on its own clock (t_rgb - time_offset), written to ``out`` (default
    ``DATASET/events_rig``) as ``events.h5`` (its sensor's size) and ``rig.yaml`` (its calibration
    as an ``event_camera`` section: ``--set event_camera.calib=out/rig.yaml`` reads it back) with
    ``preview.png``; no ``event_images.h5`` (they would be on another grid than the frames). A
    ``bag`` then holds these events and the RGB camera's frames.

    Every output file is written atomically (an exception, SIGTERM turned into SystemExit
    included, leaves none of them half-written)."""
    from tqdm import tqdm

    from ..data.io import read_gray, read_rgb
    from ..runs import check_output_path
    from .event_images_h5 import EventImageWriter
    from .event_pngs import event_png_name, write_event_png
    from .raw_writers import EventStreamWriter
    from .sequences import iter_frames_events, iter_scene_events, sampling_attrs

    for name, value, allowed in (("mode", mode, MODES), ("source", source, SOURCES), ("grid", grid, GRIDS)):
        if value not in allowed:
            raise ValueError(f"simulate_dataset: {name} must be one of {', '.join(allowed)}, got {value!r}")
    sim = simulator
    if upsample is not None:
        if upsample < 0:
            raise DataError(f"--upsample: expected K >= 0, got {upsample}")
        sim = dataclasses.replace(simulator, upsample=int(upsample))
    if num_frames is not None and num_frames < 1:
        raise DataError(f"--num-frames: expected N >= 1, got {num_frames}")
    if esim_py and mode != "pairs":
        raise DataError("--esim-py: only with --mode pairs (it reproduces the authors' per-pair use)")
    if bag is not None and mode != "stream":
        raise DataError("--bag: needs --mode stream (a bag holds the raw events)")
    if bag is not None and bag_storage not in BAG_STORAGES:
        raise DataError(f"--bag-storage: expected one of {', '.join(BAG_STORAGES)}, got {bag_storage!r}")
    root = Path(dataset)
    if not root.is_dir():
        raise DataError(f"{root}: dataset folder is missing")
    want_rig = _simulates_rig(root, rig, mode=mode, source=source, grid=grid, png=png)
    rg = None  # the Rig, once the scene's camera is known
    out = Path(out) if out else root / ("events_rig" if want_rig else "events")
    check_output_path(out, folder=True)
    if png:
        check_output_path(out / "png", folder=True)
    names = (["event_images.h5", "preview.png"] + (["events.h5"] if mode == "stream" else [])
             if not want_rig else ["events.h5", "rig.yaml", "preview.png"])
    existing = [n for n in names if (out / n).exists()] + (["png/"] if png and (out / "png").exists()
                                                            else [])
    if existing and not force:
        raise RunError(f"{out}: {', '.join(existing)} exist already (use --force to overwrite)")
    if bag is not None:
        check_output_path(bag, folder=ros_version(bag) == 2)
        if Path(bag).exists() and not force:
            raise RunError(f"{bag}: exists already (use --force to overwrite)")

    scene = None
    if esim_py and source == "scene":
        raise DataError("--esim-py: works on the frame files (--source frames), not on renders")
    if source in ("auto", "scene") and (root / "meta.json").is_file() and not esim_py:
        try:
            from ..data.synth import load_scene

            scene = load_scene(root)
        except (ImportError, DataError) as e:
            if source == "scene":
                raise DataError(f"{root}: cannot rebuild the synthetic scene ({e})") from None
            scene = None
    elif source == "scene":
        raise DataError(f"{root}: --source scene needs a synthetic scene (meta.json)")
    if want_rig and scene is None:
        raise DataError(f"{root}: event_camera: cannot rebuild the synthetic scene to render the "
                        "event camera's views")

    if scene is not None:
        from ..data.replica import read_meta

        meta = read_meta(root)
        ts = np.asarray(scene.timestamps, dtype=np.float64)[:num_frames]
        cam = scene.camera
        h, w = cam.height, cam.width
        k = int(meta.get("supersample", 2))
        if want_rig:
            from .rig import rig_from_config

            rg = rig_from_config(rig, cam)
            if rg.time_offset > ts[0]:  # events come after the first frame, t > ts[0]
                raise DataError(f"event_camera.time_offset={rg.time_offset:g}: the event camera's "
                                f"clock (t_rgb - time_offset) would start at {ts[0] - rg.time_offset:g} s; "
                                f"expected times >= 0 (the frames start at {ts[0]:g} s: give an "
                                f"offset <= {ts[0]:g} s)")
            it = _rig_events(scene, rg, ts, sim, k)
        else:
            it = iter_scene_events(scene, cam, ts, sim, mode, supersample=k)
        kind, source = "synthetic", "scene"
        rgb_files = frame_list(root)[0] if (root / "results").is_dir() else []
        bag_cam = cam

        def bag_frame(i: int) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
            c2w = np.asarray(scene.pose_at(float(ts[i])), dtype=np.float64)
            img = read_rgb(rgb_files[i]) if i < len(rgb_files) else None
            if img is None or img.shape[:2] != (h, w):  # no frame file of the scene's size: render it
                rgb = scene.render(c2w, cam, supersample=int(meta.get("supersample", 2)))[0]
                img = np.rint(np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8)
            return img, None, c2w
    elif grid == "run":
        if run_config is None:
            raise DataError("--grid run: needs --config (the run's config: its camera and data "
                            "sections say how the frames are read)")
        from ..data import open_dataset

        ds = open_dataset(run_config.camera, dataclasses.replace(run_config.data, path=str(root), start=0,
                                                                 stride=1, num_frames=num_frames))
        ts = np.asarray(ds.timestamps, dtype=np.float64)
        h, w = ds.camera.height, ds.camera.width
        kind = run_config.data.dataset

        def frame(i: int) -> np.ndarray:  # the reader's float RGB is uint8 / 255: undo it exactly
            return np.rint(ds[i].rgb * 255.0).astype(np.uint8)

        bag_cam = ds.camera

        def bag_frame(i: int) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
            f = ds[i]
            return np.rint(f.rgb * 255.0).astype(np.uint8), f.depth, f.c2w

        it = iter_frames_events(frame, ts, sim, mode, esim_py=esim_py)
        source = "frames"
    else:
        files, ts, kind = frame_list(root)
        files, ts = files[:num_frames], ts[:num_frames]
        first = read_rgb(files[0])
        h, w = first.shape[:2]

        def frame(i: int) -> np.ndarray:
            img = first if i == 0 else read_rgb(files[i])
            if img.shape[:2] != (h, w):
                raise DataError(f"{files[i]}: image is {img.shape[1]}x{img.shape[0]}, the first frame "
                                f"is {w}x{h}")
            return img

        bag_cam = None

        def bag_frame(i: int) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
            return frame(i), None, None

        def frame_gray(i: int) -> np.ndarray:  # esim_py decodes each file as 8-bit gray itself
            img = read_gray(files[i])
            if img.shape[:2] != (h, w):
                raise DataError(f"{files[i]}: image is {img.shape[1]}x{img.shape[0]}, the first frame "
                                f"is {w}x{h}")
            return img

        it = iter_frames_events(frame_gray if esim_py else frame, ts, sim, mode, esim_py=esim_py)
        source = "frames"
    n = len(ts)
    attrs = sampling_attrs(sim, mode, source, esim_py=esim_py)
    if esim_py and grid == "run":
        attrs["sampling"] += "; gray of the run's decoded colour frames, not the files' gray decode"
    attrs["dataset"] = str(root)
    if grid == "run" and scene is None:
        attrs["frame_grid"] = "prepared"  # attach_events uses these images as they are
    preview_ids = [0]
    if n > 1:
        preview_ids = sorted({int(round(k)) for k in np.linspace(1, n - 1, min(4, n - 1))})
    prev_counts, prev_labels = [], []
    total_events = total_samples = 0
    png_dir = out / "png"
    t_start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    if png and png_dir.is_dir():  # force: no stale files from a longer earlier run
        for old in png_dir.glob("*frame*.png"):
            old.unlink()
    eh, ew = (h, w) if rg is None else (rg.camera.height, rg.camera.width)  # the event sensor
    if rg is not None:
        attrs.update(event_camera=f"offset event camera {ew}x{eh}, calibration in rig.yaml")
    with contextlib.ExitStack() as stack:
        imgs = (stack.enter_context(EventImageWriter(out / "event_images.h5", ts, h, w, attrs=attrs))
                if rg is None else None)
        stream = EventStreamWriter(out / "events.h5", eh, ew, attrs=attrs) if mode == "stream" else None
        bagw = None
        try:
            if bag is not None:
                from .bags import BagWriter

                bagw = BagWriter(bag, storage=bag_storage, force=force)
            for r in tqdm(it, total=n, desc=f"events {root.name}", unit="frame", disable=not progress):
                if imgs is not None:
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
                if png and r.index > 0:
                    write_event_png(png_dir / event_png_name(root.name, r.index - 1), r.counts)
                if bagw is not None:
                    _bag_frame(bagw, r.index, float(ts[r.index]), r.events, eh, ew, bag_frame, bag_cam)
            if imgs is not None:
                imgs.f.attrs["samples"] = total_samples
            if stream is not None:
                stream.f.attrs["samples"] = total_samples
                stream.close()
            if rg is not None:
                write_rig_yaml(out / "rig.yaml", rg, root)
            if bagw is not None:
                bagw.close()
        except BaseException:
            if stream is not None:
                stream.abort()
            if bagw is not None:
                bagw.abort()
            raise
    write_preview(prev_counts, prev_labels, out / "preview.png")
    secs = time.perf_counter() - t_start
    files_out = [str(out / nm) for nm in names] + ([str(bag)] if bag is not None else [])
    return DatasetEvents(dataset=str(root), kind=kind, source=source, mode=mode, frames=n, height=eh,
                         width=ew, events=total_events, samples=total_samples,
                         sampling=attrs["sampling"], seconds=secs, out=str(out),
                         files=files_out + ([str(png_dir)] if png else []))


def _simulates_rig(root: Path, rig: EventCameraConfig | None, *, mode: str, source: str, grid: str,
                   png: bool) -> bool:
    """Whether ``rig`` is an event camera to simulate: False for None or the co-located camera
    (its calibration keys at their defaults; read-side keys such as hot pixels do not count).
    An offset camera needs a synthetic scene to render and stream mode; else a one-line error."""
    d = EventCameraConfig()
    if rig is None or dataclasses.replace(rig, calib=d.calib, hot_pixels=d.hot_pixels,
                                          hot_pixel_factor=d.hot_pixel_factor,
                                          warp_depth=d.warp_depth, plane_depth=d.plane_depth) == d:
        return False
    if not (root / "meta.json").is_file() or source == "frames":
        raise DataError(f"{root}: event_camera: simulating an event camera other than the RGB "
                        "camera needs a synthetic scene to render its views (meta.json, --source "
                        "auto or scene)")
    for flag, bad in (("--mode pairs", mode != "stream"), ("--png", png), ("--grid run", grid != "sensor")):
        if bad:
            raise DataError(f"{flag}: not with an offset event camera (event_camera keys): it "
                            "writes a raw stream, events.h5, and its calibration")
    return True


def _rig_events(scene: Any, rig: Any, ts: np.ndarray, sim: SimulatorConfig, supersample: int):
    """ESIM on the rig's event camera (:func:`simulate_dataset`, ``rig``): its views at
    c2w_rgb(t) @ T_rgb_event through its lens; event times on its clock, t_rgb - time_offset."""
    from .rpg_export import distorted_ray_directions, render_distorted
    from .sequences import iter_scene_events

    cam = rig.camera
    dirs = distorted_ray_directions(cam, supersample, rig.model)

    def view(t: float) -> np.ndarray:
        return render_distorted(scene, rig.event_pose(scene.pose_at(t)), cam, supersample, dirs)

    off = rig.time_offset
    for r in iter_scene_events(scene, cam, ts, sim, "stream", supersample=supersample, view=view):
        ev = r.events
        if off and ev is not None and len(ev):
            r.events = Events(ev.x, ev.y, ev.t - off, ev.p, ev.height, ev.width)
        yield r


def write_rig_yaml(path: Path, rig: Any, dataset: Path) -> None:
    """The rig's calibration as an ``event_camera`` config section, atomically."""
    import yaml

    from ..runs import atomic_write_text

    head = (f"# the event camera of events.h5 beside this file, simulated from {dataset} by "
            "`evennicer events`;\n# read it back with --set event_camera.calib=<this file> "
            "(conventions: config/schema.py EventCameraConfig)\n")
    atomic_write_text(path, head + yaml.safe_dump({"event_camera": rig.calibration()},
                                                  sort_keys=False, default_flow_style=None))
