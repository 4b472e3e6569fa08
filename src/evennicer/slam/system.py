"""The SLAM system: a deterministic sequential scheduler with the τ schedule.

For every processed frame t (in order)::

    track(t) with the latest map          # frame 0: the GT pose (identity when unknown)
    if t is a mapping frame: map(t)       # frame 0 first, with iters_first and lr_first_factor
    keyframe(t) when due                  # frame 0 and every keyframe_every frames
    checkpoint every output.ckpt_every processed frames
    ...
    final colour refinement (mapping.color_refine) around the last mapped frame, RGB-D only

This is exactly the original's ``strict`` synchronisation without processes.

τ schedule (``events.rgbd_every`` = τ, one key; 1 = plain NICE-SLAM): the dataset is wrapped in
:class:`evennicer.data.SparseRGBD`, so RGB-D exists only on frames t % τ == 0. Mapping frames are
the RGB-D frames with t % mapping.every_frame == 0 (see :func:`is_mapping_frame` when
every_frame is not a multiple of τ), and the mapper reads RGB-D only through
``SparseRGBD.rgbd`` (which raises with ``strict=True`` on a hidden frame). The final refinement
uses the last *mapped* frame, not the sequence's last frame (the original used the last frame).
Without the event loss, τ > 1 gives NICE-SLAM at frame gap τ, ``events.baseline``:

* ``subsample``: only frames 0, τ, 2τ, ... are processed (and mapped), the constant-speed guess
  spans τ frames; the trajectory holds those frames only;
* ``extrapolate``: every frame is processed; event-only frames take the constant-speed
  extrapolation of the two previous estimates.

Extra tracking terms (the EvenNICER event loss)
-----------------------------------------------
:func:`build_extra_terms` returns ``[]`` when ``events.enabled`` is false, else
``slam.event_loss.build_terms(...)``: :class:`evennicer.slam.tracker.TrackerTerm` instances.
Per frame the scheduler asks each term for the initial guess (``initial_guess``), the frame's
iterations, lr and translation lr factor, calls ``begin_frame``, lets the tracker add ``loss``,
and calls ``end_frame`` with the final pose; ``state_dict`` goes into checkpoints.

Lost tracking (no ground truth used): see :class:`evennicer.slam.tracker.LostDetector`. The run
stops, ``summary.json`` gets ``status: lost`` and ``failed_at`` = n, the number of frames
processed (F(n)), and every output is still written.

What the run writes (config.yaml, log.txt, checkpoints, trajectories, frames.csv, mesh.ply,
summary.json) goes through :class:`evennicer.slam.recorder.RunRecorder`; this module decides
only what is done to which frame.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..config import Config
from ..config.loader import dump_yaml
from ..data import Dataset, SparseRGBD
from ..errors import ConfigError, EvennicerError, RunError
from ..geometry import const_speed_guess
from ..runs import RunDir
from .keyframes import Keyframe, keyframe_due
from .mapper import Mapper, init_online_geometry
from .recorder import RunRecorder, format_bound, trajectory_arrays
from .tracker import LostDetector, ReferenceFrame, Tracker, TrackerTerm


def build_extra_terms(cfg: Config, model, dataset, device: torch.device) -> list[TrackerTerm]:
    """The extra tracking loss terms: [] for NICE-SLAM, the event loss for EvenNICER."""
    if not cfg.events.enabled:
        return []
    from .event_loss import build_terms

    return list(build_terms(cfg, model, dataset, device))


def method_name(cfg: Config) -> str:
    return "evennicer" if cfg.events.enabled else "nice"


def frame_schedule(n: int, cfg: Config) -> list[int]:
    """Frame indices processed, in order."""
    tau = cfg.events.rgbd_every
    if tau > 1 and not cfg.events.enabled and cfg.events.baseline == "subsample":
        return list(range(0, n, tau))
    return list(range(n))


def is_mapping_frame(t: int, cfg: Config, first: bool) -> bool:
    """Whether processed frame ``t`` is mapped: an RGB-D frame (t % tau == 0) that is every
    ``max(1, every_frame // tau)``-th RGB-D frame, i.e. t % every_frame == 0 whenever every_frame
    is a multiple of tau (NICE-SLAM: every 5th frame; the paper at tau = 5: every RGB-D frame),
    and never less often than every_frame when it is not (tau = 3, every_frame = 5: every
    RGB-D frame)."""
    tau = cfg.events.rgbd_every
    if t % tau != 0:
        return False
    if first:
        return True
    if tau > 1 and not cfg.events.enabled and cfg.events.baseline == "subsample":
        return True  # the sub-sampled stream maps every input frame
    k = max(1, cfg.mapping.every_frame // tau)
    return (t // tau) % k == 0


def resolve_bound(cfg: Config, base_dataset, ds: SparseRGBD) -> tuple[np.ndarray, bool]:
    """(bound (3, 2) float64, grows). grid.bound, else the synthetic dataset's bound: used as
    given. Else estimated from frame 0's depth at its pose (GT when known, else identity: it
    defines the world frame) plus ``grid.bound_margin``, and ``grows`` is True: the grids then
    grow with every mapped frame's depth (:meth:`SLAM.grow_bound`). Frame 0 is the only frame
    whose pose is known before tracking, so no later frame's ground truth enters."""
    from .model.grids import estimate_bound, scene_bound

    raw = cfg.grid.bound
    if raw is None:
        raw = base_dataset.bound
    grows = raw is None
    if grows:
        f = ds.rgbd(0)
        pose = f.c2w if f.c2w is not None else np.eye(4)
        raw = estimate_bound([f.depth], [pose], ds.camera, cfg.grid.bound_margin)
    return scene_bound(cfg.grid, raw).double().numpy(), grows


STUCK_MIN_FRAMES = 3
MOVED_TOL = 1e-5  # a pose entry changed by more than this (float32 round trips: ~1e-7) moved
CHECKPOINT_KEYS = ("config", "model", "run", "keyframes", "tracker", "mapper", "lost")
# config keys a --resume may change (they do not change what is computed)
RESUME_MAY_CHANGE = ("output.", "eval.", "device")


def _flatten(d, prefix: str = "") -> dict:
    out = {}
    for k, v in (d or {}).items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def config_changes(old_yaml: str | None, new_yaml: str) -> list[str]:
    """Dotted keys whose value differs between a checkpoint's config and this run's, outside
    :data:`RESUME_MAY_CHANGE` (``old_yaml`` None: a checkpoint without its config: no check)."""
    import yaml

    if old_yaml is None:
        return []
    try:
        old = _flatten(yaml.safe_load(old_yaml))
    except yaml.YAMLError:
        return ["config (unreadable in the checkpoint)"]
    new = _flatten(yaml.safe_load(new_yaml))
    keys = sorted(set(old) | set(new))
    return [k for k in keys if old.get(k) != new.get(k)
            and not any(k == p or (p.endswith(".") and k.startswith(p)) for p in RESUME_MAY_CHANGE)]


def dataset_fingerprint(ds: Dataset) -> dict:
    """What identifies a dataset for --resume: its frame count, timestamps and poses (hashed)."""
    import hashlib

    ts = np.ascontiguousarray(np.asarray(ds.timestamps, dtype=np.float64))
    fp = {"frames": int(len(ts)), "timestamps": hashlib.sha1(ts.tobytes()).hexdigest()[:16]}
    if ds.poses is not None:
        arr = np.ascontiguousarray(np.asarray(ds.poses, dtype=np.float64).round(6))
        fp["poses"] = hashlib.sha1(arr.tobytes()).hexdigest()[:16]
    return fp


def field_mismatch(cls, d) -> list[str]:
    """What keeps dataclass ``cls(**d)`` from being built: the keys of ``d`` that are no field of
    ``cls`` and the required fields that ``d`` lacks (a checkpoint of another version)."""
    if not isinstance(d, dict):
        return [f"a {type(d).__name__}, not a mapping"]
    fields = dataclasses.fields(cls)
    required = {f.name for f in fields
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING}
    return ([f"unknown {k}" for k in sorted(set(d) - {f.name for f in fields})]
            + [f"no {k}" for k in sorted(required - set(d))])


def resume_checkpoint(cfg: Config, dataset, run_dir: RunDir) -> tuple[dict, Path]:
    """(state, path) of the newest readable checkpoint in ``run_dir`` (an unreadable newer one
    is skipped, with a line in log.txt). Refuses (RunError, one line) a file that is not a run
    checkpoint, one whose run state or keyframes have other fields than :class:`RunState` and
    :class:`Keyframe` (another version), one of another config (keys outside
    :data:`RESUME_MAY_CHANGE`, listed) or of another dataset. Checked before the SLAM is built,
    so a structural change is this error."""
    from .checkpoint import load_latest_valid

    ck, path, skipped = load_latest_valid(run_dir.path("ckpt"))
    for why in skipped:
        run_dir.log(f"resume: skipped an unreadable checkpoint: {why}")
    if not isinstance(ck, dict) or not all(k in ck for k in CHECKPOINT_KEYS):
        missing = [k for k in CHECKPOINT_KEYS if not isinstance(ck, dict) or k not in ck]
        raise RunError(f"{path}: not a run checkpoint (missing {', '.join(missing)})")
    bad = [f"run: {m}" for m in field_mismatch(RunState, ck["run"])]
    bad += sorted({f"keyframe: {m}" for kf in ck["keyframes"] for m in field_mismatch(Keyframe, kf)})
    if bad:
        raise RunError(f"{path}: a checkpoint of another version ({', '.join(bad[:8])}"
                       f"{', ...' if len(bad) > 8 else ''}); start afresh with --force")
    changed = config_changes(ck.get("config"), dump_yaml(cfg))
    if changed:
        raise RunError(f"{path}: --resume with a changed config ({', '.join(changed[:8])}"
                       f"{', ...' if len(changed) > 8 else ''}); rerun with the checkpoint's "
                       "config or start afresh with --force")
    fp_old, fp_new = ck.get("dataset"), dataset_fingerprint(dataset)
    if fp_old is not None and fp_old != fp_new:
        diff = [k for k in fp_new if fp_old.get(k) != fp_new[k]]
        raise RunError(f"{path}: --resume on another dataset ({', '.join(diff)} differ from the "
                       "checkpoint's); start afresh with --force")
    return ck, path


def _motion(poses: list[np.ndarray]) -> tuple[float, float]:
    """(largest translation in m, largest rotation in degrees) of ``poses`` from the first."""
    P = np.asarray(poses, dtype=np.float64)
    trans = float(np.linalg.norm(P[:, :3, 3] - P[0, :3, 3], axis=1).max())
    R0 = P[0, :3, :3]
    cos = (np.einsum("nij,ij->n", P[:, :3, :3], R0) - 1.0) / 2.0  # trace(R0^T R) = sum R0*R
    rot = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).max())
    return trans, rot


LOSS_JUMP = 100.0  # an RGB-D loss this many times the median of the earlier ones is worth a line
RECENT = 100  # frames.csv rows that median looks back on (a per-frame cost independent of n)


def loss_jump_warning(records: list[dict], loss: float, min_frames: int = 5) -> str | None:
    """A warning when an RGB-D frame's tracking loss is at least :data:`LOSS_JUMP` times the
    median RGB-D loss of the last :data:`RECENT` frames' ``records`` (frames.csv rows; at least
    ``min_frames`` of them): the tracking is likely failing before the lost detector fires."""
    past = [float(r["rgbd_loss"]) for r in records[-RECENT:]
            if r.get("rgbd") and np.isfinite(float(r.get("rgbd_loss", float("nan"))))]
    if len(past) < min_frames or not np.isfinite(loss):
        return None
    med = float(np.median(past))
    if med <= 0 or loss < LOSS_JUMP * med:
        return None
    return (f"tracking loss {loss:.3g} is {loss / med:.0f}x the median of the {len(past)} earlier "
            "RGB-D frames (the tracking may be failing)")


def event_record(res) -> dict:
    """The event columns of a frame's row from its ``TrackResult``: ``event_loss`` (the extra
    terms at the chosen pose), ``event_share`` (event_loss / loss) and ``event_mass_ratio``
    (predicted / target event mass there, ``EventTerm.diagnostics``); NaN where absent."""
    ev, total = float(res.extra_loss), float(res.loss)
    share = ev / total if np.isfinite(ev) and np.isfinite(total) and total > 0 else float("nan")
    return {"event_loss": ev, "event_share": share,
            "event_mass_ratio": float(res.diagnostics.get("event_mass_ratio", float("nan")))}


def event_log_line(t: int, rec: dict) -> str | None:
    """log.txt's line for frame t's event term, or None on a frame where it measured nothing."""
    if not (np.isfinite(rec["event_loss"]) and rec["event_loss"] > 0):
        return None
    return (f"frame {t}: event loss {rec['event_loss']:.4g}, {100 * rec['event_share']:.1f} % of "
            f"the tracking loss, predicted / target event mass {rec['event_mass_ratio']:.3g}")


def mean_track_seconds(records: list[dict], rgbd: bool) -> float | None:
    """Mean tracking seconds (initial guess + tracker) over the frames.csv ``records`` of RGB-D
    (``rgbd``) or event-only frames, frame 0 left out; None when there is none."""
    v = [r["track_s"] for r in records if r.get("track_s") is not None and bool(r["rgbd"]) == rgbd]
    return round(float(np.mean(v)), 4) if v else None


@dataclass
class RunState:
    """Mutable state of a run (everything a checkpoint needs besides the modules)."""

    step: int = 0                                  # position in the frame schedule
    frame_ids: list[int] = field(default_factory=list)
    est: list[np.ndarray] = field(default_factory=list)
    gt: list[np.ndarray | None] = field(default_factory=list)
    rgbd: list[bool] = field(default_factory=list)
    keyframes: list[Keyframe] = field(default_factory=list)
    ref: tuple[int, np.ndarray] | None = None      # (index, est c2w) of the latest RGB-D frame
    last_mapped: int | None = None
    status: str = "running"
    failed_at: int | None = None
    fail_reason: str = ""
    seconds: float = 0.0
    refined: bool = False
    records: list[dict] = field(default_factory=list)  # frames.csv rows
    tracked: int = 0                               # frames tracked with iterations > 0
    moved: int = 0                                 # ... whose pose left the initial guess


class SLAM:
    """A run of NICE-SLAM / EvenNICER-SLAM over ``dataset`` (any reader)."""

    def __init__(self, cfg: Config, dataset, device: torch.device, recorder: RunRecorder | None = None,
                 strict_rgbd: bool = False, extra_terms_factory: Callable | None = None,
                 on_frame: Callable | None = None):
        self.cfg = cfg
        self.base = dataset
        self.ds = SparseRGBD(dataset, cfg.events.rgbd_every, strict=strict_rgbd)
        self.device = device
        self.recorder = recorder if recorder is not None else RunRecorder(None)
        self.camera = dataset.camera
        self.bound, self.grows = resolve_bound(cfg, dataset, self.ds)
        self.model = make_model(cfg, self.bound, device)
        if cfg.decoders.geometry == "online":
            init_online_geometry(self.model)
        self.tracker = Tracker(cfg.tracking, cfg.rendering, self.camera, device, cfg.seed)
        self.mapper = Mapper(cfg.mapping, cfg.decoders, cfg.rendering, self.camera, device, cfg.seed)
        self.lost = LostDetector(cfg.tracking)
        factory = extra_terms_factory or build_extra_terms
        self.terms = factory(cfg, self.model, self.ds, device)
        self.schedule = frame_schedule(len(self.ds), cfg)
        self.state = RunState()
        self.last_loss = float("nan")
        self._ref_img: tuple | None = None
        self.on_frame = on_frame  # observer: on_frame(slam, t) after each processed (or lost) frame

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        s = self.state
        return {
            "version": 1,
            "config": dump_yaml(self.cfg),
            "model": {k: v.detach().cpu().clone() for k, v in self.model.state_dict().items()},
            "run": dataclasses.asdict(dataclasses.replace(s, keyframes=[])),
            "keyframes": [dataclasses.asdict(k) for k in s.keyframes],
            "tracker": self.tracker.state_dict(),
            "mapper": self.mapper.state_dict(),
            "lost": self.lost.state_dict(),
            "terms": [t.state_dict() for t in self.terms],
            "dataset": dataset_fingerprint(self.base),
        }

    def load_state_dict(self, ck: dict) -> None:
        self.model.load_state_dict(ck["model"])  # a grown model's grids keep their saved shapes
        self.bound = self.model.bound.detach().cpu().double().numpy()
        run = dict(ck["run"])
        run["keyframes"] = [Keyframe(**k) for k in ck["keyframes"]]
        if run.get("ref") is not None:
            run["ref"] = tuple(run["ref"])
        self.state = RunState(**run)
        self.tracker.load_state_dict(ck["tracker"])
        self.mapper.load_state_dict(ck["mapper"])
        self.lost.load_state_dict(ck["lost"])
        for t, st in zip(self.terms, ck.get("terms", [])):
            if st is not None:
                t.load_state_dict(st)

    def checkpoint(self) -> None:
        self.recorder.checkpoint(self.state_dict, self.state.frame_ids, self.state.records)

    def resume(self, ck: dict, path: Path) -> None:
        """Continue from checkpoint ``ck`` read from ``path`` (:func:`resume_checkpoint`'s answer:
        its structure is checked there)."""
        try:
            self.load_state_dict(ck)
        except (KeyError, RuntimeError, ValueError, AttributeError, IndexError) as e:
            first = str(e).strip().splitlines()[0][:200] if str(e).strip() else ""
            raise RunError(f"{path}: checkpoint does not fit this run ({type(e).__name__}: {first})"
                           "; start afresh with --force") from None
        self.recorder.log(f"resume after {len(self.state.frame_ids)} frames from {path.name}")

    # ------------------------------------------------------------------ one frame
    def _reference(self) -> ReferenceFrame:
        """The latest RGB-D frame (images kept in memory; re-read after a resume)."""
        s = self.state
        if s.ref is None:
            return ReferenceFrame(-1, None, None, np.eye(4))
        t_ref = int(s.ref[0])
        if self._ref_img is None or self._ref_img[0] != t_ref:
            f = self.ds.rgbd(t_ref)
            self._ref_img = (t_ref, f.rgb, f.depth)
        return ReferenceFrame(t_ref, self._ref_img[1], self._ref_img[2], s.ref[1])

    def _frame_step(self, rgbd: bool) -> tuple[int, float, float]:
        """(iterations, lr, translation lr factor) of a frame: the tracker's, as the terms set
        them (the event loss's on event-only frames)."""
        cfg = self.cfg
        iters, lr, tf = cfg.tracking.iters, cfg.tracking.lr, 1.0
        for term in self.terms:
            iters = int(term.iterations(rgbd, iters))
            lr = float(term.learning_rate(rgbd, lr))
            tf *= float(term.trans_lr_factor(rgbd))
        return iters, lr, tf

    def _initial_guess(self) -> np.ndarray:
        s = self.state
        prev = s.est[-1]
        prev2 = s.est[-2] if len(s.est) >= 2 else None
        if not self.cfg.tracking.const_speed:
            prev2 = None
        return const_speed_guess(prev, prev2)

    def process(self, t: int) -> bool:
        """Track (and map) frame t. Returns False when tracking is lost (the run stops)."""
        cfg = self.cfg
        s = self.state
        first = not s.frame_ids
        frame = self.ds[t]
        rgbd = self.ds.is_rgbd(t)
        gt = frame.c2w
        record = {"frame": t, "timestamp": float(frame.timestamp), "rgbd": int(rgbd), "iters": 0}
        if first:
            c2w = np.array(gt if gt is not None else np.eye(4), dtype=np.float64)
            self.last_loss = float("nan")
            if first:
                for term in self.terms:  # lets a term start its state (no loss is evaluated)
                    term.begin_frame(frame, c2w, ReferenceFrame(-1, None, None, c2w), rgbd, 0)
        else:
            t_track = time.perf_counter()
            init = self._initial_guess()
            ref = self._reference()
            for term in self.terms:
                init = term.initial_guess(frame, init, ref)
            iters, lr, tf = self._frame_step(rgbd)
            best_pose = None
            for term in self.terms:
                term.begin_frame(frame, init, ref, rgbd, iters)
                best_pose = term.best_pose or best_pose
            res = self.tracker.track(self.model, frame.rgb if rgbd else None,
                                     frame.depth if rgbd else None, init, self.terms,
                                     iters=iters, lr=lr, trans_lr_factor=tf, best_pose=best_pose)
            record["track_s"] = time.perf_counter() - t_track
            self.last_loss = res.loss
            if iters > 0 and res.iters > 0:
                s.tracked += 1
                if np.isfinite(res.c2w).all() and np.abs(np.asarray(res.c2w) - init).max() > MOVED_TOL:
                    s.moved += 1
            record.update(iters=res.iters, loss=res.loss, rgbd_loss=res.rgbd_loss,
                          n_rays=res.n_rays, **event_record(res))
            line = event_log_line(t, record) if self.terms else None
            if line:
                self.recorder.log(line)
            for note in res.notes:
                self.recorder.log(f"frame {t}: {note}")
            warning = loss_jump_warning(s.records, res.rgbd_loss) if rgbd else None
            if warning:
                self.recorder.log(f"warning: frame {t}: {warning}")
            reason = self.lost.check(res, s.est[-1], rgbd)
            if reason is not None:
                s.status = "lost"
                s.failed_at = len(s.frame_ids)
                s.fail_reason = f"frame {t}: {reason}"
                s.records.append(record)
                self.recorder.log(f"lost tracking at frame {t} after {len(s.frame_ids)} frames: {reason}")
                return False
            c2w = res.c2w
        if is_mapping_frame(t, cfg, first):
            f = self.ds.rgbd(t)
            if self.grows:
                self.grow_bound(t, f.depth, c2w)
            c2w = self.mapper.map_frame(self.model, f.rgb, f.depth, c2w, s.keyframes, first=first)
            s.last_mapped = t
            if keyframe_due(t, s.keyframes, cfg.mapping.keyframe_every):
                s.keyframes.append(Keyframe(t, f.rgb, f.depth, np.array(c2w), gt))
        if rgbd:
            s.ref = (t, np.array(c2w))
            self._ref_img = (t, frame.rgb, frame.depth)
        for term in self.terms:
            term.end_frame(frame, c2w)
        s.records.append(record)
        s.frame_ids.append(t)
        s.est.append(np.array(c2w, dtype=np.float64))
        s.gt.append(None if gt is None else np.array(gt, dtype=np.float64))
        s.rgbd.append(bool(rgbd))
        return True

    def grow_bound(self, t: int, depth: np.ndarray, c2w: np.ndarray) -> None:
        """Grow the grids to cover this frame's depth (at its estimated pose) with the margin."""
        from .model.grids import estimate_bound

        try:
            want = estimate_bound([depth], [c2w], self.camera, self.cfg.grid.bound_margin)
        except ConfigError:  # no valid depth in this frame: nothing to cover
            return
        if self.model.grids.grow(want):
            self.bound = self.model.bound.detach().cpu().double().numpy()
            self.recorder.log(f"frame {t}: grid bound grown to {format_bound(self.bound)}")

    def refine(self) -> None:
        s = self.state
        if not self.cfg.mapping.color_refine or s.last_mapped is None or s.refined:
            return
        t = s.last_mapped
        f = self.ds.rgbd(t)
        k = s.frame_ids.index(t)
        s.est[k] = self.mapper.refine(self.model, f.rgb, f.depth, s.est[k], s.keyframes)
        s.refined = True

    # ------------------------------------------------------------------ the loop
    def run(self, progress: bool = False, stop_after: int | None = None) -> dict:
        """Process the remaining schedule. ``stop_after``: stop (as if killed) once that many
        frames are processed, after the checkpoint due there (tests of --resume)."""
        cfg = self.cfg
        s = self.state
        t0 = time.perf_counter() - s.seconds
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(self.schedule), initial=s.step, unit="frame", dynamic_ncols=True)
        try:
            while s.step < len(self.schedule) and s.status == "running":
                t = self.schedule[s.step]
                ok = self.process(t)
                s.step += 1
                s.seconds = time.perf_counter() - t0
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix({k: _short(v) for k, v in (("loss", self.last_loss),
                                    ("map", self.mapper.last_loss)) if np.isfinite(v)})
                if self.on_frame is not None:
                    self.on_frame(self, t)
                if not ok:
                    break
                n = len(s.frame_ids)
                if n % cfg.output.ckpt_every == 0:
                    self.checkpoint()
                if stop_after is not None and n >= stop_after and s.step < len(self.schedule):
                    return {"status": "stopped", "frames_processed": n}
        finally:
            if bar is not None:
                bar.close()
        if s.status == "running":
            reason = self.stuck_reason()
            if reason is not None:
                s.status = "failed"
                s.failed_at = len(s.frame_ids)
                s.fail_reason = reason
                self.recorder.log(f"failed: {reason}")
            else:
                self.refine()
                s.status = "completed"
        s.seconds = time.perf_counter() - t0
        self.checkpoint()
        return self.summary()

    def stuck_reason(self) -> str | None:
        """Why a run that went through every frame is not a success, or None: its tracker never
        left the initial guess on any of >= STUCK_MIN_FRAMES frames tracked with iterations
        while the ground truth moves (> 1 cm or 1 degree over the run): e.g. a learning rate
        so large or small that no step ever lowered the loss."""
        s = self.state
        if s.tracked < STUCK_MIN_FRAMES or s.moved > 0:
            return None
        gts = [g for g in s.gt if g is not None]
        if len(gts) < 2:
            return None
        trans, rot = _motion(gts)
        if trans < 0.01 and rot < 1.0:
            return None
        return (f"the tracker never moved from its initial guess on any of the {s.tracked} frames "
                f"it tracked, while the ground truth moves {trans * 100:.1f} cm / {rot:.1f} deg "
                f"(no step lowered the loss: is tracking.lr={self.cfg.tracking.lr:g} sensible?)")

    # ------------------------------------------------------------------ outputs
    def summary(self) -> dict:
        s = self.state
        n = len(s.frame_ids)
        return {
            "status": s.status,
            "frames_total": len(self.schedule),
            "frames_processed": n,
            "failed_at": s.failed_at,
            "fail_reason": s.fail_reason or None,
            "seconds": round(s.seconds, 3),
            "seconds_per_frame": round(s.seconds / max(n, 1), 4),
            "track_s_rgbd": mean_track_seconds(s.records, True),
            "track_s_event": mean_track_seconds(s.records, False),
            "method": method_name(self.cfg),
            "tau": self.cfg.events.rgbd_every,
            "baseline": None if self.cfg.events.enabled or self.cfg.events.rgbd_every == 1
            else self.cfg.events.baseline,
            "device": str(self.device),
            "keyframes": len(s.keyframes),
            "mapping_calls": self.mapper.calls,
            "bound": np.asarray(self.bound).round(4).tolist(),
            "bound_source": "estimated, grown with the map" if self.grows else "given",
        }

    def trajectory(self) -> dict[str, np.ndarray]:
        s = self.state
        return trajectory_arrays(self.ds.timestamps, s.frame_ids, s.est, s.gt, s.rgbd)

    def write_outputs(self, mesh: bool = True) -> dict:
        """The run directory's end files (:meth:`RunRecorder.finish`); summary.json's content."""
        return self.recorder.finish(self.trajectory(), self.summary(), self.state.records,
                                    self.write_mesh if mesh and self.cfg.output.mesh else None)

    def write_mesh(self, path: Path) -> None:
        from .mesher import extract_mesh, write_ply

        s = self.state
        # culled by the frustums of every processed frame's estimated pose (the original's
        # eval_rec mesh); frames without RGB-D count too, they were looked at
        mesh = extract_mesh(self.model, self.bound, self.cfg.output.mesh_resolution,
                            poses=s.est, camera=self.camera)
        write_ply(mesh, path)


def _short(v: float) -> str:
    return f"{v:.3g}" if np.isfinite(v) else "-"


def make_model(cfg: Config, bound: np.ndarray, device: torch.device):
    """A fresh scene model (``slam.model.SceneModel``) of ``cfg`` in ``bound`` (3, 2)."""
    from .model import SceneModel

    return SceneModel(cfg.grid, cfg.decoders, torch.as_tensor(bound, dtype=torch.float32), device,
                      seed=int(cfg.seed))


def run_slam(cfg: Config, dataset, device: torch.device, run_dir: RunDir, resume: bool = False,
             progress: bool = False, strict_rgbd: bool = False, stop_after: int | None = None,
             extra_terms_factory: Callable | None = None, on_frame: Callable | None = None,
             sources: list[str] | None = None) -> dict:
    """Run (or resume) and write the run directory. Returns summary.json's content.
    ``on_frame(slam, t)``: called after every processed frame (and the one tracking is lost at);
    ``sources``: the config files loaded (``config.inherit_chain``), noted in config.yaml."""
    found = resume_checkpoint(cfg, dataset, run_dir) if resume else None
    recorder = RunRecorder(run_dir)
    slam = SLAM(cfg, dataset, device, recorder, strict_rgbd=strict_rgbd,
                extra_terms_factory=extra_terms_factory, on_frame=on_frame)
    if found is not None:
        slam.resume(*found)
        run_dir.started = True
    else:
        run_dir.started = True
        recorder.start(cfg, method_name(cfg), len(slam.schedule), str(device), slam.bound, slam.grows,
                       sources)
    for note in dataset.notes:
        recorder.log(note)
    try:
        summary = slam.run(progress=progress, stop_after=stop_after)
    except Exception as e:
        # a bad frame found mid-sequence (or a bug): summary.json says why, log.txt ends with it
        s = slam.state
        s.status, s.failed_at = "failed", len(s.frame_ids)
        t = slam.schedule[s.step] if s.step < len(slam.schedule) else None
        s.fail_reason = (f"frame {t}: " if t is not None else "") + (
            str(e) if isinstance(e, EvennicerError) else f"{type(e).__name__}: {e}")
        try:
            recorder.log(f"failed after {s.failed_at} frames: {s.fail_reason}")
            slam.write_outputs(mesh=False)
        except Exception:  # noqa: BLE001 - the original error is the one to report
            pass
        raise
    if summary.get("status") == "stopped":
        return summary
    return slam.write_outputs()
