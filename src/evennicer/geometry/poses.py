"""Pose math. Convention everywhere: OpenCV camera frame (x right, y down, z forward),
camera-to-world 4x4 matrices ``c2w``. Quaternions are scalar-first ``[qw, qx, qy, qz]``
(the tracker's tensor layout); TUM files are scalar-last, converted at the file boundary.

Torch functions accept batches ``(..., 4)`` / ``(..., 4, 4)`` and are differentiable;
NumPy helpers are float64 for host-side composition.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation, Slerp

# ---------------------------------------------------------------- torch, differentiable


def quat_to_rotmat(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) [w, x, y, z] -> (..., 3, 3). Non-unit quaternions are implicitly normalised
    (s = 2 / |q|^2), as in NICE-SLAM's ``quad2rotation``."""
    w, x, y, z = q.unbind(-1)
    s = 2.0 / (q * q).sum(-1)
    r = torch.stack([
        1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w),
        s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w),
        s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y),
    ], -1)
    return r.reshape(q.shape[:-1] + (3, 3))


def rotmat_to_quat(r: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 4) unit [w, x, y, z] with w >= 0 (robust branch selection)."""
    m = r.detach().cpu().double().numpy().reshape(-1, 3, 3)
    q = Rotation.from_matrix(m).as_quat()  # x y z w
    q = np.concatenate([q[:, 3:], q[:, :3]], 1)
    q = q * np.where(q[:, :1] < 0, -1.0, 1.0)
    return torch.as_tensor(q, dtype=r.dtype, device=r.device).reshape(r.shape[:-2] + (4,))


def c2w_to_tensor(c2w: torch.Tensor) -> torch.Tensor:
    """(..., 4, 4) -> (..., 7) [qw, qx, qy, qz, tx, ty, tz]."""
    return torch.cat([rotmat_to_quat(c2w[..., :3, :3]), c2w[..., :3, 3]], -1)


def tensor_to_c2w(t: torch.Tensor) -> torch.Tensor:
    """(..., 7) [q, t] -> (..., 4, 4), differentiable."""
    r = quat_to_rotmat(t[..., :4])
    top = torch.cat([r, t[..., 4:, None]], -1)
    bottom = torch.zeros(t.shape[:-1] + (1, 4), dtype=t.dtype, device=t.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], -2)


def skew(v: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) cross-product matrix."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], -1).reshape(v.shape[:-1] + (3, 3))


def so3_exp(w: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle -> (..., 3, 3) via Rodrigues, stable near zero (Taylor terms)."""
    theta2 = (w * w).sum(-1, keepdim=True)[..., None]
    theta = torch.sqrt(theta2 + 1e-24)
    small = theta2 < 1e-8
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / (theta2 + 1e-24))
    k = skew(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(k.shape)
    return eye + a * k + b * (k @ k)


def se3_exp(xi: torch.Tensor) -> torch.Tensor:
    """(..., 6) [rho (translation), omega (rotation)] -> (..., 4, 4) with the SE(3) left Jacobian."""
    rho, w = xi[..., :3], xi[..., 3:]
    theta2 = (w * w).sum(-1, keepdim=True)[..., None]
    theta = torch.sqrt(theta2 + 1e-24)
    small = theta2 < 1e-8
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / (theta2 + 1e-24))
    c = torch.where(small, 1.0 / 6 - theta2 / 120, (theta - torch.sin(theta)) / (theta2 * theta + 1e-24))
    k = skew(w)
    eye = torch.eye(3, dtype=xi.dtype, device=xi.device).expand(k.shape)
    v = eye + b * k + c * (k @ k)
    r = so3_exp(w)
    t = (v @ rho[..., None])[..., 0]
    top = torch.cat([r, t[..., None]], -1)
    bottom = torch.zeros(xi.shape[:-1] + (1, 4), dtype=xi.dtype, device=xi.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], -2)


# ---------------------------------------------------------------- numpy, host side


def inv_se3(T: np.ndarray) -> np.ndarray:
    """(..., 4, 4) rigid inverse."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ t[..., None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def nearest_rotation(r: np.ndarray) -> np.ndarray:
    """(3, 3) -> the closest rotation matrix in the Frobenius norm (SVD, det +1)."""
    u, _, vt = np.linalg.svd(np.asarray(r, dtype=np.float64))
    d = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(u @ vt)) or 1.0)])
    return u @ d @ vt


def const_speed_guess(prev: np.ndarray, prev2: np.ndarray | None) -> np.ndarray:
    """Constant-velocity initial guess: (prev @ inv(prev2)) @ prev; ``prev`` when prev2 is None.

    The rotation is projected back onto SO(3): frames that are only extrapolated (NICE-SLAM
    between RGB-D frames) feed the next guess, and a rigid inverse of a slightly non-orthonormal
    matrix doubles its error every frame (a 1e-16 rounding error reached det 0.03, and a 3.5 m
    jump, within 40 frames before this projection)."""
    out = np.array(prev, dtype=np.float64)
    if prev2 is not None:
        delta = out @ inv_se3(prev2)
        out = delta @ out
    out[:3, :3] = nearest_rotation(out[:3, :3])
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out


def pose_from_tum(t: np.ndarray, q_xyzw: np.ndarray) -> np.ndarray:
    """(N, 3), (N, 4) scalar-last -> (N, 4, 4) c2w."""
    t = np.asarray(t, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(q_xyzw, dtype=np.float64).reshape(-1, 4)
    T = np.tile(np.eye(4), (len(t), 1, 1))
    T[:, :3, :3] = Rotation.from_quat(q).as_matrix()
    T[:, :3, 3] = t
    return T


def pose_to_tum(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 4, 4) -> translations (N, 3), quaternions (N, 4) scalar-last."""
    T = np.asarray(T, dtype=np.float64).reshape(-1, 4, 4)
    return T[:, :3, 3].copy(), Rotation.from_matrix(T[:, :3, :3]).as_quat()


def interpolate_poses(times: np.ndarray, poses: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Piecewise SLERP / linear interpolation of (N, 4, 4) poses at ``query`` times (clamped)."""
    times = np.asarray(times, dtype=np.float64)
    query = np.clip(np.asarray(query, dtype=np.float64), times[0], times[-1])
    rots = Rotation.from_matrix(np.asarray(poses)[:, :3, :3])
    out = np.tile(np.eye(4), (len(query), 1, 1))
    out[:, :3, :3] = Slerp(times, rots)(query).as_matrix()
    for k in range(3):
        out[:, k, 3] = np.interp(query, times, np.asarray(poses)[:, k, 3])
    return out


def opencv_to_opengl(c2w: np.ndarray) -> np.ndarray:
    """Negate the y and z camera axes (NICE-SLAM's internal convention). Involutive."""
    out = np.array(c2w, dtype=np.float64, copy=True)
    out[..., :3, 1] *= -1
    out[..., :3, 2] *= -1
    return out


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> rotation angle in degrees."""
    tr = np.trace(np.asarray(R), axis1=-2, axis2=-1)
    return np.degrees(np.arccos(np.clip((tr - 1) / 2, -1.0, 1.0)))
