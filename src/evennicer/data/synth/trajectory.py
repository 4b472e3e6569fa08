"""Smooth, collision-free hand-held camera trajectories.

A trajectory is two cubic splines in time (C2): the camera centre p(t) and a look-at target
g(t), plus a small smooth "hand-held" jitter (sums of sines) on both and on the roll angle. The
pose at t looks from p(t) towards g(t) with world z up (OpenCV camera axes: x right, y down,
z forward). Everything needed to rebuild it exactly is in :meth:`Trajectory.to_dict`.

Generation: waypoints are drawn in free space (clear of every surface), chained into a random
walk, interpolated by a chord-length spline, re-sampled at constant arc-length speed and re-fitted
as a spline in time. The camera is then checked to stay ``clearance`` metres from every surface
at sub-frame resolution; if not, everything is drawn again.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

REPLICA_SPEED = 0.30  # m/s: about 1 cm per frame at 30 fps
FAST_FACTOR = 4.0  # --fast multiplies the speed (the paper's hard case is 3-5x)
UP = np.array([0.0, 0.0, 1.0])
# every 5th frame is at least MIN_CHORD_RATIO * 5 * speed / fps apart: with --fast (4 cm/frame)
# >= 12 cm, at speed factor s >= 3 s cm, so --speed 1.7 (or --fast) gives >= 5 cm
MIN_CHORD_RATIO = 0.6


def look_at(p: np.ndarray, g: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Camera-to-world (N, 4, 4) for centres p (N, 3) looking at g (N, 3), roll (N,) radians."""
    f = g - p
    f /= np.linalg.norm(f, axis=1, keepdims=True)
    r = np.cross(f, UP)
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    d = np.cross(f, r)
    c, s = np.cos(roll)[:, None], np.sin(roll)[:, None]
    r2 = c * r + s * d
    d2 = -s * r + c * d
    T = np.tile(np.eye(4), (len(p), 1, 1))
    T[:, :3, 0] = r2
    T[:, :3, 1] = d2
    T[:, :3, 2] = f
    T[:, :3, 3] = p
    return T


def _sines(t: np.ndarray, amp: np.ndarray, freq: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """sum_j amp[..., j] sin(2 pi freq[j] t + phase[..., j]); t (N,) -> (N, ...)."""
    arg = 2 * np.pi * t[:, None, None] * freq[None, None, :] + phase[None]
    return (amp[None] * np.sin(arg)).sum(-1)


class Trajectory:
    def __init__(self, times, positions, targets, jitter: dict):
        self.times = np.asarray(times, dtype=np.float64)
        self.positions = np.asarray(positions, dtype=np.float64)
        self.targets = np.asarray(targets, dtype=np.float64)
        self.jitter = {k: np.asarray(v, dtype=np.float64) for k, v in jitter.items()}
        self._p = CubicSpline(self.times, self.positions, axis=0)
        self._g = CubicSpline(self.times, self.targets, axis=0)

    def to_dict(self) -> dict:
        return {
            "times": self.times.tolist(),
            "positions": self.positions.tolist(),
            "targets": self.targets.tolist(),
            "jitter": {k: v.tolist() for k, v in self.jitter.items()},
        }

    @classmethod
    def from_dict(cls, d: dict) -> Trajectory:
        return cls(d["times"], d["positions"], d["targets"], d["jitter"])

    def centres(self, t: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        j = self.jitter
        return self._p(t) + _sines(t, j["pos_amp"], j["freq"], j["pos_phase"])

    def pose_at(self, t):
        """c2w (4, 4) at time t (s), or (N, 4, 4) for an array."""
        scalar = np.ndim(t) == 0
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        j = self.jitter
        p = self.centres(tt)
        g = self._g(tt) + _sines(tt, j["tgt_amp"], j["freq"], j["tgt_phase"])
        roll = _sines(tt, j["roll_amp"], j["freq"], j["roll_phase"])[:, 0]
        T = look_at(p, g, roll)
        return T[0] if scalar else T


def _jitter(rng: np.random.Generator, amount: float = 1.0) -> dict:
    freq = np.array([0.37, 0.83, 1.61])
    return {
        "freq": freq,
        "pos_amp": amount * rng.uniform(0.001, 0.003, (3, 3)),
        "pos_phase": rng.uniform(0, 2 * np.pi, (3, 3)),
        "tgt_amp": amount * rng.uniform(0.004, 0.012, (3, 3)),
        "tgt_phase": rng.uniform(0, 2 * np.pi, (3, 3)),
        "roll_amp": amount * np.radians(rng.uniform(0.2, 0.6, (1, 3))),
        "roll_phase": rng.uniform(0, 2 * np.pi, (1, 3)),
    }


class TrajectoryError(RuntimeError):
    pass


def _free_points(scene, rng, n: int, zlo: float, zhi: float, clear: float) -> np.ndarray:
    W, D, H = scene.room
    cand = np.stack(
        [
            rng.uniform(-W / 2 + clear, W / 2 - clear, n),
            rng.uniform(-D / 2 + clear, D / 2 - clear, n),
            rng.uniform(zlo, zhi, n),
        ],
        1,
    )
    ok = (scene.distance(cand) >= clear) & ~scene.inside_objects(cand, 0.05)
    return cand[ok]


def _segment_clear(scene, a: np.ndarray, b: np.ndarray, clear: float) -> bool:
    s = np.linspace(0, 1, 12)[:, None]
    pts = a[None] * (1 - s) + b[None] * s
    return bool(np.all(scene.distance(pts) >= clear) and not scene.inside_objects(pts, 0.02).any())


def interest_points(scene) -> np.ndarray:
    """Points worth looking at (M, 3): centres of objects and pictures, plus spots on the walls."""
    pts = []
    W, D, H = scene.room
    for p in scene.spec["primitives"]:
        if p["kind"] == "room" or p.get("look") is False:
            continue
        c = np.asarray(p["center"], dtype=np.float64)
        if p.get("look") or p["size"][0] * p["size"][1] * p["size"][2] > 0.004:
            pts.append(c)
    for x in np.linspace(-W / 2, W / 2, 5)[1:-1]:
        pts.append([x, -D / 2, 1.2])
        pts.append([x, D / 2, 1.2])
    for y in np.linspace(-D / 2, D / 2, 4)[1:-1]:
        pts.append([-W / 2, y, 1.2])
        pts.append([W / 2, y, 1.2])
    return np.asarray(pts, dtype=np.float64)


def _attempt(scene, rng, length: float, clearance: float) -> tuple[np.ndarray, np.ndarray]:
    W, D, H = scene.room
    zlo, zhi = 1.1, min(1.75, H - 0.7)
    free = _free_points(scene, rng, 3000, zlo, zhi, clearance + 0.35)
    if len(free) < 10:
        raise TrajectoryError("not enough free space for a camera path")
    wps = [free[rng.integers(len(free))]]
    heading = None
    total = 0.0
    tries = 0
    while total < length and tries < 2000:
        tries += 1
        cur = wps[-1]
        d = np.linalg.norm(free - cur, axis=1)
        cand = np.nonzero((d > 0.7) & (d < 1.8))[0]
        if len(cand) == 0:
            break
        j = cand[rng.integers(len(cand))]
        step = free[j] - cur
        hdir = step / np.linalg.norm(step)
        if heading is not None and hdir @ heading < -0.3 and tries < 1000:
            continue  # no sharp U-turns: they spike the rotation rate and stall the camera
        if not _segment_clear(scene, cur, free[j], clearance + 0.15):
            continue
        wps.append(free[j])
        heading = hdir
        total += float(np.linalg.norm(step))
    if total < length:
        raise TrajectoryError("could not chain enough waypoints")
    wps = np.asarray(wps)
    # one look-at target per waypoint: interesting content 1.2-4.5 m away, turning gently
    ip = interest_points(scene)
    tg = []
    prev = None
    for w in wps:
        dv = ip - w
        dist = np.linalg.norm(dv, axis=1)
        dirs = dv / dist[:, None]
        ok = (dist > 1.2) & (dist < 4.5) & (np.abs(dirs[:, 2]) < 0.6)
        idx = np.nonzero(ok)[0]
        if prev is not None:  # turn by 25-75 degrees between waypoints (about 0.5 deg per frame)
            cosang = dirs @ prev
            pref = np.nonzero(ok & (cosang < np.cos(np.radians(25))) & (cosang > np.cos(np.radians(75))))[0]
            idx = pref if len(pref) else np.nonzero(ok & (cosang > np.cos(np.radians(75))))[0]
        if len(idx) == 0:
            idx = np.nonzero(dist > 1.0)[0] if prev is None else [int(np.argmax(dirs @ prev))]
        k = idx[rng.integers(len(idx))]
        tg.append(ip[k])
        prev = dirs[k]
    return wps, np.asarray(tg)


def generate_trajectory(
    scene,
    n_frames: int,
    fps: float,
    speed_mps: float,
    seed: int,
    clearance: float = 0.3,
    max_attempts: int = 30,
) -> Trajectory:
    """A trajectory covering ``n_frames`` frames at ``fps`` with camera speed ``speed_mps`` m/s."""
    rng = np.random.default_rng(seed)
    duration = max(n_frames - 1, 1) / fps
    lead = 0.5  # seconds of spline before the first and after the last frame
    length = speed_mps * (duration + 2 * lead) + 0.5
    last_err = "no attempt"
    for _ in range(max_attempts):
        try:
            wps, tg = _attempt(scene, rng, length, clearance)
        except TrajectoryError as e:
            last_err = str(e)
            continue
        u = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(wps, axis=0), axis=1))])
        P = CubicSpline(u, wps, axis=0)
        G = CubicSpline(u, tg, axis=0)
        uu = np.linspace(0, u[-1], max(2000, int(u[-1] * 400)))
        seg = np.linalg.norm(np.diff(P(uu), axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        if arc[-1] < length:
            last_err = "path shorter than needed"
            continue
        dt = float(np.clip(0.12 / speed_mps, 1.0 / fps, 0.5))
        times = np.arange(-lead, duration + lead + dt, dt)
        s_k = 0.25 + speed_mps * (times + lead)
        u_k = np.interp(s_k, arc, uu)
        traj = Trajectory(times, P(u_k), G(u_k), _jitter(rng))
        tq = np.linspace(0.0, duration, max(4 * n_frames, 50))
        c = traj.centres(tq)
        if (
            scene.distance(c).min() < clearance
            or scene.inside_objects(c).any()
            or scene.outside_room(c, clearance).any()
        ):
            last_err = "camera came closer than the clearance"
            continue
        if n_frames > 5:  # no cusps: 5 frames apart the camera is >= 60 % of the arc length away
            cf = traj.centres(np.arange(n_frames) / fps)
            if np.linalg.norm(cf[5:] - cf[:-5], axis=1).min() < MIN_CHORD_RATIO * 5 * speed_mps / fps:
                last_err = "path turns too sharply"
                continue
        g = traj._g(tq)
        if np.linalg.norm(g - c, axis=1).min() < 0.5:
            last_err = "look-at target too close"
            continue
        return traj
    raise TrajectoryError(f"no collision-free trajectory after {max_attempts} attempts ({last_err})")


def motion_stats(poses: np.ndarray) -> dict:
    """Per-frame translation (m) and rotation (deg) of (N, 4, 4) poses, and 5-frame steps."""
    from ...geometry import rotation_angle_deg

    if len(poses) < 2:
        return {}
    tr = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    rel = np.swapaxes(poses[:-1, :3, :3], 1, 2) @ poses[1:, :3, :3]
    rot = rotation_angle_deg(rel)
    out = {
        "mean_translation_per_frame_m": float(tr.mean()),
        "max_translation_per_frame_m": float(tr.max()),
        "mean_rotation_per_frame_deg": float(rot.mean()),
        "max_rotation_per_frame_deg": float(rot.max()),
    }
    if len(poses) > 5:
        t5 = np.linalg.norm(poses[5:, :3, 3] - poses[:-5, :3, 3], axis=1)
        out["min_translation_5_frames_m"] = float(t5.min())
        out["mean_translation_5_frames_m"] = float(t5.mean())
    return out
