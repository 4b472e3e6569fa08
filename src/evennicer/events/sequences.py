"""Simulating sequences: frame by frame over real frames, or over a synthetic scene's renders at
the frame times and sub-frame times (fixed up-sampling or adaptive bisection); in stream mode
(:class:`~evennicer.events.esim.EventSimulator`) or per pair (:mod:`evennicer.events.pairs`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..config import SimulatorConfig
from ..errors import DataError
from .esim import EventSimulator
from .eventset import Events
from .intensity import esim_py_log_image, log_intensity
from .pairs import esim_py_pair, pair_counts


@dataclass
class IntervalResult:
    """Events and counts of one frame interval (t_{i-1}, t_i]; entry 0 is the first frame."""

    index: int
    events: Events | None  # None in pairs mode
    counts: np.ndarray  # (2, H, W) int32 [neg, pos]
    samples: int  # samples (renders / frames) used for this interval, the end frame included


@dataclass
class SimulationResult:
    events: Events | None
    counts: np.ndarray  # (N, 2, H, W) int32
    timestamps: np.ndarray  # (N,)
    attrs: dict[str, Any] = field(default_factory=dict)


def sampling_attrs(cfg: SimulatorConfig, mode: str, source: str, esim_py: bool = False) -> dict[str, Any]:
    """Attributes that record how a sequence was simulated (stored in the HDF5 files)."""
    if mode == "pairs" and esim_py:
        sampling = ("pairs: each consecutive frame pair on its own, esim_py exactly (uint8 gray "
                    "decoded from the files, shared-buffer refractory quirk, dt = 1/120 s)")
    elif mode == "pairs":
        sampling = "pairs: each consecutive frame pair on its own (authors' ESIM use), closed form"
    elif source == "scene":
        sampling = (f"scene renders, fixed {cfg.upsample} samples per interval" if cfg.upsample > 0
                    else f"scene renders, adaptive: {cfg.adaptive_quantile:g} quantile of |dL| <= "
                         f"{cfg.max_log_step:g} C between samples, at most {cfg.max_samples} per interval")
    else:
        sampling = "frames; log intensity linear in time between frames (no extra samples needed)"
        if cfg.upsample > 0:
            sampling += f"; upsample {cfg.upsample} has no effect here (the same linear model)"
    return {"mode": mode, "sampling": sampling, "source": source, "c_pos": cfg.c_pos,
            "c_neg": cfg.c_neg, "refractory": cfg.refractory, "log_eps": cfg.log_eps,
            "sigma_c": cfg.sigma_c, "c_drift": cfg.c_drift, "shot_noise_rate": cfg.shot_noise_rate,
            "leak_rate": cfg.leak_rate, "seed": cfg.seed}


def iter_frames_events(frame_fn: Callable[[int], np.ndarray], timestamps: np.ndarray,
                       cfg: SimulatorConfig, mode: str = "stream", esim_py: bool = False
                       ) -> Iterator[IntervalResult]:
    """Events of a real RGB sequence: ``frame_fn(i) -> (H, W, 3)`` RGB (uint8 or float), or
    (H, W) gray.

    Stream mode treats log intensity as linear in time between frames, which is the simulator's
    own model, so no sub-frames are needed (an up-sampling factor would give the same events).
    ``esim_py=True`` (pairs mode, uint8 frames): esim_py exactly, i.e. uint8 gray (give the file's
    own gray decode, :func:`~evennicer.data.io.read_gray`, as esim_py reads it; an RGB frame is
    converted with OpenCV's RGB2GRAY) and :func:`esim_py_pair` with its buffer-sharing quirk, at
    dt = 1/120 s as the authors' script.
    Yields one :class:`IntervalResult` per frame (entry 0: zeros)."""
    ts = np.asarray(timestamps, dtype=np.float64)
    if mode == "pairs" and cfg.c_drift != 0:
        raise DataError("simulator.c_drift: a drifting threshold needs --mode stream (pairs mode "
                        "takes each frame pair on its own, at the fixed C)")
    L_prev = None
    sim = None
    for i in range(len(ts)):
        img = frame_fn(i)
        if esim_py and np.asarray(img).dtype == np.uint8:
            L = esim_py_log_image(img, cfg.log_eps, rgb=True)
        else:
            L = log_intensity(img, cfg.log_eps)
        h, w = L.shape
        if i == 0:
            if mode == "stream":
                sim = EventSimulator(cfg, h, w)
                sim.init(L, ts[0])
            L_prev = L
            yield IntervalResult(0, Events.empty(h, w) if mode == "stream" else None,
                                 np.zeros((2, h, w), np.int32), 1)
            continue
        if mode == "pairs" and esim_py:
            c = esim_py_pair(L_prev, L, cfg.c_pos, cfg.c_neg, cfg.refractory, alias=True).counts()
            L_prev = L
            yield IntervalResult(i, None, c, 1)
        elif mode == "pairs":
            c = pair_counts(L_prev, L, cfg.c_pos, cfg.c_neg, is_log=True)
            L_prev = L
            yield IntervalResult(i, None, c, 1)
        else:
            ev = sim.step(L, ts[i])
            yield IntervalResult(i, ev, ev.counts(), 1)


def iter_scene_events(scene: Any, camera: Any, timestamps: np.ndarray, cfg: SimulatorConfig,
                      mode: str = "stream", supersample: int = 1,
                      view: Callable[[float], np.ndarray] | None = None) -> Iterator[IntervalResult]:
    """Events of a synthetic scene (``Scene.render(c2w, camera, supersample=k) -> (rgb, depth)``,
    ``Scene.pose_at(t) -> (4, 4)``), rendered at the frame times and at sub-frame times.

    ``cfg.upsample = K > 0``: K - 1 evenly spaced sub-frames per interval. ``K = 0``: adaptive
    bisection: a span is halved while the ``cfg.adaptive_quantile`` quantile of |dL| between its
    ends exceeds ``cfg.max_log_step * min(C)``, up to ``cfg.max_samples`` samples per interval
    (rounded down to a power of two). A quantile below 1 is needed in practice: at an occlusion
    edge the rendered intensity jumps, so its |dL| never shrinks however fine the sampling; those
    pixels get their events at linearly interpolated times. Pairs mode renders only the frames.
    ``view(t) -> rgb (H, W, 3)``: the image at time t instead of ``scene.render`` at
    ``scene.pose_at(t)`` (an offset, distorted event camera: ``simulate_dataset`` with a rig)."""
    ts = np.asarray(timestamps, dtype=np.float64)

    def rgb_at(t: float) -> np.ndarray:
        if view is not None:
            return view(float(t))
        return scene.render(scene.pose_at(float(t)), camera, supersample=supersample)[0]

    def render_L(t: float) -> np.ndarray:
        return log_intensity(rgb_at(t), cfg.log_eps)

    if mode == "pairs":
        yield from iter_frames_events(lambda i: rgb_at(float(ts[i])), ts, cfg, "pairs")
        return
    thr = cfg.max_log_step * min(cfg.c_pos, cfg.c_neg)
    max_depth = int(np.floor(np.log2(max(1, cfg.max_samples))))
    q = float(cfg.adaptive_quantile)
    L_prev = render_L(ts[0])
    h, w = L_prev.shape
    sim = EventSimulator(cfg, h, w)
    sim.init(L_prev, ts[0])
    yield IntervalResult(0, Events.empty(h, w), np.zeros((2, h, w), np.int32), 1)
    for i in range(1, len(ts)):
        ta, tb = ts[i - 1], ts[i]
        L_end = render_L(tb)
        if cfg.upsample > 0:
            samples = [(ta + (tb - ta) * k / cfg.upsample, None) for k in range(1, cfg.upsample)]
            samples.append((tb, L_end))
        else:
            samples = list(_bisect(render_L, ta, L_prev, tb, L_end, thr, max_depth, q))
        parts = []
        for t, L in samples:
            if L is None:
                L = render_L(t)
            parts.append(sim.step(L, t))
        L_prev = L_end
        ev = Events.concat(parts, h, w)
        yield IntervalResult(i, ev, ev.counts(), len(samples))


def _step_size(La: np.ndarray, Lb: np.ndarray, q: float) -> float:
    d = np.abs(Lb.astype(np.float64) - La).ravel()
    if q >= 1.0:
        return float(d.max())
    k = min(d.size - 1, int(np.ceil(q * d.size)) - 1)
    return float(np.partition(d, max(k, 0))[max(k, 0)])


def _bisect(render_L, ta, La, tb, Lb, thr, depth, q) -> Iterator[tuple[float, np.ndarray]]:
    """Samples in (ta, tb], in time order, until the q-quantile of |dL| <= thr between
    neighbours or ``depth`` halvings are used up."""
    if depth > 0 and thr > 0 and _step_size(La, Lb, q) > thr:
        tm = 0.5 * (ta + tb)
        Lm = render_L(tm)
        yield from _bisect(render_L, ta, La, tm, Lm, thr, depth - 1, q)
        yield from _bisect(render_L, tm, Lm, tb, Lb, thr, depth - 1, q)
    else:
        yield tb, Lb


def simulate_sequence(timestamps: np.ndarray, cfg: SimulatorConfig, *,
                      frame_fn: Callable[[int], np.ndarray] | None = None, scene: Any = None,
                      camera: Any = None, mode: str = "stream", supersample: int = 1) -> SimulationResult:
    """Simulate a whole sequence in memory (for small ones; the CLI streams to disk instead).

    Give ``frame_fn(i) -> RGB`` for a real sequence, or ``scene`` and ``camera`` for a synthetic
    one. Returns all events (stream mode; None in pairs mode), the (N, 2, H, W) int32 event
    images (entry i = events in (t_{i-1}, t_i], entry 0 = zeros) and the sampling attributes."""
    if mode not in ("stream", "pairs"):
        raise ValueError(f"mode must be 'stream' or 'pairs', got {mode!r}")
    if scene is not None:
        it = iter_scene_events(scene, camera, timestamps, cfg, mode, supersample)
        source = "scene"
    elif frame_fn is not None:
        it = iter_frames_events(frame_fn, timestamps, cfg, mode)
        source = "frames"
    else:
        raise ValueError("simulate_sequence: give frame_fn or scene + camera")
    parts, counts, n_samples = [], [], 0
    for r in it:
        counts.append(r.counts)
        n_samples += r.samples
        if r.events is not None:
            parts.append(r.events)
    attrs = sampling_attrs(cfg, mode, source)
    attrs["samples"] = n_samples
    events = Events.concat(parts) if mode == "stream" else None
    return SimulationResult(events, np.stack(counts), np.asarray(timestamps, np.float64), attrs)
