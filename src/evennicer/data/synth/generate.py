"""Write a synthetic dataset (Replica/NICE-SLAM layout + ground truth) and rebuild it later.

Output folder::

    results/frame%06d.jpg   RGB, JPEG quality 95; with blur_exposure = e > 0 each frame is the mean of
                            BLUR_SUBFRAMES renders spread over [t - e/2, t + e/2] (sensor.render_blurred)
    results/depth%06d.png   uint16, metres * 6553.5: the z-depth at t (sensor="ideal"), or that depth
                            through the Kinect v1 model (sensor="kinect", sensor.kinect_depth: noise,
                            disparity steps, holes), seeded per frame from the dataset seed
    traj.txt                one row-major 4x4 OpenCV camera-to-world per line
    mesh.ply                ground-truth mesh with vertex colours (a union of watertight parts)
    camera.yaml             camera: (height, width, fx, fy, cx, cy, png_depth_scale); grid: bound
    meta.json               preset, seed, generator_version, fps, timestamps, ..., sensor,
                            blur_exposure_s, scene, trajectory
    preview.png             (with preview=True) frames, depths and a top-down trajectory plot

Ground truth (traj.txt, mesh.ply, the scene in meta.json) is the same whatever the sensor and blur;
events re-rendered from the scene (``load_scene``) are sharp and noise-free.
Everything is written into a temporary folder beside ``out`` and renamed at the end.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import yaml

from ...errors import DataError, RunError
from ...geometry import PinholeCamera
from ..io import write_depth_png, write_replica_traj
from .presets import BARE, PRESETS, build_spec
from .scene import Scene
from .sensor import (
    SENSORS,
    frame_rng,
    incidence_cos,
    kinect_depth,
    render_blurred,
    subframe_times,
    triangle_normals,
)
from .trajectory import (
    FAST_FACTOR,
    HANDHELD_ANGULAR_SPEED,
    HANDHELD_TRANSLATION_SPEED,
    REPLICA_SPEED,
    TrajectoryError,
    generate_handheld,
    generate_trajectory,
    motion_stats,
    trajectory_from_dict,
)

GENERATOR_VERSION = "2"  # bump whenever geometry, textures or shading change (load_scene checks it)
FPS = 30.0
DEPTH_SCALE = 6553.5
REPLICA_W, REPLICA_FX = 1200, 600.0
RENDER_THREADS = 2
MOTIONS = ("smooth", "handheld")


def default_camera(width: int = 320, height: int = 180) -> PinholeCamera:
    """Replica's field of view at another resolution: fx = fy = 600 * width / 1200, centred."""
    f = REPLICA_FX * width / REPLICA_W
    return PinholeCamera(int(height), int(width), f, f, (width - 1) / 2.0, (height - 1) / 2.0)


def camera_speed(speed: float = 1.0, fast: bool = False) -> float:
    """Camera centre speed in m/s: Replica-like 0.3 m/s (1 cm/frame), x4 with ``fast``, x ``speed``."""
    return REPLICA_SPEED * float(speed) * (FAST_FACTOR if fast else 1.0)


def build_scene(
    preset: str,
    seed: int = 0,
    *,
    frames: int = 300,
    width: int = 320,
    height: int = 180,
    speed: float = 1.0,
    fast: bool = False,
    motion: str = "smooth",
    angular_speed: float = HANDHELD_ANGULAR_SPEED,
) -> Scene:
    """The scene of ``preset`` (or ``"bare"``) with its trajectory and camera, without writing.

    ``motion="smooth"``: a spline at constant speed (``speed``, ``fast``); ``"handheld"``: rotation
    swings with a median of ``angular_speed`` deg/s and a centre moving at up to 0.3 x ``speed`` m/s."""
    if preset not in PRESETS and preset != BARE:
        raise DataError(f"unknown scene {preset!r} (expected one of: {', '.join(PRESETS)}, {BARE})")
    _validate(frames, width, height, speed, seed)
    _validate_motion(motion, fast, angular_speed)
    spec = build_spec(preset, seed)
    scene = Scene(spec)
    try:
        if motion == "handheld":
            traj_seed = (seed * 7919 + zlib.crc32(preset.encode())) & 0x7FFFFFFF
            traj = generate_handheld(scene, frames, FPS, traj_seed, angular_speed,
                                     HANDHELD_TRANSLATION_SPEED * float(speed))
        else:
            traj = generate_trajectory(scene, frames, FPS, camera_speed(speed, fast),
                                       seed=(seed * 7919 + 17) & 0x7FFFFFFF)
    except TrajectoryError as e:
        raise DataError(f"scene {preset} seed {seed}: {e}; try another --seed") from None
    scene.trajectory = traj
    scene.camera = default_camera(width, height)
    scene.timestamps = np.arange(frames, dtype=np.float64) / FPS
    return scene


def _check_out(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise RunError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise RunError(f"{out}: output folder exists and is not empty (use --force to overwrite)")


def _validate(frames, width, height, speed, seed=0, supersample=1) -> None:
    if int(frames) < 1:
        raise DataError(f"frames: expected a positive number of frames, got {frames}")
    if int(width) < 8 or int(height) < 8:
        raise DataError(f"width/height: expected at least 8 pixels, got {width}x{height}")
    if not float(speed) > 0:
        raise DataError(f"speed: expected a positive speed factor, got {speed}")
    if int(seed) < 0:
        raise DataError(f"seed: expected a non-negative integer, got {seed}")
    if int(supersample) < 1:
        raise DataError(f"supersample: expected at least 1 ray per pixel side, got {supersample}")


def _validate_motion(motion: str, fast: bool, angular_speed: float) -> None:
    if motion not in MOTIONS:
        raise DataError(f"motion: expected one of {', '.join(MOTIONS)}, got {motion!r}")
    if motion == "handheld" and fast:
        raise DataError("fast: applies to the smooth motion only (with --motion handheld: "
                        "--angular-speed, --speed)")
    if not (np.isfinite(angular_speed) and 0 < float(angular_speed) <= 400):
        raise DataError(f"angular_speed: expected a median angular speed in (0, 400] deg/s, "
                        f"got {angular_speed}")


def _validate_sensor(sensor, blur_exposure) -> None:
    if sensor not in SENSORS:
        raise DataError(f"sensor: expected one of {', '.join(SENSORS)}, got {sensor!r}")
    e = float(blur_exposure)
    if not (e == 0 or 0 < e < 1 / FPS):  # NaN fails both
        raise DataError(
            f"--exposure-ms: expected more than 0 and less than the frame interval "
            f"({1000 / FPS:.1f} ms at {FPS:g} fps), got {1000 * e:g}"
        )


def generate(
    preset: str,
    out: str | Path,
    *,
    frames: int = 300,
    width: int = 320,
    height: int = 180,
    speed: float = 1.0,
    fast: bool = False,
    motion: str = "smooth",
    angular_speed: float = HANDHELD_ANGULAR_SPEED,
    seed: int = 0,
    force: bool = False,
    preview: bool = False,
    progress: bool = True,
    supersample: int = 2,
    sensor: str = "ideal",
    blur_exposure: float = 0.0,
) -> Path:
    """Generate the dataset of ``preset`` into ``out`` and return its folder. ``sensor``: "ideal"
    (exact depth) or "kinect" (:func:`.sensor.kinect_depth` on the written depth);
    ``blur_exposure``: seconds (0 < e < 1/FPS) of motion blur in the RGB frames, 0 = sharp."""
    out = Path(out)
    _validate(frames, width, height, speed, seed, supersample)
    _validate_motion(motion, fast, angular_speed)
    _validate_sensor(sensor, blur_exposure)
    _check_out(out, force)
    scene = build_scene(preset, seed, frames=frames, width=width, height=height, speed=speed, fast=fast,
                        motion=motion, angular_speed=angular_speed)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        _write(
            scene,
            tmp,
            preset=preset,
            seed=seed,
            speed=speed,
            fast=fast,
            motion=motion,
            preview=preview,
            progress=progress,
            supersample=supersample,
            sensor=sensor,
            blur_exposure=float(blur_exposure),
        )
        _check_out(out, force)
        if out.exists():
            trash = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
            os.replace(out, trash / "old")
            os.replace(tmp, out)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out


def _write(
    scene: Scene,
    root: Path,
    *,
    preset,
    seed,
    speed,
    fast,
    motion,
    preview,
    progress,
    supersample,
    sensor="ideal",
    blur_exposure=0.0,
) -> None:
    from tqdm import tqdm

    cam = scene.camera
    ts = scene.timestamps
    poses = scene.pose_at(ts)
    res = root / "results"
    res.mkdir()

    normals = triangle_normals(scene.vertices, scene.triangles) if sensor == "kinect" else None

    def render(i: int):
        if blur_exposure > 0:
            sub = scene.pose_at(subframe_times(ts[i], blur_exposure))
            sub[len(sub) // 2] = poses[i]  # the middle sub-frame is at ts[i]: the frame's pose bits
            rgb, depth = render_blurred(scene, sub, cam, supersample)
        else:
            rgb, depth = scene.render(poses[i], cam, supersample=supersample)
        if sensor == "kinect":
            depth = kinect_depth(depth, incidence_cos(scene, poses[i], cam, normals), cam, frame_rng(seed, i))
        return rgb, depth

    # two frames in flight: the Numba kernels and NumPy release the GIL (Open3D holds it while it
    # casts), so part of the rendering overlaps the writing
    with ThreadPoolExecutor(max_workers=RENDER_THREADS) as pool:
        pending = {}
        bar = tqdm(range(len(ts)), desc=f"synth {preset}", unit="frame", disable=not progress)
        for i in bar:
            for j in range(i, min(i + RENDER_THREADS + 1, len(ts))):
                if j not in pending:
                    pending[j] = pool.submit(render, j)
            rgb, depth = pending.pop(i).result()
            bgr = cv2.cvtColor(np.round(rgb * 255).astype(np.uint8), cv2.COLOR_RGB2BGR)
            if not cv2.imwrite(str(res / f"frame{i:06d}.jpg"), bgr, [cv2.IMWRITE_JPEG_QUALITY, 95]):
                raise DataError(f"{res}: cannot write JPEG")
            write_depth_png(res / f"depth{i:06d}.png", depth, DEPTH_SCALE)
        for f in pending.values():
            f.cancel()
    write_replica_traj(root / "traj.txt", poses)
    scene.write_mesh(root / "mesh.ply")
    cam_yaml = {
        "camera": {
            "height": cam.height,
            "width": cam.width,
            "fx": cam.fx,
            "fy": cam.fy,
            "cx": cam.cx,
            "cy": cam.cy,
            "png_depth_scale": DEPTH_SCALE,
        },
        "grid": {"bound": scene.bound},
    }
    (root / "camera.yaml").write_text(yaml.safe_dump(cam_yaml, sort_keys=False))
    d_min = float(scene.distance(scene.trajectory.centres(np.linspace(0, ts[-1], 4 * len(ts)))).min())
    meta = {
        "preset": preset,
        "seed": int(seed),
        "generator_version": GENERATOR_VERSION,
        "fps": FPS,
        "timestamps": ts.tolist(),
        "n_frames": len(ts),
        "width": cam.width,
        "height": cam.height,
        "speed": float(speed),
        "fast": bool(fast),
        "motion_model": motion,
        "camera_speed_mps": (camera_speed(speed, fast) if motion == "smooth"
                             else HANDHELD_TRANSLATION_SPEED * float(speed)),
        "supersample": int(supersample),
        "sensor": sensor,
        "blur_exposure_s": float(blur_exposure),
        "bound": scene.bound,
        "room": scene.room,
        "camera": {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy},
        "motion": {**motion_stats(poses, FPS), "min_distance_to_surface_m": d_min},
        "scene": scene.spec,
        "trajectory": scene.trajectory.to_dict(),
    }
    (root / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    if preview:
        write_preview(scene, poses, root / "preview.png")


def load_scene(dataset_dir: str | Path) -> Scene:
    """Rebuild the scene (geometry, textures, trajectory, camera, timestamps) of a dataset written
    by :func:`generate`."""
    from ..replica import camera_from_config, read_meta, read_scene_camera

    root = Path(dataset_dir)
    meta = read_meta(root)
    for key in ("scene", "trajectory", "timestamps"):
        if key not in meta:
            raise DataError(
                f"{root / 'meta.json'}: key {key!r} is missing (not written by `evennicer synth`?)"
            )
    version = str(meta.get("generator_version"))
    if version != GENERATOR_VERSION:
        raise DataError(
            f"{root / 'meta.json'}: generator_version {version}, this evennicer renders version "
            f"{GENERATOR_VERSION} (renders would not match the frames; regenerate: evennicer synth --force)"
        )
    cam = camera_from_config(read_scene_camera(root))
    try:
        traj = trajectory_from_dict(meta["trajectory"])
        return Scene(meta["scene"], traj, cam, meta["timestamps"])
    except (KeyError, TypeError, ValueError) as e:
        raise DataError(f"{root / 'meta.json'}: malformed scene or trajectory ({e})") from None


def write_preview(scene: Scene, poses: np.ndarray, path: Path, n: int = 4) -> None:
    """Contact sheet: ``n`` frames (top), their depth (middle), top-down trajectory (bottom)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon, Rectangle

    idx = np.unique(np.linspace(0, len(poses) - 1, n).round().astype(int))
    fig = plt.figure(figsize=(3.2 * len(idx), 9.5))
    gs = fig.add_gridspec(3, len(idx), height_ratios=[1, 1, 2.2])
    dmax = 0.0
    renders = [scene.render(poses[i], scene.camera, supersample=2) for i in idx]
    for _, d in renders:
        dmax = max(dmax, float(d.max()))
    for j, (i, (rgb, d)) in enumerate(zip(idx, renders)):
        ax = fig.add_subplot(gs[0, j])
        ax.imshow(rgb)
        ax.set_title(f"frame {i}  t={scene.timestamps[i]:.2f}s", fontsize=8)
        ax.axis("off")
        ax = fig.add_subplot(gs[1, j])
        ax.imshow(d, cmap="viridis", vmin=0, vmax=dmax)
        ax.set_title(f"depth (0-{dmax:.1f} m)", fontsize=8)
        ax.axis("off")
    ax = fig.add_subplot(gs[2, :])
    W, D, _ = scene.room
    ax.add_patch(Rectangle((-W / 2, -D / 2), W, D, fill=False, lw=2, color="k"))
    for p in scene.spec["primitives"]:
        if p["kind"] == "room" or p["center"][2] - p["size"][2] / 2 > 2.0:
            continue
        c, (sx, sy) = np.asarray(p["center"][:2]), p["size"][:2]
        yaw = p.get("yaw", 0.0)
        R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        corners = np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]]) / 2 @ R.T + c
        ax.add_patch(Polygon(corners, closed=True, alpha=0.25, color="tab:brown", lw=0))
    xy = poses[:, :3, 3]
    ax.plot(xy[:, 0], xy[:, 1], "-", color="tab:blue", lw=1.5, label="camera")
    step = max(1, len(poses) // 25)
    f = poses[::step, :3, 2]
    ax.quiver(
        xy[::step, 0],
        xy[::step, 1],
        f[:, 0],
        f[:, 1],
        color="tab:red",
        angles="xy",
        scale_units="xy",
        scale=3.0,
        width=0.003,
    )
    ax.plot(xy[idx, 0], xy[idx, 1], "o", color="tab:orange", label="shown frames")
    ax.set_aspect("equal")
    ax.set_xlim(-W / 2 - 0.2, W / 2 + 0.2)
    ax.set_ylim(-D / 2 - 0.2, D / 2 + 0.2)
    ax.set_title(f"{scene.spec.get('preset', '')}: top view, room {W:.2f} x {D:.2f} m", fontsize=9)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
