"""Recordings: ROS 1 / ROS 2 bags (rosbags) and AEDAT4 files, read and (bags) written.

Bags written by rosbags itself with its standard serialisers (dvs_msgs registered, sensor_msgs,
geometry_msgs) are read back by our readers, and bags of our writer are read back by rosbags.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from evennicer.cli.main import main
from evennicer.errors import DataError
from evennicer.events import bags
from evennicer.events.eventset import Events
from evennicer.events.raw_readers import read_events

H, W = 24, 32


def random_events(n: int, seed: int = 0, t0: float = 1.5, h: int = H, w: int = W) -> Events:
    rng = np.random.default_rng(seed)
    t = t0 + np.sort(rng.integers(0, 2_000_000, n)) * 1e-6  # whole microseconds
    return Events(rng.integers(0, w, n), rng.integers(0, h, n), t, rng.choice([-1, 1], n), h, w)


def _time(store, t: float):
    ns = int(round(t * 1e9))
    return store.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def _header(store, ros: int, t: float, frame_id: str = "cam", seq: int = 0):
    if ros == 1:
        return store.types["std_msgs/msg/Header"](seq=seq, stamp=_time(store, t), frame_id=frame_id)
    return store.types["std_msgs/msg/Header"](stamp=_time(store, t), frame_id=frame_id)


def rosbags_event_array(store, ros: int, ev: Events, stamp: float, frame_id: str = "cam", seq: int = 0,
                        hw: tuple[int, int] = (H, W)):
    """A dvs_msgs/EventArray built from rosbags' own message classes."""
    E = store.types[bags.EVENT]
    events = [E(x=int(ev.x[i]), y=int(ev.y[i]), ts=_time(store, float(ev.t[i])), polarity=bool(ev.p[i] > 0))
              for i in range(len(ev))]
    return store.types[bags.EVENT_ARRAY](header=_header(store, ros, stamp, frame_id, seq), height=hw[0],
                                         width=hw[1], events=events)


def rosbags_serialize(store, ros: int, msg, typ: str, little: bool = True) -> bytes:
    if ros == 1:
        return bytes(store.serialize_ros1(msg, typ))
    return bytes(store.serialize_cdr(msg, typ, little_endian=little))


# ------------------------------------------------------------------ EventArray bytes


def test_registered_dvs_msgs_hash_like_rpg_dvs_ros():
    # the md5 `rosbag info` prints for rpg_dvs_ros' dvs_msgs/EventArray (ECD, MVSEC, VECtor bags),
    # so ROS 1 tools with dvs_msgs read our bags, and real bags pass the definition check
    store = bags.typestore(1)
    assert bags.event_array_md5(store) == "5e8beee5a6c107e504c2e78903c224b8"
    assert store.generate_msgdef(bags.IMAGE)[1] == "060021388200f6f0f447d0fcd9c64743"


@pytest.mark.parametrize("ros", [1, 2])
def test_event_array_bytes_equal_rosbags_serialiser_both_ways(ros):
    store = bags.typestore(ros)
    parse = bags.parse_event_array_ros1 if ros == 1 else bags.parse_event_array_cdr
    for n in (0, 1, 2, 3, 7):
        for fid in ("", "a", "ab", "abc", "cam0"):  # every alignment of the sequence's start
            ev = random_events(n, seed=n)
            msg = rosbags_event_array(store, ros, ev, 3.25, fid, seq=4)
            ref = rosbags_serialize(store, ros, msg, bags.EVENT_ARRAY)
            mine = bags.serialize_event_array(ev, H, W, 3.25, fid, ros, seq=4)
            assert mine == ref, (n, fid)
            m = parse(ref)
            assert (m.height, m.width, m.stamp) == (H, W, 3.25)
            np.testing.assert_array_equal(m.x, ev.x)
            np.testing.assert_array_equal(m.y, ev.y)
            np.testing.assert_array_equal(m.p, (ev.p > 0).astype(np.uint8))
            np.testing.assert_allclose(m.t, ev.t, rtol=0, atol=1e-9)
            # the first k events as a message of its own, as rosbags decodes it
            head = bags.head_event_array(ref, ros, 2)
            deser = store.deserialize_ros1 if ros == 1 else store.deserialize_cdr
            got = deser(head, bags.EVENT_ARRAY).events
            assert [(e.x, e.y, e.polarity) for e in got] == [
                (int(ev.x[i]), int(ev.y[i]), bool(ev.p[i] > 0)) for i in range(min(2, n))]
    if ros == 2:  # big-endian CDR is read too
        ev = random_events(5, seed=9)
        big = rosbags_serialize(store, 2, rosbags_event_array(store, 2, ev, 1.0, "xy"), bags.EVENT_ARRAY,
                                little=False)
        m = bags.parse_event_array_cdr(big)
        np.testing.assert_array_equal(m.x, ev.x)
        np.testing.assert_allclose(m.t, ev.t, rtol=0, atol=1e-9)


# ------------------------------------------------------------------ bags written by rosbags itself


def rgb_image(i: int, h: int = H, w: int = W) -> np.ndarray:
    rng = np.random.default_rng(100 + i)
    return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)


def depth_mm(i: int, h: int = H, w: int = W) -> np.ndarray:
    rng = np.random.default_rng(200 + i)
    return rng.integers(300, 5000, (h, w)).astype(np.uint16)


def pose(i: int) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.1 * i, -0.05 * i, 0.02]).as_matrix()
    T[:3, 3] = (0.1 * i, -0.2, 1.0 + 0.01 * i)
    return T


K = np.array([[30.0, 0, 15.5], [0, 31.0, 11.5], [0, 0, 1]])


def write_rosbags_bag(path: Path, ros: int, ev_chunks: list[Events], n_frames: int, storage: str = "sqlite3",
                      image_topic: str = "/cam/image_raw", depth_topic: str = "/cam/depth/image_raw",
                      hw: tuple[int, int] = (H, W)) -> None:
    """A bag written by rosbags' own writer and serialisers (no code of ours)."""
    store = bags.typestore(ros)
    T = store.types
    if ros == 1:
        from rosbags.rosbag1 import Writer

        w = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap"
                   else StoragePlugin.SQLITE3)

    def ser(msg, typ):
        return store.serialize_ros1(msg, typ) if ros == 1 else store.serialize_cdr(msg, typ)

    with w:
        ce = w.add_connection("/dvs/events", bags.EVENT_ARRAY, typestore=store)
        ci = w.add_connection(image_topic, bags.IMAGE, typestore=store)
        cd = w.add_connection(depth_topic, bags.IMAGE, typestore=store)
        cc = w.add_connection("/cam/camera_info", bags.CAMERA_INFO, typestore=store)
        cp = w.add_connection("/cam/pose", bags.POSE, typestore=store)
        for k, ev in enumerate(ev_chunks):
            stamp = float(ev.t[0])
            w.write(ce, int(round(stamp * 1e9)), ser(rosbags_event_array(store, ros, ev, stamp, seq=k, hw=hw),
                                                     bags.EVENT_ARRAY))
        arrays = {"d": np.array([0.1, -0.01, 0.0, 0.0, 0.0]), "k": K.ravel(), "r": np.eye(3).ravel(),
                  "p": np.c_[K, np.zeros(3)].ravel()}
        if ros == 1:
            arrays = {k.upper(): v for k, v in arrays.items()}
        roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                   do_rectify=False)
        info = T[bags.CAMERA_INFO](header=_header(store, ros, 1.5), height=H, width=W,
                                   distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi, **arrays)
        w.write(cc, int(1.5e9), ser(info, bags.CAMERA_INFO))
        for i in range(n_frames):
            t = 1.5 + 0.1 * i
            img = T[bags.IMAGE](header=_header(store, ros, t), height=H, width=W, encoding="bgr8",
                                is_bigendian=0, step=W * 3, data=rgb_image(i)[:, :, ::-1].ravel().copy())
            w.write(ci, int(round(t * 1e9)), ser(img, bags.IMAGE))
            d = T[bags.IMAGE](header=_header(store, ros, t), height=H, width=W, encoding="16UC1",
                              is_bigendian=0, step=W * 2,
                              data=np.frombuffer(depth_mm(i).astype("<u2").tobytes(), np.uint8).copy())
            w.write(cd, int(round(t * 1e9)), ser(d, bags.IMAGE))
            from scipy.spatial.transform import Rotation

            P = pose(i)
            q = Rotation.from_matrix(P[:3, :3]).as_quat()
            ps = T[bags.POSE](header=_header(store, ros, t), pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=P[0, 3], y=P[1, 3], z=P[2, 3]),
                orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))
            w.write(cp, int(round(t * 1e9)), ser(ps, bags.POSE))


BAG_KINDS = [(1, "rec.bag", "sqlite3"), (2, "rec2", "sqlite3"), (2, "rec2m", "mcap")]


@pytest.mark.parametrize("ros,name,storage", BAG_KINDS)
def test_reader_reads_a_bag_written_by_rosbags(tmp_path, ros, name, storage):
    ev = random_events(3000, seed=ros)
    chunks = [ev.take(slice(a, a + 700)) for a in range(0, 3000, 700)]
    path = tmp_path / name
    write_rosbags_bag(path, ros, chunks, n_frames=4, storage=storage)
    got = read_events(path)
    assert (got.height, got.width) == (H, W) and len(got) == 3000
    np.testing.assert_array_equal(got.x, ev.x)
    np.testing.assert_array_equal(got.y, ev.y)
    np.testing.assert_array_equal(got.p, ev.p)
    np.testing.assert_allclose(got.t, ev.t, rtol=0, atol=1e-6)
    with bags.BagReader(path) as b:
        # chunked: whole messages, about `chunk` events each, the same events in order
        parts = list(b.iter_events(chunk=1000))
        assert [len(p) for p in parts] == [1400, 1400, 200]
        np.testing.assert_array_equal(np.concatenate([p.x for p in parts]), ev.x)
        imgs = list(b.images("/cam/image_raw"))
        assert [round(t, 6) for t, _ in imgs] == [1.5, 1.6, 1.7, 1.8]
        for i, (_, img) in enumerate(imgs):
            np.testing.assert_array_equal(img, rgb_image(i))  # bgr8 -> RGB
        deps = list(b.images("/cam/depth/image_raw", depth=True))
        np.testing.assert_allclose(deps[2][1], depth_mm(2) * 1e-3, rtol=1e-6)
        cam = b.camera_info("/cam/camera_info")
        assert (cam.height, cam.width, cam.distortion_model) == (H, W, "plumb_bob")
        np.testing.assert_array_equal(cam.K, K)
        assert cam.distortion[:2] == (0.1, -0.01)
        ts, T = b.poses("/cam/pose")
        np.testing.assert_allclose(T, np.stack([pose(i) for i in range(4)]), atol=1e-12)
    if ros == 2:  # a ROS 2 bag's storage file opens by itself too
        db = next(path.glob("*.mcap" if storage == "mcap" else "*.db3"))
        assert len(read_events(db)) == 3000


@pytest.mark.parametrize("ros,name,storage", BAG_KINDS)
def test_writer_bag_read_back_by_rosbags(tmp_path, ros, name, storage):
    from rosbags.highlevel import AnyReader

    ev = random_events(25_017, seed=3)
    path = tmp_path / name
    with bags.BagWriter(path, storage=storage) as w:
        w.camera_info("/camera/camera_info", 1.5, H, W, K, (0.1, 0.0, 0.0, 0.0))
        w.events("/dvs/events", ev, H, W, max_events=10_000)  # messages of <= 10,000 events
        w.image("/camera/image_raw", 1.6, rgb_image(0))
        w.image("/camera/depth", 1.6, depth_mm(0) * 1e-3)
        w.pose("/camera/pose", 1.6, pose(3))
    assert path.exists() and not list(tmp_path.glob(".*partial*"))
    with AnyReader([path]) as r:  # rosbags on its own, with the definitions stored in the bag
        msgs = {}
        for conn, _, raw in r.messages():
            msgs.setdefault(conn.topic, []).append(r.deserialize(raw, conn.msgtype))
    arrays = msgs["/dvs/events"]
    assert [len(m.events) for m in arrays] == [10_000, 10_000, 5_017]
    assert (arrays[0].height, arrays[0].width) == (H, W)
    e = arrays[2].events[-1]
    assert (e.x, e.y, e.polarity) == (ev.x[-1], ev.y[-1], bool(ev.p[-1] > 0))
    assert abs(e.ts.sec + e.ts.nanosec * 1e-9 - ev.t[-1]) < 1e-6
    img = msgs["/camera/image_raw"][0]
    assert img.encoding == "rgb8"
    np.testing.assert_array_equal(np.asarray(img.data).reshape(H, W, 3), rgb_image(0))
    dep = msgs["/camera/depth"][0]
    assert dep.encoding == "32FC1"
    np.testing.assert_allclose(np.frombuffer(np.asarray(dep.data).tobytes(), "<f4").reshape(H, W),
                               depth_mm(0) * 1e-3, rtol=1e-6)
    p = msgs["/camera/pose"][0].pose
    assert (p.position.x, p.position.y, p.position.z) == pytest.approx(tuple(pose(3)[:3, 3]))
    info = msgs["/camera/camera_info"][0]
    np.testing.assert_array_equal(np.asarray(info.K if ros == 1 else info.k).reshape(3, 3), K)
    # and our reader gets the same events
    got = read_events(path)
    np.testing.assert_array_equal(got.x, ev.x)
    np.testing.assert_allclose(got.t, ev.t, rtol=0, atol=1e-6)
    with pytest.raises(DataError, match="exists already"):
        bags.BagWriter(path)


def test_writer_leaves_nothing_on_an_exception(tmp_path):
    path = tmp_path / "x.bag"
    with pytest.raises(RuntimeError), bags.BagWriter(path) as w:
        w.events("/dvs/events", random_events(10), H, W)
        raise RuntimeError("stop")
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ errors


def test_reader_errors_name_the_bag_and_topic(tmp_path):
    path = tmp_path / "rec.bag"
    write_rosbags_bag(path, 1, [random_events(50)], n_frames=1)
    with pytest.raises(DataError, match=r"rec.bag: no topic /nope \(expected events as dvs_msgs/EventArray"):
        read_events(path, topic="/nope")
    with pytest.raises(DataError, match=r"topic /cam/image_raw is sensor_msgs/Image, expected "
                                        r"dvs_msgs/EventArray"):
        read_events(path, topic="/cam/image_raw")
    with bags.BagReader(path) as b, pytest.raises(DataError, match="depth image encoding 'bgr8'"):
        list(b.images("/cam/image_raw", depth=True))
    # a bag without events
    store = bags.typestore(1)
    from rosbags.rosbag1 import Writer

    empty = tmp_path / "noev.bag"
    with Writer(empty) as w:
        c = w.add_connection("/x", bags.POSE, typestore=store)
        w.write(c, 1, store.serialize_ros1(store.types[bags.POSE](
            header=_header(store, 1, 0.0), pose=store.types["geometry_msgs/msg/Pose"](
                position=store.types["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                orientation=store.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))),
            bags.POSE))
    with pytest.raises(DataError, match=r"noev.bag: no dvs_msgs/EventArray topic "
                                        r".*/x \(geometry_msgs/PoseStamped\)"):
        read_events(empty)


def test_bag_events_are_checked_chunk_by_chunk(tmp_path):
    late, early = random_events(300, seed=1, t0=5.0), random_events(200, seed=2, t0=1.0)
    path = tmp_path / "order.bag"
    with bags.BagWriter(path) as w:  # the second message (stamped 5.x s) goes back to 1 s
        w.events("/dvs/events", Events.concat([late, early]), H, W, max_events=250)
    with pytest.raises(DataError, match=r"order.bag: timestamps decrease at event 300 "
                                        r"\(1\.\d+ s after 6\.\d+ s\)"):
        read_events(path)
    got = read_events(path, sort=True)
    np.testing.assert_allclose(got.t, np.sort(np.r_[late.t, early.t]), atol=1e-6)
    outside = Events([3, W + 5, 4], [1, 2, 3], [1.0, 1.1, 1.2], [1, -1, 1], H, W)
    path = tmp_path / "outside.bag"
    with bags.BagWriter(path) as w:
        w.events("/dvs/events", outside, H, W)
    with pytest.raises(DataError, match=rf"outside.bag: event 1 at \(x={W + 5}, y=2\) lies outside "
                                        rf"the {W}x{H}"):
        read_events(path)
    assert len(read_events(path, clip=True)) == 2


def test_reader_refuses_a_different_event_definition(tmp_path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)  # an EventArray of another layout (float32 x)
    store.register({**get_types_from_msg("float32 x\nuint16 y\ntime ts\nbool polarity\n", bags.EVENT),
                    **get_types_from_msg(bags.DVS_EVENT_ARRAY_MSG, bags.EVENT_ARRAY)})
    path = tmp_path / "other.bag"
    msg = store.types[bags.EVENT_ARRAY](header=_header(store, 1, 0.0), height=H, width=W, events=[
        store.types[bags.EVENT](x=1.0, y=2, ts=_time(store, 0.5), polarity=True)])
    with Writer(path) as w:
        c = w.add_connection("/dvs/events", bags.EVENT_ARRAY, typestore=store)
        w.write(c, 1, store.serialize_ros1(msg, bags.EVENT_ARRAY))
    with pytest.raises(DataError, match="definition differs"):
        read_events(path)


def corrupt_files(tmp_path: Path) -> dict[str, Path]:
    good = tmp_path / "good.bag"
    write_rosbags_bag(good, 1, [random_events(2000)], n_frames=2)
    data = good.read_bytes()
    trunc = tmp_path / "trunc.bag"
    trunc.write_bytes(data[: len(data) // 2])
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag at all\n" * 40)
    junk2 = tmp_path / "junk.mcap"
    junk2.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 100)
    from rosbags.rosbag1 import Writer

    lz4 = tmp_path / "lz4.bag"  # an LZ4-compressed bag with a damaged chunk: its index is intact
    store = bags.typestore(1)
    w = Writer(lz4)
    w.set_compression(Writer.CompressionFormat.LZ4)
    ev = random_events(200_000, seed=4)
    with w:
        c = w.add_connection("/dvs/events", bags.EVENT_ARRAY, typestore=store)
        for a in range(0, len(ev), 20_000):
            part = ev.take(slice(a, a + 20_000))
            w.write(c, int(part.t[0] * 1e9), bags.serialize_event_array(part, H, W, float(part.t[0]), "c", 1))
    b = bytearray(lz4.read_bytes())
    b[len(b) // 2: len(b) // 2 + 2000] = bytes(2000)
    lz4.write_bytes(bytes(b))
    junk3 = tmp_path / "junk.db3"
    junk3.write_bytes(b"SQLite format 3\x00" + b"\x07" * 200)
    folder = tmp_path / "junk_ros2"
    folder.mkdir()
    (folder / "metadata.yaml").write_text("rosbag2_bagfile_information: [1, 2\n")
    aedat = tmp_path / "junk.aedat4"
    aedat.write_bytes(b"#!AER-DAT4.0\r\n" + b"\xff" * 64)
    return {"trunc": trunc, "junk": junk, "lz4": lz4, "mcap": junk2, "db3": junk3, "ros2": folder,
            "aedat4": aedat}


def test_corrupt_recordings_are_one_line_errors(tmp_path):
    for name, path in corrupt_files(tmp_path).items():
        with pytest.raises(DataError) as e:
            read_events(path)
        msg = str(e.value)
        assert msg.startswith(str(path)) and "\n" not in msg, (name, msg)


# ------------------------------------------------------------------ CLI


def _one_line_error(capsys, rc: int, *needles: str) -> str:
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for s in needles:
        assert s in err, (s, err)
    return err


def test_cli_events_writes_a_bag_and_reads_it_back(tmp_path, capsys):
    import json

    from test_events_cli import replica_folder

    frames = replica_folder(tmp_path / "seq")
    for bag_name in ("sim.bag", "sim_ros2"):
        rc = main(["events", str(tmp_path / "seq"), "--json", "--force", "--set", "simulator.refractory=0",
                   "--bag", str(tmp_path / bag_name)])
        assert rc == 0
        res = json.loads(capsys.readouterr().out)
        assert str(tmp_path / bag_name) in res["files"]
        h5 = read_events(tmp_path / "seq" / "events" / "events.h5")
        got = read_events(tmp_path / bag_name)
        assert len(got) == len(h5) == res["events"] > 100
        np.testing.assert_array_equal(got.x, h5.x)
        np.testing.assert_array_equal(got.p, h5.p)
        np.testing.assert_allclose(got.t, h5.t, rtol=0, atol=1e-6)  # the HDF5 holds microseconds
        with bags.BagReader(tmp_path / bag_name) as b:
            imgs = list(b.images("/camera/image_raw"))
            assert len(imgs) == 6
            np.testing.assert_array_equal(imgs[3][1], frames[3])
    # a bag into a dataset folder: events.h5 streamed, rgb.txt + images
    rc = main(["events", str(tmp_path / "sim.bag"), "--out", str(tmp_path / "imp"), "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["events"] == len(got) and res["frames"] == 6 and (res["height"], res["width"]) == (48, 64)
    back = read_events(tmp_path / "imp" / "events" / "events.h5")
    np.testing.assert_array_equal(back.x, got.x)
    lines = [ln for ln in (tmp_path / "imp" / "rgb.txt").read_text().splitlines() if not ln.startswith("#")]
    assert len(lines) == 6
    # pairs mode has no raw events to write
    rc = main(["events", str(tmp_path / "seq"), "--mode", "pairs", "--force", "--bag",
               str(tmp_path / "p.bag")])
    _one_line_error(capsys, rc, "--bag: needs --mode stream")
    rc = main(["events", str(tmp_path / "seq"), "--out", str(tmp_path / "fresh"), "--quiet", "--bag",
               str(tmp_path / "sim.bag")])  # no --force: the bag is kept
    _one_line_error(capsys, rc, "sim.bag: exists already")


def test_cli_imports_a_rosbags_bag_with_frames_depth_poses_camera(tmp_path, capsys):
    from evennicer.data.io import read_depth_png, read_rgb, read_tum_trajectory

    path = tmp_path / "rec2"
    write_rosbags_bag(path, 2, [random_events(500)], n_frames=3)
    rc = main(["events", str(path), "--quiet"])
    assert rc == 0
    out = tmp_path / "rec2_dataset"
    assert len(read_events(out / "events" / "events.h5")) == 500
    rgb = [ln.split() for ln in (out / "rgb.txt").read_text().splitlines() if not ln.startswith("#")]
    dep = [ln.split() for ln in (out / "depth.txt").read_text().splitlines() if not ln.startswith("#")]
    assert len(rgb) == len(dep) == 3
    np.testing.assert_array_equal(read_rgb(out / rgb[1][1]), rgb_image(1))
    np.testing.assert_allclose(read_depth_png(out / dep[1][1], 5000.0), depth_mm(1) * 1e-3, atol=1e-4)
    ts, T = read_tum_trajectory(out / "groundtruth.txt")
    np.testing.assert_allclose(T[2], pose(2), atol=1e-8)
    cfg_text = (out / "config.yaml").read_text()
    assert "inherit_from: tum/tum.yaml" in cfg_text and "fx: 30.0" in cfg_text
    from evennicer.config import load_config

    cfg = load_config(str(out / "config.yaml"))
    assert (cfg.camera.width, cfg.camera.height, cfg.camera.fy) == (W, H, 31.0)
    assert cfg.data.events_path.endswith("events.h5") and cfg.data.dataset == "tum"
    # second time: refuses to overwrite
    _one_line_error(capsys, main(["events", str(path), "--quiet"]), "exist already")


def test_cli_recording_errors_are_one_line(tmp_path, capsys):
    path = tmp_path / "rec.bag"
    write_rosbags_bag(path, 1, [random_events(100)], n_frames=1, image_topic="/a/image",
                      depth_topic="/b/image")  # two colour topics, no depth-named one
    _one_line_error(capsys, main(["events", str(path), "--events-topic", "/nope"]),
                    "rec.bag: no topic /nope", "dvs_msgs/EventArray")
    _one_line_error(capsys, main(["events", str(path), "--events-topic", "/a/image"]),
                    "topic /a/image is sensor_msgs/Image, expected dvs_msgs/EventArray")
    _one_line_error(capsys, main(["events", str(path), "--out", str(tmp_path / "o")]),
                    "several sensor_msgs/Image topics", "--rgb-topic")
    _one_line_error(capsys, main(["events", str(path), "--rgb-topic", "/cam/pose", "--out",
                                  str(tmp_path / "o")]),
                    "topic /cam/pose is geometry_msgs/PoseStamped, expected sensor_msgs/Image")
    _one_line_error(capsys, main(["events", str(path), "--png"]), "--png apply to dataset folders")
    _one_line_error(capsys, main(["events", str(tmp_path), "--events-topic", "/x"]), "apply to recordings")
    assert main(["events", str(path), "--events-only", "--out", str(tmp_path / "o2"), "--quiet"]) == 0
    for name, bad in corrupt_files(tmp_path).items():
        _one_line_error(capsys, main(["events", str(bad), "--out", str(tmp_path / f"o_{name}")]), str(bad))
        assert not (tmp_path / f"o_{name}" / "events" / "events.h5").exists()
    _one_line_error(capsys, main(["events", str(tmp_path / "missing.bag")]), "missing.bag", "missing")


def test_cli_corrupt_bag_in_a_subprocess_no_traceback(tmp_path):
    bad = tmp_path / "junk.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + b"\x01" * 300)
    r = subprocess.run([sys.executable, "-m", "evennicer", "events", str(bad)], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and r.stderr.count("\n") == 1
    assert str(bad) in r.stderr and "cannot read ROS 1 bag" in r.stderr


# ------------------------------------------------------------------ events_path = a bag


def test_attach_events_from_a_bag(tmp_path):
    from evennicer.events.attach import attach_events
    from evennicer.events.images import integrate
    from test_events_io import make_ds

    ev = random_events(4000, seed=7, t0=3e-7, h=12, w=16)  # no event within 0.3 us of a frame time
    path = tmp_path / "ev.bag"
    with bags.BagWriter(path) as w:
        w.events("/dvs/events", ev, 12, 16, max_events=900)
    ds = attach_events(make_ds(tmp_path, n=6), path)
    for i in range(1, 6):
        want = integrate(ev.x, ev.y, ev.t, ev.p, ds.timestamps[i - 1], ds.timestamps[i], 12, 16, right=True)
        np.testing.assert_array_equal(ds.event_source(i), want)
    with pytest.raises(DataError, match=r"events from a 16x12 sensor, the frames are 32x24"):
        attach_events(make_ds(tmp_path, n=6, h=24, w=32), path)
    with pytest.raises(DataError, match="no topic /other"):
        attach_events(make_ds(tmp_path, n=6), path, topic="/other")


# ------------------------------------------------------------------ AEDAT4


def write_aedat4_with_dv(path: Path, ev: Events) -> None:
    """An AEDAT4 file written by iniVation's dv-processing (the format's own implementation)."""
    dv = pytest.importorskip("dv_processing")
    store = dv.EventStore()
    for i in range(len(ev)):
        store.push_back(int(round(ev.t[i] * 1e6)), int(ev.x[i]), int(ev.y[i]), bool(ev.p[i] > 0))
    cfg = dv.io.MonoCameraWriter.EventOnlyConfig("DVXplorer_test", (int(ev.width), int(ev.height)))
    writer = dv.io.MonoCameraWriter(str(path), cfg)
    writer.writeEvents(store)
    del writer  # closes the file


def test_aedat4_written_by_dv_processing(tmp_path, capsys):
    ev = random_events(5000, seed=11, t0=1_700_000_000.0, h=260, w=346)
    path = tmp_path / "rec.aedat4"
    write_aedat4_with_dv(path, ev)
    got = read_events(path)
    assert (got.height, got.width) == (260, 346) and len(got) == 5000
    np.testing.assert_array_equal(got.x, ev.x)
    np.testing.assert_array_equal(got.y, ev.y)
    np.testing.assert_array_equal(got.p, ev.p)
    np.testing.assert_allclose(got.t, ev.t, rtol=0, atol=1e-6)
    assert main(["events", str(path), "--out", str(tmp_path / "d"), "--quiet"]) == 0
    assert len(read_events(tmp_path / "d" / "events" / "events.h5")) == 5000
    _one_line_error(capsys, main(["events", str(path), "--events-topic", "/x", "--out", str(tmp_path / "e")]),
                    "AEDAT4 file has no topics")
    cut = tmp_path / "cut.aedat4"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    _one_line_error(capsys, main(["events", str(cut), "--out", str(tmp_path / "c")]),
                    "cut.aedat4: cannot read AEDAT4 packets (corrupt or truncated?")
    dv = pytest.importorskip("dv_processing")
    frames = tmp_path / "frames.aedat4"
    w = dv.io.MonoCameraWriter(str(frames), dv.io.MonoCameraWriter.FrameOnlyConfig("DAVIS_x", (34, 26)))
    w.writeFrame(dv.Frame(1000, np.zeros((26, 34), np.uint8)))
    del w
    with pytest.raises(DataError, match="frames.aedat4: no events stream .*its streams: frame"):
        read_events(frames)


# ------------------------------------------------------------------ real sensor output


def test_ecd_sample_through_a_rosbags_bag_and_an_aedat4_file(ecd_events, tmp_path):
    """The DAVIS240C sample (bursts, repeated timestamps) written by rosbags into ROS 1 and ROS 2
    bags in messages of ~30 ms, and by dv-processing into AEDAT4, reads back event for event."""
    ecd = read_events(ecd_events, height=180, width=240)
    cuts = np.searchsorted(ecd.t, np.arange(ecd.t[0], ecd.t[-1], 0.03)[1:])
    chunks = [ecd.take(slice(a, b)) for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(ecd)]) if b > a]
    for ros, name in ((1, "ecd.bag"), (2, "ecd_ros2")):
        path = tmp_path / name
        write_rosbags_bag(path, ros, chunks, n_frames=0, hw=(180, 240))
        got = read_events(path)
        assert (got.height, got.width, len(got)) == (180, 240, len(ecd))
        np.testing.assert_array_equal(got.x, ecd.x)
        np.testing.assert_array_equal(got.y, ecd.y)
        np.testing.assert_array_equal(got.p, ecd.p)
        np.testing.assert_allclose(got.t, ecd.t, rtol=0, atol=1e-7)
    ev = Events(ecd.x, ecd.y, np.round(ecd.t, 6), ecd.p, 180, 240)  # AEDAT4 holds microseconds
    write_aedat4_with_dv(tmp_path / "ecd.aedat4", ev)
    got = read_events(tmp_path / "ecd.aedat4")
    assert (got.height, got.width, len(got)) == (180, 240, len(ecd))
    np.testing.assert_array_equal(got.x, ev.x)
    np.testing.assert_array_equal(got.p, ev.p)
    np.testing.assert_allclose(got.t, ev.t, rtol=0, atol=1e-9)


def test_synthetic_scene_to_a_bag_and_back_into_a_tum_dataset(tmp_path, capsys):
    """`events SCENE --bag`: events, frames, camera and poses of a synthetic scene; the bag as
    data.events_path gives the stored event images; the bag converted back is a TUM dataset with
    the scene's frames, poses and camera."""
    import json

    from evennicer.config import CameraConfig, DataConfig, load_config
    from evennicer.data import SyntheticDataset, open_dataset
    from evennicer.data.io import read_rgb
    from evennicer.events.attach import attach_events
    from evennicer.events.event_images_h5 import EventImages

    synth = pytest.importorskip("evennicer.data.synth")
    root = synth.generate(synth.BARE, tmp_path / "scene", frames=6, width=64, height=48, progress=False,
                          supersample=1)
    bag = tmp_path / "scene.bag"
    assert main(["events", str(root), "--json", "--upsample", "2", "--bag", str(bag)]) == 0
    res = json.loads(capsys.readouterr().out)
    imgs = EventImages(root / "events" / "event_images.h5")
    ds = SyntheticDataset(CameraConfig(), DataConfig(dataset="synthetic", path=str(root)))
    with bags.BagReader(bag) as b:
        assert b.topics()["/dvs/events"][0] == bags.EVENT_ARRAY
        cam = b.camera_info("/camera/camera_info")
        assert (cam.width, cam.height) == (64, 48)
        np.testing.assert_allclose(cam.K, ds.camera.K)
        ts, T = b.poses("/camera/pose")
        np.testing.assert_allclose(ts, ds.timestamps, atol=1e-9)
        np.testing.assert_allclose(T, ds.poses, atol=1e-7)
        frames = list(b.images("/camera/image_raw"))
        assert len(frames) == 6
        np.testing.assert_array_equal(frames[2][1], read_rgb(root / "results" / "frame000002.jpg"))
    assert len(read_events(bag)) == res["events"] > 0
    via_bag = attach_events(SyntheticDataset(CameraConfig(), DataConfig(dataset="synthetic", path=str(root))),
                            bag)
    for i in range(1, 6):
        np.testing.assert_array_equal(via_bag.event_source(i), imgs[i])
    # the bag back into a dataset folder: no depth topic in a scene's bag, so no config.yaml
    assert main(["events", str(bag), "--out", str(tmp_path / "tum"), "--quiet"]) == 0
    out = tmp_path / "tum"
    assert (out / "rgb.txt").is_file() and (out / "groundtruth.txt").is_file()
    assert not (out / "config.yaml").exists()
    (out / "depth.txt").write_text((out / "rgb.txt").read_text())  # stand-in depth list for the reader
    cfg = load_config("tum/tum.yaml", [f"data.path={out}", "camera.crop_edge=0", "camera.height=48",
                                       "camera.width=64", f"camera.fx={cam.fx}", f"camera.fy={cam.fy}",
                                       f"camera.cx={cam.cx}", f"camera.cy={cam.cy}"])
    tum = open_dataset(cfg.camera, cfg.data)
    assert len(tum) == 6
    np.testing.assert_allclose(tum.poses, ds.poses, atol=1e-6)
