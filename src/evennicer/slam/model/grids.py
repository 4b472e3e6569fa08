"""Dense feature grids over the scene bound (NICE-SLAM middle / fine / colour, optional coarse).

Layout: every grid is a float32 tensor of shape ``(nz, ny, nx, C)`` (channel-last), so that the
node ``[k, j, i]`` sits at world position ``lo + (i, j, k) * L / (n - 1)`` (``align_corners``
spacing). Channel-last keeps the 8 corners of a cell as 8 contiguous runs of C floats, which is
what the Numba lookup kernel wants; ``lookup.trilinear`` turns it into grid_sample's
``(1, C, D, H, W)`` view for the torch backend. A frustum mask for a level is a bool tensor of
shape ``(nz, ny, nx)``: ``grids[name].data[mask]`` is ``(M, C)``.

Growth (:meth:`FeatureGrids.grow`): a level keeps its node spacing and gains whole node layers
on the sides where a larger bound asks for them, old values in place, new nodes initialised as
at the start. Each level therefore has its own bound (``level_bound``, a buffer), which covers
the scene bound ``bound``; lookups use the level's bound, ray and inside tests the scene bound.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from ...config.schema import GridConfig
from ...errors import ConfigError
from ...geometry import PinholeCamera

LEVELS = ("coarse", "middle", "fine", "color")
INIT_STD = {"coarse": 0.01, "middle": 0.01, "fine": 1e-4, "color": 0.01}
COARSE_ENLARGE = 2.0


def enlarge_bound(bound: np.ndarray | Sequence, divisible: float) -> np.ndarray:
    """NICE-SLAM's bound rule: hi = lo + (floor((hi - lo) / divisible) + 1) * divisible.

    bound: (3, 2) [[x0, x1], [y0, y1], [z0, z1]] metres. Returns (3, 2) float64. The upper bound
    always strictly grows. ``divisible <= 0`` leaves the bound unchanged.
    """
    b = np.asarray(bound, dtype=np.float64).reshape(3, 2).copy()
    if divisible > 0:
        n = np.floor((b[:, 1] - b[:, 0]) / divisible).astype(np.int64) + 1
        b[:, 1] = n * divisible + b[:, 0]
    return b


def scene_bound(cfg: GridConfig, fallback_bound: np.ndarray | Sequence | None = None) -> torch.Tensor:
    """The enlarged scene bound (3, 2) float32 from ``cfg.bound`` or else ``fallback_bound``
    (e.g. the dataset's bound or :func:`estimate_bound`)."""
    raw = cfg.bound if cfg.bound is not None else fallback_bound
    if raw is None:
        raise ConfigError("grid.bound: no scene bound given and none could be estimated "
                          "(set grid.bound: [[x0,x1],[y0,y1],[z0,z1]] in metres)")
    b = np.asarray(raw, dtype=np.float64)
    if b.shape != (3, 2) or not np.all(np.isfinite(b)) or np.any(b[:, 1] <= b[:, 0]):
        raise ConfigError(f"grid.bound: expected [[x0,x1],[y0,y1],[z0,z1]] with x0<x1 etc., got "
                          f"{np.asarray(raw).tolist()}")
    return torch.tensor(enlarge_bound(b, cfg.bound_divisible), dtype=torch.float32)


def estimate_bound(depths: Sequence[np.ndarray], poses: Sequence[np.ndarray], camera: PinholeCamera,
                   margin: float = 0.3, max_points: int = 200_000, percentile: float = 0.5
                   ) -> list[list[float]]:
    """Axis-aligned scene bound from depth frames (H, W) metres and their c2w poses (4, 4).

    Back-projects the valid pixels, takes the [percentile, 100 - percentile] range per axis
    (robust to a few flying pixels), includes the camera centres and adds ``margin`` metres.
    Returns [[x0, x1], [y0, y1], [z0, z1]]. Raises ConfigError when no frame has valid depth.
    """
    pts = []
    centres = []
    for depth, c2w in zip(depths, poses):
        if depth is None or c2w is None:
            continue
        c2w = np.asarray(c2w, dtype=np.float64)
        centres.append(c2w[:3, 3])
        v, u = np.nonzero(np.isfinite(depth) & (depth > 0))
        if len(v) == 0:
            continue
        step = max(1, len(v) * max(1, len(depths)) // max_points)
        v, u = v[::step], u[::step]
        z = depth[v, u].astype(np.float64)
        pc = np.stack([(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z], -1)
        pts.append(pc @ c2w[:3, :3].T + c2w[:3, 3])
    if not pts:
        raise ConfigError("grid.bound: not given, and the first frames have no valid depth to "
                          "estimate it from (set grid.bound: [[x0,x1],[y0,y1],[z0,z1]])")
    p = np.concatenate(pts + [np.asarray(centres)], 0)
    lo = np.minimum(np.percentile(p, percentile, axis=0), np.min(centres, 0))
    hi = np.maximum(np.percentile(p, 100 - percentile, axis=0), np.max(centres, 0))
    return [[float(a - margin), float(b + margin)] for a, b in zip(lo, hi)]


def level_bound(bound: torch.Tensor, level: str) -> torch.Tensor:
    """Bound (3, 2) of a level. The coarse level is the bound scaled by 2 about the world origin
    (NICE-SLAM's quirk)."""
    return bound * COARSE_ENLARGE if level == "coarse" else bound


def grid_counts(bound: torch.Tensor | np.ndarray, voxel: float, enlarge: float = 1.0
                ) -> tuple[int, int, int]:
    """Nodes per axis (nx, ny, nz) = int(L * enlarge / voxel), as NICE-SLAM (truncation), at least 2.

    A small epsilon (1e-4 voxel) absorbs float32 error so that an exact multiple of the voxel
    size is not truncated down."""
    b = np.asarray(bound, dtype=np.float64)
    lengths = (b[:, 1] - b[:, 0]) * enlarge
    return tuple(max(2, int(math.floor(v / voxel + 1e-4))) for v in lengths)  # type: ignore[return-value]


class FeatureGrids(nn.Module):
    """The feature grids of one scene, as ``nn.Parameter``s named by level.

    ``grids["middle"]`` (nz, ny, nx, C). Levels: middle, fine, color, plus coarse when
    ``cfg.use_coarse``. ``bound`` (3, 2) is the enlarged scene bound (see :func:`scene_bound`).
    """

    def __init__(self, cfg: GridConfig, bound: torch.Tensor, generator: torch.Generator | None = None):
        super().__init__()
        self.cfg = cfg
        self.c_dim = cfg.c_dim
        self.register_buffer("bound", torch.as_tensor(bound, dtype=torch.float32).clone())
        self.names: tuple[str, ...] = (("coarse",) if cfg.use_coarse else ()) + ("middle", "fine", "color")
        voxel = {"coarse": cfg.coarse, "middle": cfg.middle, "fine": cfg.fine, "color": cfg.color}
        self.generator = generator
        for name in self.names:
            if voxel[name] <= 0:
                raise ConfigError(f"grid.{name}: expected a voxel size > 0 m, got {voxel[name]}")
            enlarge = COARSE_ENLARGE if name == "coarse" else 1.0
            nx, ny, nz = grid_counts(self.bound.double().numpy(), voxel[name], enlarge)
            g = torch.randn((nz, ny, nx, cfg.c_dim), generator=generator, dtype=torch.float32)
            self.register_parameter(name, nn.Parameter(g * INIT_STD[name]))
            self.register_buffer(f"bound_{name}", level_bound(self.bound, name).clone())

    def spacing(self, name: str) -> np.ndarray:
        """Node spacing (3,) [x, y, z] of a level, metres (float64)."""
        b = self.level_bound(name).double().cpu().numpy()
        nz, ny, nx = self.shape_of(name)
        return (b[:, 1] - b[:, 0]) / (np.array([nx, ny, nz], dtype=np.float64) - 1.0)

    @torch.no_grad()
    def grow(self, bound: np.ndarray | Sequence) -> bool:
        """Enlarge the grids to cover ``bound`` (3, 2) m (united with the current bound). Every
        level adds whole node layers at its own spacing, so old nodes keep their world position
        and value; new nodes get the initial distribution. Returns whether anything grew."""
        want = np.asarray(bound, dtype=np.float64).reshape(3, 2)
        cur = self.bound.double().cpu().numpy()
        tol = 1e-5  # float32 storage: a bound equal to the current one is not growth
        new = np.stack([np.where(want[:, 0] < cur[:, 0] - tol, want[:, 0], cur[:, 0]),
                        np.where(want[:, 1] > cur[:, 1] + tol, want[:, 1], cur[:, 1])], 1)
        if np.all(new == cur):
            return False
        for name in self.names:
            lb = self.level_bound(name).double().cpu().numpy()
            sp = self.spacing(name)
            add_lo = np.maximum(0, np.ceil((lb[:, 0] - new[:, 0]) / sp - 1e-6)).astype(np.int64)
            add_hi = np.maximum(0, np.ceil((new[:, 1] - lb[:, 1]) / sp - 1e-6)).astype(np.int64)
            if not (add_lo.any() or add_hi.any()):
                continue
            old = self[name].data
            nz, ny, nx = self.shape_of(name)
            shape = (nz + add_lo[2] + add_hi[2], ny + add_lo[1] + add_hi[1], nx + add_lo[0] + add_hi[0],
                     self.c_dim)
            g = torch.randn(shape, generator=self.generator, dtype=torch.float32) * INIT_STD[name]
            g = g.to(old.device)
            g[add_lo[2]:add_lo[2] + nz, add_lo[1]:add_lo[1] + ny, add_lo[0]:add_lo[0] + nx] = old
            self.register_parameter(name, nn.Parameter(g, requires_grad=self[name].requires_grad))
            lb_new = np.stack([lb[:, 0] - add_lo * sp, lb[:, 1] + add_hi * sp], 1)
            getattr(self, f"bound_{name}").copy_(torch.as_tensor(lb_new, dtype=torch.float32))
        self.bound.copy_(torch.as_tensor(new, dtype=torch.float32))
        return True

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # a grown model's grids have other shapes than a fresh one's: take the saved shapes
        for name in self.names:
            saved = state_dict.get(prefix + name)
            if saved is not None and tuple(saved.shape) != tuple(self[name].shape):
                self.register_parameter(name, nn.Parameter(
                    torch.zeros(saved.shape, dtype=self[name].dtype, device=self[name].device),
                    requires_grad=self[name].requires_grad))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def __getitem__(self, name: str) -> nn.Parameter:
        if name not in self.names:
            raise KeyError(f"no grid level {name!r} (have {self.names})")
        return getattr(self, name)

    def items(self):
        return [(n, self[n]) for n in self.names]

    def shape_of(self, name: str) -> tuple[int, int, int]:
        """(nz, ny, nx) of a level."""
        return tuple(self[name].shape[:3])  # type: ignore[return-value]

    def level_bound(self, name: str) -> torch.Tensor:
        """(3, 2) bound of a level's nodes (covers ``bound``; the coarse level's is twice it)."""
        return getattr(self, f"bound_{name}")

    def node_positions(self, name: str) -> torch.Tensor:
        """World positions (nz, ny, nx, 3) [x, y, z] of the nodes of a level (align_corners)."""
        b = self.level_bound(name)
        nz, ny, nx = self.shape_of(name)
        xs = torch.linspace(float(b[0, 0]), float(b[0, 1]), nx)
        ys = torch.linspace(float(b[1, 0]), float(b[1, 1]), ny)
        zs = torch.linspace(float(b[2, 0]), float(b[2, 1]), nz)
        gz, gy, gx = torch.meshgrid(zs, ys, xs, indexing="ij")
        return torch.stack([gx, gy, gz], -1).to(self.bound.device)

    def numel_total(self) -> int:
        return sum(self[n].numel() for n in self.names)
