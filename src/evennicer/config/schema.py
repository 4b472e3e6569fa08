"""Typed configuration: one dataclass per component, validated when built from YAML.

Each field may carry ``lo``/``hi`` bounds and ``choices`` (see :func:`opt`); :mod:`.loader`
checks types and ranges and reports ``file: key.path: expected ..., got ...``.
Units: metres, seconds, pixels. Defaults are NICE-SLAM's / EvenNICER's values for Replica
unless a comment says otherwise; CPU-sized presets override them in ``configs/``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


def opt(default: Any, *, lo: float | None = None, hi: float | None = None,
        choices: tuple | None = None, doc: str = "", positive: bool = False) -> Any:
    """A dataclass field with validation metadata. Mutable defaults are copied per instance.
    ``positive``: the value must be > 0 (learning rates). Floats must be finite (no NaN/inf)."""
    meta = {"lo": lo, "hi": hi, "choices": choices, "doc": doc, "positive": positive}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda d=default: _deepcopy(d), metadata=meta)
    return field(default=default, metadata=meta)


def _deepcopy(x: Any) -> Any:
    if isinstance(x, list):
        return [_deepcopy(v) for v in x]
    if isinstance(x, dict):
        return {k: _deepcopy(v) for k, v in x.items()}
    return x


@dataclass
class CameraConfig:
    """Pinhole camera of the dataset, before ``crop_edge`` / ``resize`` are applied."""

    height: int = opt(680, lo=1, doc="image height, px")
    width: int = opt(1200, lo=1, doc="image width, px")
    fx: float = opt(600.0, lo=0.0, doc="focal length in x, px")
    fy: float = opt(600.0, lo=0.0, doc="focal length in y, px")
    cx: float = opt(599.5, doc="principal point x, px")
    cy: float = opt(339.5, doc="principal point y, px")
    distortion: list[float] = opt([], doc="OpenCV k1 k2 p1 p2 [k3 ...]; empty = none")
    png_depth_scale: float = opt(6553.5, lo=0.0, doc="depth PNG value per metre")
    crop_edge: int = opt(0, lo=0, doc="pixels cut from every border after undistortion")
    resize: list[int] | None = opt(None, doc="[H, W] to resize to after cropping")
    depth_max: float | None = opt(None, lo=0.0, doc="depth beyond this (m) is invalid (0): the "
                                                    "sensor's range; null = no limit")


@dataclass
class DataConfig:
    dataset: str = opt("synthetic", choices=("replica", "synthetic", "tum", "rpg", "rpg_event",
                                             "rpg_event_dense"),
                       doc="reader: Replica layout, our synthetic layout, TUM RGB-D, or an RPG "
                           "DAVIS346 recording (rpg; rpg_event / rpg_event_dense: with its event PNGs)")
    path: str = opt("", doc="dataset folder; may be relative to the working directory")
    events_path: str | None = opt(None, doc="event_images.h5, a folder holding it or the authors' "
                                  "PNGs, a raw event file, a ROS 1/2 bag or an AEDAT4 file; null = "
                                  "<path>/events/event_images.h5 (rpg_event*: "
                                  "<path>/../../RPG_event/<recording>[_density{d}])")
    events_topic: str | None = opt(None, doc="ROS bag in events_path: its dvs_msgs/EventArray "
                                             "topic; None = the bag's only one")
    start: int = opt(0, lo=0, doc="first frame index used")
    num_frames: int | None = opt(None, lo=1, doc="None = all frames")
    stride: int = opt(1, lo=1, doc="use every stride-th frame")
    tum_max_dt: float = opt(0.02, lo=0.0, doc="TUM association: max |t_rgb - t_other| in s")
    density: int = opt(1, lo=1, doc="rpg_event_dense: event images (and traj_density{d}.txt poses) "
                                    "per frame interval, d")


@dataclass
class GridConfig:
    bound: list[list[float]] | None = opt(None, doc="[[x0,x1],[y0,y1],[z0,z1]] m, used as given; "
                                          "None = estimated from frame 0's depth, then grown "
                                          "to cover every mapped frame's depth")
    bound_margin: float = opt(0.3, lo=0.0, doc="margin added around the depth points when the "
                                               "bound is estimated or grown, m")
    bound_divisible: float = opt(0.32, lo=0.0,
                                 doc="the bound's extent is rounded up to a multiple of this, m (NICE-SLAM)")
    middle: float = opt(0.32, lo=0.0, doc="middle grid voxel, m")
    fine: float = opt(0.16, lo=0.0, doc="fine grid voxel, m")
    color: float = opt(0.16, lo=0.0, doc="colour grid voxel, m")
    coarse: float = opt(2.0, lo=0.0, doc="coarse grid voxel, m (only with use_coarse)")
    use_coarse: bool = opt(False, doc="build the coarse grid and decoder (NICE-SLAM's coarse level)")
    c_dim: int = opt(32, lo=1, doc="feature channels per grid node")
    lookup: str = opt("auto", choices=("auto", "numba", "grid_sample"),
                      doc="trilinear lookup: auto = numba on CPU, grid_sample elsewhere")


@dataclass
class DecodersConfig:
    hidden: int = opt(32, lo=1, doc="hidden width of the decoder MLPs")
    n_blocks: int = opt(5, lo=1, doc="layers of the decoder MLPs")
    fourier_dim: int = opt(93, lo=1, doc="output size of the Gaussian Fourier embedding")
    fourier_scale: float = opt(25.0, lo=0.0, doc="scale of the Gaussian Fourier matrix B")
    geometry: str = opt("online", choices=("online", "pretrained", "nice"),
                        doc="online = learn middle/fine online; pretrained = bundled weights; "
                            "nice = NICE-SLAM's middle_fine.pt at `weights`")
    weights: str | None = opt(None, doc="path of decoder weights; None = bundled file")
    freeze_after_calls: int = opt(3, lo=0, doc="online geometry decoders frozen after N map calls")
    lr: float = opt(0.003, positive=True, doc="online geometry decoder learning rate (x lr_factor)")


@dataclass
class RenderingConfig:
    n_samples: int = opt(32, lo=1, doc="uniform samples per ray")
    n_surface: int = opt(16, lo=0, doc="extra samples per ray around the depth")
    near_factor: float = opt(0.01, lo=0.0, doc="uniform samples start at near_factor * depth")
    far_factor: float = opt(1.2, lo=1.0,
                            doc="uniform samples end at far_factor * the batch's max depth (or the box exit)")
    surface_halfwidth: float = opt(0.05, lo=0.0, doc="surface samples in [(1-h)d, (1+h)d]")
    perturb: bool = opt(False, doc="stratified jitter of the uniform samples")
    ray_batch: int = opt(20000, lo=1, doc="rays per chunk for full-image renders")
    autocast_bf16: bool = opt(False, doc="bf16 autocast of the MLPs on CPU")
    prune_eps: float = opt(1e-4, lo=0.0, hi=0.1,
                           doc="renders with a pose gradient only (tracking, event loss): the "
                               "differentiable decoder pass only at samples whose gradient can "
                               "exceed this (render.prune_mask); 0 = every sample")
    prune_screen: float | None = opt(-8.0, hi=0.0,
                                     doc="that pruning pass evaluates the fine residual only "
                                         "where the middle raw occupancy is >= this (free space "
                                         "below it keeps the middle value); null = everywhere")


@dataclass
class TrackingConfig:
    iters: int = opt(10, lo=0, doc="optimisation iterations per frame")
    pixels: int = opt(200, lo=1, doc="rays sampled per iteration")
    lr: float = opt(0.001, positive=True, doc="pose learning rate (Adam)")
    lm_iters: int = opt(0, lo=0, doc="Levenberg-Marquardt steps on the RGB-D residuals before Adam "
                                     "(RGB-D frames; 0 = Adam only)")
    rot_lr_factor: float = opt(1.0, lo=0.0, doc="rotation lr = lr * factor (NICE seperate_LR: 0.2)")
    ignore_edge_w: int = opt(20, lo=0, doc="pixels left out at the left/right border")
    ignore_edge_h: int = opt(20, lo=0, doc="pixels left out at the top/bottom border")
    w_color: float = opt(0.5, lo=0.0, doc="weight of the colour term")
    handle_dynamic: bool = opt(True, doc="drop rays whose depth residual exceeds 10x the median")
    const_speed: bool = opt(True, doc="start from the constant-speed guess (else from the previous pose)")
    best_pose: str = opt("pre_step", choices=("pre_step", "post_step", "average"),
                         doc="the lowest-loss iterate (post_step = the original's off-by-one), "
                             "or the mean of the second half's iterates (slam/tracker.py)")
    lost_depth_residual: float = opt(0.3, lo=0.0, doc="median |depth err| (m) that counts as lost")
    lost_patience: int = opt(3, lo=1, doc="consecutive bad RGB-D frames before a run is lost")
    lost_max_jump: float = opt(1.0, lo=0.0, doc="translation jump per frame (m) that counts as lost")


@dataclass
class MappingConfig:
    every_frame: int = opt(5, lo=1, doc="map every N-th frame (RGB-D frames only)")
    iters: int = opt(60, lo=0, doc="iterations per mapping call")
    iters_first: int = opt(1500, lo=0, doc="iterations on the first frame")
    pixels: int = opt(1000, lo=1, doc="rays sampled per iteration")
    window: int = opt(5, lo=2, doc="frames per mapping window (keyframes + current)")
    keyframe_every: int = opt(50, lo=1, doc="a mapped frame of every N-frame block becomes a keyframe")
    keyframe_selection: str = opt("overlap", choices=("overlap", "overlap_topk", "global"),
                                  doc="window keyframes: overlapping ones at random, the top-k, or any")
    ba: bool = opt(True, doc="also optimise the window's keyframe poses (bundle adjustment)")
    ba_cam_lr: float = opt(0.001, positive=True, doc="pose learning rate in bundle adjustment")
    w_color: float = opt(0.2, lo=0.0, doc="weight of the colour term")
    frustum_selection: bool = opt(True, doc="update only grid nodes in the current frustum")
    lr_first_factor: float = opt(5.0, positive=True, doc="learning-rate factor on the first frame")
    lr_factor: float = opt(1.0, positive=True, doc="learning-rate factor after it")
    middle_iter_ratio: float = opt(0.4, lo=0.0, hi=1.0, doc="share of iterations in the middle stage")
    fine_iter_ratio: float = opt(0.6, lo=0.0, hi=1.0,
                                 doc="iterations up to this share run the fine stage, then the colour stage")
    color_refine: bool = opt(True, doc="final colour refinement after the last frame")
    refine_iters: int = opt(300, lo=0, doc="iterations of the final refinement")
    refine_outer: int = opt(5, lo=1, doc="calls the refinement is split into")
    lr_middle: float = opt(0.1, positive=True, doc="middle grid lr in the middle stage")
    lr_fine_stage: float = opt(0.005, positive=True, doc="middle+fine grid lr in fine/color stages")
    lr_color: float = opt(0.005, positive=True, doc="color grid and color decoder lr")
    w_occupancy: float = opt(0.0, lo=0.0, doc="weight of the soft occupancy BCE along rays "
                             "(losses.occupancy_loss; 0 = NICE-SLAM's loss)")
    occupancy_softness: float = opt(0.02, lo=1e-4, doc="tau (m) of its target sigmoid((z - D) / tau)")


@dataclass
class SimulatorConfig:
    """ESIM-style event simulator (``evennicer events``)."""

    c_pos: float = opt(0.1, lo=1e-6, doc="positive contrast threshold (log intensity)")
    c_neg: float = opt(0.1, lo=1e-6, doc="negative contrast threshold (log intensity)")
    refractory: float = opt(1e-4, lo=0.0, doc="s")
    log_eps: float = opt(1e-3, positive=True, doc="log intensity = log(I + log_eps); > 0 (black has no log)")
    sigma_c: float = opt(0.0, lo=0.0, doc="per-pixel threshold mismatch (std of C)")
    c_drift: float = opt(0.0, doc="stream mode: thresholds drift, C(t) = C (1 + c_drift (t - t0)) "
                                  "per second, held over each simulator step")
    shot_noise_rate: float = opt(0.0, lo=0.0, doc="noise events per pixel per s")
    leak_rate: float = opt(0.0, lo=0.0, doc="leak events per pixel per s")
    max_log_step: float = opt(0.5, lo=0.0, doc="adaptive sampling: max dL per sample, in units of C")
    upsample: int = opt(0, lo=0, doc="fixed sub-frames per interval; 0 = adaptive")
    adaptive_quantile: float = opt(0.99, lo=0.0, hi=1.0,
                                   doc="adaptive: quantile of |dL| held below max_log_step*C "
                                       "(1 = every pixel; occlusion edges never settle)")
    max_samples: int = opt(32, lo=1, doc="adaptive: most samples per frame interval")
    seed: int = opt(0, doc="seed of the noise generators")


@dataclass
class EventsConfig:
    """The event loss in the tracker (EvenNICER-SLAM). The defaults are the ``default`` preset;
    ``configs/events/{paper,faithful}.yaml`` set every key they change (inherit one of them)."""

    enabled: bool = opt(False, doc="add the event loss (EvenNICER) or not (NICE-SLAM)")
    rgbd_every: int = opt(1, lo=1, doc="tau: RGB-D only on frames t % tau == 0")
    baseline: str = opt("extrapolate", choices=("extrapolate", "subsample"),
                        doc="NICE at tau: sub-sampled stream, or constant-speed in between")
    generator: str = opt("analytic", choices=("analytic", "unet"),
                         doc="event prediction: analytic model or the Event-Net U-Net")
    weights: str | None = opt(None, doc="U-Net weights; None = bundled")
    unet_base: int = opt(16, lo=1, doc="U-Net base width (paper 64)")
    unet_heads: int = opt(2, choices=(1, 2), doc="2 = counts + 'event exists' head (UNet_2heads)")
    weight: float = opt(0.025, lo=0.0, doc="lambda")
    scale: float = opt(0.15, lo=0.0, hi=1.0, doc="event render scale s of the dense loss (the sparse "
                                                 "loss samples full-resolution pixels)")
    kernel_sizes: list[int] = opt([15, 9, 5], doc="odd Gaussian kernel sizes of the dense loss")
    kernel_weights: list[float] | None = opt(None, doc="one per kernel; null = all 1")
    kernel_schedule: str = opt("coarse_to_fine", choices=("sum", "coarse_to_fine"),
                               doc="sum = all kernels every iteration (the original); "
                                   "coarse_to_fine = iterations split over kernels in order")
    sigma: float | None = opt(None, lo=0.0, doc="null = torchvision's 0.3((k-1)/2-1)+0.8 (1.7 at k=9)")
    unblurred_weight: float = opt(0.0, lo=0.0, doc="weight of the unblurred L2 term")
    downsample: str = opt("area", choices=("area", "nearest"),
                          doc="events area-sum / image area-mean, or the original's NEAREST "
                              "point sample; sets the generator's gain (1/s^2 or 1)")
    quantize_target: bool = opt(False, doc="round the blurred GT to uint8 (the original)")
    select_by: str = opt("total", choices=("event", "total"),
                         doc="best pose by the event loss (the original) or the total loss")
    best_pose: str = opt("pre_step", choices=("pre_step", "post_step"),
                         doc="overrides tracking.best_pose when the event loss is on")
    reference: str = opt("render", choices=("gt", "render"),
                         doc="reference image: GT RGB of frame t_GT (the paper), or the "
                             "map rendered at t_GT's estimated pose (map bias cancels)")
    contrast: float = opt(0.1, lo=1e-6, doc="C of the analytic generator")
    loss: str = opt("sparse", choices=("dense", "sparse"),
                    doc="dense = full render at `scale` (slam.event_loss.DenseEventTerm); sparse = "
                        "log-intensity loss at sampled rays (SparseEventTerm)")
    sparse_pixels: int = opt(400, lo=1, doc="rays per iteration of the sparse loss")
    event_only_iters: int | None = opt(None, lo=0, doc="tracking iters on event-only frames; "
                                                       "null = tracking.iters")
    event_only_lr: float | None = opt(None, positive=True,
                                      doc="tracking lr on event-only frames; null = tracking.lr")
    event_only_trans_lr_factor: float = opt(
        0.0, lo=0.0, doc="translation lr / lr on event-only frames (0 = translation from the "
                         "constant-speed guess)")
    prune_refresh: int = opt(4, lo=1,
                             doc="sparse loss: the renderer's pruning pass runs on every "
                                 "k-th iteration of a frame and the others reuse it "
                                 "(1 = every iteration, exact)")
    odometry: str = opt("none", choices=("none", "rotation", "pose"),
                        doc="start each frame's tracking from event odometry against the last "
                            "RGB-D frame (slam.event_odometry): rotation only (position held at "
                            "that frame's), full pose, or none")
    render_depth: str = opt("warp", choices=("gt", "initial", "warp"),
                            doc="event-render samples on event-only frames: gt = the "
                                "original's leak, initial = depth rendered at the guess, "
                                "warp = the last RGB-D frame's depth warped to the guess")


IDENTITY4 = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]


@dataclass
class EventCameraConfig:
    """The event camera of the rig (:mod:`evennicer.events.rig`). The defaults are the co-located camera: the
    events are on the RGB camera's raw sensor, lens and clock (``camera``), as before rigs existed.
    Conventions: ``T_rgb_event`` maps event-camera coordinates to RGB-camera coordinates,
    p_rgb = T_rgb_event p_event (so the event camera's pose is c2w_rgb @ T_rgb_event), both
    OpenCV cameras; the clocks: t_rgb = t_event + time_offset."""

    calib: str | None = opt(None, doc="YAML file (`evennicer events --set event_camera...` writes "
                                      "rig.yaml) whose event_camera section fills the keys not set "
                                      "here; read at load (the resolved config holds its values)")
    height: int | None = opt(None, lo=1, doc="event sensor height, px; null (with width, fx, fy, "
                                             "cx, cy) = the RGB camera's raw sensor")
    width: int | None = opt(None, lo=1, doc="event sensor width, px; null = camera.width")
    fx: float | None = opt(None, lo=0.0, doc="event camera focal length in x, px; null = camera.fx")
    fy: float | None = opt(None, lo=0.0, doc="event camera focal length in y, px; null = camera.fy")
    cx: float | None = opt(None, doc="event camera principal point x, px; null = camera.cx")
    cy: float | None = opt(None, doc="event camera principal point y, px; null = camera.cy")
    distortion_model: str = opt("radtan", choices=("radtan", "plumb_bob", "equidistant"),
                                doc="radtan = plumb_bob (OpenCV k1 k2 p1 p2 [k3 [k4 k5 k6]]) or "
                                    "equidistant (OpenCV fisheye / Kalibr k1 k2 k3 k4)")
    distortion: list[float] | None = opt(None, doc="its coefficients; [] = none; null = "
                                                   "camera.distortion with null intrinsics, else none")
    T_rgb_event: list[list[float]] = opt(IDENTITY4, doc="4x4 rigid transform, event-camera to "
                                                        "RGB-camera coordinates (m)")
    time_offset: float = opt(0.0, doc="s; t_rgb = t_event + time_offset (added to every event time)")
    hot_pixels: list[list[int]] = opt([], doc="[[x, y], ...] event-sensor pixels whose events are "
                                              "dropped")
    hot_pixel_factor: float | None = opt(None, lo=1.0, doc="also drop pixels with more than this "
                                         "x the median event count (of pixels with events) over "
                                         "the recording; null = off")
    warp_depth: str = opt("rgbd", choices=("rgbd", "plane"),
                          doc="an offset camera's events reach the RGB grid through the depth of "
                              "the latest RGB-D frame (rgbd) or a plane at plane_depth")
    plane_depth: float = opt(2.0, lo=1e-3, doc="m; the plane of warp_depth = plane, and the depth "
                                               "of pixels without one")

    def problems(self) -> list[tuple[str, str]]:
        """(key, what was expected) for each value the types and ranges alone do not catch."""
        out: list[tuple[str, str]] = []
        intr = {"height": self.height, "width": self.width, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy}
        given = [k for k, v in intr.items() if v is not None]
        if given and len(given) < len(intr):
            missing = [k for k in intr if intr[k] is None]
            out.append((f"event_camera.{given[0]}", "height, width, fx, fy, cx and cy set "
                        f"together (missing: {', '.join(missing)})"))
        n = len(self.distortion or [])
        counts = "0 or 4" if self.distortion_model == "equidistant" else "0, 4, 5 or 8"
        if n not in ((0, 4) if self.distortion_model == "equidistant" else (0, 4, 5, 8)):
            out.append(("event_camera.distortion", f"{counts} coefficients for "
                        f"{self.distortion_model}, got {n}"))
        T = self.T_rgb_event
        if len(T) != 4 or any(len(r) != 4 for r in T) or [float(v) for v in T[3]] != [0, 0, 0, 1]:
            out.append(("event_camera.T_rgb_event", "a 4x4 matrix with last row [0, 0, 0, 1]"))
        else:
            R = [r[:3] for r in T[:3]]
            off = max(abs(sum(R[i][k] * R[j][k] for k in range(3)) - (i == j))
                      for i in range(3) for j in range(3))
            det = (R[0][0] * (R[1][1] * R[2][2] - R[1][2] * R[2][1])
                   - R[0][1] * (R[1][0] * R[2][2] - R[1][2] * R[2][0])
                   + R[0][2] * (R[1][0] * R[2][1] - R[1][1] * R[2][0]))
            if off > 1e-5 or det < 0:
                out.append(("event_camera.T_rgb_event", "a rigid transform (rotation orthonormal "
                            f"to 1e-5 with det +1; off by {off:.2g}, det {det:.3g})"))
        bad = [p for p in self.hot_pixels if len(p) != 2 or min(p) < 0]
        if bad:
            out.append(("event_camera.hot_pixels", f"[x, y] pairs of pixel indices >= 0, got {bad[0]}"))
        return out


@dataclass
class EvalConfig:
    """``evennicer eval``. Depth-L1 views are CPU-sized by default (the paper: 1000 views, 500 px)."""

    mesh_samples: int = opt(200000, lo=100, doc="points sampled per mesh for the 3-D metrics")
    completion_threshold: float = opt(0.05, lo=0.0, doc="m")
    depth_views: int = opt(100, lo=0, doc="virtual views for depth L1 (the paper: 1000)")
    depth_view_size: int = opt(200, lo=8, doc="view side in px, f = 300*size/500 (the paper: 500)")
    depth_view_unseen_max: float = opt(0.01, lo=0.0, hi=1.0,
                                       doc="max fraction of a view's pixels on GT surface never seen")
    depth_view_max_tries: int = opt(20, lo=1, doc="draws per wanted view before giving up")
    depth_far: float = opt(20.0, lo=0.0, doc="m; depth beyond counts as no hit (0)")
    cull_max_edge: float = opt(0.1, lo=0.0, doc="m; meshes subdivided to this edge before culling")
    cull_max_views: int = opt(300, lo=1, doc="GT frustums used for culling (evenly subsampled)")
    cull: str = opt("frustum", choices=("frustum", "occlusion"),
                    doc="3-D metrics on faces in some GT frustum (NICE-SLAM), or also unoccluded "
                        "from that camera (Co-SLAM's frustum+occlusion); depth L1 always frustum")
    cull_depth_tol: float = opt(0.02, lo=0.0, doc="m; occlusion culling's depth-test tolerance")
    icp: bool = opt(False, doc="ICP-align the mesh before 3D metrics (the original does)")
    icp_threshold: float = opt(0.1, lo=0.0, doc="m")
    psnr_frames: int = opt(10, lo=0, doc="frames rendered for PSNR/SSIM")
    seed: int = opt(0, doc="seed of the samples and views")


@dataclass
class OutputConfig:
    dir: str = opt("runs/run", doc="run directory")
    ckpt_every: int = opt(100, lo=1, doc="frames between checkpoints")
    mesh: bool = opt(True, doc="write mesh.ply at the end")
    mesh_resolution: float = opt(0.04, lo=0.001, doc="marching-cubes voxel, m")
    progress: bool = opt(True, doc="print a progress line per frame")


#: Keys that no longer exist, and what to do instead (the loader's one-line error says it).
REMOVED_KEYS: dict[str, str] = {
    "events.mode": "inherit the preset instead, e.g. inherit_from: [your.yaml, events/paper.yaml] "
                   "(events/faithful.yaml; the schema's defaults are events/default.yaml)",
}


@dataclass
class Config:
    """The whole resolved config. Components get only their own section."""

    device: str = opt("auto", doc="auto | cpu | cuda | cuda:N")
    seed: int = opt(0, doc="seed of every random generator of a run (rays, samples, initialisation)")
    camera: CameraConfig = field(default_factory=CameraConfig)
    data: DataConfig = field(default_factory=DataConfig)
    grid: GridConfig = field(default_factory=GridConfig)
    decoders: DecodersConfig = field(default_factory=DecodersConfig)
    rendering: RenderingConfig = field(default_factory=RenderingConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    simulator: SimulatorConfig = field(default_factory=SimulatorConfig)
    events: EventsConfig = field(default_factory=EventsConfig)
    event_camera: EventCameraConfig = field(default_factory=EventCameraConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
