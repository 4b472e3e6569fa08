"""The tracker (NICE-SLAM's), with a pluggable extra loss for EvenNICER.

The optimised vector is NICE-SLAM's ``[qw, qx, qy, qz, tx, ty, tz]`` (world frame), matrix via
``geometry.tensor_to_c2w`` (non-unit quaternions implicitly normalised); rotation and
translation are separate Adam groups: rotation lr = lr · rot_lr_factor.
A fresh Adam per frame. Grids and decoders are frozen and out of autograd while tracking
(``requires_grad`` off, restored afterwards), so no ``.grad`` accumulates on model parameters.

Loss per iteration (RGB-D frames): ``pixels`` random pixels (seeded generator, with replacement)
in rows [edge_h, H - edge_h) and columns [edge_w, W - edge_w); rays whose box exit lies before
the GT depth are dropped; render with stage ``color`` and the GT depth; L = Σ |D−D̂|/sqrt(var+1e-10)
+ w_color Σ |c−ĉ| with outlier masking (:func:`.losses.tracking_loss`). Extra terms add
``term.loss(c2w, iteration)``.

Best pose (``tracking.best_pose``, scored by the loss): ``pre_step`` evaluates each
iteration's loss at the tensor *before* its step and keeps that tensor, plus one evaluation
after the last step (no off-by-one); ``post_step`` reproduces the original: the loss is
computed before the step but the tensor kept is the one after it. ``average`` keeps the mean of
the pre-step tensors of the second half of the iterations and the final one
(:func:`mean_pose`), evaluated once more (``pre_step``'s pick when that evaluation fails): every
iteration draws new pixels, so on a few hundred rays the lowest loss marks the luckiest draw more
than the best pose, and Adam's lr-sized steps leave the iterates scattered about the optimum.

Extra terms (the EvenNICER event loss plugs in here)
-----------------------------------------------------
A :class:`TrackerTerm` adds ``term.loss(c2w, iteration)`` to every iteration's loss; the
scheduler (``slam.system``) calls its other methods around each frame. ``ReferenceFrame`` is the
latest RGB-D frame t_GT < t (index, rgb, depth, estimated c2w); events for k = t_GT+1..t are the
term's business (it gets ``frame`` every frame, and the dataset from its factory).
"""

from __future__ import annotations

import contextlib
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np
import torch

from ..config import RenderingConfig, TrackingConfig
from ..geometry import PinholeCamera, c2w_to_tensor, camera_rays, tensor_to_c2w
from .losses import tracking_loss
from .render import SceneField, ray_box_exit, render_rays


@dataclass
class ReferenceFrame:
    """The latest RGB-D frame before the one being tracked. rgb (H, W, 3), depth (H, W),
    c2w (4, 4) estimated pose."""

    index: int
    rgb: np.ndarray | None
    depth: np.ndarray | None
    c2w: np.ndarray


class TrackerTerm(ABC):
    """An extra loss term of the tracker, and its hooks into the frame schedule.

    ``select_by_term``: the best pose is picked by this term's loss alone (the original EvenNICER
    picks by event loss); ``best_pose``: overrides ``tracking.best_pose`` (None = keep it)."""

    select_by_term: bool = False
    best_pose: str | None = None

    def initial_guess(self, frame, init_c2w: np.ndarray, ref: ReferenceFrame) -> np.ndarray:
        """The pose (4, 4) tracking of ``frame`` starts from, given the scheduler's guess."""
        return np.asarray(init_c2w, dtype=np.float64)

    @abstractmethod
    def begin_frame(self, frame, init_c2w: np.ndarray, ref: ReferenceFrame, rgbd: bool,
                    n_iters: int) -> None:
        """Before tracking ``frame`` from ``init_c2w`` (4, 4) for ``n_iters`` iterations."""

    @abstractmethod
    def loss(self, c2w: torch.Tensor, iteration: int) -> torch.Tensor:
        """Scalar loss at c2w (4, 4) float32 (differentiable) on iteration ``iteration``."""

    def end_frame(self, frame, c2w_est: np.ndarray) -> None:
        """After ``frame`` is tracked (and mapped), with its final pose (4, 4)."""
        return None

    def diagnostics(self) -> dict[str, float]:
        """Numbers about the last :meth:`loss` call that the run records per frame (the
        tracker keeps those of the chosen pose in ``TrackResult.diagnostics``); {} by default."""
        return {}

    def iterations(self, rgbd: bool, default_iters: int) -> int:
        return int(default_iters)

    def learning_rate(self, rgbd: bool, default_lr: float) -> float:
        return float(default_lr)

    def trans_lr_factor(self, rgbd: bool) -> float:
        """The translation's lr relative to the frame's."""
        return 1.0

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` (on resume)."""
        return None


@dataclass
class TrackResult:
    """c2w (4, 4) float64 best pose; loss: its loss; depth_residual: median |D - D_hat| at it
    (m, NaN on frames without RGB-D); n_rays: rays used; ok / reason: tracking failure flags
    (a non-finite pose); iters: iterations run; rgbd_loss / extra_loss: the RGB-D term and the
    sum of the extra terms at the best pose (NaN when absent); skipped: iterations whose loss
    was not finite (their step was skipped; ``notes`` says which term); diagnostics: the extra
    terms' :meth:`TrackerTerm.diagnostics` at the best pose."""

    c2w: np.ndarray
    loss: float
    depth_residual: float
    n_rays: int
    ok: bool = True
    reason: str = ""
    iters: int = 0
    rgbd_loss: float = float("nan")
    extra_loss: float = float("nan")
    skipped: int = 0
    notes: list[str] = field(default_factory=list)
    diagnostics: dict[str, float] = field(default_factory=dict)


class PoseParam:
    """The optimised pose: two leaf tensors (rotation part, translation part) and ``c2w()``."""

    def __init__(self, init_c2w: np.ndarray, device: torch.device):
        init = torch.as_tensor(init_c2w, dtype=torch.float32)
        t = c2w_to_tensor(init).to(device)
        self.rot = t[:4].clone().requires_grad_(True)
        self.trans = t[4:].clone().requires_grad_(True)

    def params(self) -> tuple[torch.Tensor, torch.Tensor]:
        return self.rot, self.trans

    def c2w(self, rot: torch.Tensor | None = None, trans: torch.Tensor | None = None) -> torch.Tensor:
        """(4, 4) float32, differentiable in the parameters."""
        rot = self.rot if rot is None else rot
        trans = self.trans if trans is None else trans
        return tensor_to_c2w(torch.cat([rot, trans]))

    def snapshot(self) -> tuple[torch.Tensor, torch.Tensor]:
        return self.rot.detach().clone(), self.trans.detach().clone()

    def matrix(self, snap: tuple[torch.Tensor, torch.Tensor]) -> np.ndarray:
        with torch.no_grad():
            T = self.c2w(*snap).double().cpu().numpy()
        T[3] = (0.0, 0.0, 0.0, 1.0)
        return T


def mean_pose(snaps: list[tuple[torch.Tensor, torch.Tensor]]) -> tuple[torch.Tensor, torch.Tensor]:
    """The mean of pose snapshots (rotation (4,) quaternion, translation (3,)): (4,), (3,).
    The quaternions are normalised and put on the last one's side (q and -q are one rotation)
    before averaging, which is accurate for the nearby poses of one frame's iterations."""
    q = torch.stack([r / r.norm() for r, _ in snaps])
    q = q * torch.sign((q * q[-1]).sum(1, keepdim=True))
    return q.mean(0), torch.stack([t for _, t in snaps]).mean(0)


def sample_pixels(h: int, w: int, n: int, edge_h: int, edge_w: int, gen: torch.Generator
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """n pixels (u, v) (N,) int64 uniform with replacement in [edge_w, w-edge_w) x [edge_h, h-edge_h).
    The margin shrinks when the image is too small for it."""
    eh = min(edge_h, max(0, (h - 1) // 2))
    ew = min(edge_w, max(0, (w - 1) // 2))
    v = torch.randint(eh, h - eh, (n,), generator=gen)
    u = torch.randint(ew, w - ew, (n,), generator=gen)
    return u, v


def frozen(model: SceneField | None):
    """Context manager: every scene-model parameter has ``requires_grad`` False inside (``None``,
    the tests' map-free terms: nothing to freeze)."""
    if model is None:
        return contextlib.nullcontext()
    return model.frozen()


COLOR_SIGMA = 0.1  # colour error (0-1 scale) that weighs like one depth standard deviation in LM
LM_ROBUST = 2.0  # Cauchy scale of the LM residuals (in those units); without it Kinect depth's
# holes and edges lost hand-held room0 at frame 10 (docs/benchmarks.md, "Hard motion")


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
    def _bound(self, model) -> torch.Tensor:
        """The model's bound (3, 2) float32 on the tracker's device."""
        return torch.as_tensor(np.asarray(torch.as_tensor(model.bound).cpu()), dtype=torch.float32,
                               device=self.device).reshape(3, 2)

    def rgbd_loss_fn(self, model, rgb: np.ndarray, depth: np.ndarray):
        """A closure ``f(c2w (4, 4)) -> LossOut`` on fresh random pixels of this frame."""

        cfg = self.cfg
        dev = self.device
        h, w = depth.shape
        rgb_t = torch.as_tensor(rgb, dtype=torch.float32, device=dev).reshape(-1, 3)
        depth_t = torch.as_tensor(depth, dtype=torch.float32, device=dev).reshape(-1)
        bound = self._bound(model)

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

    def rgbd_residual_fn(self, model, rgb: np.ndarray, depth: np.ndarray, init_c2w: np.ndarray):
        """A residual function ``r(c2w (4, 4)) -> (4 M,)`` on one fixed draw of pixels (the same
        rays for every pose, so finite differences see only the pose), or None when no ray has
        valid depth inside the bound at ``init_c2w``: the depth errors in units of the rendered
        depth's standard deviation at ``init_c2w`` (fixed: NICE-SLAM's normalisation, held still
        so the problem is least squares) and sqrt(w_color) x the colour errors / COLOR_SIGMA."""

        cfg = self.cfg
        dev = self.device
        h, w = depth.shape
        u, v = sample_pixels(h, w, cfg.pixels, cfg.ignore_edge_h, cfg.ignore_edge_w, self.gen)
        flat = (v * w + u).to(dev)
        uf, vf = u.to(dev).float(), v.to(dev).float()
        gd = torch.as_tensor(depth, dtype=torch.float32, device=dev).reshape(-1)[flat]
        gc = torch.as_tensor(rgb, dtype=torch.float32, device=dev).reshape(-1, 3)[flat]
        bound = self._bound(model)
        c0 = torch.as_tensor(init_c2w, dtype=torch.float32, device=dev)
        with torch.no_grad():
            o, d = camera_rays(self.camera, c0, uf, vf)
            keep = (gd > 0) & (ray_box_exit(o, d, bound) > gd)
            if not bool(keep.any()):
                return None
            uf, vf, gd, gc = uf[keep], vf[keep], gd[keep], gc[keep]
            out = render_rays(model, o[keep], d[keep], gd, self.render_cfg, stage="color")
            inv_sd = 1.0 / torch.sqrt(out.depth_var + 1e-10)
        wc = float(np.sqrt(cfg.w_color)) / COLOR_SIGMA

        def r(c2w: torch.Tensor) -> torch.Tensor:
            o, d = camera_rays(self.camera, c2w, uf, vf)
            out = render_rays(model, o, d, gd, self.render_cfg, stage="color")
            return torch.cat([(gd - out.depth) * inv_sd, wc * (gc - out.rgb).reshape(-1)])

        return r

    def lm_refine(self, model, rgb: np.ndarray, depth: np.ndarray, init_c2w: np.ndarray,
                  iters: int) -> np.ndarray:
        """``iters`` Levenberg-Marquardt steps (slam/solver.py, 6-DoF, Cauchy weights) on
        :meth:`rgbd_residual_fn` from ``init_c2w`` (4, 4); returns the pose (4, 4) float64
        (``init_c2w`` when there is no ray to measure or no step lowered the cost)."""
        from .solver import lm_pose

        with frozen(model):
            r = self.rgbd_residual_fn(model, rgb, depth, init_c2w)
            if r is None:
                return np.array(init_c2w, dtype=np.float64)
            c0 = torch.as_tensor(init_c2w, dtype=torch.float32, device=self.device)
            res = lm_pose(r, c0, iters, rotation_only=False, robust=LM_ROBUST)
        T = res.c2w.detach().cpu().double().numpy()
        return T if np.isfinite(T).all() else np.array(init_c2w, dtype=np.float64)

    # ------------------------------------------------------------------ tracking
    def track(self, model, rgb: np.ndarray | None, depth: np.ndarray | None,
              init_c2w: np.ndarray, extra_terms: list[TrackerTerm] | None = None,
              iters: int | None = None, lr: float | None = None, trans_lr_factor: float = 1.0,
              best_pose: str | None = None) -> TrackResult:
        """Optimise the pose of one frame from ``init_c2w`` (4, 4). RGB-D (rgb (H, W, 3),
        depth (H, W)) may be None on event-only frames; then only ``extra_terms`` drive it, and
        with no terms the initial guess is returned unchanged. ``iters`` / ``lr`` override the
        config's for this frame; the translation's lr is ``lr * trans_lr_factor``; ``best_pose``
        overrides ``tracking.best_pose``."""
        extra_terms = list(extra_terms or [])
        rgbd = rgb is not None and depth is not None
        n_iters = self.cfg.iters if iters is None else iters
        if not rgbd and not extra_terms:
            return TrackResult(np.array(init_c2w, dtype=np.float64), float("nan"), float("nan"),
                               0, iters=0)
        if rgbd and self.cfg.lm_iters > 0:
            init_c2w = self.lm_refine(model, rgb, depth, init_c2w, self.cfg.lm_iters)
        with frozen(model):
            rgbd_f = self.rgbd_loss_fn(model, rgb, depth) if rgbd else None
            return self._optimise(init_c2w, rgbd_f, extra_terms, n_iters,
                                  self.cfg.lr if lr is None else lr, trans_lr_factor,
                                  best_pose or self.cfg.best_pose)

    def _evaluate(self, c2w: torch.Tensor, rgbd_f, terms: list, it: int) -> _Eval | None:
        """The loss at ``c2w`` and its parts; None when no term has anything to measure (no
        RGB-D ray with valid depth inside the bound, and no extra term)."""
        ev = _Eval()
        if rgbd_f is not None:
            lo = rgbd_f(c2w)
            if lo is not None and lo.n_used > 0:
                ev.total = ev.rgbd = lo.loss
                ev.resid, ev.n = lo.depth_residual, lo.n_used
        if ev.total is None and not terms:
            return None
        term_sel = None
        for term in terms:
            t = term.loss(c2w, it)
            ev.diag.update(term.diagnostics())
            ev.extra = t if ev.extra is None else ev.extra + t
            ev.total = t if ev.total is None else ev.total + t
            if term.select_by_term:
                term_sel = t if term_sel is None else term_sel + t
        if term_sel is not None:
            ev.sel = term_sel
        elif ev.sel is None:
            ev.sel = ev.total
        return ev

    def _optimise(self, init_c2w, rgbd_f, terms, n_iters, lr, trans_lr_factor, best_pose
                  ) -> TrackResult:
        cfg = self.cfg
        pose = PoseParam(init_c2w, self.device)
        opt = torch.optim.Adam([{"params": [pose.rot], "lr": lr * cfg.rot_lr_factor},
                                {"params": [pose.trans], "lr": lr * trans_lr_factor}])
        best = pose.snapshot()
        best_sel = float("inf")
        best_ev: _Eval | None = None
        pre = best_pose in ("pre_step", "average")
        tail: list[tuple[torch.Tensor, torch.Tensor]] = []  # for "average"
        any_rays = False
        skipped: dict[str, int] = {}

        def finite(ev: _Eval) -> bool:
            bad = ev.non_finite()
            if bad:
                skipped[bad] = skipped.get(bad, 0) + 1
            return not bad

        for it in range(n_iters):
            opt.zero_grad(set_to_none=True)
            if best_pose == "average" and it >= n_iters // 2:
                tail.append(pose.snapshot())
            ev = self._evaluate(pose.c2w(), rgbd_f, terms, it)
            if ev is None:
                continue
            any_rays = True
            if not finite(ev):
                continue  # a bug, not the data's fault: skip the step, keep the run (noted)
            sel_v = float(ev.sel.detach())
            if pre and sel_v < best_sel:
                best, best_sel, best_ev = pose.snapshot(), sel_v, ev.detached()
            ev.total.backward()
            if not all(torch.isfinite(p.grad).all() for p in pose.params() if p.grad is not None):
                skipped["gradient"] = skipped.get("gradient", 0) + 1
                continue
            opt.step()
            if not pre and sel_v < best_sel:
                best, best_sel, best_ev = pose.snapshot(), sel_v, ev.detached()
        if pre and n_iters > 0:
            with torch.no_grad():
                ev = self._evaluate(pose.c2w(), rgbd_f, terms, n_iters)
            if ev is not None:
                any_rays = True
                if not ev.non_finite() and float(ev.sel) < best_sel:
                    best, best_sel, best_ev = pose.snapshot(), float(ev.sel), ev.detached()
        if tail and best_ev is not None:
            mean = mean_pose([*tail, pose.snapshot()])
            with torch.no_grad():
                ev = self._evaluate(pose.c2w(*mean), rgbd_f, terms, n_iters)
            if ev is not None and not ev.non_finite():
                best, best_ev = mean, ev.detached()
        T = pose.matrix(best)
        notes = [f"{k} non-finite in {v} of {n_iters} iterations (steps skipped)"
                 for k, v in skipped.items()]
        if n_iters > 0 and not any_rays:
            notes.append("no ray with valid depth inside the bound (initial guess kept)")
        b = best_ev or _Eval()
        res = TrackResult(T, b.value("total"), b.resid, b.n, True, "", n_iters,
                          b.value("rgbd"), b.value("extra"), sum(skipped.values()), notes,
                          dict(b.diag))
        if not np.isfinite(T).all():
            res.ok, res.reason = False, "non-finite pose"
        return res


@dataclass
class _Eval:
    """One loss evaluation: total, its RGB-D and extra parts (tensors or None), the selection
    value, the median depth residual, the RGB-D rays used and the terms' diagnostics."""

    total: torch.Tensor | None = None
    rgbd: torch.Tensor | None = None
    extra: torch.Tensor | None = None
    sel: torch.Tensor | None = None
    resid: float = float("nan")
    n: int = 0
    diag: dict = field(default_factory=dict)

    def non_finite(self) -> str:
        """Name of the first part that is not finite ('' when all are)."""
        for name in ("rgbd", "extra"):
            v = getattr(self, name)
            if v is not None and not bool(torch.isfinite(v.detach())):
                return "RGB-D loss" if name == "rgbd" else "extra-term loss"
        if self.sel is not None and not bool(torch.isfinite(torch.as_tensor(self.sel).detach())):
            return "selection value"
        return ""

    def detached(self) -> _Eval:
        d = {k: (v.detach() if isinstance(v, torch.Tensor) else v) for k, v in vars(self).items()}
        return _Eval(**d)

    def value(self, name: str) -> float:
        v = getattr(self, name)
        return float("nan") if v is None else float(v)


class LostDetector:
    """Tracking-failure detection without ground truth:
    a failed :class:`TrackResult` (a non-finite pose), a translation jump above ``max_jump``
    between consecutive estimates, or a median depth residual above ``depth_residual`` (or no
    usable ray at all) on ``patience`` consecutive RGB-D frames."""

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
        if rgbd and (res.n_rays == 0 or np.isfinite(res.depth_residual)):
            if res.n_rays == 0 or res.depth_residual > self.max_resid:
                self.bad += 1
                if self.bad >= self.patience:
                    if res.n_rays == 0:
                        return (f"no ray with valid depth inside the bound on {self.bad} "
                                "consecutive RGB-D frames")
                    return (f"median depth residual {res.depth_residual:.3f} m > "
                            f"{self.max_resid} on {self.bad} consecutive RGB-D frames")
            else:
                self.bad = 0
        return None
