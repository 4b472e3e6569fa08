"""Event-Net training (``evennicer train-eventnet``).

Training pairs are ``(I_k, I_{k+g})`` with the gap ``g`` drawn uniformly from ``1..tau_max``;
the target is the sum of the event images of the intervals ``k+1..k+g`` (what the tracker
accumulates between its reference frame and the current frame). Event images come from the
scene's ``events/event_images.h5`` when present, else from the per-pair simulator in memory.

At a scale ``s < 1`` (the SLAM's event scale, 0.15) the inputs are area-mean down-sampled and
the targets area-sum down-sampled (:mod:`evennicer.events.images`); ``s = 1`` trains at full
resolution (optionally on random crops). The network regresses counts in "per full-resolution
pixel" units (target / area factor) and multiplies by the area factor (``out_scale``) at
inference, which keeps the loss O(1) and lets weights move between scales.

Loss: mean squared error of the (gated) prediction, plus ``bce_weight`` x binary cross-entropy
of the existence head against ``[no event, event]`` when there are two heads. Adam with a
cosine learning-rate decay, seeded ``torch.Generator`` for sampling and augmentation, atomic
checkpoints (``OUT.ckpt``) every ``ckpt_every`` steps and ``resume``.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ..errors import DataError
from ..geometry import scaled_size
from .generators import AnalyticEventGenerator, read_weights, save_weights
from .unet import MIN_SIZE, EventUNet, infer_architecture, load_authors_state_dict

EVENT_IMAGES = Path("events") / "event_images.h5"


@dataclass
class TrainOptions:
    """Options of one training run (the CLI's flags)."""

    data: list[str]
    out: str
    val: list[str] = field(default_factory=list)
    tau_max: int = 5
    scale: float = 0.15
    crop: int | None = None  # random crops of this size (pixels at the training scale)
    base: int = 16
    heads: int = 2
    steps: int | None = None
    epochs: float | None = None
    batch: int = 16
    lr: float = 1e-3
    lr_min_factor: float = 0.1
    bce_weight: float = 0.1
    augment: bool = False
    seed: int = 0
    resume: bool = False
    stop_after: int | None = None  # stop after this many steps of this call (checkpoint kept)
    ckpt_every: int = 200
    val_every: int = 200
    val_pairs: int = 256
    device: str = "cpu"
    progress: bool = True


# --------------------------------------------------------------------------- data

def frame_paths(root: Path) -> list[Path]:
    """The RGB frames of a Replica-layout scene, ``results/frame%06d.{jpg,png}``, sorted."""
    if not root.is_dir():
        raise DataError(f"{root}: training scene folder is missing")
    res = root / "results"
    if not res.is_dir():
        raise DataError(f"{root}: no results/ folder (expected a scene written by `evennicer synth`)")
    paths = sorted(res.glob("frame*.jpg")) or sorted(res.glob("frame*.png"))
    if len(paths) < 2:
        raise DataError(f"{res}: {len(paths)} frame*.jpg/png images, need at least 2")
    return paths


def load_frames(root: Path) -> np.ndarray:
    """``(N, H, W, 3)`` uint8 RGB frames of a scene."""
    from ..data.io import read_rgb

    imgs = [read_rgb(p) for p in frame_paths(root)]
    shape = imgs[0].shape
    for p, im in zip(frame_paths(root), imgs):
        if im.shape != shape:
            raise DataError(f"{p}: image is {im.shape[1]}x{im.shape[0]}, the first frame is "
                            f"{shape[1]}x{shape[0]}")
    return np.stack(imgs)


def load_interval_events(root: Path, frames: np.ndarray) -> tuple[np.ndarray, str]:
    """Per-interval event images ``(N, 2, H, W)`` int32, entry k = events in (frame k-1, frame k]
    (entry 0 is zero), and where they came from: ``"h5"`` or ``"pairs"`` (simulated here)."""
    n, h, w = frames.shape[:3]
    path = root / EVENT_IMAGES
    if path.is_file():
        from .event_images_h5 import EventImages

        ei = EventImages(path)  # counts[i] = events in (t[i-1], t[i]], counts[0] = 0
        if (ei.height, ei.width) != (h, w):
            raise DataError(f"{path}: event images are {ei.width}x{ei.height}, frames are {w}x{h}")
        if len(ei) != n:
            raise DataError(f"{path}: {len(ei)} event images for {n} frames")
        return np.stack([ei[i] for i in range(n)]).astype(np.int32), "h5"
    from ..config import SimulatorConfig
    from .sequences import iter_frames_events

    ev = np.zeros((n, 2, h, w), np.int32)  # the simulator's default thresholds and log eps
    for r in iter_frames_events(frames.__getitem__, np.arange(n, dtype=np.float64), SimulatorConfig(),
                                "pairs"):
        ev[r.index] = r.counts
    return ev, "pairs"


def _down_mean(x: torch.Tensor, hw: tuple[int, int]) -> torch.Tensor:
    from .images import area_mean

    return area_mean(x, *hw)


def _down_sum(x: torch.Tensor, hw: tuple[int, int]) -> torch.Tensor:
    from .images import area_sum

    return area_sum(x, *hw)


def _point_sample(x: torch.Tensor, hw: tuple[int, int]) -> torch.Tensor:
    """Bilinear samples at the low-resolution pixel centres ((i + 0.5) H/h - 0.5), i.e. what a
    renderer casting one ray per low-resolution pixel sees (aliased, unlike the area mean)."""
    return F.interpolate(x, size=hw, mode="bilinear", align_corners=False, antialias=False)


@dataclass
class SceneTensors:
    """One scene at the training scale.

    imgs (N, 3, h, w) f32 area-mean; imgs_point (N, 3, h, w) f32 point-sampled (augmentation);
    cum (N, 2, h, w) f32 cumulative events, target(k, k+g) = cum[k+g] - cum[k].
    """

    name: str
    imgs: torch.Tensor
    imgs_point: torch.Tensor
    cum: torch.Tensor
    source: str
    full_size: tuple[int, int]

    def __len__(self) -> int:
        return self.imgs.shape[0]


def prepare_scene(root: str | Path, scale: float) -> SceneTensors:
    root = Path(root)
    frames = load_frames(root)
    ev, source = load_interval_events(root, frames)
    n, H, W = frames.shape[:3]
    hw = scaled_size(H, W, scale)
    if min(hw) < MIN_SIZE:
        raise DataError(f"{root}: {W}x{H} at scale {scale} is {hw[1]}x{hw[0]}, smaller than "
                        f"the U-Net's minimum {MIN_SIZE}x{MIN_SIZE}")
    imgs, pts, evs = [], [], []
    for a in range(0, n, 32):  # chunks keep the full-resolution float copies small
        x = torch.from_numpy(frames[a:a + 32]).permute(0, 3, 1, 2).float() / 255.0
        e = torch.from_numpy(ev[a:a + 32]).float()
        if hw == (H, W):
            imgs.append(x)
            pts.append(x)
            evs.append(e)
        else:
            imgs.append(_down_mean(x, hw))
            pts.append(_point_sample(x, hw))
            evs.append(_down_sum(e, hw))
    cum = torch.cumsum(torch.cat(evs), dim=0)
    return SceneTensors(root.name, torch.cat(imgs).contiguous(), torch.cat(pts).contiguous(),
                        cum.contiguous(), source, (H, W))


def pair_index(scenes: list[SceneTensors], tau_max: int) -> torch.Tensor:
    """All training pairs as rows ``(scene, k, g)`` (M, 3) int64."""
    rows = []
    for s, sc in enumerate(scenes):
        for g in range(1, tau_max + 1):
            k = torch.arange(0, len(sc) - g)
            rows.append(torch.stack([torch.full_like(k, s), k, torch.full_like(k, g)], 1))
    if not rows or sum(r.shape[0] for r in rows) == 0:
        raise DataError("no training pairs: scenes are shorter than 2 frames")
    return torch.cat(rows)


def gather(scenes: list[SceneTensors], rows: torch.Tensor, point: torch.Tensor | None = None
           ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``rows (B, 3)`` -> ``(ref (B,3,h,w), cur (B,3,h,w), target (B,2,h,w))``; ``point (B,)``
    bool selects the point-sampled current image."""
    refs, curs, tgts = [], [], []
    for i, (s, k, g) in enumerate(rows.tolist()):
        sc = scenes[s]
        refs.append(sc.imgs[k])
        use_pt = point is not None and bool(point[i])
        curs.append((sc.imgs_point if use_pt else sc.imgs)[k + g])
        tgts.append(sc.cum[k + g] - sc.cum[k])
    return torch.stack(refs), torch.stack(curs), torch.stack(tgts)


# --------------------------------------------------------------------------- augmentation

def _gauss_kernel(sigma: torch.Tensor, radius: int) -> torch.Tensor:
    """Per-sample 1-D Gaussian kernels ``(B, 2r+1)`` (sigma (B,) > 0)."""
    t = torch.arange(-radius, radius + 1, dtype=torch.float32)
    k = torch.exp(-0.5 * (t[None] / sigma[:, None].clamp_min(1e-3)) ** 2)
    return k / k.sum(1, keepdim=True)


def blur_batch(x: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """Separable Gaussian blur with a per-sample sigma (reflect padding). ``x (B, C, h, w)``."""
    B, C = x.shape[:2]
    r = 2
    k = _gauss_kernel(sigma, r)  # (B, 5)
    w_h = k.repeat_interleave(C, 0).view(B * C, 1, 1, 2 * r + 1)
    w_v = k.repeat_interleave(C, 0).view(B * C, 1, 2 * r + 1, 1)
    y = x.reshape(1, B * C, *x.shape[2:])
    y = F.conv2d(F.pad(y, (r, r, 0, 0), mode="reflect"), w_h, groups=B * C)
    y = F.conv2d(F.pad(y, (0, 0, r, r), mode="reflect"), w_v, groups=B * C)
    return y.view_as(x)


def augment_batch(ref: torch.Tensor, cur: torch.Tensor, tgt: torch.Tensor, gen: torch.Generator
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Make ``cur`` look like a render (blur, noise, colour shift), plus flips and time reversal
    (swap ref/cur and the polarities). All draws from ``gen``; ``(B, ·, h, w)`` tensors."""
    B = ref.shape[0]

    def u(*shape):
        return torch.rand(*shape, generator=gen)

    # time reversal: events of cur -> ref are the polarity swap (exact for per-pair counts)
    rev = u(B) < 0.5
    if rev.any():
        r = rev[:, None, None, None]
        ref, cur = torch.where(r, cur, ref), torch.where(r, ref, cur)
        tgt = torch.where(r, tgt.flip(1), tgt)
    # flips of the whole sample
    fh, fv = u(B) < 0.5, u(B) < 0.5
    for m, d in ((fh, 3), (fv, 2)):
        if m.any():
            mm = m[:, None, None, None]
            ref, cur, tgt = (torch.where(mm, t.flip(d), t) for t in (ref, cur, tgt))
    # render-like degradations of cur only
    sig = u(B) * 1.0
    do_blur = u(B) < 0.5
    if do_blur.any():
        cur = torch.where(do_blur[:, None, None, None], blur_batch(cur, sig.clamp_min(0.05)), cur)
    gain = 1.0 + (u(B, 3) - 0.5) * 0.1
    offset = (u(B, 3) - 0.5) * 0.04
    do_col = (u(B) < 0.5)[:, None]
    gain = torch.where(do_col, gain, torch.ones_like(gain))
    offset = torch.where(do_col, offset, torch.zeros_like(offset))
    cur = cur * gain[:, :, None, None] + offset[:, :, None, None]
    noise_std = u(B) * 0.02
    cur = cur + torch.randn(cur.shape, generator=gen) * noise_std[:, None, None, None]
    return ref, cur, tgt


def random_crop(ref, cur, tgt, size: int, gen: torch.Generator):
    h, w = ref.shape[-2:]
    ch, cw = min(size, h), min(size, w)
    y = int(torch.randint(0, h - ch + 1, (1,), generator=gen))
    x = int(torch.randint(0, w - cw + 1, (1,), generator=gen))
    sl = (..., slice(y, y + ch), slice(x, x + cw))
    return ref[sl], cur[sl], tgt[sl]


# --------------------------------------------------------------------------- loss

def loss_terms(model: EventUNet, ref: torch.Tensor, cur: torch.Tensor, tgt: torch.Tensor,
               out_scale: float, bce_weight: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``(total loss, MSE in count units)``; MSE is computed in per-full-res-pixel units
    (counts / out_scale) for the optimiser."""
    ev, lg = model.raw(torch.cat([ref, cur], 1))
    pred = EventUNet.combine(ev, lg)  # density units
    t = tgt / out_scale
    mse = F.mse_loss(pred, t)
    loss = mse
    if lg is not None:
        exists = (tgt.sum(1, keepdim=True) > 0).float()
        loss = loss + bce_weight * F.binary_cross_entropy_with_logits(lg, torch.cat([1 - exists, exists], 1))
    return loss, mse.detach() * out_scale ** 2


@torch.no_grad()
def evaluate(model: EventUNet, scenes: list[SceneTensors], rows: torch.Tensor, batch: int = 64
             ) -> dict[str, float]:
    """MSE (counts) of the U-Net, "predict zero" and the analytic model (gain = the area
    factor, as :func:`build_generator` makes it for area-summed GT) on fixed pairs."""
    was = model.training
    model.eval()
    ana = AnalyticEventGenerator(gain=float(model.out_scale))
    tot = {"unet": 0.0, "zero": 0.0, "analytic": 0.0}
    n = 0
    dev = next(model.parameters()).device
    for a in range(0, rows.shape[0], batch):
        ref, cur, tgt = gather(scenes, rows[a:a + batch])
        ref, cur, tgt = ref.to(dev), cur.to(dev), tgt.to(dev)
        tot["unet"] += F.mse_loss(model(ref, cur), tgt, reduction="sum").item()
        tot["zero"] += tgt.pow(2).sum().item()
        tot["analytic"] += F.mse_loss(ana(ref, cur), tgt, reduction="sum").item()
        n += tgt.numel()
    model.train(was)
    return {k: v / max(n, 1) for k, v in tot.items()}


def val_rows(scenes: list[SceneTensors], tau_max: int, n: int, seed: int) -> torch.Tensor:
    rows = pair_index(scenes, tau_max)
    g = torch.Generator().manual_seed(seed + 7919)
    perm = torch.randperm(rows.shape[0], generator=g)[: min(n, rows.shape[0])]
    return rows[perm.sort().values]


# --------------------------------------------------------------------------- training

def _ckpt_path(out: Path) -> Path:
    return out.with_name(out.name + ".ckpt")


def _lr_at(step: int, total: int, lr: float, lo: float) -> float:
    return lr * (lo + (1 - lo) * 0.5 * (1 + math.cos(math.pi * min(step, total) / max(total, 1))))


def train(opts: TrainOptions, log=print) -> dict:
    """Run one training; writes ``opts.out`` (weights) and ``opts.out + '.ckpt'`` (checkpoint).
    Returns a summary dict (steps, losses, data sources, seconds)."""
    from tqdm import tqdm

    from ..runs import atomic_path

    out = Path(opts.out)
    t0 = time.time()
    scenes = [prepare_scene(d, opts.scale) for d in opts.data]
    sizes = {sc.imgs.shape[-2:] for sc in scenes}
    if len(sizes) > 1 and opts.crop is None:
        raise DataError(f"{', '.join(opts.data)}: scenes have different sizes at scale {opts.scale} "
                        f"({sorted(tuple(s) for s in sizes)}); use --crop")
    for sc in scenes:
        if sc.source == "pairs":
            log(f"{sc.name}: no {EVENT_IMAGES}; simulated per-pair event images in memory")
    val_scenes = [prepare_scene(d, opts.scale) for d in opts.val]
    H, W = scenes[0].full_size
    h, w = scenes[0].imgs.shape[-2:]
    out_scale = (H * W) / float(h * w)
    rows = pair_index(scenes, opts.tau_max)
    steps_per_epoch = max(1, rows.shape[0] // opts.batch)
    if opts.steps is not None:
        total = int(opts.steps)
    elif opts.epochs is not None:
        total = max(1, int(round(opts.epochs * steps_per_epoch)))
    else:
        total = steps_per_epoch
    vrows = val_rows(val_scenes, opts.tau_max, opts.val_pairs, opts.seed) if val_scenes else None

    dev = torch.device(opts.device)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(opts.seed)
        model = EventUNet(base=opts.base, heads=opts.heads)
    model.out_scale = out_scale
    model.to(dev).train()
    optim = torch.optim.Adam(model.parameters(), lr=opts.lr)
    gen = torch.Generator().manual_seed(opts.seed)
    step, history = 0, []
    ckpt = _ckpt_path(out)
    if opts.resume:
        if not ckpt.is_file():
            raise DataError(f"{ckpt}: no checkpoint to resume from")
        try:
            import warnings

            with warnings.catch_warnings():  # torch's protocol warning on a foreign pickle
                warnings.simplefilter("ignore")
                state = torch.load(ckpt, map_location="cpu", weights_only=True)
            sd = state["model"]
            base, heads = infer_architecture(sd, str(ckpt))
            if (base, heads) != (opts.base, opts.heads):
                raise DataError(f"{ckpt}: checkpoint is for base {base} with {heads} head(s), "
                                f"the command asks for base {opts.base} with {opts.heads}")
            load_authors_state_dict(model, sd, source=str(ckpt))
            optim.load_state_dict(state["optimizer"])
            gen.set_state(state["generator"])
            step, history = int(state["step"]), list(state.get("history", []))
        except DataError:
            raise
        except Exception as e:  # noqa: BLE001 - a corrupt or foreign file (pickle, zip, EOF, keys)
            raise DataError(f"{ckpt}: not a train-eventnet checkpoint, or a corrupt one "
                            f"({type(e).__name__}); delete it to start afresh") from None
        log(f"resumed from {ckpt} at step {step}")

    meta = {"scale": opts.scale, "out_scale": out_scale, "tau_max": opts.tau_max,
            "train_size": [int(h), int(w)], "data": [Path(d).name for d in opts.data],
            "val": [Path(d).name for d in opts.val], "options": {**asdict(opts), "resume": False}}

    def save_ckpt():
        with atomic_path(ckpt) as tmp:
            torch.save({"model": model.state_dict(), "optimizer": optim.state_dict(),
                        "generator": gen.get_state(), "step": step, "history": history,
                        "meta": meta}, tmp)

    bar = tqdm(total=total, initial=step, disable=not opts.progress, desc="train-eventnet", unit="step")
    run_mse = None
    start, stopped = step, False
    while step < total:
        for gp in optim.param_groups:
            gp["lr"] = _lr_at(step, total, opts.lr, opts.lr_min_factor)
        idx = torch.randint(0, rows.shape[0], (opts.batch,), generator=gen)
        point = (torch.rand(opts.batch, generator=gen) < 0.5) if opts.augment else None
        ref, cur, tgt = gather(scenes, rows[idx], point)
        if opts.crop:
            ref, cur, tgt = random_crop(ref, cur, tgt, opts.crop, gen)
        if opts.augment:
            ref, cur, tgt = augment_batch(ref, cur, tgt, gen)
        ref, cur, tgt = ref.to(dev), cur.to(dev), tgt.to(dev)
        loss, mse = loss_terms(model, ref, cur, tgt, out_scale, opts.bce_weight)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        step += 1
        run_mse = mse.item() if run_mse is None else 0.95 * run_mse + 0.05 * mse.item()
        bar.update(1)
        bar.set_postfix(loss=f"{loss.item():.4f}", mse=f"{run_mse:.2f}")
        if vrows is not None and (step % opts.val_every == 0 or step == total):
            v = evaluate(model, val_scenes, vrows)
            history.append({"step": step, "train_mse": run_mse, **{f"val_{k}": x for k, x in v.items()}})
            bar.write(f"step {step}: train MSE {run_mse:.3f}, val MSE {v['unet']:.3f} "
                      f"(zero {v['zero']:.3f}, analytic {v['analytic']:.3f})")
        elif vrows is None and step % opts.val_every == 0:
            history.append({"step": step, "train_mse": run_mse})
        if step % opts.ckpt_every == 0 or step == total:
            save_ckpt()
        if opts.stop_after and step - start >= opts.stop_after and step < total:
            save_ckpt()
            stopped = True
            break
    bar.close()
    model.eval()
    meta.update({"steps": step, "history": history})
    if not stopped:
        save_weights(out, model, meta)
    summary = {"out": None if stopped else str(out), "stopped": stopped, "checkpoint": str(ckpt),
               "steps": step, "total_steps": total, "steps_per_epoch": steps_per_epoch,
               "pairs": int(rows.shape[0]), "train_size": [int(h), int(w)], "out_scale": out_scale,
               "sources": {sc.name: sc.source for sc in scenes}, "seconds": time.time() - t0,
               "train_mse": run_mse, "val": history[-1] if history and vrows is not None else None}
    return summary


def load_weights_meta(path: str | Path) -> dict:
    return read_weights(path)[1]
