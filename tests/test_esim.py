"""The stream simulator's tie rule (integer levels over each pixel's first value), checked against
a slow reference written here, and the per-pair esim_py mode reading JPEG frames as esim_py does."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from evennicer.config import SimulatorConfig
from evennicer.events.esim import TOLERANCE, EventSimulator
from evennicer.events.eventset import Events
from evennicer.events.intensity import esim_py_log_image, log_intensity

GREY = log_intensity(np.arange(256, dtype=np.uint8).reshape(16, 16)).ravel()  # L of each grey value


def level_offset(up: int, down: int, cp: float, cn: float) -> float:
    """The documented rule: the reference sits at base + this after up / down crossings."""
    return float(up - down) * cp if cp == cn else float(up) * cp - float(down) * cn


def slow_reference(Ls, ts, c_pos, c_neg, refractory):
    """The stream simulator, one pixel and one crossing at a time in plain Python: levels are
    stepped through one by one (no division, no estimate). Ls: (N, H, W) samples; c_pos, c_neg:
    per-pixel (H*W,) thresholds. -> events [(t, pixel, crossing order, p)] in time order
    (ties: pixel order, then crossing order) and the final (up, down) per pixel."""
    Ls = [np.asarray(L, dtype=np.float64).ravel() for L in Ls]
    n = Ls[0].size
    base = Ls[0].copy()
    up, down = [0] * n, [0] * n
    last = [-np.inf] * n
    events = []
    for s in range(1, len(Ls)):
        t0, t1 = float(ts[s - 1]), float(ts[s])
        dt = t1 - t0
        for i in range(n):
            a, b = float(Ls[s - 1][i]), float(Ls[s][i])
            if abs(b - a) <= TOLERANCE:
                continue
            cp, cn = float(c_pos[i]), float(c_neg[i])
            d = b - float(base[i])
            offs = []
            if b > a:
                while level_offset(up[i] + 1, down[i], cp, cn) <= d:
                    up[i] += 1
                    offs.append((level_offset(up[i], down[i], cp, cn), 1))
            else:
                while level_offset(up[i], down[i] + 1, cp, cn) >= d:
                    down[i] += 1
                    offs.append((level_offset(up[i], down[i], cp, cn), -1))
            inv = dt / (b - a)
            for order, (off, p) in enumerate(offs):
                t = t0 + min(max((float(base[i]) + off - a) * inv, 0.0), dt)
                if t - last[i] >= refractory:
                    last[i] = t
                    events.append((t, i, s, order, p))
    events.sort(key=lambda e: (e[0], e[2], e[1], e[3]))
    return events, np.array(up), np.array(down)


def run_sim(Ls, ts, cfg):
    h, w = np.asarray(Ls[0]).shape
    sim = EventSimulator(cfg, h, w)
    sim.init(Ls[0], ts[0])
    parts = [sim.step(L, t) for L, t in zip(Ls[1:], ts[1:])]
    return sim, parts


def grey_walk(rng, n_frames, h, w, values):
    """8-bit frames whose pixels hop among a few grey values: many exact returns to a pixel's
    first value (ties on level 0) and to other visited values."""
    g = rng.choice(values, size=(n_frames, h, w))
    return [log_intensity(f.astype(np.uint8)) for f in g]


# --------------------------------------------------------------------------- the tie rule


def test_returns_to_the_first_value_land_on_level_zero_for_every_grey_value():
    """Each of the 256 grey values walks up and down between half levels and comes back exactly
    to itself four times, by different paths: every return reaches level 0, so each step gives
    the same events for every grey value, and the reference ends on the base bit for bit."""
    c = 0.1
    L0 = GREY.reshape(16, 16).astype(np.float64)
    walk = [0, 1.5, 3.5, 2.5, 0, 2.5, 4.5, 0.5, 0, -1.5, -3.5, 0, 5.5, 0]  # in units of C
    want = [1, 2, 0, -3, 2, 2, -3, -1, -1, -2, 3, 5, -5]  # net events per step
    seq = [L0 if v == 0 else L0 + v * c for v in walk]
    sim, parts = run_sim(seq, np.arange(len(seq)) / 30.0, SimulatorConfig(c_pos=c, c_neg=c))
    for j, ev in enumerate(parts):
        cnt = ev.counts()
        pol = 1 if want[j] > 0 else 0
        np.testing.assert_array_equal(cnt[pol], abs(want[j]), err_msg=f"step {j + 1}")
        np.testing.assert_array_equal(cnt[1 - pol], 0, err_msg=f"step {j + 1}")
    np.testing.assert_array_equal(sim.ref, L0.ravel())
    np.testing.assert_array_equal(sim.n_up - sim.n_down, 0)
    # the last event of each return to the first value sits exactly at the interval's end
    end = parts[-1]
    assert np.sum(end.t == 13 / 30.0) == 256


def test_samples_exactly_on_levels_reach_them():
    """With C = 1/8 and L on a 1/64 grid all arithmetic is exact: every sample on a level
    reaches it, rising or falling (inclusive on both sides, as esim.cpp's ``cross <= L``)."""
    c = 0.125
    base = 0.25
    levels = [0, 3, 1, 3, 3.5, 0, -2, 1, 0]  # in units of C above the base
    seq = [np.full((1, 1), base + v * c) for v in levels]
    sim, parts = run_sim(seq, np.arange(len(seq), dtype=np.float64),
                         SimulatorConfig(c_pos=c, c_neg=c, refractory=0.0))
    got = [int(e.counts()[1].sum()) - int(e.counts()[0].sum()) for e in parts]
    assert got == [3, -2, 2, 0, -3, -2, 3, -1]
    np.testing.assert_allclose(parts[0].t, [1 / 3, 2 / 3, 1.0], rtol=0, atol=1e-15)


def test_asymmetric_thresholds_return_to_the_base():
    """C+ = 0.2, C- = 0.1: two rises of one level each, then a fall of four levels lands exactly
    on the base (offset 2 * 0.2 - 4 * 0.1 = 0 in float64 too)."""
    base = float(GREY[77])
    seq = [np.full((1, 1), v) for v in (base, base + 0.25, base + 0.45, base)]
    sim, parts = run_sim(seq, np.arange(4) / 30.0, SimulatorConfig(c_pos=0.2, c_neg=0.1))
    assert [len(e) for e in parts] == [1, 1, 4]
    assert (int(sim.n_up[0]), int(sim.n_down[0])) == (2, 4)
    assert sim.ref[0] == base


@pytest.mark.parametrize("cfg", [SimulatorConfig(), SimulatorConfig(c_pos=0.15, c_neg=0.07),
                                 SimulatorConfig(sigma_c=0.02, seed=3)],
                         ids=["symmetric", "asymmetric", "mismatch"])
def test_events_equal_the_slow_reference(cfg):
    """8-bit frames with many ties (a few grey values, revisited): the same events as the slow
    reference, in the same order, with the same times; the refractory period binds (short
    intervals)."""
    rng = np.random.default_rng(11)
    Ls = grey_walk(rng, 30, 7, 9, np.array([3, 20, 21, 60, 140, 141, 255]))
    ts = np.cumsum(np.r_[0.0, rng.uniform(2e-4, 5e-3, len(Ls) - 1)])
    sim, parts = run_sim(Ls, ts, cfg)
    ref, up, down = slow_reference(Ls, ts, sim.c_pos, sim.c_neg, cfg.refractory)
    got_t = np.concatenate([e.t for e in parts])
    got_i = np.concatenate([e.y.astype(np.int64) * 9 + e.x for e in parts])
    got_p = np.concatenate([e.p for e in parts])
    assert len(ref) == len(got_t) > 500
    np.testing.assert_array_equal(got_i, [e[1] for e in ref])
    np.testing.assert_array_equal(got_p, [e[4] for e in ref])
    np.testing.assert_allclose(got_t, [e[0] for e in ref], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(sim.n_up, up)
    np.testing.assert_array_equal(sim.n_down, down)
    crossings = int(up.sum() + down.sum())
    assert len(ref) < crossings  # some were inside the refractory period


def test_result_does_not_depend_on_how_the_sequence_is_cut():
    """The same piecewise-linear L, sampled at the frames only or with each interval cut into
    2, 3 or 7 pieces at points on the line: the same events per pixel and polarity and the
    same final levels (no running sum to round differently), times equal to rounding."""
    rng = np.random.default_rng(5)
    Ls = [L.astype(np.float64) for L in grey_walk(rng, 25, 6, 8, np.array([5, 40, 41, 90, 200]))]
    ts = np.arange(len(Ls)) / 30.0
    cfg = SimulatorConfig(refractory=0.0)

    def cut(pieces):
        seq, tt = [Ls[0]], [ts[0]]
        for i in range(1, len(Ls)):
            for q in range(1, pieces + 1):
                f = q / pieces
                seq.append(Ls[i] if q == pieces else Ls[i - 1] + f * (Ls[i] - Ls[i - 1]))
                tt.append(ts[i] if q == pieces else ts[i - 1] + f * (ts[i] - ts[i - 1]))
        return seq, np.array(tt)

    results = []
    for pieces in (1, 2, 3, 7):
        sim, parts = run_sim(*cut(pieces), cfg)
        ev = [e for e in parts if len(e)]
        allev = Events.concat(ev)
        order = np.lexsort((allev.t, allev.p, allev.x, allev.y))
        results.append((sim.n_up.copy(), sim.n_down.copy(), allev.counts(6, 8),
                        allev.take(order)))
    n_up, n_down, counts, ev1 = results[0]
    assert counts.sum() > 300
    for u, d, c, ev in results[1:]:
        np.testing.assert_array_equal(c, counts)
        np.testing.assert_array_equal(ev.x, ev1.x)
        np.testing.assert_array_equal(ev.p, ev1.p)
        np.testing.assert_allclose(ev.t, ev1.t, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(u, n_up)
        np.testing.assert_array_equal(d, n_down)


def test_events_sorted_and_stable_on_equal_times():
    """Many pixels with the same crossing times: sorted by time, equal times in pixel order."""
    L0 = np.zeros((40, 50))
    L1 = np.tile(np.array([0.25, -0.25, 0.35, 0.0, 0.15]), (40, 10))
    sim = EventSimulator(SimulatorConfig(refractory=0.0), 40, 50)
    sim.init(L0, 0.0)
    ev = sim.step(L1, 1.0)
    assert len(ev) == 40 * 10 * (2 + 2 + 3 + 1)
    key = np.lexsort((ev.y.astype(np.int64) * 50 + ev.x, ev.t))
    np.testing.assert_array_equal(key, np.arange(len(ev)))


def test_log_intensity_of_uint8_gray_is_a_table_of_the_same_values():
    g = np.random.default_rng(0).integers(0, 256, (37, 41), dtype=np.uint8)
    want = np.log(g.astype(np.float32) * np.float32(1.0 / 255.0) + np.float32(1e-3))
    got = log_intensity(g)
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(log_intensity(g, 0.01),
                                  np.log(g.astype(np.float32) * np.float32(1.0 / 255.0) + np.float32(0.01)))


# --------------------------------------------------------------------------- esim_py's frame reading


def test_pairs_esim_py_reads_jpeg_frames_as_grayscale_like_esim_py(tmp_path):
    """esim_py decodes each file with cv2.IMREAD_GRAYSCALE: for a JPEG, libjpeg's own luma (the
    Y channel), which differs from the gray of the decoded colour image where colours clip."""
    from PIL import Image

    from evennicer.events import simulate_dataset
    from evennicer.events.event_images_h5 import EventImages
    from evennicer.events.pairs import esim_py_pair

    rng = np.random.default_rng(2)
    res = tmp_path / "seq" / "results"
    res.mkdir(parents=True)
    h, w, n = 40, 56, 3
    tex = rng.integers(0, 256, (h, w + 8, 3)).astype(np.uint8)  # saturated colour noise
    files = []
    for i in range(n):
        f = res / f"frame{i:06d}.jpg"
        cv2.imwrite(str(f), np.ascontiguousarray(tex[:, 3 * i:3 * i + w]), [cv2.IMWRITE_JPEG_QUALITY, 95])
        cv2.imwrite(str(res / f"depth{i:06d}.png"), np.full((h, w), 6553, np.uint16))
        files.append(f)
    np.savetxt(tmp_path / "seq" / "traj.txt", np.tile(np.eye(4).ravel(), (n, 1)))

    out = simulate_dataset(tmp_path / "seq", SimulatorConfig(), out=tmp_path / "ev", mode="pairs",
                           esim_py=True, progress=False)
    assert out.frames == n
    imgs = EventImages(tmp_path / "ev" / "event_images.h5")
    assert "decoded from the files" in imgs.attrs["sampling"]
    gray = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files]
    for f, g in zip(files, gray):  # an independent decoder of the Y channel: PIL's draft mode 'L'
        im = Image.open(f)
        im.draft("L", im.size)
        np.testing.assert_array_equal(np.asarray(im), g)
    colour = [cv2.cvtColor(cv2.imread(str(f), cv2.IMREAD_COLOR), cv2.COLOR_BGR2GRAY) for f in files]
    assert any(np.any(g != c) for g, c in zip(gray, colour))
    differs = False
    for i in range(1, n):
        want = esim_py_pair(esim_py_log_image(gray[i - 1]), esim_py_log_image(gray[i])).counts()
        np.testing.assert_array_equal(imgs[i], want)
        old = esim_py_pair(esim_py_log_image(colour[i - 1]), esim_py_log_image(colour[i])).counts()
        differs |= bool(np.any(old != want))
    assert differs  # the gray of the decoded colour image would have given other counts
