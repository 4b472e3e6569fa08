"""A tiny analytic RGB-D scene for SLAM tests: a textured box room with a box inside, ray-cast
in NumPy at 64x48. Independent of ``data.synth`` so the SLAM tests only depend on the SLAM code."""

from __future__ import annotations

import contextlib

import numpy as np
from scipy.spatial.transform import Rotation

from evennicer.data import Dataset
from evennicer.geometry import PinholeCamera

ROOM = np.array([[-1.2, 1.2], [-0.9, 0.9], [-1.2, 1.6]])
BOX = np.array([[-0.3, 0.25], [0.1, 0.9], [0.6, 1.0]])  # an object standing on the floor (y down)
CAMERA = PinholeCamera(48, 64, 48.0, 48.0, 31.5, 23.5)


def _ray_aabb(o, d, box, inside: bool):
    """Entry (outside) or exit (inside) distance of rays o (3,), d (N, 3) and the hit axis."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (box[:, 0] - o) / d
        t1 = (box[:, 1] - o) / d
    tmin = np.minimum(t0, t1)
    tmax = np.maximum(t0, t1)
    if inside:
        t = np.nanmin(np.where(np.isfinite(tmax), tmax, np.inf), axis=1)
        return t
    tn = np.nanmax(np.where(np.isfinite(tmin), tmin, -np.inf), axis=1)
    tf = np.nanmin(np.where(np.isfinite(tmax), tmax, np.inf), axis=1)
    hit = (tn <= tf) & (tn > 1e-6)
    return np.where(hit, tn, np.inf)


def texture(p: np.ndarray) -> np.ndarray:
    """Smooth colour (N, 3) in [0, 1] of surface points (N, 3)."""
    r = 0.5 + 0.35 * np.sin(4.0 * p[:, 0] + 1.3 * p[:, 2])
    g = 0.5 + 0.35 * np.sin(3.5 * p[:, 1] - 2.1 * p[:, 0] + 0.5)
    b = 0.5 + 0.35 * np.cos(3.0 * p[:, 2] + 2.7 * p[:, 1])
    return np.clip(np.stack([r, g, b], -1), 0, 1)


def render(c2w: np.ndarray, cam: PinholeCamera = CAMERA) -> tuple[np.ndarray, np.ndarray]:
    """rgb (H, W, 3) float [0, 1], z-depth (H, W) metres."""
    v, u = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
    dc = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], -1).reshape(-1, 3)
    dw = dc @ c2w[:3, :3].T
    o = c2w[:3, 3]
    t_room = _ray_aabb(o, dw, ROOM, inside=True)
    t_box = _ray_aabb(o, dw, BOX, inside=False)
    t = np.minimum(t_room, t_box)
    p = o + dw * t[:, None]
    rgb = texture(p)
    rgb = np.where((t_box < t_room)[:, None], 0.8 * rgb[:, [2, 0, 1]], rgb)
    return rgb.reshape(cam.height, cam.width, 3), t.reshape(cam.height, cam.width)


def trajectory(n: int, step: float = 0.01, yaw_deg: float = 0.4) -> np.ndarray:
    """(n, 4, 4) c2w: the camera at the room's back looking +z, drifting sideways and turning."""
    out = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        out[i, :3, :3] = Rotation.from_euler("yx", [yaw_deg * i, 0.2 * i], degrees=True).as_matrix()
        out[i, :3, 3] = [step * i, -0.1 + 0.3 * step * i, -0.7 + 0.5 * step * i]
    return out


class ToyDataset(Dataset):
    """In-memory frames of the toy scene; ``bound`` as a synthetic scene would give it."""

    name = "toy"

    def __init__(self, n: int = 12, step: float = 0.01, yaw_deg: float = 0.4):
        super().__init__(CAMERA)
        self.poses = trajectory(n, step, yaw_deg)
        self.timestamps = np.arange(n, dtype=np.float64) / 30.0
        self.reads: list[int] = []
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    @property
    def bound(self) -> list[list[float]]:
        return (ROOM + np.array([[-0.05, 0.05]] * 3)).tolist()

    def _load(self, i: int):
        self.reads.append(i)
        if i not in self._cache:
            rgb, depth = render(self.poses[i])
            self._cache[i] = ((rgb * 255).round().astype(np.uint8), depth.astype(np.float32))
        rgb, depth = self._cache[i]
        return rgb.copy(), depth.copy()


# ---------------------------------------------------------------- an exact scene "model"

import torch  # noqa: E402


class AnalyticScene(torch.nn.Module):
    """A stand-in for ``SceneModel`` with the toy scene's exact geometry and texture: raw
    occupancy = -sharp * (distance to the nearest surface in free space), texture of
    :func:`texture` in torch. Has no parameters; used to test the tracker alone."""

    def __init__(self, sharp: float = 10.0):
        super().__init__()
        b = np.array(ToyDataset(1).bound)
        self.register_buffer("bound", torch.tensor(b, dtype=torch.float32))
        self.room = torch.tensor(ROOM, dtype=torch.float32)
        self.box = torch.tensor(BOX, dtype=torch.float32)
        self.sharp = sharp
        self.grids = {"middle": torch.zeros(1)}  # the renderer reads the working dtype here

    @property
    def device(self) -> torch.device:
        return self.bound.device

    def frozen(self):
        return contextlib.nullcontext(self)  # no parameters to freeze

    def query(self, p, stage="color", grids=None, autocast_bf16=False, screen=None):
        # one level, no fine residual: the renderer's middle-occupancy screen changes nothing
        d_room = torch.minimum(p - self.room[:, 0], self.room[:, 1] - p).amin(-1)
        c = self.box.mean(1)
        half = (self.box[:, 1] - self.box[:, 0]) / 2
        q = (p - c).abs() - half
        d_box = q.clamp(min=0).norm(dim=-1) + q.amax(-1).clamp(max=0)
        free = torch.minimum(d_room, d_box)
        raw = -self.sharp * free
        r = 0.5 + 0.35 * torch.sin(4.0 * p[:, 0] + 1.3 * p[:, 2])
        g = 0.5 + 0.35 * torch.sin(3.5 * p[:, 1] - 2.1 * p[:, 0] + 0.5)
        bl = 0.5 + 0.35 * torch.cos(3.0 * p[:, 2] + 2.7 * p[:, 1])
        rgb = torch.stack([r, g, bl], -1).clamp(0, 1)
        in_box = d_box < 0.01
        rgb = torch.where(in_box[:, None], 0.8 * rgb[:, [2, 0, 1]], rgb)
        return raw, rgb


def stream_event_counts(rgbs: list[np.ndarray], timestamps, h: int, w: int) -> list[np.ndarray]:
    """ESIM stream events between consecutive frames ``rgbs`` ((H, W, 3) float32) as (2, h, w)
    int32 [neg, pos] counts per frame; frame 0 gets zeros."""
    from evennicer.config import SimulatorConfig
    from evennicer.events.esim import EventSimulator
    from evennicer.events.intensity import log_intensity

    sim = EventSimulator(SimulatorConfig(), h, w)
    sim.init(log_intensity(rgbs[0]), float(timestamps[0]))
    out = [np.zeros((2, h, w), np.int32)]
    for k in range(1, len(rgbs)):
        out.append(sim.step(log_intensity(rgbs[k]), float(timestamps[k])).counts(h, w))
    return out


def pose_perturbations() -> list[tuple[str, np.ndarray]]:
    """(name, (4, 4)) right-multiplied perturbations: ±2 cm along and ±1 degree about each
    camera axis ("tx+1", ..., "rz-1")."""
    out = []
    for ax in range(3):
        for sgn in (1.0, -1.0):
            T = np.eye(4)
            T[ax, 3] = 0.02 * sgn
            out.append((f"t{'xyz'[ax]}{sgn:+.0f}", T))
    for ax in range(3):
        for sgn in (1.0, -1.0):
            rv = np.zeros(3)
            rv[ax] = np.radians(1.0) * sgn
            T = np.eye(4)
            T[:3, :3] = Rotation.from_rotvec(rv).as_matrix()
            out.append((f"r{'xyz'[ax]}{sgn:+.0f}", T))
    return out


def load_benchmark(name: str):
    """The module of ``benchmarks/<name>.py`` (tests that reuse a benchmark's scene and measure,
    defined once there)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
