"""Collision-free camera trajectories: smooth (the paper-like benchmark) and hand-held (hard motion).

**Smooth** (:class:`Trajectory`, :func:`generate_trajectory`): two cubic splines in time (C2):
the camera centre p(t) and a look-at target g(t), plus a small smooth "hand-held" jitter (sums
of sines) on both and on the roll angle. The pose at t looks from p(t) towards g(t) with world z
up (OpenCV camera axes: x right, y down, z forward). Everything needed to rebuild it exactly is in
:meth:`Trajectory.to_dict`.

Generation: waypoints are drawn in free space (clear of every surface), chained into a random
walk, interpolated by a chord-length spline, re-sampled at constant arc-length speed and re-fitted
as a spline in time. The camera is then checked to stay ``clearance`` metres from every surface
at sub-frame resolution; if not, everything is drawn again.

**Hand-held** (:class:`HandheldTrajectory`, :func:`generate_handheld`): TUM fr1/rpy-like motion.
The centre wanders around a free start point (segments of 0.3-0.9 s at random speeds up to 0.3 m/s,
half of them turning back); the view swings about yaw, pitch and roll between random turning points
about 0.6 s apart, scaled until the median frame-to-frame angular speed is the one asked for
(default 70 deg/s; fr1/rpy: 67). Both are C2 splines in time, so blur and events can sample
between frames. The clearance test of the smooth motion applies, and the optical axis must keep
a surface at least 0.7 m away (a Kinect sees nothing nearer than about 0.5 m).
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


def path_is_clear(scene, centres: np.ndarray, clearance: float) -> bool:
    """Whether camera centres (N, 3) keep ``clearance`` m from every surface, outside every object
    and inside the room."""
    return not (
        scene.distance(centres).min() < clearance
        or scene.inside_objects(centres).any()
        or scene.outside_room(centres, clearance).any()
    )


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
        if not path_is_clear(scene, c, clearance):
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


def motion_stats(poses: np.ndarray, fps: float | None = None) -> dict:
    """Per-frame translation (m) and rotation (deg) of (N, 4, 4) poses, and 5-frame steps; with
    ``fps``, also the median / 90th-percentile angular speed (deg/s) and linear speed (m/s)."""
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
    if fps:
        out.update(
            angular_speed_median_dps=float(np.median(rot) * fps),
            angular_speed_p90_dps=float(np.percentile(rot, 90) * fps),
            linear_speed_median_mps=float(np.median(tr) * fps),
            linear_speed_max_mps=float(tr.max() * fps),
        )
    if len(poses) > 5:
        t5 = np.linalg.norm(poses[5:, :3, 3] - poses[:-5, :3, 3], axis=1)
        out["min_translation_5_frames_m"] = float(t5.min())
        out["mean_translation_5_frames_m"] = float(t5.mean())
    return out


# ------------------------------------------------------------------ hand-held motion
HANDHELD_ANGULAR_SPEED = 70.0  # deg/s, median; TUM fr1/rpy: 67 median, 111 at the 90th percentile
HANDHELD_BURST = 1.5  # the 90th percentile of the angular speed is at least this x its median (fr1/rpy:
# 1.66); swings are redrawn below it
HANDHELD_TRANSLATION_SPEED = 0.3  # m/s, the most the centre moves; it passes through 0 at reversals
HANDHELD_SWING = 0.6  # s, mean time between two turning points of one rotation axis
HANDHELD_AXES = (1.0, 0.7, 0.6)  # relative swing of yaw, pitch and roll (fr1/rpy turns about all three)
HANDHELD_LEAD = 0.5  # s of motion before the first and after the last frame (blur, events)
MIN_VIEW_DEPTH = 0.7  # m: the optical axis must hit a surface at least this far (Kinect: >= 0.5 m)


def _swing_knots(
    rng: np.random.Generator, t0: float, t1: float, mean_gap: float
) -> tuple[np.ndarray, np.ndarray]:
    """Turning points of one angle: times (K,) from t0 past t1, spaced 0.3-1.7 x ``mean_gap``,
    and unit values (K,) in [-1, 1] that mostly alternate in sign (a reversal at each knot), with
    about one knot in three keeping its side (a pause or a slow drift between two bursts)."""
    times, vals = [t0], [rng.uniform(-0.5, 0.5)]
    side = rng.choice([-1.0, 1.0])
    while times[-1] <= t1:
        times.append(times[-1] + mean_gap * rng.uniform(0.3, 1.7))
        if rng.random() >= 0.35:
            side = -side
        vals.append(side * rng.uniform(0.1, 1.0))
    return np.asarray(times), np.asarray(vals)


class HandheldTrajectory:
    """Hand-held motion: the camera centre wanders around a start point ``origin`` (3,) with
    spline offsets through ``offset_times`` (K,) / ``offsets`` (K, 3) m, and looks along the base
    heading (yaw, pitch) = ``base`` (2,) rad plus three swinging angles (yaw, pitch, roll), each a
    C2 spline through its own turning points ``angle_times[a]`` / ``angle_values[a]`` (rad)."""

    kind = "handheld"

    def __init__(self, origin, base, offset_times, offsets, angle_times, angle_values):
        self.origin = np.asarray(origin, dtype=np.float64)
        self.base = np.asarray(base, dtype=np.float64)
        self.offset_times = np.asarray(offset_times, dtype=np.float64)
        self.offsets = np.asarray(offsets, dtype=np.float64)
        self.angle_times = [np.asarray(t, dtype=np.float64) for t in angle_times]
        self.angle_values = [np.asarray(v, dtype=np.float64) for v in angle_values]
        self._p = CubicSpline(self.offset_times, self.offsets, axis=0)
        self._a = [CubicSpline(t, v) for t, v in zip(self.angle_times, self.angle_values)]

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "origin": self.origin.tolist(),
            "base": self.base.tolist(),
            "offset_times": self.offset_times.tolist(),
            "offsets": self.offsets.tolist(),
            "angle_times": [t.tolist() for t in self.angle_times],
            "angle_values": [v.tolist() for v in self.angle_values],
        }

    @classmethod
    def from_dict(cls, d: dict) -> HandheldTrajectory:
        keys = ("origin", "base", "offset_times", "offsets", "angle_times", "angle_values")
        return cls(*(d[k] for k in keys))

    def centres(self, t) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        return self.origin[None] + self._p(t)

    def pose_at(self, t):
        """c2w (4, 4) at time t (s), or (N, 4, 4) for an array."""
        scalar = np.ndim(t) == 0
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        yaw = self.base[0] + self._a[0](tt)
        pitch = np.clip(self.base[1] + self._a[1](tt), -np.radians(70), np.radians(70))
        f = np.stack([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)], 1)
        p = self.centres(tt)
        T = look_at(p, p + f, self._a[2](tt))
        return T[0] if scalar else T


def trajectory_from_dict(d: dict) -> Trajectory | HandheldTrajectory:
    """Rebuild either trajectory kind from its :meth:`to_dict` (no ``kind``: the smooth one)."""
    kind = d.get("kind", "smooth")
    if kind == "handheld":
        return HandheldTrajectory.from_dict(d)
    if kind != "smooth":
        raise ValueError(f"unknown trajectory kind {kind!r}")
    return Trajectory.from_dict(d)


def _speeds(traj: HandheldTrajectory, t: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Angular (deg/s) and linear (m/s) speed between poses ``dt`` apart at times t (N,)."""
    from ...geometry import rotation_angle_deg

    a, b = traj.pose_at(t), traj.pose_at(t + dt)
    rot = rotation_angle_deg(np.swapaxes(a[:, :3, :3], 1, 2) @ b[:, :3, :3]) / dt
    return rot, np.linalg.norm(b[:, :3, 3] - a[:, :3, 3], axis=1) / dt


def _fit_swings(rng, origin, base, kt, off, tq, fps, angular_speed, angular_p90, translation_speed,
                tries: int = 20) -> HandheldTrajectory | None:
    """Draw swing knots and scale them (and the centre offsets) until the median angular speed
    over the frame times ``tq`` is ``angular_speed`` within 2 % and the centre's top speed is
    ``translation_speed``; keep the first draw whose 90th percentile reaches ``angular_p90``."""
    t0, t1 = kt[0], kt[-1]
    for _ in range(tries):
        knots = [_swing_knots(rng, t0, t1, HANDHELD_SWING) for _ in HANDHELD_AXES]
        amp = np.radians(30.0)
        for _ in range(8):
            vals = [amp * s * k[1] for s, k in zip(HANDHELD_AXES, knots)]
            traj = HandheldTrajectory(origin, base, kt, off, [k[0] for k in knots], vals)
            rot, lin = _speeds(traj, tq[:-1] if len(tq) > 1 else tq, 1.0 / fps)
            off = off * min(1.0, translation_speed / max(float(lin.max()), 1e-9))
            med = float(np.median(rot))
            if abs(med / angular_speed - 1.0) < 0.02 and lin.max() <= translation_speed * 1.001:
                break
            amp *= angular_speed / max(med, 1e-6)
        traj = HandheldTrajectory(origin, base, kt, off, [k[0] for k in knots], vals)
        rot, _ = _speeds(traj, tq[:-1] if len(tq) > 1 else tq, 1.0 / fps)
        if np.percentile(rot, 90) >= angular_p90 and abs(np.median(rot) / angular_speed - 1.0) < 0.03:
            return traj
    return None


def generate_handheld(
    scene,
    n_frames: int,
    fps: float,
    seed: int,
    angular_speed: float = HANDHELD_ANGULAR_SPEED,
    translation_speed: float = HANDHELD_TRANSLATION_SPEED,
    clearance: float = 0.3,
    max_attempts: int = 30,
) -> HandheldTrajectory:
    """A hand-held trajectory over ``n_frames`` frames at ``fps``: rotation swings about yaw, pitch
    and roll whose median angular speed (frame to frame) is ``angular_speed`` deg/s and whose 90th
    percentile is at least ``HANDHELD_BURST`` times that (swings are redrawn until it is), and a centre
    that moves at up to ``translation_speed`` m/s, reversing at random turning points, at least
    ``clearance`` m from every surface and seeing a surface >= ``MIN_VIEW_DEPTH`` away."""
    rng = np.random.default_rng(seed)
    duration = max(n_frames - 1, 1) / fps
    t0, t1 = -HANDHELD_LEAD, duration + HANDHELD_LEAD
    H = scene.room[2]
    reach = translation_speed * HANDHELD_SWING * 2.0  # about how far the centre strays
    free = _free_points(scene, rng, 3000, 1.1, min(1.75, H - 0.7), clearance + reach)
    if len(free) < 1:
        raise TrajectoryError("not enough free space for a hand-held camera")
    ip = interest_points(scene)
    tq = np.arange(n_frames) / fps
    ts = np.linspace(t0, t1, max(8 * n_frames, 80))
    last_err = "no attempt"
    for _ in range(max_attempts):
        origin = free[rng.integers(len(free))]
        dv = ip - origin
        dist = np.linalg.norm(dv, axis=1)
        ok = np.nonzero((dist > 1.2) & (dist < 4.5))[0]
        if len(ok) == 0:
            last_err = "nothing to look at from the start point"
            continue
        g = dv[ok[rng.integers(len(ok))]]
        base = np.array([np.arctan2(g[1], g[0]), np.clip(np.arcsin(g[2] / np.linalg.norm(g)), -0.35, 0.35)])
        # centre: segments of 0.3-0.9 s at 0-v m/s; half of them turn back along the previous one
        kt, off, v_prev = [t0], [np.zeros(3)], None
        while kt[-1] <= t1:
            dt = rng.uniform(0.3, 0.9)
            d = rng.normal(size=3) * np.array([1.0, 1.0, 0.4])
            d /= np.linalg.norm(d)
            if v_prev is not None and rng.random() < 0.5:
                d = -v_prev / max(np.linalg.norm(v_prev), 1e-9)
            v = d * rng.uniform(0.0, translation_speed)
            kt.append(kt[-1] + dt)
            off.append(off[-1] + v * dt)
            v_prev = v
        off = np.asarray(off)
        p90 = HANDHELD_BURST * angular_speed
        traj = _fit_swings(rng, origin, base, kt, off, tq, fps, angular_speed, p90, translation_speed)
        if traj is None:
            last_err = f"no swing reached a 90th percentile of {p90:g} deg/s"
            continue
        if not path_is_clear(scene, traj.centres(ts), clearance):
            last_err = "camera came closer than the clearance"
            continue
        poses = traj.pose_at(ts)
        hit = _axis_hits(scene, poses)
        if not np.all(np.isfinite(hit)) or hit.min() < MIN_VIEW_DEPTH:
            last_err = "the camera looked at a surface closer than the depth range"
            continue
        return traj
    raise TrajectoryError(
        f"no collision-free hand-held trajectory after {max_attempts} attempts ({last_err})"
    )


def _axis_hits(scene, poses: np.ndarray) -> np.ndarray:
    """Distance (N,) along the optical axis of each pose (N, 4, 4) to the first surface (inf: none)."""
    z = np.array([[0.0, 0.0, 1.0]], dtype=np.float32)
    return np.array([float(scene.cast(T, z)[0][0]) for T in poses])
