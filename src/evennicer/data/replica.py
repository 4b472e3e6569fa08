"""Replica in NICE-SLAM's layout, and our synthetic scenes (the same layout plus metadata).

Layout: ``results/frame%06d.jpg`` (RGB), ``results/depth%06d.png`` (uint16, metres = value /
``png_depth_scale``, 6553.5 for Replica), ``traj.txt`` (one row-major 4x4 OpenCV camera-to-world
per line). Synthetic scenes add ``meta.json`` (timestamps, frame rate, preset, seed, bound),
``camera.yaml`` (a ``camera:`` section SLAM configs inherit) and ``mesh.ply`` (ground truth).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import yaml

from ..config import CameraConfig, DataConfig
from ..config.loader import build
from ..errors import DataError
from ..geometry import PinholeCamera
from .frame import Dataset, read_frame_files
from .io import read_replica_traj, read_rgb

REPLICA_FPS = 30.0


def camera_from_config(cfg: CameraConfig) -> PinholeCamera:
    return PinholeCamera(cfg.height, cfg.width, cfg.fx, cfg.fy, cfg.cx, cfg.cy, tuple(cfg.distortion))


def _frame_indices(n_total: int, data: DataConfig, where: str | Path = "") -> np.ndarray:
    if n_total and data.start >= n_total:
        raise DataError(f"{where or data.path}: data.start={data.start} is past the last frame "
                        f"(the sequence has {n_total} frames, 0..{n_total - 1})")
    idx = np.arange(data.start, n_total, data.stride)
    if data.num_frames is not None:
        idx = idx[: data.num_frames]
    return idx


class ReplicaDataset(Dataset):
    name = "replica"

    def __init__(self, cam_cfg: CameraConfig, data: DataConfig):
        root = Path(data.path)
        if not root.is_dir():
            raise DataError(f"{root}: dataset folder is missing")
        res = root / "results"
        if not res.is_dir():
            raise DataError(f"{root}: no results/ folder (expected Replica/NICE-SLAM layout)")
        n_files = len(list(res.glob("frame*.jpg"))) or len(list(res.glob("frame*.png")))
        if n_files == 0:
            raise DataError(f"{res}: no frame*.jpg images")
        self.root = root
        self.depth_scale = cam_cfg.png_depth_scale
        self._ext = "jpg" if (res / "frame000000.jpg").exists() or list(res.glob("frame*.jpg")) else "png"
        super().__init__(camera_from_config(cam_cfg), cam_cfg.crop_edge, cam_cfg.resize,
                         cam_cfg.depth_max)
        all_poses = read_replica_traj(root / "traj.txt", n_files, notes=self.notes)
        self.frame_ids = _frame_indices(n_files, data, root)
        self.poses = all_poses[self.frame_ids]
        self.timestamps = self._timestamps(n_files)[self.frame_ids]

    def _timestamps(self, n: int) -> np.ndarray:
        return np.arange(n, dtype=np.float64) / REPLICA_FPS

    def frame_files(self, i: int) -> tuple[Path, Path]:
        """(colour image, depth PNG) of frame i."""
        k = int(self.frame_ids[i])
        return (self.root / "results" / f"frame{k:06d}.{self._ext}",
                self.root / "results" / f"depth{k:06d}.png")

    def _load(self, i: int):
        cpath, dpath = self.frame_files(i)
        return read_frame_files(cpath, dpath, read_rgb, self.depth_scale, self.raw_camera)


def read_meta(root: str | Path) -> dict:
    p = Path(root) / "meta.json"
    if not p.is_file():
        raise DataError(f"{p}: missing (expected a synthetic scene written by `evennicer synth`)")
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise DataError(f"{p}: invalid JSON ({e.msg} at line {e.lineno})") from None


def read_scene_camera(root: str | Path) -> CameraConfig:
    p = Path(root) / "camera.yaml"
    if not p.is_file():
        raise DataError(f"{p}: missing (expected a synthetic scene written by `evennicer synth`)")
    data = yaml.safe_load(p.read_text()) or {}
    return build(CameraConfig, data.get("camera", {}), {"": str(p)}, "camera.")


class SyntheticDataset(ReplicaDataset):
    """A scene from ``evennicer synth``: Replica layout, camera and timestamps from its own files.
    The scene's ``camera.yaml`` wins over the config's camera section (it describes the files)."""

    name = "synthetic"

    def __init__(self, cam_cfg: CameraConfig, data: DataConfig):
        root = Path(data.path)
        if not root.is_dir():
            raise DataError(f"{root}: dataset folder is missing")
        self.meta = read_meta(root)
        scene_cam = read_scene_camera(root)
        scene_cam.crop_edge, scene_cam.resize = cam_cfg.crop_edge, cam_cfg.resize
        scene_cam.depth_max = cam_cfg.depth_max
        super().__init__(scene_cam, data)
        if cam_cfg.png_depth_scale != scene_cam.png_depth_scale:
            self.notes.append(f"camera.png_depth_scale={cam_cfg.png_depth_scale:g} not used: the "
                              f"scene's {root / 'camera.yaml'} ({scene_cam.png_depth_scale:g}) "
                              "describes its depth files")

    def _timestamps(self, n: int) -> np.ndarray:
        ts = np.asarray(self.meta.get("timestamps", []), dtype=np.float64)
        if len(ts) < n:
            fps = float(self.meta.get("fps", REPLICA_FPS))
            return np.arange(n, dtype=np.float64) / fps
        return ts[:n]

    @property
    def mesh_path(self) -> Path:
        return self.root / "mesh.ply"

    @property
    def bound(self) -> list[list[float]] | None:
        return self.meta.get("bound")
