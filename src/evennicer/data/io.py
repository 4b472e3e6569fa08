"""File readers with one-line errors: images, depth PNGs, Replica ``traj.txt``, TUM trajectories."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from ..errors import DataError
from ..geometry import pose_from_tum, pose_to_tum


def _read_image(path: str | Path, flag: int) -> np.ndarray:
    """``cv2.imread(path, flag)``; DataError (one line) when the file is missing or undecodable."""
    path = str(path)
    if not os.path.isfile(path):
        raise DataError(f"{path}: image file is missing")
    img = cv2.imread(path, flag)
    if img is None:
        raise DataError(f"{path}: cannot decode image (expected a JPEG or PNG)")
    return img


def read_rgb(path: str | Path) -> np.ndarray:
    """-> (H, W, 3) uint8 RGB."""
    return cv2.cvtColor(_read_image(path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def read_gray(path: str | Path) -> np.ndarray:
    """-> (H, W) uint8: the file decoded as grayscale by OpenCV (``cv2.IMREAD_GRAYSCALE``), as
    esim_py reads its frames. For a JPEG that is libjpeg's own luma (the Y channel of the file's
    YCbCr data), for a colour PNG libpng's RGB -> gray; either differs from the gray of the
    decoded colour image (``cvtColor`` of :func:`read_rgb`) by one grey level on some pixels."""
    return _read_image(path, cv2.IMREAD_GRAYSCALE)


def read_depth_png(path: str | Path, scale: float) -> np.ndarray:
    """16-bit depth PNG -> (H, W) float32 metres (value / scale)."""
    path = str(path)
    if not os.path.isfile(path):
        raise DataError(f"{path}: depth file is missing")
    d = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if d is None:
        raise DataError(f"{path}: cannot decode depth image (expected a 16-bit PNG)")
    if d.ndim != 2:
        raise DataError(f"{path}: depth image has {d.shape[2]} channels, expected 1")
    return d.astype(np.float32) / np.float32(scale)


def write_depth_png(path: str | Path, depth: np.ndarray, scale: float) -> None:
    d = np.clip(np.round(np.asarray(depth, dtype=np.float64) * scale), 0, 65535).astype(np.uint16)
    if not cv2.imwrite(str(path), d):
        raise DataError(f"{path}: cannot write depth PNG")


RIGID_TOL = 1e-2    # max |R^T R - I| re-orthonormalised; beyond it a pose is not rigid
RIGID_QUIET = 1e-6  # below this a rotation is used as read (text rounding)


def orthonormality_error(R: np.ndarray) -> float:
    R = np.asarray(R, dtype=np.float64)
    return float(np.abs(R.T @ R - np.eye(3)).max())


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """The rotation nearest to ``R`` (SVD; Frobenius norm)."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    if np.linalg.det(U @ Vt) < 0:
        U[:, -1] *= -1
    return U @ Vt


def _check_pose(path: str, line: int, T: np.ndarray) -> float:
    """Check a 4x4 camera-to-world read from ``path``:``line`` in place: finite, last row 0 0 0 1,
    a rotation block orthonormal to RIGID_TOL with det > 0. A rotation off by more than
    RIGID_QUIET (real recordings' pose files: ~1e-4) is replaced by the nearest rotation.
    Returns its orthonormality error before the fix (0 when not fixed)."""
    if not np.all(np.isfinite(T)):
        raise DataError(f"{path}:{line}: pose contains NaN or inf")
    if np.abs(T[3] - np.array([0.0, 0.0, 0.0, 1.0])).max() > 1e-6:
        raise DataError(f"{path}:{line}: last row of the pose is {' '.join(f'{v:g}' for v in T[3])}, "
                        "expected 0 0 0 1 (a rigid 4x4 camera-to-world)")
    err = orthonormality_error(T[:3, :3])
    det = float(np.linalg.det(T[:3, :3]))
    if err > RIGID_TOL or det <= 0:
        raise DataError(f"{path}:{line}: pose is not rigid (rotation block off orthonormal by "
                        f"{err:.2g}, det {det:.3g}); expected a rotation and a translation")
    if err > RIGID_QUIET:
        T[:3, :3] = orthonormalize(T[:3, :3])
        return err
    return 0.0


def rigidity_note(path: str, errs: list[float]) -> str | None:
    """The log line for poses re-orthonormalised while read, or None."""
    fixed = [e for e in errs if e > 0]
    if not fixed:
        return None
    return (f"{path}: {len(fixed)} of {len(errs)} rotations re-orthonormalised when read "
            f"(largest |R^T R - I| {max(fixed):.2g})")


def read_replica_traj(path: str | Path, n: int | None = None,
                      notes: list[str] | None = None) -> np.ndarray:
    """Replica/NICE-SLAM ``traj.txt``: one row-major 4x4 c2w per line -> (N, 4, 4) float64.
    Poses are checked as rigid (:func:`_check_pose`); ``notes`` gets a line when some were
    re-orthonormalised."""
    path = str(path)
    errs: list[float] = []
    if not os.path.isfile(path):
        raise DataError(f"{path}: pose file is missing")
    poses = []
    with open(path) as fh:
        for ln, line in enumerate(fh, 1):
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            parts = line.split()
            if len(parts) != 16:
                raise DataError(f"{path}:{ln}: expected 16 numbers (a row-major 4x4), got {len(parts)}")
            try:
                T = np.array([float(p) for p in parts], dtype=np.float64).reshape(4, 4)
            except ValueError:
                raise DataError(f"{path}:{ln}: expected 16 numbers, got {line.strip()[:60]!r}") from None
            errs.append(_check_pose(path, ln, T))
            poses.append(T)
    note = rigidity_note(path, errs)
    if note and notes is not None:
        notes.append(note)
    if n is not None and len(poses) < n:
        raise DataError(f"{path}: has {len(poses)} poses, expected at least {n} (one per frame)")
    if n is not None:
        poses = poses[:n]
    return np.stack(poses) if poses else np.zeros((0, 4, 4))


def write_replica_traj(path: str | Path, poses: np.ndarray) -> None:
    np.savetxt(path, np.asarray(poses).reshape(-1, 16), fmt="%.9f")


def read_tum_trajectory(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """TUM ``timestamp tx ty tz qx qy qz qw`` -> timestamps (N,), c2w (N, 4, 4)."""
    path = str(path)
    if not os.path.isfile(path):
        raise DataError(f"{path}: trajectory file is missing")
    ts, rows = [], []
    with open(path) as fh:
        for ln, line in enumerate(fh, 1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            parts = s.replace(",", " ").split()
            if len(parts) != 8:
                raise DataError(f"{path}:{ln}: expected 8 values 'timestamp tx ty tz qx qy qz qw', "
                                f"got {len(parts)}")
            try:
                vals = [float(p) for p in parts]
            except ValueError:
                raise DataError(f"{path}:{ln}: expected numbers, got {s[:60]!r}") from None
            if not np.all(np.isfinite(vals)):
                raise DataError(f"{path}:{ln}: pose contains NaN or inf")
            if np.linalg.norm(vals[4:]) < 1e-9:
                raise DataError(f"{path}:{ln}: zero quaternion")
            ts.append(vals[0])
            rows.append(vals[1:])
    if not rows:
        return np.zeros(0), np.zeros((0, 4, 4))
    a = np.array(rows)
    return np.array(ts), pose_from_tum(a[:, :3], a[:, 3:])


def write_tum_trajectory(path: str | Path, timestamps: np.ndarray, poses: np.ndarray) -> None:
    """Write (N,) timestamps and (N, 4, 4) c2w in TUM format (atomic: tmp file then rename)."""
    t, q = pose_to_tum(poses)
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for ts, tt, qq in zip(np.asarray(timestamps), t, q):
        lines.append(f"{ts:.6f} " + " ".join(f"{v:.9f}" for v in (*tt, *qq)))
    from ..runs import atomic_write_text

    atomic_write_text(path, "\n".join(lines) + "\n")


def read_list_file(path: str | Path) -> list[tuple[float, str]]:
    """TUM ``rgb.txt`` / ``depth.txt``: ``timestamp filename`` lines."""
    path = str(path)
    if not os.path.isfile(path):
        raise DataError(f"{path}: list file is missing")
    out = []
    with open(path) as fh:
        for ln, line in enumerate(fh, 1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            parts = s.split()
            if len(parts) < 2:
                raise DataError(f"{path}:{ln}: expected 'timestamp filename'")
            try:
                out.append((float(parts[0]), parts[1]))
            except ValueError:
                raise DataError(f"{path}:{ln}: bad timestamp {parts[0]!r}") from None
    return out
