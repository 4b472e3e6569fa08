"""The RPG DAVIS346 recordings as the EvenNICER code reads them (reference 1.2 and 9.4).

Layout (the authors' ``Datasets/`` folder)::

    RPG/<recording>/results/frame*        grayscale frames (PNG), sorted by name
    RPG/<recording>/results/depth*        16-bit depth PNGs, metres = value / 1000, sorted by name
    RPG/<recording>/traj.txt              one row-major 4x4 OpenCV camera-to-world per line
    RPG/<recording>/traj_density{d}.txt   rpg_event_dense: the pose of every dense index
    RPG_event/<recording>/*.png           rpg_event: N - 1 event images, sorted by name
    RPG_event/<recording>_density{d}/*.png   rpg_event_dense: d (N - 1) event images

Three readers (``data.dataset``):

* ``rpg``: frames read as grayscale and replicated to 3 channels; depth / ``png_depth_scale``
  (1000); the configured 8-parameter OpenCV distortion is undone on colour (bilinear) and on the
  event images (nearest pixel, :meth:`Dataset.prepare_events`), **not** on depth: it was rendered
  with the pinhole camera, so it is on the undistorted grid already (the original does the same).
* ``rpg_event``: the same frames; events from ``RPG_event/<recording>`` (``data.events_path``,
  default the sibling folder of that layout). Each PNG holds RGB = [pos, neg, 0] (file R =
  positive count, G = negative); ``n_frames - 1`` files, file k = events between frames k and
  k + 1. (The authors' Replica PNGs hold B = pos instead: ``events.event_pngs``.)
* ``rpg_event_dense``: ``d = data.density`` event images per frame interval. The dataset has
  ``d (N - 1) + 1`` (dense) frames, posed by ``traj_density{d}.txt``; dense frame j has the RGB-D
  of frame j / d when j % d == 0 and none otherwise (the original returns frame j // d's images
  as placeholders there; :meth:`RPGDenseDataset.ground_truth` still gives them, for the faithful
  GT-depth leak). ``events.rgbd_every`` counts dense frames and must be a multiple of d.

The files carry no time: timestamps are nominal, frame index / :data:`RPG_FPS` s (dense: / (d
RPG_FPS)), as Replica's.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..config import CameraConfig, DataConfig
from ..errors import DataError
from ..runs import atomic_path
from .frame import Dataset, Frame, read_frame_files
from .io import read_replica_traj
from .replica import _frame_indices, camera_from_config

RPG_FPS = 30.0  # nominal clock of the timestamps (the files hold none)
RPG_DEPTH_SCALE = 1000.0  # depth PNG value per metre (reference 1.2)
#: The DAVIS346 calibration of the authors' configs/rpg/rpg.yaml (reference 1.2).
RPG_CAMERA = {"height": 260, "width": 346, "fx": 196.71854278974607, "fy": 196.68898128242577,
              "cx": 172.5, "cy": 129.5,
              "distortion": [-0.08409333, 0.05335822, -0.00065521, -0.0001679, 0.0, 0.0, 0.0, 0.0]}


def read_gray_as_rgb(path: str | Path) -> np.ndarray:
    """A frame read as grayscale (a colour file through OpenCV's 0.299 R + 0.587 G + 0.114 B),
    replicated to (H, W, 3) uint8."""
    path = str(path)
    if not Path(path).is_file():
        raise DataError(f"{path}: image file is missing")
    g = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if g is None:
        raise DataError(f"{path}: cannot decode image (expected a PNG or JPEG)")
    return np.repeat(g[..., None], 3, axis=2)


def write_rpg_event_png(path: str | Path, counts: np.ndarray) -> None:
    """(2, H, W) [neg, pos] -> PNG with RGB = [pos, neg, 0] (uint8, values above 255 clipped);
    atomic."""
    c = np.clip(np.asarray(counts), 0, 255).astype(np.uint8)
    bgr = np.stack([np.zeros_like(c[0]), c[0], c[1]], axis=-1)  # B = 0, G = neg, R = pos
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), bgr):
            raise DataError(f"{path}: cannot write PNG")


def read_rpg_event_png(path: str | Path) -> np.ndarray:
    """An RPG event PNG (RGB = [pos, neg, 0]) -> (2, H, W) int32 [neg, pos]."""
    path = str(path)
    if not Path(path).is_file():
        raise DataError(f"{path}: event PNG is missing")
    bgr = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if bgr is None:
        raise DataError(f"{path}: cannot decode event PNG")
    if bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
        raise DataError(f"{path}: event PNG is {bgr.dtype} with shape {bgr.shape}; expected 8-bit "
                        "RGB = [positive, negative, 0]")
    return np.ascontiguousarray(np.stack([bgr[..., 1], bgr[..., 2]])).astype(np.int32)


def _sorted_files(folder: Path, pattern: str, what: str) -> list[Path]:
    files = sorted(p for p in folder.glob(pattern) if p.is_file())
    if not files:
        raise DataError(f"{folder}: no {pattern} files ({what})")
    return files


class RPGDataset(Dataset):
    """``data.dataset: rpg``: frames, depth and ``traj.txt`` of an RPG recording (module doc)."""

    name = "rpg"
    undistort_depth = False  # rendered with the pinhole camera: on the undistorted grid

    def __init__(self, cam_cfg: CameraConfig, data: DataConfig):
        root = Path(data.path)
        if not root.is_dir():
            raise DataError(f"{root}: dataset folder is missing (data.path; expected an RPG "
                            "recording with results/ and traj.txt)")
        res = root / "results"
        if not res.is_dir():
            raise DataError(f"{res}: folder is missing (expected the RPG layout: results/frame*, "
                            "results/depth*, traj.txt)")
        self.root = root
        self.colour_files = _sorted_files(res, "frame*", "the recording's grayscale frames")
        self.depth_files = _sorted_files(res, "depth*", "the depth rendered from the point cloud")
        if len(self.depth_files) != len(self.colour_files):
            raise DataError(f"{res}: {len(self.colour_files)} frame* files but "
                            f"{len(self.depth_files)} depth* files; expected one depth per frame")
        self.n_raw = len(self.colour_files)
        self.depth_scale = cam_cfg.png_depth_scale
        super().__init__(camera_from_config(cam_cfg), cam_cfg.crop_edge, cam_cfg.resize,
                         cam_cfg.depth_max)
        self._set_frames(data)

    def _set_frames(self, data: DataConfig) -> None:
        poses = read_replica_traj(self.root / "traj.txt", self.n_raw, notes=self.notes)
        self.frame_ids = _frame_indices(self.n_raw, data, self.root)
        self.poses = poses[self.frame_ids]
        self.timestamps = self.frame_ids.astype(np.float64) / RPG_FPS

    def _raw_frame(self, i: int) -> int:
        """The frame (position in results/) of dataset frame ``i``."""
        return int(self.frame_ids[i])

    def frame_files(self, i: int) -> tuple[Path, Path]:
        """(grayscale frame, depth PNG) of frame i."""
        k = self._raw_frame(i)
        return self.colour_files[k], self.depth_files[k]

    def _load(self, i: int):
        cpath, dpath = self.frame_files(i)
        return read_frame_files(cpath, dpath, read_gray_as_rgb, self.depth_scale, self.raw_camera)


class RPGEventDataset(RPGDataset):
    """``data.dataset: rpg_event``: :class:`RPGDataset` whose events are the RGB = [pos, neg, 0]
    PNGs of ``RPG_event/<recording>`` (``attach_events`` reads them through the hooks below)."""

    name = "rpg_event"

    @property
    def default_events_path(self) -> Path:
        """``<data.path>/../../RPG_event/<recording>``: the authors' layout."""
        return self.root.resolve().parent.parent / "RPG_event" / self._events_folder_name()

    def _events_folder_name(self) -> str:
        return self.root.resolve().name

    events_hint = ("the RPG layout's RPG_event/<recording> folder beside RPG/; set "
                   "data.events_path to the recording's event PNG folder")

    def _n_event_files(self) -> int:
        return self.n_raw - 1

    def list_event_files(self, folder: str | Path) -> list[Path]:
        """The event PNGs (``*.png``, sorted by name = time order); exactly one per interval."""
        folder = Path(folder)
        if not folder.is_dir():
            raise DataError(f"{folder}: event PNG folder is missing ({self.events_hint})")
        files = sorted(p for p in folder.glob("*.png") if p.is_file())
        want = self._n_event_files()
        if len(files) != want:
            raise DataError(f"{folder}: {len(files)} event PNGs, expected {want} (one per interval "
                            f"of the {self.n_raw} frames in {self.root / 'results'})")
        return files

    def read_event_file(self, path: str | Path) -> np.ndarray:
        return read_rpg_event_png(path)


class RPGDenseDataset(RPGEventDataset):
    """``data.dataset: rpg_event_dense``: ``d = data.density`` event images per frame interval,
    one dataset frame per event image (module doc)."""

    name = "rpg_event_dense"

    def __init__(self, cam_cfg: CameraConfig, data: DataConfig):
        self.density = int(data.density)
        if data.stride != 1 or data.start % self.density:
            raise DataError(f"{data.path}: rpg_event_dense needs data.stride=1 and data.start a "
                            f"multiple of data.density={self.density} (got stride {data.stride}, "
                            f"start {data.start}), so that every d-th frame is a recorded one")
        super().__init__(cam_cfg, data)

    @property
    def rgbd_step(self) -> int:
        """Frames with RGB-D are every ``density``-th (``SparseRGBD`` checks τ against it)."""
        return self.density

    def _events_folder_name(self) -> str:
        return f"{self.root.resolve().name}_density{self.density}"

    def _n_event_files(self) -> int:
        return self.density * (self.n_raw - 1)

    def _set_frames(self, data: DataConfig) -> None:
        d = self.density
        n_dense = d * (self.n_raw - 1) + 1
        path = self.root / f"traj_density{d}.txt"
        poses = read_replica_traj(path, n_dense, notes=self.notes)
        with open(path) as fh:
            n_lines = sum(1 for line in fh if line.strip() and not line.lstrip().startswith("#"))
        if n_lines != n_dense:
            raise DataError(f"{path}: has {n_lines} poses, expected {n_dense} (d (N - 1) + 1 for "
                            f"data.density={d} and the {self.n_raw} frames in results/)")
        self.frame_ids = _frame_indices(n_dense, data, self.root)  # dense indices
        self.poses = poses[self.frame_ids]
        self.timestamps = self.frame_ids.astype(np.float64) / (RPG_FPS * d)

    def has_rgbd(self, i: int) -> bool:
        return int(self.frame_ids[i]) % self.density == 0

    def _raw_frame(self, i: int) -> int:
        return int(self.frame_ids[i]) // self.density

    def __getitem__(self, i: int) -> Frame:
        if not -len(self) <= i < len(self):
            raise IndexError(i)
        i = i % len(self)
        if self.has_rgbd(i):
            return super().__getitem__(i)
        ev = self.event_source(i) if self.event_source is not None else None
        return Frame(i, float(self.timestamps[i]), None, None, self.poses[i].copy(), ev)

    def rgbd(self, i: int) -> Frame:
        if not self.has_rgbd(i % len(self)):
            raise DataError(f"{self.root}: dense frame {i} has no RGB-D (only every "
                            f"data.density={self.density}-th frame is a recorded one)")
        return self[i]

    def ground_truth(self, i: int) -> Frame:
        """Frame ``i`` with the original loader's images: on a frame without RGB-D those of the
        recorded frame i // d before it (its placeholders), which the faithful event preset's
        GT-depth leak reads."""
        f = self[i]
        if f.rgb is None:
            f.rgb, f.depth = self._prepare(*self._load(i % len(self)))
        return f
