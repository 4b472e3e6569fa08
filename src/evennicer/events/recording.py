"""A recording (ROS bag or AEDAT4) into a dataset folder: :func:`import_recording`, what
``evennicer events RECORDING`` runs.

Writes into ``out``: ``events/events.h5`` (the events, DSEC layout, streamed chunk by chunk, so a
multi-GB recording never sits in memory whole) and, from a bag with frames, the TUM RGB-D layout:
``rgb/*.png`` + ``rgb.txt`` (``sensor_msgs/Image``), ``depth/*.png`` (16-bit, 5000 per metre) +
``depth.txt``, ``groundtruth.txt`` (``geometry_msgs/PoseStamped``), and ``config.yaml`` (inherits
``tum/tum.yaml``; the camera of ``sensor_msgs/CameraInfo`` and this folder's paths), so that
``evennicer run OUT/config.yaml`` runs on it.

Topics are found by type when the bag has one of that type (colour and depth images: the
``sensor_msgs/Image`` topics without and with "depth" in their name); the ``*_topic`` arguments
pick one. Errors are one-line :class:`DataError`\\ s naming the recording and topic.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataError, RunError
from .aedat4 import is_aedat4, iter_aedat4_events
from .bags import CAMERA_INFO, EVENT_ARRAY, IMAGE, POSE, BagReader, is_bag
from .eventset import Events

TUM_DEPTH_SCALE = 5000.0


@dataclass
class RecordingImport:
    """What :func:`import_recording` wrote."""

    recording: str
    kind: str  # "ros1", "ros2" or "aedat4"
    out: str
    events: int
    height: int | None
    width: int | None
    t_first: float | None
    t_last: float | None
    frames: int = 0
    depth_frames: int = 0
    poses: int = 0
    camera: dict[str, Any] | None = None
    topics: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0
    files: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """The JSON summary of ``evennicer events RECORDING --json``."""
        return {"recording": self.recording, "kind": self.kind, "out": self.out, "events": self.events,
                "height": self.height, "width": self.width, "t_first": self.t_first,
                "t_last": self.t_last, "frames": self.frames, "depth_frames": self.depth_frames,
                "poses": self.poses, "camera": self.camera, "topics": dict(self.topics),
                "seconds": round(self.seconds, 3), "files": list(self.files)}

    def summary(self) -> str:
        """One line: events, sensor, frames, output folder."""
        size = f"{self.width}x{self.height}" if self.height else "size unknown"
        extra = f", {self.frames} colour / {self.depth_frames} depth frames, {self.poses} poses" \
            if self.frames or self.depth_frames or self.poses else ""
        return f"{self.events} events ({size}){extra} in {self.seconds:.1f} s -> {self.out}"


class _EventSink:
    """Events chunk by chunk into events.h5, checked on the way: time order across chunks and
    coordinates inside the sensor, each failure naming the recording."""

    def __init__(self, src: Path, path: Path, attrs: dict[str, Any]):
        self.src, self.path, self.attrs = src, path, attrs
        self.writer: Any = None
        self.n = 0
        self.last: float | None = None
        self.first: float | None = None
        self.hw: tuple[int, int] | None = None

    def add(self, ev: Events) -> None:
        from .raw_writers import EventStreamWriter

        if not len(ev):
            return
        if ev.height is None or ev.width is None:
            raise DataError(f"{self.src}: the events state no sensor size (height/width 0)")
        hw = (int(ev.height), int(ev.width))
        if self.writer is None:
            self.hw = hw
            self.writer = EventStreamWriter(self.path, hw[0], hw[1], attrs=self.attrs)
        elif hw != self.hw:
            raise DataError(f"{self.src}: the sensor size changes from {self.hw[1]}x{self.hw[0]} to "
                            f"{hw[1]}x{hw[0]}")
        out = (ev.x >= hw[1]) | (ev.y >= hw[0])
        if out.any():
            k = int(np.argmax(out))
            raise DataError(f"{self.src}: event {self.n + k} at (x={int(ev.x[k])}, y={int(ev.y[k])}) lies "
                            f"outside the {hw[1]}x{hw[0]} sensor")
        d = np.diff(ev.t)
        back = self.last is not None and ev.t[0] < self.last
        if back or (len(d) and d.min() < 0):
            k = 0 if back else int(np.argmax(d < 0)) + 1
            raise DataError(f"{self.src}: timestamps decrease at event {self.n + k}; expected events "
                            "sorted by time")
        if not np.all(np.isfinite(ev.t)) or ev.t.min() < 0:
            raise DataError(f"{self.src}: a negative or non-finite event time near event {self.n}")
        self.writer.append(ev)
        self.first = float(ev.t[0]) if self.first is None else self.first
        self.last = float(ev.t[-1])
        self.n += len(ev)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()

    def abort(self) -> None:
        if self.writer is not None:
            self.writer.abort()


def default_out(path: str | Path) -> Path:
    """``NAME_dataset`` beside the recording (``NAME``: its file or folder name, no suffix)."""
    p = Path(path)
    return p.with_name(f"{p.stem if p.is_file() else p.name}_dataset")


def import_recording(path: str | Path, out: str | Path | None = None, *, events_topic: str | None = None,
                     rgb_topic: str | None = None, depth_topic: str | None = None,
                     camera_info_topic: str | None = None, pose_topic: str | None = None,
                     events_only: bool = False, force: bool = False,
                     chunk: int = 1 << 20) -> RecordingImport:
    """Convert the recording ``path`` into the dataset folder ``out`` (default
    :func:`default_out`). ``events_only``: only ``events/events.h5``. ``force``: overwrite
    existing output files. ``chunk``: events per chunk held in memory."""
    from ..runs import check_output_path

    src = Path(path)
    if not (is_bag(src) or is_aedat4(src)):
        raise DataError(f"{src}: not a recording (expected a ROS .bag, a ROS 2 bag folder, .mcap, "
                        ".db3 or .aedat4)")
    if not src.exists():
        raise DataError(f"{src}: recording is missing")
    root = Path(out) if out is not None else default_out(src)
    check_output_path(root, folder=True)
    h5 = root / "events" / "events.h5"
    names = ["events/events.h5"] + ([] if events_only else ["rgb.txt", "depth.txt", "groundtruth.txt",
                                                           "config.yaml"])
    existing = [n for n in names if (root / n).exists()]
    if existing and not force:
        raise RunError(f"{root}: {', '.join(existing)} exist already (use --force to overwrite)")
    t0 = time.perf_counter()
    kind = "aedat4" if is_aedat4(src) else ("ros1" if src.suffix.lower() == ".bag" else "ros2")
    result = RecordingImport(recording=str(src), kind=kind, out=str(root), events=0, height=None,
                             width=None, t_first=None, t_last=None)
    sink = _EventSink(src, h5, {"recording": str(src)})
    try:
        if kind == "aedat4":
            if any(v is not None for v in (events_topic, rgb_topic, depth_topic, camera_info_topic,
                                           pose_topic)):
                raise DataError(f"{src}: an AEDAT4 file has no topics (the --*-topic options are for "
                                "ROS bags)")
            for ev in iter_aedat4_events(src, chunk):
                sink.add(ev)
        else:
            with BagReader(src) as bag:
                topics = _topics(bag, events_topic, rgb_topic, depth_topic, camera_info_topic,
                                 pose_topic, events_only)
                result.topics = {k: v for k, v in topics.items() if v is not None}
                sink.attrs["topic"] = topics["events"]
                for ev in bag.iter_events(topics["events"], chunk):
                    sink.add(ev)
                if sink.n and not events_only:
                    _frames(bag, topics, root, result)
        if sink.n == 0:
            raise DataError(f"{src}: no events (expected a recording with events)")
        sink.close()
    except BaseException:
        sink.abort()
        raise
    result.events = sink.n
    result.height, result.width = sink.hw if sink.hw is not None else (None, None)
    result.t_first, result.t_last = sink.first, sink.last
    result.files = [str(h5)] + [str(root / n) for n in names[1:] if (root / n).exists()]
    result.seconds = time.perf_counter() - t0
    return result


def _topics(bag: BagReader, events: str | None, rgb: str | None, depth: str | None,
            info: str | None, pose: str | None, events_only: bool) -> dict[str, str | None]:
    ev = bag.find_topic(EVENT_ARRAY, events, "events", "--events-topic")
    if ev is None:
        raise DataError(f"{bag.path}: no dvs_msgs/EventArray topic (expected events; the bag has: "
                        f"{bag.topic_list()})")
    out: dict[str, str | None] = {"events": ev, "rgb": None, "depth": None, "camera_info": None,
                                  "pose": None}
    if events_only:
        return out
    images = sorted(k for k, v in bag.topics().items() if v[0] == IMAGE)
    for key, given, flag, want_depth in (("rgb", rgb, "--rgb-topic", False),
                                         ("depth", depth, "--depth-topic", True)):
        if given is not None:
            out[key] = bag.find_topic(IMAGE, given, f"{key} images", flag)
            continue
        cands = [k for k in images if ("depth" in k.lower()) == want_depth]
        if len(cands) > 1:
            raise DataError(f"{bag.path}: several sensor_msgs/Image topics for {key} images "
                            f"({', '.join(cands)}); pick one with {flag}")
        out[key] = cands[0] if cands else None
    out["camera_info"] = _pick(bag, CAMERA_INFO, info, "the camera", "--camera-info-topic",
                               prefer=out["rgb"])
    out["pose"] = bag.find_topic(POSE, pose, "poses", "--pose-topic")
    return out


def _pick(bag: BagReader, msgtype: str, given: str | None, what: str, flag: str,
          prefer: str | None) -> str | None:
    """The topic of ``msgtype``; among several, the one beside ``prefer`` (same namespace)."""
    if given is not None:
        return bag.find_topic(msgtype, given, what, flag)
    cands = sorted(k for k, v in bag.topics().items() if v[0] == msgtype)
    if len(cands) > 1 and prefer is not None:
        ns = prefer.rsplit("/", 1)[0]
        near = [c for c in cands if c.rsplit("/", 1)[0] == ns]
        if len(near) == 1:
            return near[0]
    return bag.find_topic(msgtype, None, what, flag)


def _frames(bag: BagReader, topics: dict[str, str | None], root: Path, result: RecordingImport) -> None:
    import cv2

    from ..data.io import write_depth_png, write_tum_trajectory
    from ..runs import atomic_path, atomic_write_text

    for key, folder, depth in (("rgb", "rgb", False), ("depth", "depth", True)):
        topic = topics[key]
        if topic is None:
            continue
        (root / folder).mkdir(parents=True, exist_ok=True)
        lines = [f"# {key} images of {topic} in {bag.path}", "# timestamp filename"]
        for t, img in bag.images(topic, depth=depth):
            name = f"{folder}/{t:.6f}.png"
            with atomic_path(root / name) as tmp:
                if depth:
                    write_depth_png(tmp, img, TUM_DEPTH_SCALE)
                elif not cv2.imwrite(str(tmp), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
                    raise DataError(f"{root / name}: cannot write image")
            lines.append(f"{t:.6f} {name}")
        atomic_write_text(root / f"{folder}.txt", "\n".join(lines) + "\n")
        n = len(lines) - 2
        if depth:
            result.depth_frames = n
        else:
            result.frames = n
    if topics["pose"] is not None:
        ts, T = bag.poses(topics["pose"])
        write_tum_trajectory(root / "groundtruth.txt", ts, T)
        result.poses = len(ts)
    cam = bag.camera_info(topics["camera_info"]) if topics["camera_info"] is not None else None
    if cam is not None:
        result.camera = {"height": cam.height, "width": cam.width, "fx": cam.fx, "fy": cam.fy,
                         "cx": cam.cx, "cy": cam.cy, "distortion_model": cam.distortion_model,
                         "distortion": list(cam.distortion)}
    if result.frames and result.depth_frames:
        atomic_write_text(root / "config.yaml", _config_text(bag.path, root, cam))


def _config_text(src: Path, root: Path, cam: Any) -> str:
    import json

    lines = [f"# written by `evennicer events {src}`: this folder as a TUM RGB-D dataset with its events",
             "inherit_from: tum/tum.yaml", "data:", "  dataset: tum",
             f"  path: {json.dumps(str(root.resolve()))}",
             f"  events_path: {json.dumps(str((root / 'events' / 'events.h5').resolve()))}",
             "camera:", f"  png_depth_scale: {TUM_DEPTH_SCALE}"]
    if cam is not None:
        dist = list(cam.distortion) if cam.distortion_model in ("plumb_bob", "rational_polynomial") else []
        lines += [f"  height: {cam.height}", f"  width: {cam.width}", f"  fx: {cam.fx!r}",
                  f"  fy: {cam.fy!r}", f"  cx: {cam.cx!r}", f"  cy: {cam.cy!r}",
                  f"  distortion: {json.dumps([float(v) for v in dist])}"]
    return "\n".join(lines) + "\n"
