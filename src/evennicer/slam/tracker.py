"""The tracker (NICE-SLAM's, reference §6), with a pluggable extra loss for EvenNICER.

Pose parametrisation (``tracking.parametrization``):

* ``quat``: the optimised vector is NICE-SLAM's ``[qw, qx, qy, qz, tx, ty, tz]`` (world frame),
  matrix via ``geometry.tensor_to_c2w`` (non-unit quaternions implicitly normalised);
* ``se3``: a right increment on the initial guess, ``c2w = init @ se3_exp([rho, omega])`` with
  ``rho, omega`` starting at zero (translation and rotation in the camera frame of ``init``).

In both, rotation and translation are separate Adam groups: rotation lr = lr · rot_lr_factor.
A fresh Adam per frame. Grids and decoders are frozen and out of autograd while tracking
(``requires_grad`` off, restored afterwards), so no ``.grad`` accumulates on model parameters.

Loss per iteration (RGB-D frames): ``pixels`` random pixels (seeded generator, with replacement)
in rows [edge_h, H - edge_h) and columns [edge_w, W - edge_w); rays whose box exit lies before
the GT depth are dropped; render with stage ``color`` and the GT depth; L = Σ |D−D̂|/sqrt(var+1e-10)
+ w_color Σ |c−ĉ| with outlier masking (:func:`.losses.tracking_loss`). Extra terms add
``term.loss(c2w, iteration)``.

Best pose (``tracking.best_pose``, scored by ``tracking.best_pose_metric``: ``loss`` = the loss,
as the original (default); ``residual`` = the mean |D−D̂| + w_color Σ|c−ĉ| over all valid rays on
RGB-D frames, which does not reward poses that push rays out of the outlier mask, but gave a
worse trajectory in one short synthetic trial, so it is not the default): ``pre_step`` evaluates each
iteration's loss at the tensor *before* its step and keeps that tensor, plus one evaluation
after the last step (no off-by-one); ``post_step`` reproduces the original: the loss is
computed before the step but the tensor kept is the one after it (§6.4).

Extra terms (the EvenNICER event loss plugs in here)
-----------------------------------------------------
Any object with::

    begin_frame(frame: Frame, init_c2w: np.ndarray (4, 4), ref: ReferenceFrame, rgbd: bool) -> None
    loss(c2w: torch.Tensor (4, 4) float32 on the device, differentiable, iteration: int) -> scalar

and optionally ``end_frame(frame, c2w_est: np.ndarray) -> None``,
``state_dict() -> dict`` / ``load_state_dict(dict)`` (saved in checkpoints), and an attribute
``select_by_term = True`` to pick the best pose by that term's loss alone (the original
EvenNICER chooses by event loss, §7.4). ``ReferenceFrame`` is the latest RGB-D frame t_GT < t
(index, rgb, depth, estimated c2w); events for k = t_GT+1..t are the term's business (it gets
``frame`` every frame, and the dataset from its factory).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np
import torch

from ..config import RenderingConfig, TrackingConfig
from ..geometry import PinholeCamera, c2w_to_tensor, camera_rays, se3_exp, tensor_to_c2w
from .losses import tracking_loss


@dataclass
class ReferenceFrame:
    """The latest RGB-D frame before the one being tracked. rgb (H, W, 3), depth (H, W),
    c2w (4, 4) estimated pose."""

    index: int
    rgb: np.ndarray | None
    depth: np.ndarray | None
    c2w: np.ndarray


@dataclass
class TrackResult:
    """c2w (4, 4) float64 best pose; loss: its loss; depth_residual: median |D - D_hat| at it
    (m, NaN on frames without RGB-D); n_rays: rays used; ok / reason: tracking failure flags
    (non-finite values, no rays); iters: iterations run."""

    c2w: np.ndarray
    loss: float
    depth_residual: float
    n_rays: int
    ok: bool = True
    reason: str = ""
    iters: int = 0


class PoseParam:
    """The optimised pose: two leaf tensors (rotation part, translation part) and ``c2w()``."""

    def __init__(self, init_c2w: np.ndarray, parametrization: str, device: torch.device):
        self.kind = parametrization
        init = torch.as_tensor(init_c2w, dtype=torch.float32)
        self.init = init.to(device)
        if parametrization == "quat":
            t = c2w_to_tensor(init).to(device)
            self.rot = t[:4].clone().requires_grad_(True)
            self.trans = t[4:].clone().requires_grad_(True)
        elif parametrization == "se3":
            self.rot = torch.zeros(3, device=device, requires_grad=True)
            self.trans = torch.zeros(3, device=device, requires_grad=True)
        else:
            raise ValueError(f"unknown parametrization {parametrization!r}")

    def params(self) -> tuple[torch.Tensor, torch.Tensor]:
        return self.rot, self.trans

    def c2w(self, rot: torch.Tensor | None = None, trans: torch.Tensor | None = None) -> torch.Tensor:
        """(4, 4) float32, differentiable in the parameters."""
        rot = self.rot if rot is None else rot
        trans = self.trans if trans is None else trans
        if self.kind == "quat":
            return tensor_to_c2w(torch.cat([rot, trans]))
        return self.init @ se3_exp(torch.cat([trans, rot]))

    def snapshot(self) -> tuple[torch.Tensor, torch.Tensor]:
        return self.rot.detach().clone(), self.trans.detach().clone()

    def matrix(self, snap: tuple[torch.Tensor, torch.Tensor]) -> np.ndarray:
        with torch.no_grad():
            T = self.c2w(*snap).double().cpu().numpy()
        T[3] = (0.0, 0.0, 0.0, 1.0)
        return T


def sample_pixels(h: int, w: int, n: int, edge_h: int, edge_w: int, gen: torch.Generator
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """n pixels (u, v) (N,) int64 uniform with replacement in [edge_w, w-edge_w) x [edge_h, h-edge_h).
    The margin shrinks when the image is too small for it."""
    eh = min(edge_h, max(0, (h - 1) // 2))
    ew = min(edge_w, max(0, (w - 1) // 2))
    v = torch.randint(eh, h - eh, (n,), generator=gen)
    u = torch.randint(ew, w - ew, (n,), generator=gen)
    return u, v


def frozen(model):
    """Context manager: every scene-model parameter has ``requires_grad`` False inside."""
    if model is None:
        return contextlib.nullcontext()
    if hasattr(model, "frozen"):
        return model.frozen()
    return _Frozen(model)


class _Frozen:
    def __init__(self, model):
        self.model = model
        self.saved: list[tuple[torch.Tensor, bool]] = []

    def __enter__(self):
        for p in _model_params(self.model):
            self.saved.append((p, p.requires_grad))
            p.requires_grad_(False)
        return self.model

    def __exit__(self, *exc):
        for p, flag in self.saved:
            p.requires_grad_(flag)
        return False


def _model_params(model) -> list[torch.Tensor]:
    if hasattr(model, "parameters"):
        return list(model.parameters())
    from .mapper import model_all_params

    return model_all_params(model)


class Tracker:
    """Per-frame pose optimisation against the current (frozen) map."""

    def __init__(self, cfg: TrackingConfig, render_cfg: RenderingConfig, camera: PinholeCamera,
                 device: torch.device, seed: int = 0):
        self.cfg = cfg
        self.render_cfg = render_cfg
        self.camera = camera
        self.device = device
        self.gen = torch.Generator().manual_seed(int(seed) + 31337)

    def state_dict(self) -> dict:
        return {"gen": self.gen.get_state()}

    def load_state_dict(self, s: dict) -> None:
        self.gen.set_state(s["gen"])

    # ------------------------------------------------------------------ losses
    def rgbd_loss_fn(self, model, rgb: np.ndarray, depth: np.ndarray):
        """A closure ``f(c2w (4, 4)) -> LossOut`` on fresh random pixels of this frame."""
        from .render import ray_box_exit, render_rays

        cfg = self.cfg
        dev = self.device
        h, w = depth.shape
        rgb_t = torch.as_tensor(rgb, dtype=torch.float32, device=dev).reshape(-1, 3)
        depth_t = torch.as_tensor(depth, dtype=torch.float32, device=dev).reshape(-1)
        bound = torch.as_tensor(np.asarray(torch.as_tensor(model.bound).cpu()), dtype=torch.float32,
                                device=dev).reshape(3, 2)

        def f(c2w: torch.Tensor):
            u, v = sample_pixels(h, w, cfg.pixels, cfg.ignore_edge_h, cfg.ignore_edge_w, self.gen)
            flat = (v * w + u).to(dev)
            o, d = camera_rays(self.camera, c2w, u.to(dev).float(), v.to(dev).float())
            gd = depth_t[flat]
            gc = rgb_t[flat]
            with torch.no_grad():
                keep = ray_box_exit(o.detach(), d.detach(), bound) > gd
            if not bool(keep.any()):
                return None
            out = render_rays(model, o[keep], d[keep], gd[keep], self.render_cfg, stage="color",
                              prune=self.render_cfg.prune_eps)
            return tracking_loss(gd[keep], gc[keep], out.depth, out.rgb, out.depth_var,
                                 cfg.w_color, cfg.handle_dynamic)

        return f

    # ------------------------------------------------------------------ tracking
    def track(self, model, rgb: np.ndarray | None, depth: np.ndarray | None,
              init_c2w: np.ndarray, extra_terms: list | None = None, iters: int | None = None,
              lr: float | None = None, trans_lr_factor: float = 1.0) -> TrackResult:
        """Optimise the pose of one frame from ``init_c2w`` (4, 4). RGB-D (rgb (H, W, 3),
        depth (H, W)) may be None on event-only frames; then only ``extra_terms`` drive it, and
        with no terms the initial guess is returned unchanged. ``iters`` / ``lr`` override the
        config's for this frame; the translation's lr is ``lr * trans_lr_factor``."""
        extra_terms = list(extra_terms or [])
        rgbd = rgb is not None and depth is not None
        n_iters = self.cfg.iters if iters is None else iters
        if not rgbd and not extra_terms:
            return TrackResult(np.array(init_c2w, dtype=np.float64), float("nan"), float("nan"),
                               0, iters=0)
        with frozen(model):
            rgbd_f = self.rgbd_loss_fn(model, rgb, depth) if rgbd else None
            return self._optimise(init_c2w, rgbd_f, extra_terms, n_iters,
                                  self.cfg.lr if lr is None else lr, trans_lr_factor)

    def _evaluate(self, c2w: torch.Tensor, rgbd_f, terms: list, it: int):
        """Total loss, selection loss, depth residual, ray count (or None when no rays)."""
        total = None
        resid = float("nan")
        n = 0
        rgbd_sel = None
        if rgbd_f is not None:
            lo = rgbd_f(c2w)
            if lo is None:
                return None
            total = lo.loss
            resid, n = lo.depth_residual, lo.n_used
            if self.cfg.best_pose_metric == "residual":
                rgbd_sel = torch.tensor(lo.select)
        sel = None
        for term in terms:
            t = term.loss(c2w, it)
            total = t if total is None else total + t
            if getattr(term, "select_by_term", False):
                sel = t if sel is None else sel + t
        if sel is None:
            sel = rgbd_sel if rgbd_sel is not None else total
        return total, sel, resid, n

    def _optimise(self, init_c2w, rgbd_f, terms, n_iters, lr, trans_lr_factor=1.0
                  ) -> TrackResult:
        cfg = self.cfg
        pose = PoseParam(init_c2w, cfg.parametrization, self.device)
        opt = torch.optim.Adam([{"params": [pose.rot], "lr": lr * cfg.rot_lr_factor},
                                {"params": [pose.trans], "lr": lr * trans_lr_factor}])
        best = pose.snapshot()
        best_sel = float("inf")
        best_loss, best_resid, best_n = float("nan"), float("nan"), 0
        pre = cfg.best_pose == "pre_step"
        any_rays = False
        for it in range(n_iters):
            opt.zero_grad(set_to_none=True)
            ev = self._evaluate(pose.c2w(), rgbd_f, terms, it)
            if ev is None:
                continue
            any_rays = True
            total, sel, resid, n = ev
            sel_v = float(sel.detach())
            if not np.isfinite(sel_v) or not torch.isfinite(total):
                return TrackResult(pose.matrix(best), float("nan"), float("nan"), n, False,
                                   "non-finite loss", it + 1)
            if pre and sel_v < best_sel:
                best, best_sel, best_loss, best_resid, best_n = \
                    pose.snapshot(), sel_v, float(total.detach()), resid, n
            total.backward()
            opt.step()
            if not pre and sel_v < best_sel:
                best, best_sel, best_loss, best_resid, best_n = \
                    pose.snapshot(), sel_v, float(total.detach()), resid, n
        if pre and n_iters > 0:
            with torch.no_grad():
                ev = self._evaluate(pose.c2w(), rgbd_f, terms, n_iters)
            if ev is not None:
                any_rays = True
                total, sel, resid, n = ev
                sel_v = float(sel)
                if np.isfinite(sel_v) and sel_v < best_sel:
                    best, best_sel, best_loss, best_resid, best_n = \
                        pose.snapshot(), sel_v, float(total), resid, n
        T = pose.matrix(best)
        if not np.isfinite(T).all():
            return TrackResult(T, best_loss, best_resid, best_n, False, "non-finite pose", n_iters)
        if n_iters > 0 and not any_rays:
            return TrackResult(T, best_loss, best_resid, 0, False, "no rays inside the bound",
                               n_iters)
        return TrackResult(T, best_loss, best_resid, best_n, True, "", n_iters)


class LostDetector:
    """Tracking-failure detection without ground truth (reference §14 item 25, §15 item 8):
    a failed :class:`TrackResult` (non-finite, no rays), a translation jump above ``max_jump``
    between consecutive estimates, or a median depth residual above ``depth_residual`` on
    ``patience`` consecutive RGB-D frames."""

    def __init__(self, cfg: TrackingConfig):
        self.max_jump = cfg.lost_max_jump
        self.max_resid = cfg.lost_depth_residual
        self.patience = cfg.lost_patience
        self.bad = 0

    def state_dict(self) -> dict:
        return {"bad": self.bad}

    def load_state_dict(self, s: dict) -> None:
        self.bad = int(s["bad"])

    def check(self, res: TrackResult, prev_c2w: np.ndarray | None, rgbd: bool) -> str | None:
        """None when fine, else the reason the run is lost."""
        if not res.ok:
            return res.reason
        if not np.isfinite(res.c2w).all():
            return "non-finite pose"
        if prev_c2w is not None:
            jump = float(np.linalg.norm(res.c2w[:3, 3] - prev_c2w[:3, 3]))
            if jump > self.max_jump:
                return f"pose jump of {jump:.3f} m > tracking.lost_max_jump={self.max_jump}"
        if rgbd and np.isfinite(res.depth_residual):
            if res.depth_residual > self.max_resid:
                self.bad += 1
                if self.bad >= self.patience:
                    return (f"median depth residual {res.depth_residual:.3f} m > "
                            f"{self.max_resid} on {self.bad} consecutive RGB-D frames")
            else:
                self.bad = 0
        return None
