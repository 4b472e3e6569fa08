"""The ``Frame`` record and the ``Dataset`` interface shared by every reader."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from ..errors import ConfigError, DataError
from ..geometry import PinholeCamera


@dataclass
class Frame:
    """One RGB-D frame.

    index: position in the dataset (0-based); timestamp: seconds.
    rgb: (H, W, 3) float32 in [0, 1] or None when hidden (event-only frame).
    depth: (H, W) float32 metres, 0 = invalid, or None when hidden.
    c2w: (4, 4) float64 ground-truth camera-to-world (OpenCV convention) or None.
    events: (2, H, W) int32 [negative, positive] counts since the previous frame, or None.
    """

    index: int
    timestamp: float
    rgb: np.ndarray | None
    depth: np.ndarray | None
    c2w: np.ndarray | None
    events: np.ndarray | None = None

    @property
    def has_rgbd(self) -> bool:
        return self.rgb is not None and self.depth is not None


class Dataset:
    """Base class: subclasses fill ``_raw_camera``, ``timestamps``, ``poses`` and implement
    ``_load(i) -> (rgb uint8 (H,W,3) RGB, depth float32 m (H,W))`` in the raw camera.

    The base class undistorts (colour bilinear, depth nearest), crops ``crop_edge`` and resizes,
    so ``camera`` is the final, undistorted pinhole model of the frames it returns; depth beyond
    ``depth_max`` (m) becomes 0, invalid.
    """

    name = "dataset"
    #: False where the depth files are on the undistorted grid already (RPG: rendered offline
    #: with the pinhole camera), so only colour and events are undistorted.
    undistort_depth = True
    #: the dataset folder (readers of files set it; in-memory test readers may not)
    root: Path | None = None
    #: RGB-D exists on every ``rgbd_step``-th frame only (rpg_event_dense: ``data.density``)
    rgbd_step = 1
    #: where this layout keeps its events, for the error when they are missing (None: ours)
    events_hint: str | None = None
    #: what the reader changed or noticed, logged by a run (a list per instance once initialised)
    notes: list[str] | tuple[str, ...] = ()
    #: what ``attach_events`` attached ({"path", "kind", ...}); None before
    event_info: dict | None = None
    #: ``i -> (H, W) bool``: the frame pixels an offset event camera sees (``attach_events``
    #: with a rig; elsewhere the events carry no information); None = every pixel. Read it
    #: through :meth:`event_coverage`.
    coverage_source: Callable[[int], np.ndarray] | None = None

    @property
    def default_events_path(self) -> Path | None:
        """The events of this layout when ``data.events_path`` is null; None =
        ``<root>/events/event_images.h5`` (what ``evennicer events`` writes)."""
        return None

    @property
    def bound(self) -> list[list[float]] | None:
        """The scene's bound [[x0, x1], [y0, y1], [z0, z1]] (m) where the layout stores one (our
        synthetic scenes); None = estimated by the SLAM."""
        return None

    def frame_files(self, i: int) -> tuple[Path, Path] | None:
        """(colour, depth) files of frame ``i``, checked before a run; None = not file-backed."""
        return None

    def list_event_files(self, folder: Path) -> list[Path] | None:
        """A reader with its own event PNG layout lists the PNGs of ``folder`` in time order
        (and reads one with :meth:`read_event_file`); None = the authors' Replica PNGs."""
        return None

    def read_event_file(self, path: Path) -> np.ndarray:
        """(2, H, W) int32 [neg, pos] counts of one PNG listed by :meth:`list_event_files`."""
        raise NotImplementedError(f"{self.name} lists no event PNGs of its own")

    def __init__(self, raw_camera: PinholeCamera, crop_edge: int = 0, resize: list[int] | None = None,
                 depth_max: float | None = None):
        self.raw_camera = raw_camera
        self.depth_max = depth_max
        cam = raw_camera.undistorted()
        self._maps = None
        if raw_camera.distortion and any(abs(d) > 0 for d in raw_camera.distortion):
            self._maps = cv2.initUndistortRectifyMap(
                raw_camera.K, np.asarray(raw_camera.distortion, dtype=np.float64), None, raw_camera.K,
                (raw_camera.width, raw_camera.height), cv2.CV_32FC1)
        self.crop_edge = crop_edge
        cam = cam.crop(crop_edge)
        if cam.height <= 0 or cam.width <= 0:
            raise DataError(f"camera.crop_edge={crop_edge} leaves no pixels of a "
                            f"{raw_camera.width}x{raw_camera.height} image")
        self.resize = tuple(resize) if resize else None
        if self.resize:
            cam = cam.scaled(*self.resize)
        self.camera = cam
        self.timestamps: np.ndarray = np.zeros(0)
        self.poses: np.ndarray | None = None  # (N, 4, 4) GT c2w or None
        self.frame_ids: np.ndarray | None = None  # (N,) positions in the raw frame list
        self.event_source: Callable[[int], np.ndarray | None] | None = None
        self.notes = []

    def __len__(self) -> int:
        return len(self.timestamps)

    def _load(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _prepare(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._maps is not None:
            rgb = cv2.remap(rgb, *self._maps, cv2.INTER_LINEAR)
            if self.undistort_depth:
                depth = cv2.remap(depth, *self._maps, cv2.INTER_NEAREST)
        e = self.crop_edge
        if e:
            rgb, depth = rgb[e:-e, e:-e], depth[e:-e, e:-e]
        if self.resize:
            h, w = self.resize
            rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
            depth = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
        if self.depth_max is not None:
            depth = np.where(depth > self.depth_max, np.float32(0.0), depth)  # beyond range: invalid
        return (np.ascontiguousarray(rgb, dtype=np.float32) / 255.0).astype(np.float32), \
            np.ascontiguousarray(depth, dtype=np.float32)

    def prepare_events(self, counts: np.ndarray) -> np.ndarray:
        """Event counts (2, H_raw, W_raw) of the raw sensor grid -> (2, h, w) on the frames' grid,
        through the frames' own steps: undistortion (nearest pixel, as depth), crop, and an area
        *mean* when resized, so a value stays a count per sensor pixel at any ``camera.resize``
        (a sum would multiply it by the area ratio). Integer counts stay int32 when neither
        undistortion nor resizing applies, else float32."""
        c = np.asarray(counts)
        if self._maps is None and not self.crop_edge and not self.resize:
            return c
        img = np.ascontiguousarray(c.transpose(1, 2, 0), dtype=np.float32)  # (H, W, 2)
        if self._maps is not None:
            img = cv2.remap(img, *self._maps, cv2.INTER_NEAREST)
        e = self.crop_edge
        if e:
            img = img[e:-e, e:-e]
        if self.resize:
            h, w = self.resize
            img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
        out = np.ascontiguousarray(img.transpose(2, 0, 1))
        if self._maps is None and not self.resize and np.issubdtype(c.dtype, np.integer):
            return out.astype(np.int32)
        return out

    def __getitem__(self, i: int) -> Frame:
        if not -len(self) <= i < len(self):
            raise IndexError(i)
        i = i % len(self)
        rgb, depth = self._prepare(*self._load(i))
        c2w = None if self.poses is None else self.poses[i].copy()
        ev = self.event_source(i) if self.event_source is not None else None
        return Frame(i, float(self.timestamps[i]), rgb, depth, c2w, ev)

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]

    def depth(self, i: int) -> np.ndarray:
        """Frame ``i``'s depth (H, W) float32 m as ``self[i]`` gives it, without its events."""
        return self._prepare(*self._load(i % len(self)))[1]

    # -- the FrameSource interface (every frame of a plain dataset has its RGB-D) --------------
    def events(self, i: int) -> np.ndarray | None:
        """The events of frame ``i`` (``event_source``), without reading its images; None
        without an event source."""
        return self.event_source(i) if self.event_source is not None else None

    def event_coverage(self, i: int) -> np.ndarray | None:
        """(H, W) bool: the pixels of frame ``i`` the event camera sees (``coverage_source``);
        None = every pixel (the co-located camera, or no events)."""
        return self.coverage_source(i) if self.coverage_source is not None else None

    def rgbd(self, i: int) -> Frame:
        return self[i]

    def ground_truth(self, i: int) -> Frame:
        return self[i]


class FrameSource(Protocol):
    """What the SLAM components read of a dataset (``Dataset`` and ``SparseRGBD`` provide it).

    ``frame[i]``: the frame as the schedule shows it (RGB-D possibly hidden); ``events(i)``: its
    events (2, H, W) or None, without reading its images; ``rgbd(i)``: an RGB-D frame (raises
    where the schedule hides it); ``ground_truth(i)``: the frame with its RGB-D even where the
    schedule hides it (only the ``faithful`` event preset's GT-depth leak reads it);
    ``event_coverage(i)``: the pixels (H, W) bool the event camera sees on frame i, or None for
    all (an offset event camera's events carry no information elsewhere)."""

    camera: PinholeCamera

    def __len__(self) -> int: ...

    def __getitem__(self, i: int) -> Frame: ...

    def events(self, i: int) -> np.ndarray | None: ...

    def event_coverage(self, i: int) -> np.ndarray | None: ...

    def rgbd(self, i: int) -> Frame: ...

    def ground_truth(self, i: int) -> Frame: ...


class SparseRGBD:
    """Wraps a dataset so that RGB-D exists only on frames ``t % tau == 0``.

    Other frames keep their timestamp, ground-truth pose (for evaluation only) and events,
    with ``rgb`` and ``depth`` set to None. With ``strict=True`` reading the RGB-D of a hidden
    frame through :meth:`rgbd` raises, which tests use to prove the schedule.
    """

    def __init__(self, dataset: Dataset, tau: int, strict: bool = False):
        self.dataset = dataset
        self.tau = int(tau)
        step = int(dataset.rgbd_step)
        if self.tau % step:
            raise ConfigError(f"events.rgbd_every={self.tau} is not a multiple of data.density="
                              f"{step}: {dataset.name} has RGB-D only on "
                              f"every {step}-th frame")
        self.strict = strict
        self.camera = dataset.camera
        self.timestamps = dataset.timestamps
        self.poses = dataset.poses

    def __len__(self) -> int:
        return len(self.dataset)

    def is_rgbd(self, i: int) -> bool:
        return i % self.tau == 0

    def __getitem__(self, i: int) -> Frame:
        f = self.dataset[i]
        if not self.is_rgbd(i):
            f.rgb = None
            f.depth = None
        return f

    def rgbd(self, i: int) -> Frame:
        if not self.is_rgbd(i):
            if self.strict:
                raise AssertionError(f"RGB-D of frame {i} read, but tau={self.tau} hides it")
            raise DataError(f"frame {i}: no RGB-D (tau={self.tau})")
        return self.dataset[i]

    def events(self, i: int) -> np.ndarray | None:
        return self.dataset.events(i)

    def event_coverage(self, i: int) -> np.ndarray | None:
        return self.dataset.event_coverage(i)

    def ground_truth(self, i: int) -> Frame:
        """Frame ``i`` of the wrapped dataset, its RGB-D unhidden (strict or not)."""
        return self.dataset.ground_truth(i)


def read_frame_files(cpath: Path, dpath: Path, read_colour: Callable[[Path], np.ndarray],
                     depth_scale: float, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    """(rgb (H, W, 3) uint8, depth (H, W) float32 m) of one frame's colour file (read by
    ``read_colour``) and depth PNG (value / ``depth_scale``), checked against each other and
    against the raw ``camera``'s size (one-line DataError naming the file)."""
    from .io import read_depth_png

    rgb = read_colour(cpath)
    depth = read_depth_png(dpath, depth_scale)
    check_sizes(str(cpath), rgb, depth)
    if rgb.shape[:2] != (camera.height, camera.width):
        raise DataError(f"{cpath}: image is {rgb.shape[1]}x{rgb.shape[0]}, camera config says "
                        f"{camera.width}x{camera.height}")
    return rgb, depth


def check_sizes(path: str, rgb: np.ndarray, depth: np.ndarray) -> None:
    if rgb.shape[:2] != depth.shape[:2]:
        raise DataError(f"{path}: RGB is {rgb.shape[1]}x{rgb.shape[0]} but depth is "
                        f"{depth.shape[1]}x{depth.shape[0]}; expected the same size")
