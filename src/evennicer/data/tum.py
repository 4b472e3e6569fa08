"""TUM RGB-D benchmark layout: ``rgb.txt``, ``depth.txt``, ``groundtruth.txt``.

Association as the benchmark's ``associate.py``: for every RGB timestamp the nearest depth and
ground-truth timestamps within ``data.tum_max_dt`` (0.02 s), each used once, greedy by time
difference. Depth PNG / 5000 (``camera.png_depth_scale``). Ground truth ``tx ty tz qx qy qz qw``
is world-from-camera (OpenCV convention); poses are kept in the benchmark's world frame.
Colour and depth are undistorted with the configured OpenCV distortion. Where and why this
differs from NICE-SLAM's TUM reader: docs/design.md, "Choices and why".
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import CameraConfig, DataConfig
from ..errors import DataError
from .frame import Dataset, check_sizes
from .io import read_depth_png, read_list_file, read_rgb, read_tum_trajectory
from .replica import _frame_indices, camera_from_config


def associate(a: np.ndarray, b: np.ndarray, max_dt: float) -> dict[int, int]:
    """Greedy one-to-one matching of timestamps a (N,) to b (M,) by |a - b| < max_dt, smallest
    difference first, as TUM's ``associate.py``. Returns {index in a: index in b}."""
    a = np.asarray(a)
    b = np.asarray(b)
    if len(a) == 0 or len(b) == 0:
        return {}
    diff = np.abs(a[:, None] - b[None, :])
    cand = np.argwhere(diff < max_dt)
    order = np.argsort(diff[cand[:, 0], cand[:, 1]], kind="stable")
    used_a, used_b, out = set(), set(), {}
    for i, j in cand[order]:
        if i in used_a or j in used_b:
            continue
        used_a.add(i)
        used_b.add(j)
        out[int(i)] = int(j)
    return out


class TUMDataset(Dataset):
    name = "tum"

    def __init__(self, cam_cfg: CameraConfig, data: DataConfig):
        root = Path(data.path)
        if not root.is_dir():
            raise DataError(f"{root}: dataset folder is missing")
        self.root = root
        self.depth_scale = cam_cfg.png_depth_scale
        rgb = read_list_file(root / "rgb.txt")
        depth = read_list_file(root / "depth.txt")
        gt_path = root / "groundtruth.txt"
        gt_t, gt_T = read_tum_trajectory(gt_path) if gt_path.is_file() else (np.zeros(0), None)
        rgb_t = np.array([t for t, _ in rgb])
        dmatch = associate(rgb_t, np.array([t for t, _ in depth]), data.tum_max_dt)
        gmatch = associate(rgb_t, gt_t, data.tum_max_dt) if gt_T is not None else {}
        keep = [i for i in range(len(rgb)) if i in dmatch and (gt_T is None or i in gmatch)]
        if not keep:
            raise DataError(f"{root}: no RGB frame has a depth (and ground-truth) timestamp within "
                            f"{data.tum_max_dt} s")
        keep = [keep[k] for k in _frame_indices(len(keep), data, root)]
        self.rgb_files = [root / rgb[i][1] for i in keep]
        self.depth_files = [root / depth[dmatch[i]][1] for i in keep]
        super().__init__(camera_from_config(cam_cfg), cam_cfg.crop_edge, cam_cfg.resize,
                         cam_cfg.depth_max)
        self.timestamps = rgb_t[keep]
        self.frame_ids = np.asarray(keep, dtype=np.int64)  # rows of rgb.txt
        self.poses = None if gt_T is None else gt_T[[gmatch[i] for i in keep]]

    def frame_files(self, i: int) -> tuple[Path, Path]:
        """(colour image, depth PNG) of frame i."""
        return self.rgb_files[i], self.depth_files[i]

    def _load(self, i: int):
        rgb = read_rgb(self.rgb_files[i])
        depth = read_depth_png(self.depth_files[i], self.depth_scale)
        check_sizes(str(self.rgb_files[i]), rgb, depth)
        return rgb, depth
