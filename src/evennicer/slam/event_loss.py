"""The EvenNICER event loss in the tracker (paper Eq. 2-3): a dense and a sparse (ray-sampled)
loss over one event window.

For a frame t > 0 with the RGB-D gap τ (``events.rgbd_every``):

* reference frame t_GT = the largest multiple of τ below t (so t − τ <= t_GT <= t − 1), its GT
  RGB image I_ref (an RGB-D frame, so it is available);
* target E = Σ_{k = t_GT+1..t} E_k (int32 at full resolution, then down-sampled to the render
  grid h x w = int(H·s) x int(W·s));
* prediction Ê = f(↓I_ref, Î_t) with Î_t rendered at h x w from the pose being optimised and f
  any event generator (``events.generator``);
* L = λ · [u · Σ (E − Ê)² + Σ_k w_k · Σ (G_k∗E − G_k∗Ê)²] with Gaussian kernels G_k (reflect
  padding, torchvision's σ formula by default).

Presets (``configs/events/*.yaml``)
-----------------------------------
The schema's defaults are the ``default`` preset; ``events/paper.yaml`` and
``events/faithful.yaml`` set every event key they change, and a config inherits one of them
(``inherit_from: [scene.yaml, events/paper.yaml]``). :func:`event_settings` turns the config
section into one frozen :class:`EventSettings`.

* ``faithful``: the authors' published code, bugs included: the current frame's GT depth places the
  event-render samples even on event-only frames (``render_depth: gt``, the leak), the unblurred
  term at weight 1 (``unblurred_weight`` is ignored by the original), the blurred target rounded to
  uint8, NEAREST down-sampling of events and reference image, the best pose chosen by the event
  loss alone with the post-step off-by-one.
* ``paper``: the paper's equations: blurred term only, area-sum events / area-mean image, float
  target; event-only frames render without GT depth (depth rendered at the initial guess places
  the surface samples); best pose by the total loss, pre-step.
* ``default``: the sparse log-intensity loss (below) with the reference image rendered from the
  map at the reference frame's estimated pose, so that the map's own appearance error cancels
  between reference and current render instead of reading as events; on event-only frames only
  the rotation is optimised (``event_only_trans_lr_factor: 0``, the translation kept at the
  constant-speed guess; the RGB-D frames correct it), the render's surface samples are placed
  around the last RGB-D frame's depth warped to the guess (``render_depth: warp``,
  ``geometry.warp_depth``) and the renderer's pruning pass runs on every 4th iteration only
  (``prune_refresh: 4``). With ``loss: dense`` it is
  ``paper`` plus coarse-to-fine kernels (the paper's future work). With ``odometry: rotation``
  (the real-data preset ``tum/cpu_evennicer_tau3``) each frame's tracking starts from event
  odometry (:mod:`.event_odometry`): the rotation that best explains the events since the last
  RGB-D frame given that frame's image and depth, with the translation extrapolated from the last
  two RGB-D frames' estimates.

Deliberate differences from the original in every preset: int32 accumulation (no
uint8 wrap), one low-resolution pixel grid (``PinholeCamera.pixel_grid``) for rendering and
down-sampling (NEAREST too: the faithful preset point-samples events and reference image at the
full-res pixel nearest each render ray, where torchvision's floor(i H / h) lies half a low-res
pixel off the rays), a depth of the low-res grid taken at the nearest full-res pixel (the
original resizes it bilinearly), no dead mask cross-entropy, frozen networks.

Selection value versus gradient
-------------------------------
With ``kernel_schedule: coarse_to_fine`` the iterations of a frame are split over the kernels
(largest first). Losses with different kernels are not comparable, so :meth:`EventTerm.loss`
returns a tensor whose *value* is the loss with the finest kernel(s) (used by the tracker to pick
the best pose) and whose *gradient* is that of the current stage's kernel (``v + (g - v).detach()``
form).

Sparse variant (``events.loss: sparse``)
----------------------------------------
A log-intensity consistency loss at ``sparse_pixels`` rays (a share
``SPARSE_EVENT_FRACTION`` (half) drawn without replacement from pixels with events, the rest uniform),
rendered with ``render_rays`` at full resolution: the analytic event model inverted,
L_target = ln(gray(I_ref) + eps) + C · (pos − neg), compared with ln(gray(Î_t) + eps):
L = λ · Σ ((L_render − L_target) / C)² (in units of events²).

An offset event camera
----------------------
Where it does not see the frame (``Dataset.event_coverage``), a zero count says nothing: the
window keeps the pixels all its frames cover (``EventWindow.cover``), the sparse loss draws its rays
only there, the dense loss zeroes target and prediction at render pixels less than half covered,
and event odometry weights its residuals by the coverage. A co-located camera (None) is unchanged.

Event mass
----------
:meth:`EventTerm.diagnostics` reports, for the last loss evaluated, the ratio of predicted to
target event mass, from values the loss computes anyway: dense, Σ Ê / Σ E over the event render
(both polarities); sparse, Σ |ln gray(Î_t) − ln gray(I_ref)| / C against Σ |pos − neg| over the
frame's rays (the net events the render implies against those counted). About 1 when the
prediction is in the target's units; the run's ``frames.csv`` and ``log.txt`` record it per
frame (``slam.system``), ``evennicer eval`` its median. The generator's gain follows from
``downsample`` alone (``events.generators.prediction_gain``).

Plugging into the tracker: :class:`EventTerm` implements the tracker's ``TrackerTerm`` (the event
window, the reference frame, the events read from the dataset's ``FrameSource`` interface, the
event-odometry initial guess, the checkpoint state); :class:`DenseEventTerm` and
:class:`SparseEventTerm` add their loss. :func:`build_terms` (what
``slam.system.build_extra_terms`` calls) picks one by ``events.loss``.
"""

from __future__ import annotations

from abc import abstractmethod
from dataclasses import dataclass, fields

import numpy as np
import torch

from ..config import EventsConfig, RenderingConfig
from ..data import FrameSource
from ..events.images import GRAY_WEIGHTS, default_sigma
from ..geometry import PinholeCamera, camera_rays, scaled_size, warp_depth
from .tracker import TrackerTerm

# ------------------------------------------------------------------------ settings

#: Share of the sparse loss's rays drawn from pixels with events (the rest uniform).
SPARSE_EVENT_FRACTION = 0.5


@dataclass(frozen=True)
class EventSettings:
    """Every event-loss option of ``EventsConfig``, checked and frozen (see its docs)."""

    loss: str
    weight: float
    scale: float
    kernel_sizes: tuple[int, ...]
    kernel_weights: tuple[float, ...]
    kernel_schedule: str
    sigma: float | None
    unblurred_weight: float
    downsample: str
    quantize_target: bool
    select_by: str
    best_pose: str
    render_depth: str
    reference: str
    event_only_iters: int | None
    event_only_lr: float | None
    event_only_trans_lr_factor: float
    contrast: float
    sparse_pixels: int
    prune_refresh: int
    odometry: str


def event_settings(cfg: EventsConfig) -> EventSettings:
    """The event-loss options of ``cfg``: kernel sizes checked (odd, >= 1), kernel weights
    defaulted (null = all 1) and checked (one per kernel), lists frozen as tuples."""
    vals = {f.name: getattr(cfg, f.name) for f in fields(EventSettings)}
    ks = tuple(int(k) for k in vals["kernel_sizes"])
    for k in ks:
        if k < 1 or k % 2 == 0:
            raise ValueError(f"events.kernel_sizes: expected odd sizes >= 1, got {list(ks)}")
    kw = vals["kernel_weights"]
    kw = tuple(float(w) for w in kw) if kw is not None else (1.0,) * len(ks)
    if len(kw) != len(ks):
        from ..errors import ConfigError

        raise ConfigError(f"events.kernel_weights: expected {len(ks)} values (one per kernel), "
                          f"got {list(kw)}")
    vals["kernel_sizes"], vals["kernel_weights"] = ks, kw
    return EventSettings(**vals)


def kernel_plan(s: EventSettings, iteration: int, n_iters: int) -> list[tuple[int, float]]:
    """The (kernel size, weight) pairs whose blurred term is optimised at ``iteration`` of
    ``n_iters``. ``sum``: all kernels every iteration. ``coarse_to_fine``: iterations split into
    len(kernels) contiguous chunks in the listed order (chunk j = iterations with
    floor(i · K / n) = j); iterations >= n_iters (the post-step evaluation) use the last."""
    pairs = list(zip(s.kernel_sizes, s.kernel_weights, strict=True))
    if s.kernel_schedule == "sum" or len(pairs) <= 1:
        return pairs
    n = max(1, n_iters)
    j = min(len(pairs) - 1, (min(iteration, n - 1) * len(pairs)) // n)
    return [pairs[j]]


def selection_plan(s: EventSettings) -> list[tuple[int, float]]:
    """The kernels of the value used to compare poses (the last stage's)."""
    pairs = list(zip(s.kernel_sizes, s.kernel_weights, strict=True))
    return pairs if s.kernel_schedule == "sum" else pairs[-1:]


# ------------------------------------------------------------------------ the event window


def reference_index(t: int, tau: int) -> int:
    """t_GT: the largest multiple of τ strictly below t (t >= 1)."""
    if t < 1:
        raise ValueError(f"frame {t}: the event loss starts at frame 1")
    return ((t - 1) // tau) * tau


def accumulation_window(t: int, tau: int) -> range:
    """Frames whose event images are summed for frame t: t_GT + 1 .. t."""
    return range(reference_index(t, tau) + 1, t + 1)


class EventWindow:
    """Running Σ E_k for the current window, as the original keeps it, in int32 (float32
    for resampled counts, see ``Dataset.prepare_events``).

    ``add(t, events, coverage)`` before tracking frame t; ``end_frame(t, rgb)`` after it: on
    t % τ == 0 the reference becomes frame t and the sum is reset. While tracking t, ``acc``
    holds Σ_{k=t_GT+1..t} E_k, ``cover`` the pixels every E_k of the window covers (an offset
    event camera's ``Dataset.event_coverage``; None = all) and ``ref_index`` = t_GT.
    """

    def __init__(self, tau: int):
        self.tau = int(tau)
        self.acc: np.ndarray | None = None
        self.cover: np.ndarray | None = None  # (H, W) bool, or None = every pixel
        self.ref_index: int | None = None
        self.ref_rgb: np.ndarray | None = None
        self.ref_depth: np.ndarray | None = None  # kept by EventTerm (reference: render)
        self.ref_c2w: np.ndarray | None = None
        self.last: int | None = None

    def add(self, t: int, events: np.ndarray | None, coverage: np.ndarray | None = None) -> None:
        if events is not None:
            e = np.asarray(events)
            e = e.astype(np.int32 if np.issubdtype(e.dtype, np.integer) else np.float32)
            self.acc = e.copy() if self.acc is None else self.acc + e
        if coverage is not None:
            c = np.asarray(coverage, bool)
            self.cover = c.copy() if self.cover is None else self.cover & c
        self.last = t

    def end_frame(self, t: int, rgb: np.ndarray | None) -> None:
        if t % self.tau == 0:
            self.ref_index = t
            self.ref_rgb = rgb
            self.acc = None
            self.cover = None
            self.last = t


# ------------------------------------------------------------------------ pure loss pieces


def _images():
    from ..events import images

    return images


def low_res_size(camera: PinholeCamera, scale: float) -> tuple[int, int]:
    """(h, w) of the event render: ``geometry.scaled_size`` of the camera's image."""
    return scaled_size(camera.height, camera.width, scale)


def downsample_events(events: torch.Tensor, h: int, w: int, method: str) -> torch.Tensor:
    """(2, H, W) counts -> (2, h, w) float32: ``area`` = area sum (totals kept), ``nearest`` =
    point sampling at the render rays' pixels (the original's NEAREST; most events are dropped;
    ``events.images.nearest_downsample``)."""
    im = _images()
    if method == "area":
        out = im.area_sum(events.to(torch.float32), h, w)
    elif method == "nearest":
        out = im.nearest_downsample(events, h, w)
    else:
        raise ValueError(f"unknown downsample {method!r}")
    return torch.as_tensor(out).to(torch.float32)


def downsample_image(rgb: torch.Tensor, h: int, w: int, method: str) -> torch.Tensor:
    """(3, H, W) float image -> (3, h, w): area mean, or NEAREST point sampling (as
    :func:`downsample_events`)."""
    im = _images()
    out = im.area_mean(rgb, h, w) if method == "area" else im.nearest_downsample(rgb, h, w)
    return torch.as_tensor(out).to(torch.float32)


def blur(x: torch.Tensor, k: int, sigma: float | None) -> torch.Tensor:
    """(C, h, w) float -> (C, h, w): Gaussian blur, reflect padding, differentiable."""
    im = _images()
    if k <= 1:
        return x
    return im.gaussian_blur(x[None], k, sigma if sigma is not None else default_sigma(k))[0]


def blurred_target(target: torch.Tensor, k: int, sigma: float | None, quantize: bool
                   ) -> torch.Tensor:
    """The blurred GT event image (C, h, w) float32. With ``quantize`` the original's
    behaviour: the counts as uint8 (clipped at 255), blurred and rounded back to uint8 by
    torchvision's integer path (an isolated event blurs to 0.056 and vanishes)."""
    if k <= 1:
        return target.to(torch.float32)
    if not quantize:
        return blur(target.to(torch.float32), k, sigma)
    im = _images()
    u8 = target.round().clamp(0, 255).to(torch.uint8)
    out = im.gaussian_blur_uint8(u8[None], k, sigma if sigma is not None else default_sigma(k))[0]
    return torch.as_tensor(out).to(torch.float32)


def event_loss_value(pred: torch.Tensor, target: torch.Tensor,
                     blurred: dict[int, torch.Tensor], plan: list[tuple[int, float]],
                     weight: float, unblurred_weight: float, sigma: float | None) -> torch.Tensor:
    """λ · [u · Σ (T − P)² + Σ_(k, w_k) in plan w_k · Σ (B_k − G_k∗P)²].

    pred (2, h, w) float (differentiable), target (2, h, w) float, blurred: kernel -> blurred
    target (2, h, w) (from :func:`blurred_target`)."""
    total = pred.new_zeros(())
    if unblurred_weight > 0:
        total = total + unblurred_weight * ((target - pred) ** 2).sum()
    for k, wk in plan:
        if wk == 0:
            continue
        total = total + wk * ((blurred[k] - blur(pred, k, sigma)) ** 2).sum()
    return weight * total


def log_intensity_target(ref_log: torch.Tensor, events: torch.Tensor, contrast: float
                         ) -> torch.Tensor:
    """The analytic event model inverted: ln(gray(I_t)) ≈ ln(gray(I_ref)) + C · (pos − neg).
    ref_log (N,), events (2, N) [neg, pos] -> (N,)."""
    return ref_log + contrast * (events[1].to(ref_log.dtype) - events[0].to(ref_log.dtype))


def log_gray_rgb(rgb: torch.Tensor, eps: float = 1e-3) -> torch.Tensor:
    """(N, 3) RGB -> (N,) ln(gray + eps), gray with OpenCV weights, input clamped to [0, 1]
    straight-through (renders can leave [0, 1])."""
    x = rgb + (rgb.clamp(0.0, 1.0) - rgb).detach()
    g = GRAY_WEIGHTS[0] * x[:, 0] + GRAY_WEIGHTS[1] * x[:, 1] + GRAY_WEIGHTS[2] * x[:, 2]
    return torch.log(g + eps)


def nearest_pixel_values(img: np.ndarray, camera: PinholeCamera, h: int, w: int) -> np.ndarray:
    """(H, W, ...) full-res image sampled at the nearest pixel of every low-res pixel centre
    (``camera.pixel_grid(h, w)``) -> (h, w, ...)."""
    u, v = camera.pixel_grid(h, w)
    ui = np.clip(np.rint(u).astype(np.int64), 0, camera.width - 1)
    vi = np.clip(np.rint(v).astype(np.int64), 0, camera.height - 1)
    return np.asarray(img)[vi, ui]


def coverage_mask(cover: np.ndarray | None, h: int, w: int, device: torch.device
                  ) -> torch.Tensor | None:
    """(1, h, w) float32 {0, 1}: the render pixels at least half of whose full-res pixels the
    event camera sees (``cover`` (H, W) bool, ``EventWindow.cover``), or None (every pixel)."""
    if cover is None:
        return None
    im = _images()
    c = torch.as_tensor(np.asarray(cover, np.float32), device=device)[None]
    frac = torch.as_tensor(im.area_mean(c, h, w)).to(device=device, dtype=torch.float32)
    return (frac >= 0.5).to(torch.float32)


# ------------------------------------------------------------------------ the tracker terms


class EventTerm(TrackerTerm):
    """What the dense and the sparse event loss share, as a tracker extra term
    (``slam.tracker.TrackerTerm``): the event window and its reference frame, the events and
    RGB-D read from the dataset, the depth placing the render's samples, the event-odometry
    initial guess and the checkpoint state. A subclass prepares its loss for the frame
    (:meth:`_prepare`) and evaluates it (:meth:`_losses`).

    model: the scene model (frozen by the tracker); camera: the dataset camera; dataset: the
    (possibly ``SparseRGBD``) dataset, used to rebuild the event window on resume and, with
    ``render_depth: gt`` only, to read the hidden GT depth (the original's leak).
    """

    def __init__(self, settings: EventSettings, model, camera: PinholeCamera,
                 render_cfg: RenderingConfig, dataset: FrameSource, device: torch.device,
                 tau: int, seed: int = 0, tracking_iters: int = 10):
        self.s = settings
        self.model = model
        self.camera = camera
        self.render_cfg = render_cfg
        self.dataset = dataset
        self.device = device
        self.tau = int(tau)
        self.seed = int(seed)
        self.select_by_term = settings.select_by == "event"
        self.best_pose = settings.best_pose
        self.tracking_iters = int(tracking_iters)
        self.h, self.w = low_res_size(camera, settings.scale)
        self.window = EventWindow(self.tau)
        self.active = False
        self.n_iters = 1
        self.last_event_loss = float("nan")
        self.init_t: torch.Tensor | None = None
        self._diag: dict[str, float] = {}

    # -- the loss, per subclass ---------------------------------------------------
    @abstractmethod
    def _prepare(self, t: int, depth_src, ref) -> None:
        """Before tracking frame t (window synced, ``init_t`` set): the frame's target and
        reference. depth_src: see :meth:`_render_depth_source`."""

    @abstractmethod
    def _losses(self, c2w: torch.Tensor, iteration: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(the loss optimised on ``iteration``, the loss that selects the best pose) at c2w."""

    # -- protocol ------------------------------------------------------------
    def iterations(self, rgbd: bool, default_iters: int) -> int:
        """Tracker iterations on this frame (slam.system asks): ``event_only_iters`` on
        event-only frames when set, else ``default_iters``."""
        if not rgbd and self.s.event_only_iters is not None:
            return int(self.s.event_only_iters)
        return int(default_iters)

    def learning_rate(self, rgbd: bool, default_lr: float) -> float:
        if not rgbd and self.s.event_only_lr is not None:
            return float(self.s.event_only_lr)
        return float(default_lr)

    def trans_lr_factor(self, rgbd: bool) -> float:
        """The translation's lr relative to the frame's: ``event_only_trans_lr_factor`` on
        event-only frames, 1 on RGB-D frames."""
        return 1.0 if rgbd else float(self.s.event_only_trans_lr_factor)

    def begin_frame(self, frame, init_c2w: np.ndarray, ref=None, rgbd: bool | None = None,
                    n_iters: int | None = None) -> None:
        """Before tracking frame t: add E_t to the window, prepare target and reference.
        ``ref`` (the tracker's ReferenceFrame) is only used on a rebuild; the window keeps
        its own reference (set in :meth:`end_frame`). ``n_iters``: the frame's iteration
        count (for the coarse-to-fine schedule)."""
        t = int(frame.index)
        rgbd = frame.has_rgbd if rgbd is None else bool(rgbd)
        self.n_iters = self.iterations(rgbd, self.tracking_iters) if n_iters is None \
            else int(n_iters)
        self.active = False
        if not self._sync_window(frame, ref):
            return
        self.active = True
        self.init_t = torch.as_tensor(np.asarray(init_c2w), dtype=torch.float32,
                                      device=self.device)
        self._prepare(t, self._render_depth_source(frame, rgbd), ref)

    def _sync_window(self, frame, ref) -> bool:
        """Bring the window to frame t (E_t added once; rebuilt from the dataset on the first
        frame seen or after a resume). True when it holds events and a reference image."""
        t = int(frame.index)
        if t == 0:
            self.window.add(0, None)
            return False
        t_gt = reference_index(t, self.tau)
        if self.window.last == t and self.window.ref_index == t_gt:
            pass
        elif self.window.last == t - 1 and self.window.ref_index == t_gt:
            self.window.add(t, frame.events, self.dataset.event_coverage(t))
        else:  # first frame seen, or a resume: rebuild Σ E_k, k = t_GT+1..t, and I_ref
            self._rebuild(t, t_gt, frame, ref)
        cover = self.window.cover  # an offset event camera that sees none of the frame: no term
        return (self.window.acc is not None and self.window.ref_rgb is not None
                and (cover is None or bool(np.any(cover))))

    def initial_guess(self, frame, init_c2w: np.ndarray, ref=None) -> np.ndarray:
        """The pose (4, 4) tracking of frame t starts from: the last RGB-D frame's position and
        ``init_c2w``'s rotation, refined by event odometry against that frame
        (``events.odometry``: the rotation, or the full pose; :mod:`.event_odometry`), or
        ``init_c2w`` itself (odometry off, frame 0, no reference depth or pose yet)."""
        if self.s.odometry == "none" or not self._sync_window(frame, ref):
            return np.asarray(init_c2w, dtype=np.float64)
        w = self.window
        if w.ref_depth is None or w.ref_c2w is None:
            return np.asarray(init_c2w, dtype=np.float64)
        from . import event_odometry as eo

        init_c2w = np.array(init_c2w, dtype=np.float64)
        init_c2w[:3, 3] = w.ref_c2w[:3, 3]  # hold the last RGB-D frame's position
        from ..events.generators import log_gray

        rgb = torch.as_tensor(np.asarray(w.ref_rgb, dtype=np.float32)).permute(2, 0, 1)[None]
        levels = eo.build_levels(self.camera, log_gray(rgb)[0, 0].numpy(), w.ref_depth, w.acc,
                                 self.s.contrast, len(eo.ITERS), self.device, coverage=w.cover)
        return eo.event_odometry(levels, w.ref_c2w, init_c2w, self.s.contrast, eo.ITERS,
                                 eo.ROBUST, rotation_only=self.s.odometry == "rotation")

    def loss(self, c2w: torch.Tensor, iteration: int) -> torch.Tensor:
        self._diag = {}
        if not self.active:
            return c2w.new_zeros(()) + 0.0 * c2w.sum()
        opt, sel = self._losses(c2w, iteration)
        self.last_event_loss = float(sel.detach())
        return opt + (sel - opt).detach()

    def diagnostics(self) -> dict[str, float]:
        """``{"event_mass_ratio": predicted / target event mass}`` of the last :meth:`loss`
        call (see the module docs, "Event mass"); {} when it had no events."""
        return dict(self._diag)

    def _note_mass(self, predicted: float, target: float) -> None:
        self._diag = {"event_mass_ratio": predicted / target if target > 0 else float("nan")}

    def end_frame(self, frame, c2w_est: np.ndarray | None = None) -> None:
        t = int(frame.index)
        if t % self.tau == 0:
            rgb, depth = frame.rgb, frame.depth
            if rgb is None:
                rgb, depth = self._read_rgbd(t)
            self.window.end_frame(t, rgb)
            self.window.ref_depth = depth
            self.window.ref_c2w = None if c2w_est is None else np.array(c2w_est, np.float64)

    def load_state_dict(self, state: dict) -> None:
        """Nothing to restore: the window is rebuilt from the dataset on resume (see
        :meth:`_sync_window`)."""
        self.window = EventWindow(self.tau)

    # -- data ------------------------------------------------------------------
    def _events(self, k: int) -> np.ndarray | None:
        return self.dataset.events(k)

    def _read_rgbd(self, t: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        f = self.dataset.rgbd(t)
        return f.rgb, f.depth

    def _rebuild(self, t: int, t_gt: int, frame, ref) -> None:
        w = EventWindow(self.tau)
        rgb, depth = self._read_rgbd(t_gt)
        w.end_frame(t_gt, rgb)
        w.ref_depth = depth
        w.ref_c2w = None
        if ref is not None and ref.index == t_gt:
            w.ref_c2w = np.asarray(ref.c2w, dtype=np.float64)
        elif self.window.ref_index == t_gt:
            w.ref_c2w = self.window.ref_c2w
        for k in range(t_gt + 1, t):
            w.add(k, self._events(k), self.dataset.event_coverage(k))
        w.add(t, frame.events if frame.events is not None else self._events(t),
              self.dataset.event_coverage(t))
        self.window = w

    def _render_depth_source(self, frame, rgbd: bool) -> np.ndarray | str:
        """Full-res depth (H, W) (the frame's own on RGB-D frames; on event-only frames the
        hidden GT (``gt``) or the reference frame's depth warped to the initial guess
        (``warp``)), or ``"initial"`` (rendered at the guess). ``warp`` falls back to
        ``initial`` while the reference has no depth or pose (the first frames of a resume)."""
        if rgbd and frame.depth is not None:
            return frame.depth
        if self.s.render_depth == "gt":  # the original's leak: the hidden GT depth
            return self.dataset.ground_truth(int(frame.index)).depth
        if self.s.render_depth == "warp":
            ref_d, ref_c2w = self.window.ref_depth, self.window.ref_c2w
            if ref_d is not None and ref_c2w is not None:
                return warp_depth(self.camera, ref_d, ref_c2w, self.init_t.double().cpu().numpy())
            return "initial"
        return "initial"

    def _reference_render_inputs(self, ref):
        """(ref c2w tensor, ref GT depth (H, W)) when ``reference: render``, else (None, None).
        The reference frame t_GT is an RGB-D frame, so its depth is available; its pose is the
        estimate (after mapping) recorded in :meth:`end_frame`."""
        if self.s.reference != "render":
            return None, None
        c2w = self.window.ref_c2w
        if c2w is None:
            return None, None
        c2w_t = torch.as_tensor(np.asarray(c2w), dtype=torch.float32, device=self.device)
        return c2w_t, self.window.ref_depth


class DenseEventTerm(EventTerm):
    """The event loss on the whole (h, w) render at ``scale`` (``events.loss: dense``, the
    paper's Eq. 2-3): generator f(↓I_ref, Î_t) against the down-sampled, blurred events."""

    def __init__(self, settings: EventSettings, model, camera: PinholeCamera,
                 render_cfg: RenderingConfig, generator, dataset: FrameSource,
                 device: torch.device, tau: int, seed: int = 0, tracking_iters: int = 10):
        super().__init__(settings, model, camera, render_cfg, dataset, device, tau, seed=seed,
                         tracking_iters=tracking_iters)
        self.generator = generator
        self.mask: torch.Tensor | None = None  # (1, h, w): the render pixels with events

    def _prepare(self, t: int, depth_src, ref) -> None:
        s = self.s
        acc = torch.as_tensor(self.window.acc, device=self.device)
        self.target = downsample_events(acc, self.h, self.w, s.downsample)
        self.mask = coverage_mask(self.window.cover, self.h, self.w, self.device)
        if self.mask is not None:  # render pixels the event camera does not see: no events
            self.target = self.target * self.mask
        self.target_mass = float(self.target.sum())
        self.blurred = {k: blurred_target(self.target, k, s.sigma, s.quantize_target)
                        for k in set(s.kernel_sizes)}
        ref_c2w, ref_depth = self._reference_render_inputs(ref)
        if ref_c2w is not None:  # reference = render: the map's own image at the ref pose
            out = self._render_low(ref_c2w, self._low_depth(ref_depth, ref_c2w), False)
            self.ref_low = out.rgb.permute(2, 0, 1)[None].detach()
        else:
            rgb = torch.as_tensor(np.asarray(self.window.ref_rgb, dtype=np.float32),
                                  device=self.device).permute(2, 0, 1)
            self.ref_low = downsample_image(rgb, self.h, self.w, s.downsample)[None]
        self.depth_low = self._low_depth(depth_src, self.init_t)

    def _render_low(self, c2w: torch.Tensor, depth: torch.Tensor | None, grad: bool):
        """The whole (h, w) image at ``scale`` (``render_image``; pruned when differentiable: the map
        is frozen, only the pose has a gradient)."""
        from .render import render_image

        out = render_image(self.model, self.camera, c2w, self.render_cfg, depth=depth,
                           scale=self.s.scale, grad=grad,
                           prune=self.render_cfg.prune_eps if grad else 0.0)
        if tuple(out.rgb.shape[:2]) != (self.h, self.w):
            raise RuntimeError(f"event render is {tuple(out.rgb.shape[:2])}, expected "
                               f"{(self.h, self.w)}")
        return out

    def _low_depth(self, src, c2w: torch.Tensor) -> torch.Tensor | None:
        """(h, w) depth placing the surface samples: GT (nearest full-res pixel), rendered at
        ``c2w`` without depth (``"initial"``), or None (uniform samples only)."""
        if src is None:
            return None
        if isinstance(src, str):  # two passes: uniform samples, then surface samples around it
            d0 = self._render_low(c2w, None, grad=False).depth.detach().clamp_min(0.0)
            return self._render_low(c2w, d0, grad=False).depth.detach().clamp_min(0.0)
        d = nearest_pixel_values(src, self.camera, self.h, self.w)
        return torch.as_tensor(np.asarray(d, dtype=np.float32), device=self.device)

    def _losses(self, c2w: torch.Tensor, iteration: int) -> tuple[torch.Tensor, torch.Tensor]:
        s = self.s
        out = self._render_low(c2w, self.depth_low, grad=True)
        cur = out.rgb.permute(2, 0, 1)[None]
        pred = self.generator(self.ref_low, cur)[0]
        if self.mask is not None:
            pred = pred * self.mask
        self._note_mass(float(pred.detach().sum()), self.target_mass)
        plan = kernel_plan(s, iteration, self.n_iters)
        sel_plan = selection_plan(s)
        opt = event_loss_value(pred, self.target, self.blurred, plan, s.weight,
                               s.unblurred_weight, s.sigma)
        if plan == sel_plan:
            return opt, opt
        with torch.no_grad():
            sel = event_loss_value(pred.detach(), self.target, self.blurred, sel_plan, s.weight,
                                   s.unblurred_weight, s.sigma)
        return opt, sel


class SparseEventTerm(EventTerm):
    """The log-intensity loss at ``sparse_pixels`` rays rendered at full resolution
    (``events.loss: sparse``, see the module docs)."""

    def __init__(self, settings: EventSettings, model, camera: PinholeCamera,
                 render_cfg: RenderingConfig, dataset: FrameSource, device: torch.device,
                 tau: int, seed: int = 0, tracking_iters: int = 10):
        super().__init__(settings, model, camera, render_cfg, dataset, device, tau, seed=seed,
                         tracking_iters=tracking_iters)
        self._pruned: list | None = None  # the rays' last pruning pass (prune_refresh)

    def _prepare(self, t: int, depth_src, ref_frame) -> None:
        s = self.s
        acc = np.asarray(self.window.acc)
        H, W = acc.shape[-2:]
        gen = np.random.default_rng(self.seed * 100003 + t)
        n = int(s.sparse_pixels)
        n_ev = int(round(n * SPARSE_EVENT_FRACTION))
        cover = self.window.cover
        seen = None if cover is None else np.flatnonzero(np.asarray(cover).reshape(-1))
        has_ev = acc.sum(0).reshape(-1) > 0
        ev_idx = np.flatnonzero(has_ev if cover is None else has_ev & np.asarray(cover).reshape(-1))
        picks = []
        if n_ev > 0 and ev_idx.size > 0:
            # without replacement: a window with fewer event pixels than n_ev takes each once and
            # fills up uniformly (drawing with replacement weighted a few pixels' quantisation
            # remainders many times over, which moved the loss minimum off the true pose)
            picks.append(gen.choice(ev_idx, size=min(n_ev, ev_idx.size), replace=False))
        n_rest = n - sum(p.size for p in picks)
        if seen is None:
            picks.append(gen.integers(0, H * W, size=n_rest))
        elif seen.size:  # only pixels the event camera sees (none seen: the event rays alone)
            picks.append(seen[gen.integers(0, seen.size, size=n_rest)])
        flat = np.concatenate(picks)
        vi, ui = np.divmod(flat, W)
        self._su = torch.as_tensor(ui, dtype=torch.float32, device=self.device)
        self._sv = torch.as_tensor(vi, dtype=torch.float32, device=self.device)
        ref_c2w, ref_depth = self._reference_render_inputs(ref_frame)
        if ref_c2w is not None:
            d = self._ray_depth(ref_depth, self._su, self._sv, ref_c2w)
            with torch.no_grad():
                ref = self._render(ref_c2w, self._su, self._sv, d).rgb.detach()
        else:
            ref = torch.as_tensor(np.asarray(self.window.ref_rgb, dtype=np.float32)[vi, ui],
                                  device=self.device)
        ev = torch.as_tensor(acc[:, vi, ui], device=self.device)
        self.ref_log = log_gray_rgb(ref).detach()
        self.sparse_target = log_intensity_target(self.ref_log, ev, s.contrast)
        self.target_mass = float((ev[1].double() - ev[0].double()).abs().sum())
        self._pruned = None
        self.sparse_depth = self._ray_depth(depth_src, self._su, self._sv, self.init_t)

    def _render(self, c2w: torch.Tensor, u: torch.Tensor, v: torch.Tensor,
                depth: torch.Tensor | None, pruned: list | None = None):
        """rgb (N, 3), depth (N,) of the rays through pixels (u, v) (N,), in chunks of
        ``ray_batch``, and ``pruned``: each chunk's pruning pass (``render.Pruned``, None
        without one), which a later call on the same rays may pass back to reuse."""
        from .render import render_rays

        o, d = camera_rays(self.camera, c2w, u, v)
        n = o.shape[0]
        b = max(1, int(self.render_cfg.ray_batch))
        rgbs, depths, kept = [], [], []
        for j, i in enumerate(range(0, n, b)):
            out = render_rays(self.model, o[i:i + b], d[i:i + b],
                              None if depth is None else depth[i:i + b], self.render_cfg,
                              stage="color", prune=self.render_cfg.prune_eps,
                              pruned=None if pruned is None else pruned[j])
            rgbs.append(out.rgb)
            depths.append(out.depth)
            kept.append(out.pruned)
        return _Out(torch.cat(rgbs), torch.cat(depths), kept)

    def _ray_depth(self, src, u: torch.Tensor, v: torch.Tensor, c2w: torch.Tensor
                   ) -> torch.Tensor | None:
        """(N,) depth of the sparse rays at integer pixels (u, v): GT, rendered at ``c2w``
        without depth (``"initial"``), or None."""
        if src is None:
            return None
        if isinstance(src, str):  # two passes, as in DenseEventTerm._low_depth
            with torch.no_grad():
                d0 = self._render(c2w, u, v, None).depth.clamp_min(0.0)
                return self._render(c2w, u, v, d0).depth.detach().clamp_min(0.0)
        d = np.asarray(src)[v.long().cpu().numpy(), u.long().cpu().numpy()]
        return torch.as_tensor(np.asarray(d, dtype=np.float32), device=self.device)

    def _losses(self, c2w: torch.Tensor, iteration: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The sparse loss at pose c2w. The rays and their samples are fixed for the frame, so
        with ``prune_refresh`` k > 1 the pruning pass of iteration i (a multiple of k) serves
        iterations i+1..i+k-1 too (see ``render.render_rays``)."""
        s = self.s
        k = s.prune_refresh
        reuse = self._pruned if k > 1 and iteration % k != 0 else None
        out = self._render(c2w, self._su, self._sv, self.sparse_depth, pruned=reuse)
        if reuse is None and all(p is not None for p in out.pruned):
            self._pruned = out.pruned
        cur_log = log_gray_rgb(out.rgb)
        self._note_mass(float((cur_log.detach() - self.ref_log).abs().sum()) / s.contrast,
                        self.target_mass)
        r = (cur_log - self.sparse_target) / s.contrast
        val = s.weight * (r * r).sum()
        return val, val


@dataclass
class _Out:
    rgb: torch.Tensor
    depth: torch.Tensor
    pruned: list


def build_terms(cfg, model, dataset: FrameSource, device: torch.device) -> list[EventTerm]:
    """The extra tracker terms for a whole ``Config`` (called by
    ``slam.system.build_extra_terms``): [] when ``events.enabled`` is false, else one
    :class:`SparseEventTerm` or :class:`DenseEventTerm` (``events.loss``)."""
    ev: EventsConfig = cfg.events
    if not ev.enabled:
        return []
    settings = event_settings(ev)
    common = dict(tau=ev.rgbd_every, seed=cfg.seed, tracking_iters=cfg.tracking.iters)
    if settings.loss == "sparse":
        return [SparseEventTerm(settings, model, dataset.camera, cfg.rendering, dataset, device,
                                **common)]
    from ..events.generators import build_generator

    gen = build_generator(ev, device)
    return [DenseEventTerm(settings, model, dataset.camera, cfg.rendering, gen, dataset, device,
                           **common)]


__all__ = ["DenseEventTerm", "EventSettings", "EventTerm", "EventWindow", "SparseEventTerm",
           "accumulation_window", "blurred_target", "build_terms", "default_sigma",
           "downsample_events", "downsample_image", "event_loss_value", "event_settings",
           "kernel_plan", "log_intensity_target", "reference_index", "selection_plan"]
