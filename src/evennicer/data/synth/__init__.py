"""Procedural Replica-like scenes with ground truth (meshes, trajectories, ray-cast renders).

Public API::

    generate(preset, out, *, frames=300, width=320, height=180, speed=1.0, fast=False, seed=0,
             force=False, preview=False, progress=True, supersample=2, sensor="ideal",
             blur_exposure=0.0) -> Path
    load_scene(dataset_dir) -> Scene
    Scene.render(c2w (4,4), camera, supersample=2) -> rgb (H,W,3) f32 [0,1], depth (H,W) f32 m
    Scene.pose_at(t) -> (4,4) | (N,4,4);  Scene.mesh, Scene.bound, Scene.camera, Scene.timestamps
    PRESETS: the eight preset names;  build_scene(preset | "bare", seed, ...) -> Scene (no files)

Sensor realism (:mod:`.sensor`; ``generate(sensor="kinect", blur_exposure=e)``)::

    kinect_depth(depth (H,W) m, normal_cos (H,W), camera, rng) -> (H,W) f32 m, 0 = missing
    incidence_cos(scene, c2w (4,4), camera) -> (H,W) |cos| of ray vs hit normal (0 on a miss)
    frame_rng(seed, frame) -> np.random.Generator  (the per-frame noise stream generate uses)
    subframe_times(t, e) -> (BLUR_SUBFRAMES,);  render_blurred(scene, poses (n,4,4), camera,
        supersample) -> rgb (H,W,3) f32 mean of the n renders, depth (H,W) of the middle one

Camera speed: 0.3 m/s x ``speed`` (about 1 cm and 0.4-0.5 degrees per frame at 30 fps), x4 with
``fast``. Every 5th frame is at least 0.6 x 5 x (speed per frame) apart (sharper turns are
redrawn), so the EvenNICER benchmark's ">= 5 cm between every 5th frame" holds with ``fast``
(>= 12 cm) or with ``speed >= 1.7``; ``meta.json`` -> ``motion`` reports the measured figures.

``motion="handheld"`` (``--motion handheld``): TUM fr1/rpy-like swings of rotation (median angular
speed ``angular_speed`` = 70 deg/s, 90th percentile >= 1.5 x that) and a centre that speeds up to
0.3 x ``speed`` m/s, stops and turns back (:class:`HandheldTrajectory`).
"""

from .generate import (
    DEPTH_SCALE,
    FPS,
    GENERATOR_VERSION,
    build_scene,
    camera_speed,
    default_camera,
    generate,
    load_scene,
)
from .presets import BARE, PRESETS, bare_spec, build_spec
from .scene import Scene
from .sensor import (
    BLUR_SUBFRAMES,
    SENSORS,
    frame_rng,
    incidence_cos,
    kinect_depth,
    render_blurred,
    subframe_times,
)
from .trajectory import HandheldTrajectory, Trajectory, generate_handheld, generate_trajectory, motion_stats

__all__ = [
    "BARE",
    "BLUR_SUBFRAMES",
    "DEPTH_SCALE",
    "FPS",
    "GENERATOR_VERSION",
    "PRESETS",
    "SENSORS",
    "Scene",
    "HandheldTrajectory",
    "Trajectory",
    "bare_spec",
    "build_scene",
    "build_spec",
    "camera_speed",
    "default_camera",
    "frame_rng",
    "generate",
    "generate_handheld",
    "generate_trajectory",
    "incidence_cos",
    "kinect_depth",
    "load_scene",
    "motion_stats",
    "render_blurred",
    "subframe_times",
]
