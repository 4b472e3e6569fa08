"""The mapper (NICE-SLAM's fine mapper).

One call optimises the scene model on a window of frames (selected keyframes + the last keyframe
+ the current frame): ``pixels // len(window)`` random pixels per frame (with replacement, full
image), rays dropped when the box exit is before the depth, 48 samples with the GT depth, and a
staged schedule: ``middle`` for j <= int(middle_ratio N), ``fine`` for j <= int(fine_ratio N),
``color`` for the rest (25/12/23 for N = 60). Learning rates per stage (× lr_factor):

=========  ======  ======  ======  ==============
stage      middle  fine    color   colour decoder
=========  ======  ======  ======  ==============
middle     0.1     0       0       0
fine       0.005   0.005   0       0
color      0.005   0.005   0.005   0.005
=========  ======  ======  ======  ==============

Online-learned geometry decoders (``decoders.geometry: online``) get
``decoders.lr`` × lr_factor: the middle decoder in the middle and colour stages, the fine decoder
in the fine and colour stages, until ``decoders.freeze_after_calls`` calls have been made.

Bundle adjustment (``mapping.ba``, more than 4 keyframes): the window's poses except the oldest
keyframe are optimised in the colour stage at ``ba_cam_lr`` (not scaled). Frustum feature
selection (NICE-SLAM's): only grid vertices inside the current frustum with z <= D + 0.5, or within
0.5 m of the camera, are updated (their gradient is masked; with a fresh Adam per call this is
the same as optimising only those entries). The final colour refinement runs
``refine_outer`` calls of ``refine_iters / refine_outer`` iterations on a doubled window with the
frustum selection off and every decoder frozen. Only RGB-D frames ever reach the mapper.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from ..config import DecodersConfig, MappingConfig, RenderingConfig
from ..geometry import PinholeCamera, c2w_to_tensor, camera_rays, inv_se3, project, tensor_to_c2w
from .keyframes import CURRENT, Keyframe, build_window
from .losses import mapping_loss, occupancy_loss

STAGES = ("middle", "fine", "color")


# ---------------------------------------------------------------- pure schedule pieces


def stage_schedule(n_iters: int, middle_ratio: float, fine_ratio: float) -> list[str]:
    """Stage of each iteration j < n_iters (NICE-SLAM's ``j <= int(r N)`` rule)."""
    m = int(n_iters * middle_ratio)
    f = int(n_iters * fine_ratio)
    out = []
    for j in range(n_iters):
        if j <= m:
            out.append("middle")
        elif j <= f:
            out.append("fine")
        else:
            out.append("color")
    return out


def stage_lrs(stage: str, cfg: MappingConfig, lr_factor: float) -> dict[str, float]:
    """Learning rates of the grids and the colour decoder in ``stage`` (table above)."""
    if stage == "middle":
        lrs = {"middle": cfg.lr_middle, "fine": 0.0, "color": 0.0, "color_decoder": 0.0}
    elif stage == "fine":
        lrs = {"middle": cfg.lr_fine_stage, "fine": cfg.lr_fine_stage, "color": 0.0,
               "color_decoder": 0.0}
    elif stage == "color":
        lrs = {"middle": cfg.lr_fine_stage, "fine": cfg.lr_fine_stage, "color": cfg.lr_color,
               "color_decoder": cfg.lr_color}
    else:
        raise ValueError(f"unknown stage {stage!r}")
    return {k: v * lr_factor for k, v in lrs.items()}


def geometry_decoder_lrs(stage: str, lr: float, lr_factor: float, active: bool) -> dict[str, float]:
    """Online geometry decoders: middle in middle/colour stages, fine in fine/colour stages."""
    if not active:
        return {"middle_decoder": 0.0, "fine_decoder": 0.0}
    return {"middle_decoder": lr * lr_factor if stage in ("middle", "color") else 0.0,
            "fine_decoder": lr * lr_factor if stage in ("fine", "color") else 0.0}


def ba_active(cfg: MappingConfig, n_keyframes: int) -> bool:
    """Bundle adjustment runs when enabled and more than 4 keyframes exist."""
    return bool(cfg.ba) and n_keyframes > 4


def frustum_mask(points: np.ndarray, camera: PinholeCamera, c2w: np.ndarray,
                 depth: np.ndarray, near_radius: float = 0.5, depth_margin: float = 0.5
                 ) -> np.ndarray:
    """NICE-SLAM's frustum feature selection: points (M, 3) world -> (M,) bool. Kept when inside the image
    (0 < u < W, 0 < v < H), in front, with z <= D(u, v) + depth_margin (D bilinear, zero depths
    replaced by the image's maximum), or when within ``near_radius`` of the camera centre."""
    h, w = depth.shape
    uv, z = project(camera, inv_se3(c2w), points)
    d = depth.astype(np.float32).copy()
    if (d > 0).any():
        d[d <= 0] = d.max()
    mu = uv[:, 0].astype(np.float32).reshape(-1, 1)
    mv = uv[:, 1].astype(np.float32).reshape(-1, 1)
    dd = np.empty(len(points), dtype=np.float32)
    step = 32000  # cv2.remap wants maps below SHRT_MAX per side
    for s in range(0, len(points), step):
        dd[s:s + step] = cv2.remap(d, mu[s:s + step], mv[s:s + step], cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)[:, 0]
    inside = (uv[:, 0] > 0) & (uv[:, 0] < w) & (uv[:, 1] > 0) & (uv[:, 1] < h)
    mask = inside & (z > 0) & (z <= dd + depth_margin)
    near = np.linalg.norm(points - c2w[:3, 3], axis=-1) < near_radius
    return mask | near


# ---------------------------------------------------------------- the mapper


@dataclass
class WindowFrame:
    """A frame of a mapping window. rgb (H, W, 3), depth (H, W); c2w (4, 4) float64;
    keyframe: position in the keyframe list or CURRENT."""

    rgb: np.ndarray
    depth: np.ndarray
    c2w: np.ndarray
    keyframe: int


class Mapper:
    """Staged map optimisation on windows of RGB-D frames. ``model`` is a
    :class:`~evennicer.slam.model.SceneModel`; the mapper only touches its named grids and
    decoders through the small adapter functions below."""

    def __init__(self, cfg: MappingConfig, dec_cfg: DecodersConfig, render_cfg: RenderingConfig,
                 camera: PinholeCamera, device: torch.device, seed: int = 0):
        self.cfg = cfg
        self.dec_cfg = dec_cfg
        self.render_cfg = render_cfg
        self.camera = camera
        self.device = device
        self.gen = torch.Generator().manual_seed(int(seed) + 7919)
        self.rng = np.random.default_rng(int(seed) + 104729)
        self.calls = 0
        self.last_loss = float("nan")

    # ---- state for checkpoints
    def state_dict(self) -> dict:
        return {"calls": self.calls, "gen": self.gen.get_state(),
                "rng": self.rng.bit_generator.state}

    def load_state_dict(self, s: dict) -> None:
        self.calls = int(s["calls"])
        self.gen.set_state(s["gen"])
        self.rng.bit_generator.state = s["rng"]

    @property
    def geometry_online(self) -> bool:
        return self.dec_cfg.geometry == "online" and self.calls < self.dec_cfg.freeze_after_calls

    # ---- public calls
    def map_frame(self, model, rgb: np.ndarray, depth: np.ndarray, c2w: np.ndarray,
                  keyframes: list[Keyframe], first: bool = False) -> np.ndarray:
        """One mapping call on the current RGB-D frame (rgb (H, W, 3), depth (H, W), estimated
        c2w (4, 4)). Returns the current pose (changed by bundle adjustment)."""
        cfg = self.cfg
        window = build_window(keyframes, cfg.window, cfg.keyframe_selection, depth, c2w,
                              self.camera, self.rng) if not first else [CURRENT]
        iters = cfg.iters_first if first else cfg.iters
        lr_factor = cfg.lr_first_factor if first else cfg.lr_factor
        new_c2w = self._optimize(model, window, rgb, depth, c2w, keyframes, iters, lr_factor,
                                 cfg.middle_iter_ratio, cfg.fine_iter_ratio,
                                 frustum=cfg.frustum_selection, color_decoder=True,
                                 geometry=self.geometry_online)
        self.calls += 1
        return new_c2w

    def refine(self, model, rgb: np.ndarray, depth: np.ndarray, c2w: np.ndarray,
               keyframes: list[Keyframe]) -> np.ndarray:
        """Final colour refinement around the last mapped RGB-D frame."""
        cfg = self.cfg
        per = cfg.refine_iters // cfg.refine_outer
        for _ in range(cfg.refine_outer):
            window = build_window(keyframes, 2 * cfg.window, cfg.keyframe_selection, depth, c2w,
                                  self.camera, self.rng)
            c2w = self._optimize(model, window, rgb, depth, c2w, keyframes, per, cfg.lr_factor,
                                 0.0, 0.0, frustum=False, color_decoder=False, geometry=False)
        return c2w

    # ---- internals
    def _frustum_masks(self, model, c2w: np.ndarray, depth: np.ndarray) -> dict[str, torch.Tensor]:
        grids = model_grids(model)
        out = {}
        for name in STAGES:
            verts = grid_node_positions(model, name)  # (nz, ny, nx, 3)
            m = frustum_mask(verts.reshape(-1, 3), self.camera, c2w, depth).reshape(verts.shape[:3])
            out[name] = grid_mask_tensor(grids[name], m)
        return out

    def _optimize(self, model, window: list[int], cur_rgb: np.ndarray, cur_depth: np.ndarray,
                  cur_c2w: np.ndarray, keyframes: list[Keyframe], iters: int, lr_factor: float,
                  middle_ratio: float, fine_ratio: float, frustum: bool, color_decoder: bool,
                  geometry: bool) -> np.ndarray:
        from .render import ray_box_exit, render_rays

        cfg = self.cfg
        dev = self.device
        if iters <= 0:
            return cur_c2w
        frames: list[WindowFrame] = []
        for w in window:
            if w == CURRENT:
                frames.append(WindowFrame(cur_rgb, cur_depth, cur_c2w, CURRENT))
            else:
                kf = keyframes[w]
                frames.append(WindowFrame(kf.rgb, kf.depth, kf.est_c2w, w))
        rgbs = [torch.as_tensor(f.rgb, dtype=torch.float32).reshape(-1, 3).to(dev) for f in frames]
        depths = [torch.as_tensor(f.depth, dtype=torch.float32).reshape(-1).to(dev) for f in frames]
        h, w = cur_depth.shape
        n_pix = max(1, cfg.pixels // len(frames))

        # bundle adjustment tensors: every window frame but the oldest keyframe
        ba = ba_active(cfg, len(keyframes))
        kf_positions = [f.keyframe for f in frames if f.keyframe != CURRENT]
        oldest = min(kf_positions) if kf_positions else None
        cam_params: list[torch.Tensor | None] = []
        for f in frames:
            if ba and f.keyframe != oldest:
                p = c2w_to_tensor(torch.as_tensor(f.c2w, dtype=torch.float32)).to(dev)
                cam_params.append(p.requires_grad_(True))
            else:
                cam_params.append(None)
        fixed_c2w = [torch.as_tensor(f.c2w, dtype=torch.float32).to(dev) for f in frames]

        grids = model_grids(model)
        decs = model_decoder_params(model)
        groups = []
        masks = self._frustum_masks(model, cur_c2w, cur_depth) if frustum else None
        # frustum selection: the grids' Adam runs on the selected nodes only (RowAdam); with a
        # fresh Adam per call that is the same update as a dense Adam on masked gradients
        row_adams = {name: RowAdam(grids[name], masks[name]) for name in STAGES} if frustum else {}
        if not frustum:
            for name in STAGES:
                groups.append({"params": [grids[name]], "lr": 0.0, "name": name})
        if color_decoder:
            groups.append({"params": decs["color"], "lr": 0.0, "name": "color_decoder"})
        if geometry:
            groups.append({"params": decs["middle"], "lr": 0.0, "name": "middle_decoder"})
            groups.append({"params": decs["fine"], "lr": 0.0, "name": "fine_decoder"})
        ba_params = [p for p in cam_params if p is not None]
        if ba_params:
            groups.append({"params": ba_params, "lr": 0.0, "name": "camera"})
        trainable = [p for g in groups for p in g["params"]] + [grids[n] for n in row_adams]
        saved_flags = set_trainable(model, trainable)
        opt = torch.optim.Adam(groups) if groups else None
        bound_t = torch.as_tensor(model_bound(model), dtype=torch.float32, device=dev)
        schedule = stage_schedule(iters, middle_ratio, fine_ratio)
        try:
            for stage in schedule:
                lrs = stage_lrs(stage, cfg, lr_factor)
                lrs.update(geometry_decoder_lrs(stage, self.dec_cfg.lr, lr_factor, geometry))
                lrs["camera"] = cfg.ba_cam_lr if stage == "color" else 0.0
                if opt is not None:
                    for g in opt.param_groups:
                        g["lr"] = lrs[g["name"]]
                    opt.zero_grad(set_to_none=True)
                for name in row_adams:
                    grids[name].grad = None
                os_, ds_, gd_, gc_ = [], [], [], []
                for k in range(len(frames)):
                    idx = torch.randint(0, h * w, (n_pix,), generator=self.gen).to(dev)
                    u = (idx % w).to(torch.float32)
                    v = (idx // w).to(torch.float32)
                    c2w_k = tensor_to_c2w(cam_params[k]) if cam_params[k] is not None else fixed_c2w[k]
                    o, d = camera_rays(self.camera, c2w_k, u, v)
                    os_.append(o)
                    ds_.append(d)
                    gd_.append(depths[k][idx])
                    gc_.append(rgbs[k][idx])
                o = torch.cat(os_)
                d = torch.cat(ds_)
                gd = torch.cat(gd_)
                gc = torch.cat(gc_)
                with torch.no_grad():
                    keep = ray_box_exit(o.detach(), d.detach(), bound_t) > gd
                if not bool(keep.any()):
                    continue
                out = render_rays(model, o[keep], d[keep], gd[keep], self.render_cfg, stage=stage)
                loss = mapping_loss(gd[keep], gc[keep], out.depth, out.rgb, cfg.w_color,
                                    use_color=stage == "color")
                if cfg.w_occupancy > 0:
                    loss = loss + cfg.w_occupancy * occupancy_loss(out.raw, out.z, gd[keep],
                                                                   cfg.occupancy_softness)
                if not torch.isfinite(loss):
                    continue
                loss.backward()
                for name, ra in row_adams.items():
                    ra.step(lrs[name])
                if opt is not None:
                    opt.step()
                self.last_loss = float(loss.detach())
        finally:
            restore_trainable(model, saved_flags)

        # write bundle-adjusted poses back
        new_cur = cur_c2w
        for f, p in zip(frames, cam_params):
            if p is None:
                continue
            T = tensor_to_c2w(p.detach()).double().cpu().numpy()
            if f.keyframe == CURRENT:
                new_cur = T
            else:
                keyframes[f.keyframe].est_c2w = T
        return new_cur


def init_online_geometry(model, empty_raw: float = -0.5, out_scale: float = 0.1) -> None:
    """Start online-learned geometry decoders from (nearly) empty space.

    Randomly initialised decoders output raw occupancies of order 1, so alpha = sigmoid(10 raw)
    saturates at 0 or 1 along every ray, the rendered depth collapses to the near plane and the
    gradients vanish. Scaling the output layers by ``out_scale`` and giving the middle decoder a
    bias of ``empty_raw`` (alpha ~ 0.007 per sample) keeps every sample in the sigmoid's working
    range, as NICE-SLAM's pretrained decoders do for its near-zero initial grids.
    """
    with torch.no_grad():
        for name, bias in (("middle", empty_raw), ("fine", 0.0)):
            lin = getattr(model.decoders, name).output_linear
            lin.weight.mul_(out_scale)
            lin.bias.fill_(bias)


# ---------------------------------------------------------------- model adapter
# The scene model's layout (owned by slam.model) is reached only through these functions.


def model_grids(model) -> dict[str, torch.Tensor]:
    """Named feature grids ``middle``, ``fine``, ``color`` (leaf tensors)."""
    return {name: model.grids[name] for name in STAGES}


def model_bound(model) -> np.ndarray:
    """The (enlarged) scene bound (3, 2) float64."""
    return np.asarray(torch.as_tensor(model.bound).detach().cpu().double().numpy()).reshape(3, 2)


def model_decoder_params(model) -> dict[str, list[torch.Tensor]]:
    """Parameters of the middle, fine and colour decoders."""
    return {name: list(model.decoder_parameters(name)) for name in STAGES}


def grid_node_positions(model, name: str) -> np.ndarray:
    """World positions (nz, ny, nx, 3) float64 of a grid's nodes."""
    return model.grids.node_positions(name).detach().cpu().double().numpy()


def grid_mask_tensor(g: torch.Tensor, m_zyx: np.ndarray) -> torch.Tensor:
    """(nz, ny, nx) bool -> (M,) int64 indices of the selected nodes in ``g.view(-1, C)``."""
    return torch.as_tensor(np.flatnonzero(np.asarray(m_zyx).reshape(-1)), device=g.device)


class RowAdam:
    """Adam (torch's defaults: betas 0.9 / 0.999, eps 1e-8, no weight decay) on the rows ``idx``
    (M,) of a grid ``g`` (nz, ny, nx, C) seen as (nodes, C); the other rows are never touched.

    Element for element the arithmetic of ``torch.optim.Adam``'s single-tensor step, so on the
    selected rows it gives the same bits as a dense Adam whose gradient is zero elsewhere (there
    a fresh dense Adam's moments stay zero and its update is exactly zero), at the cost of the
    selected rows instead of the whole grid. A step without a gradient (the grid took no part in
    the loss) changes nothing, as in torch."""

    def __init__(self, g: torch.Tensor, idx: torch.Tensor, betas=(0.9, 0.999), eps: float = 1e-8):
        self.g, self.idx = g, idx
        self.b1, self.b2 = betas
        self.eps = eps
        c = g.shape[-1]
        self.m = torch.zeros((idx.numel(), c), dtype=g.dtype, device=g.device)
        self.v = torch.zeros_like(self.m)
        self.t = 0

    @torch.no_grad()
    def step(self, lr: float) -> None:
        if self.g.grad is None or self.idx.numel() == 0:
            return
        c = self.g.shape[-1]
        grad = self.g.grad.reshape(-1, c).index_select(0, self.idx)
        self.t += 1
        self.m.lerp_(grad, 1 - self.b1)
        self.v.mul_(self.b2).addcmul_(grad, grad, value=1 - self.b2)
        bc1 = 1 - self.b1 ** self.t
        bc2_sqrt = (1 - self.b2 ** self.t) ** 0.5
        denom = (self.v.sqrt() / bc2_sqrt).add_(self.eps)
        rows = self.g.data.reshape(-1, c)
        upd = rows.index_select(0, self.idx).addcdiv_(self.m, denom, value=-(lr / bc1))
        rows.index_copy_(0, self.idx, upd)


def set_trainable(model, trainable: list[torch.Tensor]) -> dict[int, bool]:
    """requires_grad on exactly ``trainable``; returns the previous flags."""
    ids = {id(p) for p in trainable}
    saved = {}
    for p in list(model.parameters()) + list(trainable):
        saved[id(p)] = (p, p.requires_grad)
        p.requires_grad_(id(p) in ids)
    return saved


def restore_trainable(model, saved: dict) -> None:
    for p, flag in saved.values():
        if p.is_leaf:
            p.requires_grad_(flag)
