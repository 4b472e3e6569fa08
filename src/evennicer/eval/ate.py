"""Absolute trajectory error with evo (SE(3) Umeyama alignment, no scale), in metres.

``ate(est, gt)`` is the paper's metric (NICE-SLAM's ``eval_ate.py``: rotation + translation
alignment on the camera centres, no scale; papers multiply by 100 for cm). The unaligned error is
reported too, because the first estimated pose is the ground truth, so an unaligned ATE is also
meaningful and cannot hide a global drift. ``rpe(est, gt)`` is the frame-to-frame relative pose
error (evo's RPE, no alignment needed): how well each step's motion is recovered.
"""

from __future__ import annotations

import copy

import numpy as np

from ..errors import DataError

STAT_KEYS = ("rmse", "mean", "median", "std", "min", "max")


def _trajectory(poses: np.ndarray, timestamps: np.ndarray):
    from evo.core.trajectory import PoseTrajectory3D

    return PoseTrajectory3D(poses_se3=[np.asarray(p, dtype=np.float64) for p in poses],
                            timestamps=np.asarray(timestamps, dtype=np.float64))


def valid_pose_mask(poses: np.ndarray) -> np.ndarray:
    """(N,) bool: poses with only finite entries (ScanNet-style GT gaps are masked)."""
    return np.all(np.isfinite(np.asarray(poses).reshape(len(poses), -1)), axis=1)


def ate(est: np.ndarray, gt: np.ndarray, timestamps: np.ndarray | None = None, *,
        align: bool = True, max_diff: float = 0.01) -> dict:
    """ATE of estimated c2w poses ``est`` (N, 4, 4) against ``gt`` (M, 4, 4), metres.

    Poses are associated by ``timestamps`` ((N,) shared by both, or None = frame index) with
    evo's nearest-time matcher; GT poses with NaN/inf are dropped. With ``align`` the estimate
    is moved by the SE(3) Umeyama transform (no scale) that best fits its camera centres to the
    GT's. Returns ``rmse mean median std min max`` (m), ``errors`` (K,) per associated frame,
    ``timestamps`` (K,), ``aligned_positions`` (K, 3), ``gt_positions`` (K, 3), ``alignment``
    (4, 4) applied to the estimate, ``alignment_method`` ("umeyama"; "first_pose" where the GT
    camera centres are collinear, so Umeyama's rotation is undetermined; "none") and ``n`` (K).
    """
    from evo.core import metrics, sync
    from evo.core.geometry import GeometryException

    est = np.asarray(est, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if est.ndim != 3 or est.shape[1:] != (4, 4) or gt.ndim != 3 or gt.shape[1:] != (4, 4):
        raise DataError(f"ate: expected (N,4,4) poses, got est {est.shape} and gt {gt.shape}")
    ts = np.arange(len(est), dtype=np.float64) if timestamps is None else np.asarray(timestamps, float)
    if len(est) != len(gt) or len(ts) != len(est):
        raise DataError(f"ate: {len(est)} estimated poses, {len(gt)} GT poses and {len(ts)} timestamps;"
                        " expected one of each per frame")
    keep = valid_pose_mask(gt) & valid_pose_mask(est)
    if keep.sum() < 3 and align:
        raise DataError(f"ate: only {int(keep.sum())} frames with finite poses; alignment needs >= 3")
    if keep.sum() == 0:
        raise DataError("ate: no frame with finite poses")
    traj_gt = _trajectory(gt[keep], ts[keep])
    traj_est = _trajectory(est[keep], ts[keep])
    traj_gt, traj_est = sync.associate_trajectories(traj_gt, traj_est, max_diff=max_diff)
    traj_est = copy.deepcopy(traj_est)
    T = np.eye(4)
    method = "none"
    if align:
        try:
            r, t, _ = traj_est.align(traj_gt, correct_scale=False)
            T[:3, :3], T[:3, 3] = r, t
            method = "umeyama"
        except GeometryException:
            # collinear or coincident camera centres: the rotation about their line is not
            # determined by them, so the first poses are aligned instead (evo's align_origin)
            T = np.asarray(traj_est.align_origin(traj_gt), dtype=np.float64)
            method = "first_pose"
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((traj_gt, traj_est))
    stats = ape.get_all_statistics()
    out = {k: float(stats[k]) for k in STAT_KEYS}
    out.update(errors=np.asarray(ape.error, dtype=np.float64), timestamps=np.asarray(traj_gt.timestamps),
               aligned_positions=np.asarray(traj_est.positions_xyz),
               gt_positions=np.asarray(traj_gt.positions_xyz), alignment=T, n=int(len(ape.error)),
               alignment_method=method)
    return out


def ate_summary(est: np.ndarray, gt: np.ndarray, timestamps: np.ndarray | None = None) -> dict:
    """Both variants in centimetres, JSON-ready: ``{"aligned": {rmse_cm, ...}, "unaligned": {...},
    "n": K}`` plus the per-frame aligned errors in cm (``errors_cm``) and ``timestamps``."""
    res = {}
    curves = {}
    for name, al in (("aligned", True), ("unaligned", False)):
        r = ate(est, gt, timestamps, align=al)
        res[name] = {f"{k}_cm": 100.0 * r[k] for k in STAT_KEYS}
        curves[name] = r
    res["n"] = curves["aligned"]["n"]
    res["alignment"] = curves["aligned"]["alignment"].tolist()
    res["alignment_method"] = curves["aligned"]["alignment_method"]
    res["errors_cm"] = (100.0 * curves["aligned"]["errors"]).tolist()
    res["errors_unaligned_cm"] = (100.0 * curves["unaligned"]["errors"]).tolist()
    res["timestamps"] = curves["aligned"]["timestamps"].tolist()
    return res


def rpe(est: np.ndarray, gt: np.ndarray, timestamps: np.ndarray | None = None, *,
        delta: int = 1) -> dict:
    """Relative pose error over ``delta`` frames (evo's RPE, all pairs i, i + delta) of c2w poses
    ``est`` (N, 4, 4) against ``gt`` (N, 4, 4): RMSE of the translation part ``trans_rmse`` (m)
    and of the rotation angle ``rot_rmse_deg`` (degrees), and ``n`` (pairs)."""
    from evo.core import metrics

    est = np.asarray(est, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if est.shape != gt.shape or est.ndim != 3 or est.shape[1:] != (4, 4):
        raise DataError(f"rpe: expected two (N,4,4) pose arrays, got {est.shape} and {gt.shape}")
    keep = valid_pose_mask(gt) & valid_pose_mask(est)
    if keep.sum() <= delta:
        raise DataError(f"rpe: {int(keep.sum())} frames with finite poses; delta {delta} needs more")
    ts = np.arange(len(est), dtype=np.float64) if timestamps is None else np.asarray(timestamps, float)
    pair = (_trajectory(gt[keep], ts[keep]), _trajectory(est[keep], ts[keep]))
    out = {"n": int(keep.sum()) - delta}
    for key, rel in (("trans_rmse", metrics.PoseRelation.translation_part),
                     ("rot_rmse_deg", metrics.PoseRelation.rotation_angle_deg)):
        m = metrics.RPE(rel, delta=delta, delta_unit=metrics.Unit.frames, all_pairs=True)
        m.process_data(pair)
        out[key] = float(m.get_statistic(metrics.StatisticsType.rmse))
    return out
