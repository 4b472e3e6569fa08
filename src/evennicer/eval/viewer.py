"""The rerun viewer: what a SLAM run does, replayed from its run directory or streamed live.

``replay(run_dir, sink)`` reads a run directory through the readers ``evennicer eval`` uses
(:func:`~evennicer.eval.evaluate.load_run`, :func:`~evennicer.eval.evaluate.open_gt_dataset`,
:func:`~evennicer.eval.evaluate.slam_model`) and logs it; :class:`LiveViewer` is the observer
that ``evennicer run --viz`` hands to the SLAM loop (``on_frame(slam, t)``). Both write through
one :class:`Recorder`, so a live recording and a replay hold the same entities, on the timeline
``frame`` (dataset frame index) and, where the dataset's timestamps are more than frame
numbers, ``sensor_time``:

* ``world/trajectory/gt``, ``world/trajectory/est``: line strips up to the current frame;
* ``world/camera``: the estimated pose (transform + pinhole), with ``world/camera/rgb`` and
  ``world/camera/depth`` the input RGB-D on RGB-D frames (cleared on event-only frames);
  ``world/camera_gt``: the ground-truth frustum;
* ``world/mesh``: the mesh at each checkpoint (a replay: those ``ckpt/`` keeps, the last two) and
  the final ``mesh.ply`` (vertex colours);
* ``events/image``: the frame's event image (positive blue, negative red), for runs with events;
* ``render/rgb``, ``render/depth``: the map rendered at the estimated pose at each checkpoint;
* scalars ``tracking/loss``, ``tracking/event_share`` (event loss / loss, from ``frames.csv`` or,
  live, the SLAM's rows of it),
  ``error/translation_cm``, ``error/rotation_deg`` (estimate vs ground truth, unaligned: a run
  starts at the ground-truth pose), ``frames/rgbd`` (1 RGB-D, 0 event-only) and ``log`` lines;
* ``world/lost``: a red marker at the last estimated position, at the frame where tracking was
  lost, labelled F(n).

A run directory still going (no trajectory file yet) replays up to its last checkpoint.
``rerun`` is imported only when a recording is made.
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DataError, EvennicerError
from ..geometry import PinholeCamera
from .evaluate import RunData, load_run, open_gt_dataset, slam_model

INSTALL_HINT = 'the viewer needs rerun-sdk: pip install -e ".[viz]" (bash scripts/setup.sh installs it)'
APP_ID = "evennicer"


def import_rerun():
    """The ``rerun`` module, or a one-line error saying how to install it."""
    try:
        import rerun
    except ImportError:
        raise EvennicerError(INSTALL_HINT) from None
    return rerun


# ---------------------------------------------------------------------------------- inputs
def read_frames_csv(path: str | Path) -> dict[int, dict[str, float]] | None:
    """``frames.csv`` of a run directory -> {frame: {column: value}} (NaN for empty cells), or
    None when the file is absent. One-line DataError on a missing column or a bad number."""
    p = Path(path)
    if not p.is_file():
        return None
    rows: dict[int, dict[str, float]] = {}
    with open(p, newline="") as fh:
        reader = csv.DictReader(fh)
        missing = [c for c in ("frame", "loss") if c not in (reader.fieldnames or [])]
        if missing:
            from ..slam.recorder import FRAME_COLUMNS

            raise DataError(f"{p}: no column {', '.join(missing)} (expected the header "
                            f"{','.join(FRAME_COLUMNS)})")
        for k, row in enumerate(reader, start=2):
            vals: dict[str, float] = {}
            for name, cell in row.items():
                if name is None:
                    raise DataError(f"{p}: line {k}: more cells than header columns")
                cell = (cell or "").strip()
                try:
                    vals[name] = float(cell) if cell else math.nan
                except ValueError:
                    raise DataError(f"{p}: line {k}: {name} = {cell!r} is not a number") from None
            if not math.isfinite(vals["frame"]):
                raise DataError(f"{p}: line {k}: empty frame index")
            rows[int(vals["frame"])] = vals
    return rows


def parse_frame_range(spec: str) -> tuple[int | None, int | None]:
    """``"A:B"`` -> (A, B): frame indices A <= f < B; either side may be empty (``"10:"``)."""
    m = re.fullmatch(r"\s*(\d*)\s*:\s*(\d*)\s*", spec or "")
    if m is None:
        raise ValueError(f"expected A:B (frame indices, B excluded), got {spec!r}")
    a = int(m.group(1)) if m.group(1) else None
    b = int(m.group(2)) if m.group(2) else None
    if a is not None and b is not None and b <= a:
        raise ValueError(f"empty frame range {spec!r} (B must be greater than A)")
    return a, b


def event_rgb(counts: np.ndarray) -> np.ndarray:
    """(2, H, W) [negative, positive] counts -> (H, W, 3) uint8: positive blue, negative red,
    black where nothing fired; brightness relative to the frame's 99th percentile count."""
    c = np.abs(np.asarray(counts, dtype=np.float32))
    nz = c[c > 0]
    scale = float(np.percentile(nz, 99)) if nz.size else 1.0
    c = np.clip(c / max(scale, 1e-6), 0.0, 1.0)
    out = np.zeros((*c.shape[1:], 3), np.uint8)
    out[..., 0] = (255 * c[0]).astype(np.uint8)
    out[..., 2] = (255 * c[1]).astype(np.uint8)
    return out


def pose_error(est: np.ndarray, gt: np.ndarray | None) -> tuple[float, float]:
    """(translation error cm, rotation error deg) of c2w ``est`` against ``gt``; NaN without gt."""
    if gt is None or not np.all(np.isfinite(gt)):
        return math.nan, math.nan
    dt = 100.0 * float(np.linalg.norm(est[:3, 3] - gt[:3, 3]))
    r = gt[:3, :3].T @ est[:3, :3]
    cos = float(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))
    return dt, math.degrees(math.acos(cos))


def _world_up(poses: np.ndarray | None):
    """The rerun ViewCoordinates of the world: right-handed, the axis the cameras' -y points
    along (their mean) as up."""
    rr = import_rerun()
    if poses is None or not len(poses):
        return rr.ViewCoordinates.RIGHT_HAND_Y_DOWN
    from .depth import estimate_up

    up = estimate_up(poses)
    k = int(np.argmax(np.abs(up)))
    name = "XYZ"[k] + ("_UP" if up[k] > 0 else "_DOWN")
    return getattr(rr.ViewCoordinates, f"RIGHT_HAND_{name}")


# ---------------------------------------------------------------------------------- output
@dataclass
class Sink:
    """Where a recording goes: ``save`` a .rrd file (no display), ``web`` the web viewer, else
    a spawned native viewer."""

    save: str | None = None
    web: bool = False
    web_port: int | None = None
    grpc_port: int | None = None


def open_recording(sink: Sink, name: str, save_hint: str = "--save FILE.rrd, or --web"):
    """A rerun RecordingStream connected to ``sink`` (call before logging)."""
    import uuid

    rr = import_rerun()
    rec = rr.RecordingStream(APP_ID, recording_id=uuid.uuid4())  # one recording per run, also in one process
    rec.send_recording_name(name)
    if sink.save:
        out = Path(sink.save)
        if out.parent and not out.parent.is_dir():
            raise DataError(f"{out}: its folder {out.parent} does not exist")
        rec.save(str(out))
    elif sink.web:
        uri = rec.serve_grpc(grpc_port=sink.grpc_port)
        rr.serve_web_viewer(web_port=sink.web_port, open_browser=False, connect_to=uri)
        from urllib.parse import quote

        print(f"web viewer: http://localhost:{sink.web_port or 9090}/?url={quote(uri, safe='')}", flush=True)
    else:
        require_display(save_hint)
        rec.connect_grpc(start_viewer(save_hint=save_hint))
    return rec


def require_display(save_hint: str) -> None:
    """A one-line error when the native viewer cannot open a window (Linux without a display)."""
    import os
    import sys

    shown = any(os.environ.get(v) for v in ("DISPLAY", "WAYLAND_DISPLAY"))
    if sys.platform.startswith("linux") and not shown:
        raise EvennicerError("no display for the rerun viewer (neither DISPLAY nor WAYLAND_DISPLAY is set): "
                             f"save a recording instead ({save_hint})")


def start_viewer(port: int = 9876, save_hint: str = "--save FILE.rrd", wait_s: float = 15.0) -> str:
    """The native viewer's gRPC address: one listening on ``port`` already, or one started here,
    detached, its output to /dev/null (so it holds no pipe of ours: `demo --viz` reads its runs'
    output to the end)."""
    import socket
    import subprocess
    import time

    def listening() -> bool:
        with socket.socket() as sock:
            sock.settimeout(0.2)
            return sock.connect_ex(("127.0.0.1", port)) == 0

    if not listening():
        exe = _viewer_executable()
        if exe is None:
            raise EvennicerError(f"rerun-sdk's viewer binary is missing; {INSTALL_HINT}")
        p = subprocess.Popen([exe, f"--port={port}", "--expect-data-soon"], stdin=subprocess.DEVNULL,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        t0 = time.monotonic()
        while not listening():
            if p.poll() is not None:
                raise EvennicerError(f"the rerun viewer exited at start (code {p.returncode}; run "
                                     f"{exe} to see why); save a recording instead ({save_hint})")
            if time.monotonic() - t0 > wait_s:
                raise EvennicerError(f"the rerun viewer did not listen on port {port} within {wait_s:.0f} s; "
                                     f"save a recording instead ({save_hint})")
            time.sleep(0.1)
    return f"rerun+http://127.0.0.1:{port}/proxy"


def _viewer_executable() -> str | None:
    """The viewer binary rerun-sdk ships (so that it is found without the venv on PATH)."""
    import importlib.util

    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or spec.origin is None:
        return None
    exe = Path(spec.origin).parent / "rerun"
    return str(exe) if exe.is_file() else None


def blueprint(poses: np.ndarray | None = None):
    """The layout: the 3D world left (seen from behind and above the cameras of ``poses``, when
    given); input, events and render images; the scalars; the time cursor follows the newest frame."""
    rr = import_rerun()
    rrb = rr.blueprint
    eye = None
    if poses is not None and len(poses) and np.all(np.isfinite(poses)):
        from .depth import estimate_up

        c = poses[:, :3, 3].mean(axis=0)
        f = poses[:, :3, 2].mean(axis=0)
        f = f / max(float(np.linalg.norm(f)), 1e-9)
        up = estimate_up(poses)
        eye = rrb.EyeControls3D(position=c - 2.5 * f + 2.0 * up, look_target=c + 1.5 * f, eye_up=up)
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="world", origin="world", eye_controls=eye,
                              contents=["+ world/**", "- world/camera/depth"]),  # no depth point cloud
            rrb.Vertical(
                rrb.Horizontal(rrb.Spatial2DView(name="input RGB", origin="world/camera",
                                                 contents=["world/camera/rgb"]),
                               rrb.Spatial2DView(name="input depth", origin="world/camera",
                                                 contents=["world/camera/depth"])),
                rrb.Horizontal(rrb.Spatial2DView(name="events", origin="events"),
                               rrb.Spatial2DView(name="render RGB", origin="render/rgb"),
                               rrb.Spatial2DView(name="render depth", origin="render/depth")),
                rrb.Horizontal(rrb.TimeSeriesView(name="tracking loss", origin="tracking/loss"),
                               rrb.TimeSeriesView(name="event share, RGB-D frames", origin="/",
                                                  contents=["tracking/event_share", "frames/rgbd"]),
                               rrb.TimeSeriesView(name="error vs GT", origin="error")),
            ),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="frame", play_state="following"),
    )


class Recorder:
    """Logs one run into a rerun RecordingStream; used by the replay and the live observer."""

    def __init__(self, rec, camera: PinholeCamera | None, world_poses: np.ndarray | None = None,
                 sensor_time: bool = True):
        self.rr = import_rerun()
        self.rec = rec
        self.camera = camera
        self.sensor_time = sensor_time
        self.est: list[np.ndarray] = []
        self.gt: list[np.ndarray] = []
        rr = self.rr
        rec.send_blueprint(blueprint(world_poses))
        rec.log("world", _world_up(world_poses), static=True)
        rec.log("tracking/loss", rr.SeriesLines(names="tracking loss"), static=True)
        rec.log("tracking/event_share", rr.SeriesLines(names="event loss / loss"), static=True)
        rec.log("error/translation_cm", rr.SeriesLines(names="translation error [cm]"), static=True)
        rec.log("error/rotation_deg", rr.SeriesLines(names="rotation error [deg]"), static=True)
        rec.log("frames/rgbd", rr.SeriesPoints(names="RGB-D frame (1) / event-only (0)"), static=True)
        if camera is not None:
            pin = dict(image_from_camera=camera.K, width=camera.width, height=camera.height,
                       camera_xyz=rr.ViewCoordinates.RDF)
            rec.log("world/camera", rr.Pinhole(**pin, image_plane_distance=0.3, color=[230, 120, 20]),
                    static=True)
            rec.log("world/camera_gt", rr.Pinhole(**pin, image_plane_distance=0.3, color=[40, 180, 60]),
                    static=True)

    def set_time(self, frame: int, timestamp: float | None) -> None:
        self.rec.set_time("frame", sequence=int(frame))
        if self.sensor_time and timestamp is not None and math.isfinite(timestamp):
            self.rec.set_time("sensor_time", duration=float(timestamp))

    def log_frame(self, frame: int, timestamp: float | None, est: np.ndarray, gt: np.ndarray | None,
                  rgbd: bool, rgb: np.ndarray | None = None, depth: np.ndarray | None = None,
                  events: np.ndarray | None = None, stats: dict[str, float] | None = None,
                  loss: float | None = None) -> None:
        """One processed frame: poses, trajectories, inputs, events and the scalars."""
        rr, rec = self.rr, self.rec
        self.set_time(frame, timestamp)
        est = np.asarray(est, np.float64)
        self.est.append(est[:3, 3].copy())
        rec.log("world/trajectory/est", rr.LineStrips3D([np.asarray(self.est)], colors=[230, 120, 20],
                                                         radii=rr.Radius.ui_points(2.0)))
        rec.log("world/camera", rr.Transform3D(translation=est[:3, 3], mat3x3=est[:3, :3]))
        if gt is not None and np.all(np.isfinite(gt)):
            gt = np.asarray(gt, np.float64)
            self.gt.append(gt[:3, 3].copy())
            rec.log("world/trajectory/gt", rr.LineStrips3D([np.asarray(self.gt)], colors=[40, 180, 60],
                                                            radii=rr.Radius.ui_points(2.0)))
            rec.log("world/camera_gt", rr.Transform3D(translation=gt[:3, 3], mat3x3=gt[:3, :3]))
        if rgbd and rgb is not None:
            rec.log("world/camera/rgb", rr.Image(_u8(rgb)))
            if depth is not None:
                rec.log("world/camera/depth", rr.DepthImage(np.asarray(depth, np.float32), meter=1.0))
        else:
            rec.log("world/camera/rgb", rr.Clear(recursive=False))
            rec.log("world/camera/depth", rr.Clear(recursive=False))
        if events is not None:
            rec.log("events/image", rr.Image(event_rgb(events)))
        rec.log("frames/rgbd", rr.Scalars([1.0 if rgbd else 0.0]))
        if stats is not None:
            loss = stats.get("loss", math.nan)
            ev = stats.get("event_loss", math.nan)
            if math.isfinite(ev) and math.isfinite(loss) and loss != 0:
                rec.log("tracking/event_share", rr.Scalars([ev / loss]))
        if loss is not None and math.isfinite(loss):
            rec.log("tracking/loss", rr.Scalars([float(loss)]))
        dt, dr = pose_error(est, gt)
        if math.isfinite(dt):
            rec.log("error/translation_cm", rr.Scalars([dt]))
            rec.log("error/rotation_deg", rr.Scalars([dr]))
        kind = "RGB-D" if rgbd else "event-only"
        rec.log("log", rr.TextLog(f"frame {frame}: {kind}"
                                  + (f", tracking loss {loss:.4g}" if loss is not None and math.isfinite(loss)
                                     else ""), level="INFO"))

    def log_mesh(self, mesh) -> None:
        """A trimesh mesh (with vertex colours when it has them) at the current time."""
        rr = self.rr
        v = np.asarray(mesh.vertices, np.float32)
        f = np.asarray(mesh.faces, np.uint32)
        if not len(v) or not len(f):
            self.rec.log("world/mesh", rr.Clear(recursive=False))
            return
        colors = None
        vc = getattr(getattr(mesh, "visual", None), "vertex_colors", None)
        if vc is not None and len(vc) == len(v):
            colors = np.asarray(vc, np.uint8)[:, :3]
        self.rec.log("world/mesh", rr.Mesh3D(vertex_positions=v, triangle_indices=f, vertex_colors=colors))

    def log_render(self, rgb: np.ndarray, depth: np.ndarray) -> None:
        rr = self.rr
        self.rec.log("render/rgb", rr.Image(_u8(rgb)))
        self.rec.log("render/depth", rr.DepthImage(np.asarray(depth, np.float32), meter=1.0))

    def log_lost(self, frame: int, timestamp: float | None, n: int | None, reason: str) -> None:
        """The marker of lost tracking at ``frame``: F(n) at the last estimated position."""
        rr = self.rr
        self.set_time(frame, timestamp)
        label = f"lost: F({n})" if n is not None else "lost"
        pos = self.est[-1] if self.est else np.zeros(3)
        self.rec.log("world/lost", rr.Points3D([pos], colors=[255, 0, 0], radii=rr.Radius.ui_points(12.0),
                                               labels=[label], show_labels=True))
        self.rec.log("log", rr.TextLog(f"{label} at frame {frame}" + (f" ({reason})" if reason else ""),
                                       level="ERROR"))


def _u8(rgb: np.ndarray) -> np.ndarray:
    a = np.asarray(rgb)
    if a.dtype == np.uint8:
        return a
    return (np.clip(a, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def map_views(model, cfg, camera: PinholeCamera, c2w: np.ndarray, poses: list[np.ndarray] | np.ndarray,
              mesh: bool = True):
    """(rgb, depth, mesh or None) of a scene model: the render at ``c2w`` and the mesh culled
    by the frustums of ``poses``, as the run writes mesh.ply. Imports the SLAM layer here."""
    import torch

    from ..slam.mesher import extract_mesh
    from ..slam.render import render_image

    with torch.no_grad():
        out = render_image(model, camera, np.asarray(c2w, np.float32), cfg.rendering)
    h, w = camera.height, camera.width
    rgb = out.rgb.reshape(h, w, 3).detach().cpu().float().numpy()
    depth = out.depth.reshape(h, w).detach().cpu().float().numpy()
    m = None
    if mesh:
        m = extract_mesh(model, model.bound, cfg.output.mesh_resolution, poses=list(poses), camera=camera)
    return rgb, depth, m


def _sensor_timeline(timestamps: np.ndarray, frame_ids: np.ndarray) -> bool:
    """Whether the timestamps say more than the frame numbers."""
    ts = np.asarray(timestamps, np.float64)
    return bool(len(ts)) and not np.array_equal(ts, np.asarray(frame_ids, np.float64))


def _lost_frame(run: RunData) -> int:
    """The frame index tracking was lost at (``fail_reason`` says 'frame T: ...')."""
    m = re.match(r"frame (\d+):", str(run.summary.get("fail_reason") or ""))
    if m:
        return int(m.group(1))
    return int(run.frame_ids[-1]) + 1


# ---------------------------------------------------------------------------------- replay
def replay(run_dir: str | Path, sink: Sink, frames: tuple[int | None, int | None] = (None, None),
           maps: bool = True, say: Callable[[str], None] | None = None) -> dict:
    """Log the run directory ``run_dir`` into ``sink``. ``frames``: (A, B) keeps processed frames
    A <= f < B. ``maps``: render and mesh each checkpoint (needs the dataset and the SLAM layer).
    Returns what was logged: frames, checkpoints, whether the final mesh was."""
    say = say or (lambda s: None)
    run = load_run_so_far(run_dir)
    a, b = frames
    keep = np.ones(len(run.est), bool)
    if a is not None:
        keep &= run.frame_ids >= a
    if b is not None:
        keep &= run.frame_ids < b
    if not keep.any():
        raise DataError(f"{run.root}: no processed frame in --frames {a if a is not None else ''}:"
                        f"{b if b is not None else ''} (the run has frames {int(run.frame_ids[0])} to "
                        f"{int(run.frame_ids[-1])})")
    ds = open_gt_dataset(run, None)
    notes: list[str] = []
    if ds is None:
        notes.append("dataset not found: no input images, events or renders")
    cfg = run.config
    if ds is not None and cfg is not None and cfg.events.enabled:
        from ..events.attach import attach_events

        try:
            attach_events(ds, cfg.data.events_path, topic=cfg.data.events_topic,
                          rig=cfg.event_camera, rgbd_every=cfg.events.rgbd_every)
        except EvennicerError as e:
            notes.append(f"no event images ({e})")
    stats = read_frames_csv(run.root / "frames.csv")
    if stats is None:
        notes.append("no frames.csv: no tracking loss or event share")
    camera = ds.camera if ds is not None else None
    rec = open_recording(sink, run.root.name)
    gt_all = run.gt
    r = Recorder(rec, camera, gt_all if gt_all is not None else run.est,
                 _sensor_timeline(run.timestamps, run.frame_ids))
    ckpts = _checkpoint_steps(run) if maps and ds is not None and cfg is not None else {}
    logged, maps_logged = 0, 0
    idx = np.flatnonzero(keep)
    for i in idx:
        fid = int(run.frame_ids[i])
        rgbd = bool(run.rgbd[i])
        frame = None
        if ds is not None and 0 <= fid < len(ds):
            frame = ds[fid]
        row = stats.get(fid) if stats is not None else None
        r.log_frame(fid, float(run.timestamps[i]), run.est[i], None if run.gt is None else run.gt[i], rgbd,
                    rgb=frame.rgb if frame is not None else None,
                    depth=frame.depth if frame is not None else None,
                    events=frame.events if frame is not None else None,
                    stats=row, loss=row.get("loss") if row is not None else None)
        logged += 1
        step = i + 1
        if step in ckpts:
            model, why = slam_model(run, ckpts[step])
            if model is None:
                notes.append(f"checkpoint {ckpts[step].name}: {why}")
            else:
                last = step == len(run.est) and (run.root / "mesh.ply").is_file()  # then mesh.ply is it
                say(f"checkpoint {ckpts[step].name}: rendering frame {fid}"
                    + ("" if last else " and extracting its mesh"))
                rgb, depth, mesh = map_views(model, cfg, camera, run.est[i], run.est[:step], mesh=not last)
                r.log_render(rgb, depth)
                if mesh is not None:
                    r.log_mesh(mesh)
                maps_logged += 1
    final_mesh = False
    last_i = int(idx[-1])
    if last_i == len(run.est) - 1 and (run.root / "mesh.ply").is_file():
        from .mesh import load_mesh

        try:
            r.log_mesh(load_mesh(run.root / "mesh.ply"))
            final_mesh = True
        except DataError as e:  # the empty mesh of a run lost early
            notes.append(str(e))
    lost = None
    if run.summary.get("status") == "lost":
        lost = _lost_frame(run)
        if (a is None or lost >= a) and (b is None or lost < b):
            ts = float(ds.timestamps[lost]) if ds is not None and 0 <= lost < len(ds) else None
            r.log_lost(lost, ts, run.summary.get("failed_at"), str(run.summary.get("fail_reason") or ""))
    return {"run": str(run.root), "status": run.summary.get("status", "completed"), "frames": logged,
            "checkpoints": maps_logged, "final_mesh": final_mesh,
            "lost_at": lost, "notes": notes, "rec": rec}


def load_run_so_far(run_dir: str | Path) -> RunData:
    """:func:`load_run`, or for a run still going (no trajectory file yet) the trajectory of its
    last checkpoint, with the dataset's timestamps."""
    root = Path(run_dir)
    try:
        return load_run(root)
    except DataError:
        if (root / "traj.npz").exists() or (root / "traj_est.txt").exists() or not (root / "ckpt").is_dir():
            raise
    from ..slam.checkpoint import list_checkpoints, load_latest

    if not list_checkpoints(root / "ckpt"):
        raise DataError(f"{root}: no trajectory yet (no traj.npz and no checkpoint in ckpt/)")
    st = load_latest(root / "ckpt")["run"]
    n = len(st["frame_ids"])
    if n == 0:
        raise DataError(f"{root}: the last checkpoint holds no processed frame yet")
    est = np.asarray(st["est"], np.float64).reshape(n, 4, 4)
    gt = None
    if all(g is not None for g in st["gt"]):
        gt = np.asarray(st["gt"], np.float64).reshape(n, 4, 4)
    fids = np.asarray(st["frame_ids"], np.int64)
    from ..config import load_config

    cfg = load_config(root / "config.yaml", None) if (root / "config.yaml").is_file() else None
    run = RunData(root, fids.astype(np.float64), est, gt, np.asarray(st["rgbd"], bool), fids,
                  {"status": "running"}, cfg)
    ds = open_gt_dataset(run, None)
    if ds is not None and int(fids.max()) < len(ds):
        run.timestamps = np.asarray(ds.timestamps, np.float64)[fids]
    return run


def _checkpoint_steps(run: RunData) -> dict[int, Path]:
    """{frames processed: checkpoint file} of the checkpoints kept in ``run_dir/ckpt``."""
    from ..slam.checkpoint import PATTERN, list_checkpoints

    out = {}
    for p in list_checkpoints(run.root / "ckpt"):
        step = int(PATTERN.match(p.name).group(1))
        if 1 <= step <= len(run.est):
            out[step] = p
    return out


# ---------------------------------------------------------------------------------- live
class LiveViewer:
    """The observer of ``evennicer run --viz``: ``on_frame(slam, t)`` after every processed
    frame (and the frame tracking was lost at); ``finish(run_dir, summary)`` logs the final mesh."""

    def __init__(self, sink: Sink, name: str, maps: bool = True):
        self.maps = maps
        self.rec = open_recording(sink, name, save_hint="--viz-save FILE.rrd")
        self.r: Recorder | None = None

    def _start(self, slam) -> Recorder:
        base = slam.base
        poses = getattr(base, "poses", None)
        ids = np.asarray(slam.schedule, np.int64)
        sensor = _sensor_timeline(np.asarray(slam.ds.timestamps)[ids], ids)
        self.r = Recorder(self.rec, slam.camera, poses[ids] if poses is not None else None, sensor)
        s = slam.state  # a resumed run: the trajectories start with the frames done before
        k = len(s.est) if s.status == "lost" else len(s.est) - 1  # a lost frame is not in s.est
        self.r.est = [np.asarray(e)[:3, 3].copy() for e in s.est[:k]]
        if all(g is not None for g in s.gt[:k]):
            self.r.gt = [np.asarray(g)[:3, 3].copy() for g in s.gt[:k]]
        return self.r

    def on_frame(self, slam, t: int) -> None:
        r = self.r or self._start(slam)
        s = slam.state
        ts = float(slam.ds.timestamps[t])
        if s.status == "lost":
            r.log_lost(t, ts, s.failed_at, s.fail_reason)
            return
        frame = slam.ds[t]
        stats = None
        if s.records and s.records[-1].get("frame") == t:  # the frames.csv row of this frame
            stats = {k: math.nan if v is None else float(v) for k, v in s.records[-1].items()}
        r.log_frame(t, ts, s.est[-1], s.gt[-1], s.rgbd[-1], rgb=frame.rgb, depth=frame.depth,
                    events=frame.events, stats=stats, loss=float(slam.last_loss))
        n = len(s.frame_ids)
        if self.maps and n % slam.cfg.output.ckpt_every == 0:
            rgb, depth, mesh = map_views(slam.model, slam.cfg, slam.camera, s.est[-1], s.est)
            r.log_render(rgb, depth)
            r.log_mesh(mesh)

    def finish(self, run_dir: str | Path, summary: dict) -> None:
        """After the run wrote its outputs: the final mesh.ply at the last frame; closes."""
        from .mesh import load_mesh

        mesh_path = Path(run_dir) / "mesh.ply"
        if self.r is not None and mesh_path.is_file():
            try:
                self.r.log_mesh(load_mesh(mesh_path))
            except DataError:
                pass
        close_recording(self.rec)


def close_recording(rec) -> None:
    """Flush and close; a viewer that went away meanwhile is a one-line warning, not a failure."""
    import sys

    try:
        rec.flush()
    except RuntimeError as e:
        print(f"warning: the rerun viewer did not take all data ({(str(e).splitlines() or [''])[0]})",
              file=sys.stderr)
    rec.disconnect()
