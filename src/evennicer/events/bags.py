"""ROS 1 and ROS 2 bags, read and written with ``rosbags`` (pure Python, no ROS install).

Reading (:class:`BagReader`): events (``dvs_msgs/EventArray``) chunk by chunk as :class:`Events`,
colour and depth images (``sensor_msgs/Image``), the camera (``sensor_msgs/CameraInfo``) and poses
(``geometry_msgs/PoseStamped``). A ROS 1 bag is a ``.bag`` file; a ROS 2 bag is a folder with
``metadata.yaml``, or one of its ``.mcap`` / ``.db3`` storage files.

Writing (:class:`BagWriter`): the same types, ROS 1 for a ``.bag`` path, else a ROS 2 bag folder
(sqlite3 or MCAP storage), renamed into place when complete.

``dvs_msgs`` is not one of rosbags' built-in types; :func:`typestore` registers its definition
(rpg_dvs_ros: ``Event``: uint16 x, uint16 y, time ts, bool polarity; ``EventArray``: Header
header, uint32 height, uint32 width, Event[] events). Event arrays are (de)serialised by NumPy
views on the message bytes instead of one Python object per event; the first message of a topic
is checked against rosbags' own deserialiser, and the topic's definition against ours.

Errors are one-line :class:`DataError`\\ s naming the bag (and topic) and what was expected.
"""

from __future__ import annotations

import os
import shutil
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataError
from .eventset import Events

EVENT = "dvs_msgs/msg/Event"
EVENT_ARRAY = "dvs_msgs/msg/EventArray"
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
POSE = "geometry_msgs/msg/PoseStamped"

DVS_EVENT_MSG = "uint16 x\nuint16 y\ntime ts\nbool polarity\n"
DVS_EVENT_ARRAY_MSG = "std_msgs/Header header\nuint32 height\nuint32 width\ndvs_msgs/Event[] events\n"

ROS2_SUFFIXES = (".mcap", ".db3")
BAG_STORAGES = ("sqlite3", "mcap")

# Depth encodings: metres per stored unit (16-bit depth is millimetres, REP 118).
DEPTH_ENCODINGS = {"16UC1": 1e-3, "mono16": 1e-3, "32FC1": 1.0}
COLOUR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "8UC1", "8UC3")


def is_bag(path: str | Path) -> bool:
    """A ROS 1 ``.bag``, a ROS 2 ``.mcap`` / ``.db3`` file or a folder with ``metadata.yaml``."""
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    return p.suffix.lower() in (".bag", *ROS2_SUFFIXES)


def ros_version(path: str | Path) -> int:
    """1 for a ``.bag`` path, else 2."""
    return 1 if Path(path).suffix.lower() == ".bag" else 2


def typestore(ros: int) -> Any:
    """rosbags' standard types of ROS 1 Noetic (``ros=1``) or ROS 2 Humble, plus dvs_msgs."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    types = {}
    types.update(get_types_from_msg(DVS_EVENT_MSG, EVENT))
    types.update(get_types_from_msg(DVS_EVENT_ARRAY_MSG, EVENT_ARRAY))
    store.register(types)
    return store


def event_array_md5(store: Any) -> str:
    """The ROS 1 md5 of dvs_msgs/EventArray in ``store`` (covers Event and Header too)."""
    return store.generate_msgdef(EVENT_ARRAY)[1]


# ------------------------------------------------------------------------------------------
# EventArray bytes <-> arrays

_FIELDS = (("x", "u2"), ("y", "u2"), ("sec", "u4"), ("nsec", "u4"), ("p", "u1"))
_ROS1_EVENT = np.dtype({"names": [f for f, _ in _FIELDS], "formats": ["<" + t for _, t in _FIELDS],
                        "offsets": [0, 2, 4, 8, 12], "itemsize": 13})


def _align(pos: int, n: int) -> int:
    return (pos + n - 1) // n * n


def _cdr_event_layout() -> tuple[dict[str, int], int, dict[str, int], int]:
    """CDR offsets of the Event fields from the start of the (4-aligned) sequence data: event 0's
    offsets, event 1's start, event 1's offsets from its start, and the stride from event 1 on
    (primitives align to their size, so the first event packs differently)."""
    pos, starts, offs = 0, [], []
    for _ in range(3):
        o = {}
        for name, t in _FIELDS:
            pos = _align(pos, int(t[1:]))
            o[name] = pos
            pos += int(t[1:])
        starts.append(o["x"])
        offs.append(o)
    stride = starts[2] - starts[1]
    rel = {k: v - starts[1] for k, v in offs[1].items()}
    assert rel == {k: v - starts[2] for k, v in offs[2].items()}
    return offs[0], starts[1], rel, stride


_CDR_FIRST, _CDR_SECOND, _CDR_REL, _CDR_STRIDE = _cdr_event_layout()


def _cdr_events_size(n: int) -> int:
    if n == 0:
        return 0
    last = _CDR_FIRST if n == 1 else {k: _CDR_SECOND + (n - 2) * _CDR_STRIDE + v for k, v in _CDR_REL.items()}
    return last["p"] + 1


@dataclass
class EventArrayMsg:
    """One dvs_msgs/EventArray: header stamp (s), sensor size and the events' fields."""

    stamp: float
    height: int
    width: int
    x: np.ndarray
    y: np.ndarray
    t: np.ndarray
    p: np.ndarray


def _strided(buf: Any, dtype: str, offset: int, stride: int, count: int) -> np.ndarray:
    return np.ndarray((count,), dtype=np.dtype(dtype), buffer=buf, offset=offset, strides=(stride,))


def parse_event_array_ros1(raw: bytes | memoryview) -> EventArrayMsg:
    """ROS 1 serialisation: Header (seq, stamp, frame_id), height, width, count, 13-byte events."""
    buf = memoryview(raw)
    _, sec, nsec, slen = struct.unpack_from("<IIII", buf, 0)
    pos = 16 + slen
    height, width, n = struct.unpack_from("<III", buf, pos)
    pos += 12
    if pos + 13 * n > len(buf):
        raise ValueError(f"message of {len(buf)} bytes is too short for {n} events")
    a = np.frombuffer(buf, dtype=_ROS1_EVENT, count=n, offset=pos)
    t = a["sec"].astype(np.float64) + a["nsec"].astype(np.float64) * 1e-9
    return EventArrayMsg(sec + nsec * 1e-9, height, width, a["x"].copy(), a["y"].copy(), t,
                         a["p"].copy())


def parse_event_array_cdr(raw: bytes | memoryview) -> EventArrayMsg:
    """ROS 2 CDR (either byte order): encapsulation header, Header (stamp, frame_id), height,
    width, count, then the events with CDR alignment (relative to the end of the 4-byte header)."""
    buf = memoryview(raw)
    if len(buf) < 4 or buf[0] != 0 or buf[1] not in (0, 1):
        raise ValueError("not a CDR message (bad encapsulation header)")
    e = "<" if buf[1] == 1 else ">"
    sec, nsec, slen = struct.unpack_from(e + "iII", buf, 4)
    r = _align(12 + slen, 4)
    height, width, n = struct.unpack_from(e + "III", buf, 4 + r)
    base = 4 + r + 12
    if base + _cdr_events_size(n) > len(buf):
        raise ValueError(f"message of {len(buf)} bytes is too short for {n} events")
    out = {}
    for name, typ in _FIELDS:
        dt = e + typ
        v = np.empty(n, dtype=dt)
        if n:
            v[0] = _strided(buf, dt, base + _CDR_FIRST[name], 1, 1)[0]
        if n > 1:
            v[1:] = _strided(buf, dt, base + _CDR_SECOND + _CDR_REL[name], _CDR_STRIDE, n - 1)
        out[name] = v
    t = out["sec"].astype(np.float64) + out["nsec"].astype(np.float64) * 1e-9
    return EventArrayMsg(sec + nsec * 1e-9, height, width, out["x"].astype(np.uint16),
                         out["y"].astype(np.uint16), t, out["p"].astype(np.uint8))


def head_event_array(raw: bytes | memoryview, ros: int, k: int) -> bytes:
    """The same EventArray message cut to its first ``k`` events (count patched), for checking a
    message against rosbags' deserialiser without one Python object per event of it all."""
    buf = bytes(raw)
    if ros == 1:
        (slen,) = struct.unpack_from("<I", buf, 12)
        at, e = 16 + slen + 8, "<"
    else:
        e = "<" if buf[1] == 1 else ">"
        (slen,) = struct.unpack_from(e + "I", buf, 12)
        at = 4 + _align(12 + slen, 4) + 8
    (n,) = struct.unpack_from(e + "I", buf, at)
    k = min(k, n)
    size = 13 * k if ros == 1 else _cdr_events_size(k)
    return buf[:at] + struct.pack(e + "I", k) + buf[at + 4: at + 4 + size]


def _split_ns(t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    ns = np.rint(np.asarray(t, dtype=np.float64) * 1e9).astype(np.int64)
    return ns // 1_000_000_000, ns % 1_000_000_000


def serialize_event_array(ev: Events, height: int, width: int, stamp: float, frame_id: str,
                          ros: int, seq: int = 0) -> bytes:
    """One dvs_msgs/EventArray message of ``ev`` (polarity +1 -> true), ROS 1 or CDR (little
    endian), the same bytes as rosbags' serialisers (tested)."""
    n = len(ev)
    fid = frame_id.encode()
    ssec, snsec = (int(v) for v in _split_ns(stamp))
    sec, nsec = _split_ns(ev.t)
    cols = {"x": ev.x, "y": ev.y, "sec": sec, "nsec": nsec, "p": (ev.p > 0).astype(np.uint8)}
    if ros == 1:
        head = struct.pack("<IIII", seq, ssec, snsec, len(fid)) + fid + struct.pack("<III", height, width, n)
        a = np.zeros(n, dtype=_ROS1_EVENT)
        for name, _ in _FIELDS:
            a[name] = cols[name]
        return head + a.tobytes()
    r = 12 + len(fid) + 1
    pad = _align(r, 4) - r
    head = (b"\x00\x01\x00\x00" + struct.pack("<iII", ssec, snsec, len(fid) + 1) + fid + b"\x00"
            + b"\x00" * pad + struct.pack("<III", height, width, n))
    body = bytearray(_cdr_events_size(n))
    for name, typ in _FIELDS:
        dt = "<" + typ
        v = np.asarray(cols[name]).astype(dt)
        if n:
            _strided(body, dt, _CDR_FIRST[name], 1, 1)[0] = v[0]
        if n > 1:
            _strided(body, dt, _CDR_SECOND + _CDR_REL[name], _CDR_STRIDE, n - 1)[:] = v[1:]
    return head + bytes(body)


# ------------------------------------------------------------------------------------------
# reading


@dataclass(frozen=True)
class BagCamera:
    """sensor_msgs/CameraInfo: size, distortion model and coefficients, K (3, 3)."""

    height: int
    width: int
    distortion_model: str
    distortion: tuple[float, ...]
    K: np.ndarray

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])


def _stamp(header: Any) -> float:
    return int(header.stamp.sec) + int(header.stamp.nanosec) * 1e-9


def _first_line(e: BaseException) -> str:
    s = str(e).strip().splitlines()
    return s[0] if s else type(e).__name__


def _bag_errors() -> tuple[type[BaseException], ...]:
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    return (AnyReaderError, Reader1Error, Reader2Error, SerdeError, TypesysError, struct.error,
            ValueError, KeyError, IndexError, EOFError, AssertionError, UnicodeDecodeError,
            RuntimeError, OSError)  # RuntimeError: lz4 on a damaged chunk; OSError: bz2, truncated reads


class BagReader:
    """A ROS 1 or ROS 2 bag opened for reading (a context manager). Every read streams the bag's
    messages: nothing holds more than a chunk of events or one image at a time."""

    def __init__(self, path: str | Path):
        from rosbags.highlevel import AnyReader

        self.path = Path(path)
        if not self.path.exists():
            raise DataError(f"{self.path}: ROS bag is missing")
        if self.path.is_dir() and not (self.path / "metadata.yaml").is_file():
            raise DataError(f"{self.path}: not a ROS 2 bag folder (no metadata.yaml)")
        if self.path.is_file() and self.path.stat().st_size == 0:
            raise DataError(f"{self.path}: ROS bag is empty")
        self.ros = ros_version(self.path)
        self.store = typestore(self.ros)
        self._errors = _bag_errors()
        try:
            self.reader = AnyReader([self.path], default_typestore=self.store)
            self.reader.open()
        except self._errors as e:
            raise DataError(f"{self.path}: cannot read ROS {self.ros} bag (corrupt or truncated? "
                            f"{_first_line(e)})") from None

    def close(self) -> None:
        self.reader.close()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def topics(self) -> dict[str, tuple[str, int]]:
        """topic -> (message type, message count)."""
        out: dict[str, tuple[str, int]] = {}
        for c in self.reader.connections:
            typ, cnt = out.get(c.topic, (c.msgtype, 0))
            out[c.topic] = (typ, cnt + max(int(c.msgcount), 0))
        return out

    def find_topic(self, msgtype: str, topic: str | None, what: str, flag: str) -> str | None:
        """The topic of ``msgtype``: ``topic`` itself (which must exist and be of that type), or
        the only topic of that type (None if there is none; several are an error naming
        ``flag``, the option that picks one)."""
        tops = self.topics()
        short = msgtype.replace("/msg/", "/")
        if topic is not None:
            if topic not in tops:
                have = ", ".join(f"{k} ({v[0].replace('/msg/', '/')})" for k, v in sorted(tops.items()))
                raise DataError(f"{self.path}: no topic {topic} (expected {what} as {short}; the bag "
                                f"has: {have or 'no topics'})")
            if tops[topic][0] != msgtype:
                raise DataError(f"{self.path}: topic {topic} is {tops[topic][0].replace('/msg/', '/')}, "
                                f"expected {short} ({what})")
            return topic
        cands = sorted(k for k, v in tops.items() if v[0] == msgtype)
        if len(cands) > 1:
            raise DataError(f"{self.path}: several {short} topics ({', '.join(cands)}); pick the "
                            f"{what} with {flag}")
        return cands[0] if cands else None

    def _messages(self, topic: str) -> Iterator[tuple[Any, bytes]]:
        conns = [c for c in self.reader.connections if c.topic == topic]
        try:
            for conn, _, raw in self.reader.messages(connections=conns):
                yield conn, raw
        except self._errors as e:
            raise DataError(f"{self.path}: topic {topic}: cannot read messages (corrupt or "
                            f"truncated? {_first_line(e)})") from None

    def _deserialize(self, raw: bytes, msgtype: str, topic: str) -> Any:
        try:
            return self.reader.deserialize(raw, msgtype)
        except self._errors as e:
            raise DataError(f"{self.path}: topic {topic}: cannot decode a {msgtype} message "
                            f"({_first_line(e)})") from None

    def _check_event_definition(self, topic: str) -> None:
        try:
            have = event_array_md5(self.reader.typestore)
        except self._errors as e:
            raise DataError(f"{self.path}: topic {topic}: cannot read the EventArray definition "
                            f"({_first_line(e)})") from None
        if have != event_array_md5(self.store):
            raise DataError(f"{self.path}: topic {topic}: dvs_msgs/EventArray definition differs from "
                            "rpg_dvs_ros' (Header header, uint32 height, uint32 width, Event[] events; "
                            "Event: uint16 x, uint16 y, time ts, bool polarity)")

    def event_messages(self, topic: str | None = None) -> Iterator[EventArrayMsg]:
        """Every dvs_msgs/EventArray message of ``topic`` (default: the bag's only such topic)."""
        name = self.find_topic(EVENT_ARRAY, topic, "events", "data.events_topic / --events-topic")
        if name is None:
            raise DataError(f"{self.path}: no dvs_msgs/EventArray topic (expected events; the bag "
                            f"has: {self.topic_list()})")
        self._check_event_definition(name)
        parse = parse_event_array_ros1 if self.ros == 1 else parse_event_array_cdr
        first = True
        for _, raw in self._messages(name):
            try:
                m = parse(raw)
            except (ValueError, struct.error) as e:
                raise DataError(f"{self.path}: topic {name}: bad EventArray message ({e})") from None
            if first:
                self._cross_check(raw, m, name)
                first = False
            yield m

    def _cross_check(self, raw: bytes, m: EventArrayMsg, topic: str) -> None:
        """The fast parser against rosbags' deserialiser on the first 64 events of a message."""
        try:
            head = head_event_array(raw, self.ros, 64)
        except (struct.error, IndexError) as e:
            raise DataError(f"{self.path}: topic {topic}: bad EventArray message ({e})") from None
        msg = self._deserialize(head, EVENT_ARRAY, topic)
        evs = msg.events
        k = len(evs)
        ok = (k == min(64, len(m.t)) and int(msg.height) == m.height and int(msg.width) == m.width
              and all(int(evs[i].x) == int(m.x[i]) and int(evs[i].y) == int(m.y[i])
                      and bool(evs[i].polarity) == bool(m.p[i])
                      and abs(int(evs[i].ts.sec) + int(evs[i].ts.nanosec) * 1e-9 - m.t[i]) < 1e-6
                      for i in range(k)))
        if not ok:  # pragma: no cover - a layout bug, not a user error
            raise DataError(f"{self.path}: topic {topic}: EventArray layout not understood")

    def iter_events(self, topic: str | None = None, chunk: int = 1 << 20) -> Iterator[Events]:
        """Events of ``topic`` in chunks of about ``chunk`` events (whole messages), in bag order;
        polarity true -> +1, false -> -1; sensor size from the messages."""
        parts: list[EventArrayMsg] = []
        count = 0
        hw: tuple[int, int] | None = None
        for m in self.event_messages(topic):
            if m.height and m.width:
                hw = (m.height, m.width)
            if len(m.t):
                parts.append(m)
                count += len(m.t)
            if count >= chunk:
                yield _events_of(parts, hw)
                parts, count = [], 0
        if parts:
            yield _events_of(parts, hw)

    def images(self, topic: str, depth: bool = False) -> Iterator[tuple[float, np.ndarray]]:
        """(header stamp s, image) of every sensor_msgs/Image of ``topic``: colour as (H, W, 3)
        uint8 RGB (mono repeated), depth as (H, W) float32 metres (16UC1/mono16 in mm, 32FC1 in
        m; NaN/inf -> 0)."""
        self.find_topic(IMAGE, topic, "depth images" if depth else "colour images",
                        "--depth-topic" if depth else "--rgb-topic")
        for _, raw in self._messages(topic):
            msg = self._deserialize(raw, IMAGE, topic)
            yield _stamp(msg.header), decode_image(msg, depth, f"{self.path}: topic {topic}")

    def camera_info(self, topic: str) -> BagCamera:
        """The first sensor_msgs/CameraInfo of ``topic``."""
        self.find_topic(CAMERA_INFO, topic, "the camera", "--camera-info-topic")
        for _, raw in self._messages(topic):
            msg = self._deserialize(raw, CAMERA_INFO, topic)
            if self.ros == 1:  # ROS 1 names the arrays D, K; ROS 2 d, k
                d, k = msg.D, msg.K
            else:
                d, k = msg.d, msg.k
            return BagCamera(int(msg.height), int(msg.width), str(msg.distortion_model),
                             tuple(float(v) for v in np.asarray(d)), np.asarray(k, np.float64).reshape(3, 3))
        raise DataError(f"{self.path}: topic {topic} has no messages (expected a sensor_msgs/CameraInfo)")

    def poses(self, topic: str) -> tuple[np.ndarray, np.ndarray]:
        """Header stamps (N,) s and poses (N, 4, 4) of the geometry_msgs/PoseStamped of ``topic``."""
        from scipy.spatial.transform import Rotation

        self.find_topic(POSE, topic, "poses", "--pose-topic")
        ts, tr, qs = [], [], []
        for _, raw in self._messages(topic):
            msg = self._deserialize(raw, POSE, topic)
            p, q = msg.pose.position, msg.pose.orientation
            ts.append(_stamp(msg.header))
            tr.append((p.x, p.y, p.z))
            qs.append((q.x, q.y, q.z, q.w))
        if not ts:
            raise DataError(f"{self.path}: topic {topic} has no messages (expected "
                            "geometry_msgs/PoseStamped)")
        q = np.asarray(qs, np.float64)
        norm = np.linalg.norm(q, axis=1)
        if not np.all(norm > 0.5):
            raise DataError(f"{self.path}: topic {topic}: pose {int(np.argmin(norm > 0.5))} has a "
                            "quaternion of norm ~0")
        T = np.tile(np.eye(4), (len(ts), 1, 1))
        T[:, :3, :3] = Rotation.from_quat(q / norm[:, None]).as_matrix()
        T[:, :3, 3] = tr
        return np.asarray(ts, np.float64), T

    def topic_list(self) -> str:
        return ", ".join(f"{k} ({v[0].replace('/msg/', '/')})" for k, v in sorted(self.topics().items())) \
            or "no topics"


def _events_of(parts: list[EventArrayMsg], hw: tuple[int, int] | None) -> Events:
    h, w = hw if hw is not None else (None, None)
    p = np.concatenate([m.p for m in parts])
    return Events(np.concatenate([m.x for m in parts]), np.concatenate([m.y for m in parts]),
                  np.concatenate([m.t for m in parts]), np.where(p > 0, 1, -1), h, w)


def decode_image(msg: Any, depth: bool, where: str) -> np.ndarray:
    """A deserialised sensor_msgs/Image as RGB uint8 (H, W, 3) or depth float32 metres (H, W)."""
    h, w, enc, step = int(msg.height), int(msg.width), str(msg.encoding), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if depth:
        if enc not in DEPTH_ENCODINGS:
            raise DataError(f"{where}: depth image encoding {enc!r}, expected one of "
                            f"{', '.join(DEPTH_ENCODINGS)}")
        dt = np.dtype((">" if msg.is_bigendian else "<") + ("f4" if enc == "32FC1" else "u2"))
        rows = _rows(data, h, w * dt.itemsize, step, where)
        d = np.frombuffer(rows.tobytes(), dtype=dt).reshape(h, w).astype(np.float32) * np.float32(
            DEPTH_ENCODINGS[enc])
        d[~np.isfinite(d)] = 0.0
        return d
    channels = {"rgb8": 3, "bgr8": 3, "8UC3": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8UC1": 1}
    if enc not in channels:
        raise DataError(f"{where}: colour image encoding {enc!r}, expected one of "
                        f"{', '.join(COLOUR_ENCODINGS)}")
    c = channels[enc]
    img = _rows(data, h, w * c, step, where).reshape(h, w, c)
    if c == 1:
        return np.repeat(img, 3, axis=2)
    if enc in ("bgr8", "bgra8", "8UC3"):  # 8UC3 is OpenCV's BGR
        img = img[:, :, 2::-1]
    return np.ascontiguousarray(img[:, :, :3])


def _rows(data: np.ndarray, h: int, row_bytes: int, step: int, where: str) -> np.ndarray:
    if step < row_bytes or data.size < step * (h - 1) + row_bytes:
        raise DataError(f"{where}: image data of {data.size} bytes, expected {h} rows of "
                        f"{row_bytes} bytes (step {step})")
    return np.lib.stride_tricks.as_strided(data, (h, row_bytes), (step, 1)).copy()


def iter_bag_events(path: str | Path, topic: str | None = None, chunk: int = 1 << 20) -> Iterator[Events]:
    """:meth:`BagReader.iter_events` of the bag at ``path`` (opened and closed here; unvalidated)."""
    with BagReader(path) as bag:
        yield from bag.iter_events(topic, chunk)


# ------------------------------------------------------------------------------------------
# writing


class BagWriter:
    """Write a ROS 1 bag (``.bag``) or a ROS 2 bag folder (anything else; ``storage`` sqlite3 or
    mcap), atomically: into a hidden sibling that is renamed over ``path`` by a clean ``close()``
    (an exception leaves nothing). ``force`` replaces an existing bag."""

    def __init__(self, path: str | Path, *, storage: str = "sqlite3", force: bool = False,
                 frame_id: str = "camera"):
        self.path = Path(path)
        self.ros = ros_version(self.path)
        if storage not in BAG_STORAGES:
            raise DataError(f"--bag-storage: expected one of {', '.join(BAG_STORAGES)}, got {storage!r}")
        if self.path.exists():
            if not force:
                raise DataError(f"{self.path}: exists already (use --force to overwrite)")
            if self.path.is_dir() and not (self.path / "metadata.yaml").is_file():
                raise DataError(f"{self.path}: a folder that is not a ROS 2 bag is in the way")
        self.force = force
        self.frame_id = frame_id
        self.store = typestore(self.ros)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # a hidden sibling folder holds the bag under its final name (a ROS 2 bag names its storage
        # file after its folder), so the rename leaves the bag as if written in place
        self.tmp_dir = self.path.with_name(f".{self.path.name}.{os.getpid()}.partial")
        _remove(self.tmp_dir)
        self.tmp_dir.mkdir()
        self.tmp = self.tmp_dir / self.path.name
        try:
            if self.ros == 1:
                from rosbags.rosbag1 import Writer

                self.w = Writer(self.tmp)
            else:
                from rosbags.rosbag2 import StoragePlugin, Writer

                plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
                self.w = Writer(self.tmp, version=8, storage_plugin=plugin)
            self.w.open()
        except BaseException:
            _remove(self.tmp_dir)
            raise
        self.conns: dict[str, Any] = {}
        self.seq: dict[str, int] = {}
        self.messages = 0

    def _conn(self, topic: str, msgtype: str) -> Any:
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=self.store)
            self.seq[topic] = 0
        return self.conns[topic]

    def _write(self, topic: str, msgtype: str, stamp: float, data: bytes | memoryview) -> None:
        conn = self._conn(topic, msgtype)
        self.w.write(conn, int(np.rint(stamp * 1e9)), data)
        self.seq[topic] += 1
        self.messages += 1

    def _header(self, topic: str, stamp: float) -> Any:
        T = self.store.types
        sec, nsec = (int(v) for v in _split_ns(stamp))
        time = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
        if self.ros == 1:  # ROS 1's Header has a sequence number
            return T["std_msgs/msg/Header"](seq=self.seq.get(topic, 0), stamp=time, frame_id=self.frame_id)
        return T["std_msgs/msg/Header"](stamp=time, frame_id=self.frame_id)

    def _serialize(self, msg: Any, msgtype: str) -> memoryview:
        if self.ros == 1:
            return self.store.serialize_ros1(msg, msgtype)
        return self.store.serialize_cdr(msg, msgtype)

    def events(self, topic: str, ev: Events, height: int, width: int, max_events: int = 100_000) -> None:
        """``ev`` (sorted by time) as EventArray messages of at most ``max_events`` events, each
        stamped with its first event's time; nothing for no events."""
        for a in range(0, len(ev), max_events):
            part = ev.take(slice(a, a + max_events))
            stamp = float(part.t[0])
            data = serialize_event_array(part, height, width, stamp, self.frame_id, self.ros,
                                         self.seq.get(topic, 0))
            self._write(topic, EVENT_ARRAY, stamp, data)

    def image(self, topic: str, stamp: float, img: np.ndarray) -> None:
        """A colour image (H, W, 3) uint8 RGB as rgb8, or a depth image (H, W) float32 metres as
        32FC1."""
        img = np.ascontiguousarray(img)
        if img.ndim == 3:
            if img.dtype != np.uint8 or img.shape[2] != 3:
                raise ValueError("BagWriter.image: colour images must be (H, W, 3) uint8")
            enc, step = "rgb8", img.shape[1] * 3
        elif img.ndim == 2:
            img = img.astype("<f4")
            enc, step = "32FC1", img.shape[1] * 4
        else:
            raise ValueError("BagWriter.image: expected (H, W, 3) uint8 or (H, W) float32")
        msg = self.store.types[IMAGE](header=self._header(topic, stamp), height=img.shape[0],
                                      width=img.shape[1], encoding=enc, is_bigendian=0, step=step,
                                      data=np.frombuffer(img.tobytes(), np.uint8))
        self._write(topic, IMAGE, stamp, self._serialize(msg, IMAGE))

    def camera_info(self, topic: str, stamp: float, height: int, width: int, K: np.ndarray,
                    distortion: tuple[float, ...] = ()) -> None:
        """A CameraInfo (plumb_bob distortion, identity R, P = [K | 0])."""
        T = self.store.types
        K = np.asarray(K, np.float64).reshape(3, 3)
        d = np.asarray(list(distortion) + [0.0] * max(0, 5 - len(distortion)), np.float64)
        P = np.zeros((3, 4))
        P[:, :3] = K
        arrays = {"d": d, "k": K.ravel(), "r": np.eye(3).ravel(), "p": P.ravel()}
        if self.ros == 1:  # ROS 1's field names are upper case
            arrays = {k.upper(): v for k, v in arrays.items()}
        roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                    do_rectify=False)
        msg = T[CAMERA_INFO](header=self._header(topic, stamp), height=height, width=width,
                             distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi, **arrays)
        self._write(topic, CAMERA_INFO, stamp, self._serialize(msg, CAMERA_INFO))

    def pose(self, topic: str, stamp: float, c2w: np.ndarray) -> None:
        """A PoseStamped of the camera-to-world pose ``c2w`` (4, 4)."""
        from scipy.spatial.transform import Rotation

        T = self.store.types
        c2w = np.asarray(c2w, np.float64)
        qx, qy, qz, qw = Rotation.from_matrix(c2w[:3, :3]).as_quat()
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(c2w[0, 3]), y=float(c2w[1, 3]), z=float(c2w[2, 3])),
            orientation=T["geometry_msgs/msg/Quaternion"](x=float(qx), y=float(qy), z=float(qz), w=float(qw)))
        msg = T[POSE](header=self._header(topic, stamp), pose=pose)
        self._write(topic, POSE, stamp, self._serialize(msg, POSE))

    def close(self) -> None:
        self.w.close()
        if self.path.exists() and self.force:
            _remove(self.path)
        os.replace(self.tmp, self.path)
        _remove(self.tmp_dir)

    def abort(self) -> None:
        try:
            self.w.abort()
        except Exception:  # noqa: BLE001 - the partial bag is removed either way
            pass
        _remove(self.tmp_dir)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, et: Any, e: Any, tb: Any) -> None:
        if et is None:
            self.close()
        else:
            self.abort()


def _remove(p: Path) -> None:
    if p.is_dir():
        shutil.rmtree(p)
    elif p.exists():
        p.unlink()
