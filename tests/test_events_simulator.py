"""ESIM simulator: stream mode with exact expected events, the per-pair mode against a literal
port of esim.cpp, and the optional noise models."""

from __future__ import annotations

import numpy as np
import pytest

from evennicer.config import SimulatorConfig
from evennicer.events.esim import EventSimulator
from evennicer.events.intensity import log_intensity
from evennicer.events.pairs import esim_py_pair, pair_counts
from evennicer.events.sequences import iter_scene_events, simulate_sequence


def one_pixel(values, times, **kw):
    """Run a 1x1 simulator over L values at times; return the list of per-step Events."""
    sim = EventSimulator(SimulatorConfig(**kw), 1, 1)
    sim.init(np.array([[values[0]]], dtype=np.float64), times[0])
    return [sim.step(np.array([[v]], dtype=np.float64), t) for v, t in zip(values[1:], times[1:])]


def test_rise_of_3_5_c_gives_3_positive_events_at_interpolated_times():
    t0, t1, c = 2.0, 2.5, 0.1
    (ev,) = one_pixel([0.0, 3.5 * c], [t0, t1])
    assert len(ev) == 3
    assert np.all(ev.p == 1)
    expected = t0 + (t1 - t0) * np.array([1, 2, 3]) / 3.5
    np.testing.assert_allclose(ev.t, expected, rtol=0, atol=1e-12)


def test_fall_gives_negative_events():
    (ev,) = one_pixel([0.5, 0.5 - 0.25], [0.0, 1.0])
    assert np.all(ev.p == -1) and len(ev) == 2
    np.testing.assert_allclose(ev.t, [0.1 / 0.25, 0.2 / 0.25], atol=1e-12)


def test_rise_then_fall_over_two_intervals_gives_both_polarities():
    e1, e2 = one_pixel([0.0, 0.35, 0.05], [0.0, 1.0, 2.0])
    assert list(e1.p) == [1, 1, 1]
    # the reference sits at 0.3 after the rise; the fall crosses 0.2 and 0.1 (not 0.0 < 0.05)
    assert list(e2.p) == [-1, -1]
    np.testing.assert_allclose(e2.t, 1.0 + (0.35 - np.array([0.2, 0.1])) / 0.30, atol=1e-12)


def test_refractory_drops_the_right_events_and_the_reference_still_moves():
    s = 0.6e-4  # crossing spacing: 4 crossings of a 4.5 C rise over 4.5 * s seconds
    e1, e2 = one_pixel([0.0, 0.45, 0.55], [0.0, 4.5 * s, 1.0], refractory=1e-4)
    # crossings at 1s, 2s, 3s, 4s: keep 1s, drop 2s (0.6e-4 < 1e-4), keep 3s, drop 4s
    np.testing.assert_allclose(e1.t, [1 * s, 3 * s], atol=1e-15)
    # the reference moved to 0.4 despite the dropped event, so the next crossing is 0.5
    assert len(e2) == 1 and e2.p[0] == 1
    np.testing.assert_allclose(e2.t, 4.5 * s + (1.0 - 4.5 * s) * (0.5 - 0.45) / 0.10, atol=1e-12)


def test_refractory_zero_keeps_everything():
    (ev,) = one_pixel([0.0, 0.45], [0.0, 4.5e-6], refractory=0.0)
    assert len(ev) == 4


def test_asymmetric_thresholds():
    e1, e2 = one_pixel([0.0, 0.5, 0.24], [0.0, 1.0, 2.0], c_pos=0.2, c_neg=0.05)
    np.testing.assert_allclose(e1.t, [0.2 / 0.5, 0.4 / 0.5], atol=1e-12)
    assert list(e2.p) == [-1, -1, -1]  # reference 0.4 -> 0.35, 0.30, 0.25 (>= 0.24)
    np.testing.assert_allclose(e2.t, 1.0 + (0.5 - np.array([0.35, 0.30, 0.25])) / 0.26, atol=1e-12)


def test_first_frame_emits_nothing_and_static_frames_neither():
    rng = np.random.default_rng(1)
    L = rng.normal(size=(6, 5))
    sim = EventSimulator(SimulatorConfig(), 6, 5)
    assert sim.init(L, 0.0) is None
    assert len(sim.step(L, 0.1)) == 0
    ev = sim.step(L + 0.15, 0.2)
    assert len(ev) == 30 and np.all(ev.p == 1)


def test_step_output_sorted_and_counts_match_crossings():
    rng = np.random.default_rng(2)
    L0 = rng.normal(size=(12, 9))
    L1 = L0 + rng.normal(scale=0.6, size=L0.shape)
    sim = EventSimulator(SimulatorConfig(refractory=0.0), 12, 9)
    sim.init(L0, 0.0)
    ev = sim.step(L1, 1.0)
    assert np.all(np.diff(ev.t) >= 0)
    d = L1 - L0
    c = ev.counts()
    np.testing.assert_array_equal(c[1], np.floor(np.maximum(d, 0) / 0.1))
    np.testing.assert_array_equal(c[0], np.floor(np.maximum(-d, 0) / 0.1))


def test_time_must_increase():
    sim = EventSimulator(SimulatorConfig(), 2, 2)
    sim.init(np.zeros((2, 2)), 1.0)
    with pytest.raises(Exception, match="increase"):
        sim.step(np.zeros((2, 2)), 1.0)


def test_log_intensity_weights_and_uint8():
    rgb = np.array([[[255, 0, 0], [0, 255, 0], [0, 0, 255], [10, 20, 30]]], dtype=np.uint8)
    L = log_intensity(rgb)
    assert L.dtype == np.float32
    g = (0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]) / 255.0
    np.testing.assert_allclose(L, np.log(g + 1e-3), rtol=1e-5)
    np.testing.assert_allclose(log_intensity(rgb / 255.0), L, rtol=1e-5)


# --------------------------------------------------------------------------- per-pair mode


def esim_cpp_port(L0, L1, c_pos, c_neg, refractory, t0, t1, alias):
    """A literal (slow) Python port of esim_py's imageCallback after init, in float32."""
    f = np.float32
    last_img = L0.astype(np.float32).copy()
    ref = last_img if alias else last_img.copy()  # init: ref_values_ = img (shared buffer)
    last_ts = np.zeros(L0.shape)
    out = []
    for y in range(L0.shape[0]):
        for x in range(L0.shape[1]):
            itdt = f(L1[y, x])
            if abs(float(f(last_img[y, x] - itdt))) > 1e-6:
                pol = f(1.0) if itdt >= last_img[y, x] else f(-1.0)
                C = f(c_pos) if pol > 0 else f(c_neg)
                cross = f(ref[y, x])
                while True:
                    cross = f(cross + pol * C)
                    it = last_img[y, x]
                    if (pol > 0 and it < cross <= itdt) or (pol < 0 and itdt <= cross < it):
                        edt = float(f(cross - it)) * (t1 - t0) / float(f(itdt - it))
                        t = t0 + edt
                        if last_ts[y, x] == 0 or t - last_ts[y, x] >= refractory:
                            out.append((x, y, t, int(pol)))
                            last_ts[y, x] = t
                        ref[y, x] = cross
                    else:
                        break
    return out


def _counts(events, h, w):
    c = np.zeros((2, h, w), np.int32)
    for x, y, _, p in events:
        c[int(p > 0), y, x] += 1
    return c


def test_pair_counts_equal_port_of_esim_cpp_and_closed_form():
    rng = np.random.default_rng(3)
    a = rng.integers(0, 256, (10, 12, 3), dtype=np.uint8)
    b = rng.integers(0, 256, (10, 12, 3), dtype=np.uint8)
    L0, L1 = log_intensity(a), log_intensity(b)
    port = _counts(esim_cpp_port(L0, L1, 0.1, 0.1, 1e-4, 0.0, 1 / 120, alias=False), 10, 12)
    got = pair_counts(a, b)
    np.testing.assert_array_equal(got, port)
    d = L1.astype(np.float64) - L0
    closed = np.stack([np.floor(np.maximum(-d, 0) / 0.1), np.floor(np.maximum(d, 0) / 0.1)])
    # the float32 running sum may differ from the closed form by one, only near integer dL/C
    diff = got - closed
    assert np.abs(diff).max() <= 1
    near = np.abs(np.abs(d) / 0.1 - np.round(np.abs(d) / 0.1)) < 1e-4
    assert np.all((diff == 0) | near[None])
    assert got.sum() > 100 and (got[0] > 0).any() and (got[1] > 0).any()
    # one polarity per pixel per pair
    assert not np.any((got[0] > 0) & (got[1] > 0))
    np.testing.assert_array_equal(pair_counts(a, b, exact=False), closed.astype(np.int32))


def test_pair_counts_asymmetric_thresholds():
    a = np.full((1, 2), 0.5, np.float32)
    b = np.array([[0.5 + 0.55, 0.5 - 0.55]], np.float32)
    c = pair_counts(a, b, c_pos=0.2, c_neg=0.1, is_log=True)
    assert c[1, 0, 0] == 2 and c[0, 0, 0] == 0
    assert c[0, 0, 1] == 5 and c[1, 0, 1] == 0


def test_esim_py_pair_matches_port_with_and_without_buffer_sharing():
    rng = np.random.default_rng(4)
    L0 = log_intensity(rng.integers(0, 256, (8, 9, 3), dtype=np.uint8))
    L1 = log_intensity(rng.integers(0, 256, (8, 9, 3), dtype=np.uint8))
    for alias in (False, True):
        ref = sorted(esim_cpp_port(L0, L1, 0.1, 0.1, 1e-4, 0.0, 1 / 120, alias))
        ev = esim_py_pair(L0, L1, alias=alias)
        got = sorted(zip(ev.x.tolist(), ev.y.tolist(), ev.t.tolist(), ev.p.tolist()))
        assert len(got) == len(ref)
        for g, r in zip(got, ref):
            assert g[:2] == r[:2] and g[3] == r[3] and abs(g[2] - r[2]) < 1e-12
    # without the quirk the refractory never binds: every crossing is kept
    assert len(esim_py_pair(L0, L1, alias=False)) == pair_counts(L0, L1, is_log=True).sum()


def test_buffer_sharing_quirk_drops_events_on_large_changes():
    # |dL| = 2.0 -> 20 crossings; with the shared buffer the k-th lands at C*dt / (dL - (k-1) C)
    L0 = np.zeros((1, 1), np.float32)
    L1 = np.full((1, 1), 2.0, np.float32)
    dt, C, refr = 1 / 120, 0.1, 1e-4
    levels, c = [], np.float32(0.0)
    while True:  # esim.cpp's float32 running sum of crossing levels
        c = np.float32(c + np.float32(C))
        if c > np.float32(2.0):
            break
        levels.append(c)
    prev = [np.float32(0.0)] + levels[:-1]
    times = [float(np.float32(lv - pv)) * dt / float(np.float32(np.float32(2.0) - pv))
             for lv, pv in zip(levels, prev)]
    kept, last = [], None
    for t in times:
        if last is None or t - last >= refr:
            kept.append(t)
            last = t
    ev = esim_py_pair(L0, L1, alias=True)
    assert len(kept) < len(levels) - 3
    np.testing.assert_allclose(ev.t, kept, rtol=1e-9)
    assert len(esim_py_pair(L0, L1, alias=False)) == len(levels) >= 19


# --------------------------------------------------------------------------- options


def test_threshold_mismatch_is_seeded_and_varies_per_pixel():
    cfg = SimulatorConfig(sigma_c=0.02, seed=7)
    a, b = EventSimulator(cfg, 4, 4), EventSimulator(cfg, 4, 4)
    np.testing.assert_array_equal(a.c_pos, b.c_pos)
    assert a.c_pos.std() > 0
    c = EventSimulator(SimulatorConfig(sigma_c=0.02, seed=8), 4, 4)
    assert not np.array_equal(a.c_pos, c.c_pos)


def test_shot_noise_rate():
    cfg = SimulatorConfig(shot_noise_rate=2.0, seed=1)
    sim = EventSimulator(cfg, 20, 25)
    L = np.zeros((20, 25))
    sim.init(L, 0.0)
    n = sum(len(sim.step(L, 0.5 * k)) for k in range(1, 21))  # 10 s
    expect = 2.0 * 500 * 10
    assert abs(n - expect) < 5 * np.sqrt(expect)


def test_leak_events_on_a_static_scene():
    cfg = SimulatorConfig(leak_rate=0.5, seed=2)
    sim = EventSimulator(cfg, 10, 10)
    L = np.zeros((10, 10))
    sim.init(L, 0.0)
    evs = [sim.step(L, 1.0 * k) for k in range(1, 11)]  # 10 s -> 5 leak events per pixel
    p = np.concatenate([e.p for e in evs])
    assert np.all(p == 1)
    per_px = sum(e.counts()[1] for e in evs)
    assert per_px.min() >= 4 and per_px.max() <= 5


def test_drifting_threshold_fires_what_the_drifted_c_predicts():
    """A log ramp of 2 per second over 1 s in 1000 steps fires 20 events at C = 0.1. With
    C(t) = 0.1 (1 + d t) it fires the integral of 2 / C(t): 40 ln 1.5 = 16.2 at d = 0.5 and
    20 / 0.3 ln(1 / 0.7) = 23.8 at d = -0.3. The re-basing before each step keeps the reference
    level: the ramp back down over the next second (C from 0.15 to 0.2) fires 40 ln(4 / 3) =
    11.5 negative events."""
    def ramp_events(drift, up_then_down=False):
        sim = EventSimulator(SimulatorConfig(c_drift=drift, refractory=0.0), 1, 1)
        sim.init(np.zeros((1, 1)), 0.0)
        ts = np.linspace(0.0, 1.0, 1001)[1:]
        evs = [sim.step(np.full((1, 1), 2.0 * t), t) for t in ts]
        if up_then_down:
            evs += [sim.step(np.full((1, 1), 2.0 * (2.0 - t)), t) for t in 1.0 + ts]
        return np.concatenate([e.p for e in evs])

    assert len(ramp_events(0.0)) == 20
    assert abs(len(ramp_events(0.5)) - 40 * np.log(1.5)) <= 1
    assert abs(len(ramp_events(-0.3)) - 20 / 0.3 * np.log(1 / 0.7)) <= 1
    p = ramp_events(0.5, up_then_down=True)
    n_up, n_down = int((p == 1).sum()), int((p == -1).sum())
    assert abs(n_down - 40 * np.log(4 / 3)) <= 1
    assert abs(n_up - 40 * np.log(1.5)) <= 1


def test_drifting_threshold_is_refused_in_pairs_mode():
    from evennicer.errors import DataError
    from evennicer.events.sequences import iter_frames_events

    frames = [np.full((2, 2, 3), v, np.float32) for v in (0.2, 0.5)]
    with pytest.raises(DataError, match="c_drift"):
        list(iter_frames_events(lambda i: frames[i], np.array([0.0, 0.1]),
                                SimulatorConfig(c_drift=0.1), mode="pairs"))


# --------------------------------------------------------------------------- sequences


class StubScene:
    """A 1D sinusoid moving right at ``speed`` pixels per second."""

    def __init__(self, speed=20.0):
        self.speed = speed
        self.renders = []

    def pose_at(self, t):
        T = np.eye(4)
        T[0, 3] = self.speed * t
        return T

    def render(self, c2w, camera, supersample=1):
        h, w = camera
        u = np.arange(w)[None, :] - c2w[0, 3]
        g = 0.5 + 0.4 * np.sin(u / 3.0)
        rgb = np.repeat(np.repeat(g, h, 0)[..., None], 3, -1).astype(np.float32)
        self.renders.append((c2w[0, 3] / self.speed, log_intensity(rgb)))
        return rgb, np.ones((h, w), np.float32)


def test_adaptive_sampling_bounds_the_log_step():
    scene = StubScene()
    cfg = SimulatorConfig(max_log_step=0.5, refractory=0.0, adaptive_quantile=1.0, max_samples=1024)
    ts = np.arange(4) / 10.0
    res = list(iter_scene_events(scene, (6, 16), ts, cfg))
    assert res[0].counts.sum() == 0 and len(res) == 4
    assert sum(r.samples for r in res[1:]) > 3  # sub-frames were rendered
    samples = sorted(scene.renders, key=lambda r: r[0])
    steps = [np.abs(b[1].astype(np.float64) - a[1]).max() for a, b in zip(samples, samples[1:])]
    assert max(steps) <= 0.05 + 1e-6
    fine = list(iter_scene_events(StubScene(), (6, 16), ts, SimulatorConfig(upsample=64, refractory=0.0)))
    for a, b in zip(res[1:], fine[1:]):
        # the adaptive result is close to a dense fixed up-sampling of the same motion
        assert abs(int(a.counts.sum()) - int(b.counts.sum())) <= 0.1 * b.counts.sum() + 5


def test_adaptive_sampling_caps_samples_at_discontinuities():
    class Step(StubScene):  # an edge that jumps across pixels: |dL| never shrinks
        def render(self, c2w, camera, supersample=1):
            h, w = camera
            g = np.where(np.arange(w)[None, :] < c2w[0, 3], 0.9, 0.1) * np.ones((h, 1))
            return np.repeat(g[..., None], 3, -1).astype(np.float32), np.ones((h, w), np.float32)

    ts = np.array([0.0, 0.5])
    res = list(iter_scene_events(Step(speed=8.0), (2, 8), ts,
                                 SimulatorConfig(adaptive_quantile=1.0, max_samples=8)))
    assert res[1].samples == 8
    # with the quantile, the few edge pixels (1 of 8 columns per sample) do not force splits
    res = list(iter_scene_events(Step(speed=8.0), (2, 8), ts,
                                 SimulatorConfig(adaptive_quantile=0.5, max_samples=8)))
    assert res[1].samples == 1


def test_fixed_upsampling_renders_k_samples_per_interval():
    scene = StubScene()
    res = list(iter_scene_events(scene, (4, 8), np.arange(3) / 10.0, SimulatorConfig(upsample=5)))
    assert [r.samples for r in res] == [1, 5, 5]
    assert len(scene.renders) == 1 + 2 * 5


def test_simulate_sequence_frames_stream_and_pairs():
    rng = np.random.default_rng(5)
    frames = [rng.integers(0, 256, (6, 7, 3), dtype=np.uint8) for _ in range(4)]
    ts = np.arange(4) / 30.0
    s = simulate_sequence(ts, SimulatorConfig(refractory=0.0), frame_fn=frames.__getitem__)
    assert s.counts.shape == (4, 2, 6, 7) and s.counts.dtype == np.int32
    assert s.counts[0].sum() == 0
    assert s.counts.sum() == len(s.events)
    p = simulate_sequence(ts, SimulatorConfig(), frame_fn=frames.__getitem__, mode="pairs")
    assert p.events is None
    for i in range(1, 4):
        np.testing.assert_array_equal(p.counts[i], pair_counts(frames[i - 1], frames[i]))
    assert "linear" in s.attrs["sampling"] and p.attrs["mode"] == "pairs"
