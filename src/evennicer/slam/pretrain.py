"""Auto-decoder pretraining of the shared middle and fine geometry decoders.

Every training scene (procedural rooms from :mod:`evennicer.data.synth`, seeds disjoint from the
evaluation seeds) gets its own middle (0.32 m) and fine (0.16 m) feature grids; the grids of all
scenes and the shared decoders are optimised jointly on occupancy samples along ground-truth
camera rays: free space in front of the depth (label 0) and a thin shell behind the surface
(label 1), with BCE on sigmoid(10 raw), the renderer's alpha.

``softness`` tau (m) > 0 makes the labels soft near the surface: label = sigmoid((z - D) / tau)
for a sample at z-depth z on a ray of depth D. Binary labels (tau = 0) teach a step from 0 to 1
within a centimetre; the renderer's samples (every few cm) then see either 0 or 1, so the
rendered depth is piecewise constant in the camera pose and the tracker gets no depth gradient.
A logistic profile a few samples wide keeps the depth a smooth function of the pose (and its 0.5
level, the mesh's iso-surface, stays on the surface).

Stage 1 trains the middle decoder (and the middle grids) alone. Stage 2 freezes them and trains
the fine decoder as a residual, the middle feature concatenated and detached.

The result is written by :func:`save_weights` in the format :func:`..model.load_geometry_weights`
reads (``decoders.geometry: pretrained``).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ..config.schema import DecodersConfig, GridConfig
from ..geometry import camera_rays
from ..runs import atomic_path
from .model.decoders import NiceDecoders
from .model.grids import FeatureGrids, scene_bound
from .model.lookup import normalise, trilinear
from .model.scene import WEIGHTS_FORMAT

ALPHA_SCALE = 10.0


@dataclass
class PretrainOptions:
    """Sizes of one pretraining run. Scenes are ``presets`` x ``seeds``."""

    presets: list[str] = field(default_factory=lambda: ["room0", "room1", "room2", "office0",
                                                        "office1", "office2", "office3", "office4"])
    seeds: list[int] = field(default_factory=lambda: [1000, 1001])
    views: int = 10  # GT views per scene, spread over its trajectory
    width: int = 80
    height: int = 45
    free_samples: int = 6  # per ray, uniform in [0.05 m, d - 3 cm], label 0
    near_samples: int = 2  # per ray, in [d - 5 cm, d - 0.5 cm], label 0
    behind_samples: int = 4  # per ray, in [d + 0.5 cm, d + 8 cm], label 1
    softness: float = 0.0  # tau (m): soft labels sigmoid((z - d) / tau) near the surface; 0 = binary
    iters_middle: int = 1500
    iters_fine: int = 1000
    batch: int = 1024  # points per scene per iteration
    lr_grid: float = 0.02
    lr_decoder: float = 0.002
    seed: int = 0


@dataclass
class SceneSamples:
    """Occupancy samples of one scene: points (M, 3) float32 world, labels (M,) float32."""

    name: str
    bound: torch.Tensor
    points: torch.Tensor
    labels: torch.Tensor


def occupancy_samples(rays_o: np.ndarray, rays_d: np.ndarray, depth: np.ndarray, opts: PretrainOptions,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Samples along rays o (N, 3), d (N, 3) (camera z = 1) with z-depth (N,) > 0.

    Returns points (N * S, 3) and labels (N * S,) with S = free + near + behind samples.
    """
    n = len(depth)
    d = depth[:, None].astype(np.float64)
    tau = float(opts.softness)
    if tau > 0:  # a band of +-5 tau (at least 5 / 8 cm) around the surface, soft labels
        front, back = max(0.05, 5 * tau), max(0.08, 5 * tau)
        free = rng.uniform(0.0, 1.0, (n, opts.free_samples)) * np.maximum(d - front - 0.05, 0.0) + 0.05
        near = d - rng.uniform(0.0, front, (n, opts.near_samples))
        behind = d + rng.uniform(0.0, back, (n, opts.behind_samples))
        z = np.concatenate([np.minimum(free, d - front), near, behind], 1)
        lab = 1.0 / (1.0 + np.exp(-(z - d) / tau))
    else:
        free = rng.uniform(0.0, 1.0, (n, opts.free_samples)) * np.maximum(d - 0.08, 0.0) + 0.05
        near = d - rng.uniform(0.005, 0.05, (n, opts.near_samples))
        behind = d + rng.uniform(0.005, 0.08, (n, opts.behind_samples))
        z = np.concatenate([np.minimum(free, d - 0.03), near, behind], 1)
        lab = np.concatenate([np.zeros((n, opts.free_samples + opts.near_samples)),
                              np.ones((n, opts.behind_samples))], 1)
    pts = rays_o[:, None, :] + rays_d[:, None, :] * z[..., None]
    return pts.reshape(-1, 3).astype(np.float32), lab.reshape(-1).astype(np.float32)


def scene_samples(preset: str, seed: int, opts: PretrainOptions, rng: np.random.Generator) -> SceneSamples:
    """Build a synthetic scene (no files), render ``opts.views`` GT depth maps along its
    trajectory and draw occupancy samples inside its bound."""
    from ..data.synth import build_scene

    scene = build_scene(preset, seed, frames=300, width=opts.width, height=opts.height)
    cam = scene.camera
    bound = scene_bound(GridConfig(bound=scene.bound))
    times = np.linspace(scene.timestamps[0], scene.timestamps[-1], opts.views)
    u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64), np.arange(cam.height, dtype=np.float64))
    pts_all, lab_all = [], []
    for t in times:
        c2w = np.asarray(scene.pose_at(float(t)), dtype=np.float64)
        _, depth = scene.render(c2w, cam, supersample=1)
        ok = depth.reshape(-1) > 0
        o, d = camera_rays(cam, torch.as_tensor(c2w), torch.as_tensor(u.reshape(-1)),
                           torch.as_tensor(v.reshape(-1)))
        p, lab = occupancy_samples(o.numpy()[ok], d.numpy()[ok], depth.reshape(-1)[ok], opts, rng)
        pts_all.append(p)
        lab_all.append(lab)
    p = torch.as_tensor(np.concatenate(pts_all))
    lab = torch.as_tensor(np.concatenate(lab_all))
    lo, hi = bound[:, 0] + 1e-3, bound[:, 1] - 1e-3
    keep = ((p > lo) & (p < hi)).all(-1)
    return SceneSamples(f"{preset}/seed{seed}", bound, p[keep].contiguous(), lab[keep].contiguous())


def _occupancy(dec: NiceDecoders, grids: list[FeatureGrids], pts: list[torch.Tensor], stage: str
               ) -> torch.Tensor:
    """Raw occupancy (sum N_i,) of points pts[i] (N_i, 3) of scene i, stage 'middle' or 'fine'.
    Features are looked up per scene; the decoders run once on the concatenation."""
    pns = [normalise(p, g.bound) for p, g in zip(pts, grids)]
    p = torch.cat(pts)
    f_mid = torch.cat([trilinear(g.middle, pn) for g, pn in zip(grids, pns)])
    occ = dec.middle(p, f_mid)[:, 0]
    if stage == "fine":
        f_fine = torch.cat([trilinear(g.fine, pn) for g, pn in zip(grids, pns)])
        occ = occ.detach() + dec.fine(p, torch.cat([f_fine, f_mid.detach()], -1))[:, 0]
    return occ


def bce_accuracy(raw: torch.Tensor, labels: torch.Tensor) -> tuple[torch.Tensor, float]:
    """BCE of sigmoid(10 raw) against labels in [0, 1] (mean) and the accuracy of raw > 0
    against labels > 0.5."""
    loss = F.binary_cross_entropy_with_logits(ALPHA_SCALE * raw, labels)
    acc = float(((raw > 0) == (labels > 0.5)).float().mean())
    return loss, acc


def _make_grids(samples: list[SceneSamples], c_dim: int, gen: torch.Generator) -> list[FeatureGrids]:
    gcfg = GridConfig(c_dim=c_dim)
    return [FeatureGrids(gcfg, s.bound, generator=gen) for s in samples]


def train_stage(dec: NiceDecoders, grids: list[FeatureGrids], samples: list[SceneSamples], stage: str,
                iters: int, opts: PretrainOptions, gen: torch.Generator, train_decoder: bool = True,
                progress: Callable[[int, float, float], None] | None = None) -> tuple[float, float]:
    """Optimise one stage; returns the mean loss and accuracy of the last 10 % of iterations."""
    level = "middle" if stage == "middle" else "fine"
    dec_params = list(getattr(dec, level).parameters()) if train_decoder else []
    for p in dec.parameters():
        p.requires_grad_(False)
    for p in dec_params:
        p.requires_grad_(True)
    for g in grids:
        g.middle.requires_grad_(stage == "middle")
        g.fine.requires_grad_(stage == "fine")
        g.color.requires_grad_(False)
    groups = [{"params": [g[level] for g in grids], "lr": opts.lr_grid}]
    if dec_params:
        groups.append({"params": dec_params, "lr": opts.lr_decoder})
    opt = torch.optim.Adam(groups)
    tail = max(1, iters // 10)
    hist: list[tuple[float, float]] = []
    for it in range(iters):
        opt.zero_grad(set_to_none=True)
        idx = [torch.randint(0, len(s.labels), (opts.batch,), generator=gen) for s in samples]
        raw = _occupancy(dec, grids, [s.points[i] for s, i in zip(samples, idx)], stage)
        loss, acc = bce_accuracy(raw, torch.cat([s.labels[i] for s, i in zip(samples, idx)]))
        loss.backward()
        opt.step()
        hist.append((loss.item(), acc))
        if progress is not None:
            progress(it, hist[-1][0], acc)
    last = np.asarray(hist[-tail:]) if hist else np.zeros((1, 2))
    for p in dec.parameters():
        p.requires_grad_(True)
    return float(last[:, 0].mean()), float(last[:, 1].mean())


def pretrain(opts: PretrainOptions, dec_cfg: DecodersConfig, c_dim: int = 32,
             progress: Callable[[str, int, int, float, float], None] | None = None,
             held_out: list[tuple[str, int]] | None = None, fit_iters: int = 300
             ) -> tuple[NiceDecoders, dict]:
    """Run both stages; returns the decoders and a report dict (losses, accuracies, timings and,
    for ``held_out`` (preset, seed) scenes, the accuracy of grids fitted with the decoders frozen
    against randomly initialised decoders)."""
    gen = torch.Generator().manual_seed(opts.seed)
    rng = np.random.default_rng(opts.seed)
    t0 = time.time()
    c0 = time.process_time()
    samples = [scene_samples(p, s, opts, rng) for p in opts.presets for s in opts.seeds]
    t_data = time.time() - t0
    dec = NiceDecoders(dec_cfg, c_dim, generator=gen)
    grids = _make_grids(samples, c_dim, gen)

    def cb(stage, total):
        if progress is None:
            return None
        return lambda it, loss, acc: progress(stage, it, total, loss, acc)

    m_loss, m_acc = train_stage(dec, grids, samples, "middle", opts.iters_middle, opts, gen,
                                progress=cb("middle", opts.iters_middle))
    f_loss, f_acc = train_stage(dec, grids, samples, "fine", opts.iters_fine, opts, gen,
                                progress=cb("fine", opts.iters_fine))
    report = {
        "scenes": [s.name for s in samples],
        "samples": int(sum(len(s.labels) for s in samples)),
        "middle": {"loss": m_loss, "accuracy": m_acc},
        "fine": {"loss": f_loss, "accuracy": f_acc},
        "seconds_data": round(t_data, 1),
        "seconds": round(time.time() - t0, 1),
        "cpu_seconds": round(time.process_time() - c0, 1),
    }
    if held_out:
        report["held_out"] = evaluate_held_out(dec, dec_cfg, c_dim, held_out, opts, fit_iters)
    return dec, report


def evaluate_held_out(dec: NiceDecoders, dec_cfg: DecodersConfig, c_dim: int,
                      scenes: list[tuple[str, int]], opts: PretrainOptions, iters: int = 300) -> dict:
    """Fit fresh grids of unseen scenes with the decoders frozen (what mapping does with
    pretrained decoders) and report the fine-stage accuracy, next to the same fit with randomly
    initialised decoders."""
    rng = np.random.default_rng(opts.seed + 1)
    samples = [scene_samples(p, s, opts, rng) for p, s in scenes]
    out = {}
    for name, d in (("pretrained", dec), ("random", NiceDecoders(dec_cfg, c_dim,
                                                                 generator=torch.Generator().manual_seed(7)))):
        gen = torch.Generator().manual_seed(opts.seed + 2)
        grids = _make_grids(samples, c_dim, gen)
        train_stage(d, grids, samples, "middle", iters, opts, gen, train_decoder=False)
        loss, acc = train_stage(d, grids, samples, "fine", iters // 2, opts, gen, train_decoder=False)
        out[name] = {"loss": loss, "accuracy": acc}
    out["scenes"] = [s.name for s in samples]
    out["iters"] = iters
    return out


def save_weights(dec: NiceDecoders, path: str | Path, meta: dict) -> Path:
    """Write {format, middle, fine, meta} atomically (read by ``load_geometry_weights``)."""
    state = {
        "format": WEIGHTS_FORMAT,
        "middle": {k: v.detach().cpu().clone() for k, v in dec.middle.state_dict().items()},
        "fine": {k: v.detach().cpu().clone() for k, v in dec.fine.state_dict().items()},
        "meta": meta,
    }
    path = Path(path)
    with atomic_path(path) as tmp:
        torch.save(state, tmp)
        tmp.chmod(0o644)  # mkstemp creates 0600; a shipped file must be readable
    return path


def options_dict(opts: PretrainOptions) -> dict:
    return dataclasses.asdict(opts)
