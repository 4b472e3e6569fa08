"""Pure pieces of the EvenNICER event loss: the window, the presets, the kernel schedule."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from evennicer.config import EventsConfig, load_config
from evennicer.errors import ConfigError
from evennicer.slam import event_loss as el


def preset(name: str, **keys) -> el.EventSettings:
    """The settings of the bundled preset ``events/NAME.yaml`` with ``keys`` replaced."""
    return el.event_settings(dataclasses.replace(load_config(f"events/{name}").events, **keys))


# ----------------------------------------------------------------------------- window


def test_reference_frame_and_window_tau5_frames_1_to_10():
    expect_ref = {1: 0, 2: 0, 3: 0, 4: 0, 5: 0, 6: 5, 7: 5, 8: 5, 9: 5, 10: 5}
    for t, r in expect_ref.items():
        assert el.reference_index(t, 5) == r
        assert list(el.accumulation_window(t, 5)) == list(range(r + 1, t + 1))
        assert t - 5 <= r <= t - 1
    assert el.reference_index(11, 5) == 10
    with pytest.raises(ValueError):
        el.reference_index(0, 5)


def test_event_window_matches_sum_and_reference_over_frames():
    """Replays the original's state machine (add before tracking, reset after RGB-D frames)."""
    rng = np.random.default_rng(0)
    tau = 5
    ev = [np.zeros((2, 4, 6), np.int32)] + [rng.integers(0, 200, (2, 4, 6)).astype(np.int32)
                                            for _ in range(12)]
    rgb = [np.full((4, 6, 3), k / 20, np.float32) for k in range(13)]
    w = el.EventWindow(tau)
    w.add(0, None)
    w.end_frame(0, rgb[0])
    peak = 0
    for t in range(1, 13):
        w.add(t, ev[t])
        r = el.reference_index(t, tau)
        assert w.ref_index == r
        assert w.ref_rgb is rgb[r]
        want = sum(ev[k] for k in el.accumulation_window(t, tau))
        assert w.acc.dtype == np.int32
        np.testing.assert_array_equal(w.acc, want)
        peak = max(peak, int(w.acc.max()))
        w.end_frame(t, rgb[t] if t % tau == 0 else None)
    # the windows went past uint8's 255 (the original's type), and int32 held them exactly
    assert peak > 255


# ----------------------------------------------------------------------------- presets


def test_presets_and_a_childs_keys_win(tmp_path):
    f = preset("faithful")
    assert (f.unblurred_weight, f.downsample, f.quantize_target, f.render_depth) == \
        (1.0, "nearest", True, "gt")
    assert (f.select_by, f.best_pose, f.kernel_sizes) == ("event", "post_step", (9,))
    p = preset("paper")
    assert (p.unblurred_weight, p.downsample, p.quantize_target) == (0.0, "area", False)
    assert p.render_depth != "gt" and p.select_by == "total"
    d = preset("default")
    assert d.render_depth != "gt" and d.downsample == "area"
    assert (d.loss, d.reference) == ("sparse", "render") and p.loss == f.loss == "dense"
    # the schema's defaults are the default preset
    assert d == el.event_settings(EventsConfig())
    # a file inheriting the preset overrides it key by key
    (tmp_path / "mine.yaml").write_text("inherit_from: events/faithful.yaml\nevents:\n"
                                        "  unblurred_weight: 0.5\n  render_depth: initial\n"
                                        "  kernel_sizes: [15, 5]\n")
    g = el.event_settings(load_config(tmp_path / "mine.yaml").events)
    assert (g.unblurred_weight, g.render_depth, g.kernel_sizes, g.kernel_weights) == \
        (0.5, "initial", (15, 5), (1.0, 1.0))
    assert dataclasses.replace(g, unblurred_weight=1.0, render_depth="gt", kernel_sizes=(9,),
                               kernel_weights=(1.0,)) == f
    with pytest.raises(ConfigError):
        el.event_settings(EventsConfig(kernel_sizes=[9, 5], kernel_weights=[1.0]))
    with pytest.raises(ValueError):
        el.event_settings(EventsConfig(kernel_sizes=[8]))


def test_default_sigma_is_torchvision_formula():
    from evennicer.events.images import default_sigma

    assert default_sigma(9) == pytest.approx(1.7)
    assert default_sigma(15) == pytest.approx(2.6)
    assert default_sigma(5) == pytest.approx(1.1)


def test_kernel_schedule_coarse_to_fine_and_sum():
    s = el.event_settings(EventsConfig(kernel_sizes=[15, 9, 5], kernel_schedule="coarse_to_fine"))
    got = [el.kernel_plan(s, i, 10)[0][0] for i in range(10)]
    assert got == [15] * 4 + [9] * 3 + [5] * 3
    assert el.kernel_plan(s, 10, 10) == [(5, 1.0)]  # the post-step evaluation
    assert el.selection_plan(s) == [(5, 1.0)]
    got20 = [el.kernel_plan(s, i, 20)[0][0] for i in range(20)]
    assert got20 == [15] * 7 + [9] * 7 + [5] * 6
    s2 = el.event_settings(EventsConfig(kernel_sizes=[15, 9], kernel_weights=[0.5, 2.0],
                                        kernel_schedule="sum"))
    assert el.kernel_plan(s2, 3, 10) == [(15, 0.5), (9, 2.0)] == el.selection_plan(s2)


# ----------------------------------------------------------------------------- the loss value


def _np_blur(x: np.ndarray, k: int, sigma: float) -> np.ndarray:
    """Independent reference: separable Gaussian (torchvision's kernel), reflect padding."""
    half = (k - 1) / 2
    g = np.exp(-0.5 * (np.linspace(-half, half, k) / sigma) ** 2)
    g /= g.sum()
    p = k // 2
    out = np.empty_like(x, dtype=np.float64)
    for c in range(x.shape[0]):
        a = np.pad(x[c].astype(np.float64), p, mode="reflect")
        rows = np.stack([np.convolve(r, g, mode="valid") for r in a])
        out[c] = np.stack([np.convolve(col, g, mode="valid") for col in rows.T]).T
    return out


def _hand_example():
    tgt = np.zeros((2, 12, 14), np.float32)
    tgt[1, 3, 4] = 1          # an isolated positive event
    tgt[0, 8, 2:12] = 3       # a one-pixel line of 3 negative events
    tgt[1, 6, 10] = 40        # a strong blob
    pred = np.zeros_like(tgt)
    pred[1, 3, 5] = 0.7
    pred[0, 8, 3:11] = 2.0
    pred[1, 6, 9] = 30.0
    return tgt, pred


def test_faithful_loss_value_with_uint8_rounding_and_unblurred_term():
    tgt, pred = _hand_example()
    s = preset("faithful")
    T, P = torch.as_tensor(tgt), torch.as_tensor(pred)
    blurred = {9: el.blurred_target(T, 9, s.sigma, s.quantize_target)}
    got = el.event_loss_value(P, T, blurred, el.kernel_plan(s, 0, 10), s.weight,
                              s.unblurred_weight, s.sigma)
    bt = np.round(_np_blur(tgt, 9, 1.7))          # uint8 rounding of the blurred GT
    bp = _np_blur(pred, 9, 1.7)                   # the prediction's blur stays float
    want = 0.025 * (((tgt - pred) ** 2).sum() + ((bt - bp) ** 2).sum())
    assert float(got) == pytest.approx(want, rel=1e-5)
    # the isolated event rounds away (0.056 -> 0); the line of 3 survives at 1 (0.236*3 -> 1)
    assert float(blurred[9][1, 3, 4]) == 0.0 and bt[1, 3, 4] == 0
    assert float(blurred[9][0, 8, 6]) == 1.0


def test_paper_loss_blurred_float_only():
    tgt, pred = _hand_example()
    s = preset("paper")
    T, P = torch.as_tensor(tgt), torch.as_tensor(pred)
    blurred = {9: el.blurred_target(T, 9, s.sigma, s.quantize_target)}
    got = el.event_loss_value(P, T, blurred, el.kernel_plan(s, 0, 10), s.weight,
                              s.unblurred_weight, s.sigma)
    want = 0.025 * ((_np_blur(tgt, 9, 1.7) - _np_blur(pred, 9, 1.7)) ** 2).sum()
    assert float(got) == pytest.approx(want, rel=1e-5)
    # a perfect prediction costs 0 with the paper preset but not the faithful one (quantised target)
    zero = el.event_loss_value(T, T, blurred, el.kernel_plan(s, 0, 10), s.weight, 0.0, s.sigma)
    assert float(zero) == pytest.approx(0.0, abs=1e-6)
    f = preset("faithful")
    fb = {9: el.blurred_target(T, 9, f.sigma, True)}
    assert float(el.event_loss_value(T, T, fb, [(9, 1.0)], f.weight, f.unblurred_weight,
                                     f.sigma)) > 0.1


def test_loss_gradient_matches_finite_differences():
    tgt, pred = _hand_example()
    T = torch.as_tensor(tgt, dtype=torch.float64)
    P = torch.as_tensor(pred, dtype=torch.float64).requires_grad_(True)
    blurred = {5: el.blurred_target(T, 5, None, False).double()}

    def f(p):
        return el.event_loss_value(p, T, blurred, [(5, 1.0)], 0.025, 0.3, None)

    assert torch.autograd.gradcheck(f, (P,), eps=1e-6, atol=1e-6)


def test_downsampling_area_keeps_totals_nearest_drops():
    rng = np.random.default_rng(1)
    ev = torch.as_tensor(rng.integers(0, 3, (2, 48, 64)).astype(np.int32))
    a = el.downsample_events(ev, 7, 9, "area")
    assert a.shape == (2, 7, 9) and a.dtype == torch.float32
    assert float(a.sum()) == pytest.approx(float(ev.sum()), rel=1e-5)
    n = el.downsample_events(ev, 7, 9, "nearest")
    assert float(n.sum()) < 0.1 * float(ev.sum())
    img = torch.rand(3, 48, 64)
    m = el.downsample_image(img, 7, 9, "area")
    assert float(m.mean()) == pytest.approx(float(img.mean()), rel=1e-4)


def test_log_intensity_target_inverts_the_analytic_model():
    from evennicer.events.generators import AnalyticEventGenerator

    rng = np.random.default_rng(2)
    ref = torch.as_tensor(rng.uniform(0.1, 0.9, (5, 3)), dtype=torch.float32)
    cur = (ref * torch.as_tensor(rng.uniform(0.6, 1.5, (5, 1)), dtype=torch.float32)).clamp(0, 1)
    gen = AnalyticEventGenerator(0.1)
    e = gen(ref.T.reshape(1, 3, 1, 5), cur.T.reshape(1, 3, 1, 5))[0, :, 0]  # (2, 5) float counts
    got = el.log_intensity_target(el.log_gray_rgb(ref), e, 0.1)
    np.testing.assert_allclose(got.numpy(), el.log_gray_rgb(cur).numpy(), atol=1e-5)



# ----------------------------------------------------------------------------- coverage


class _CoveredFrames:
    """A FrameSource of 6 flat frames (12 x 16) with events on every pixel and an event camera
    that sees the left ``seen`` columns only (``event_coverage``; None = all)."""

    def __init__(self, seen: int | None):
        from evennicer.geometry import PinholeCamera

        self.camera = PinholeCamera(12, 16, 10.0, 10.0, 7.5, 5.5)
        self.cover = None
        if seen is not None:
            self.cover = np.zeros((12, 16), bool)
            self.cover[:, :seen] = True

    def __len__(self):
        return 6

    def __getitem__(self, i):
        from evennicer.data import Frame

        rgbd = i % 5 == 0
        return Frame(i, i / 30, np.full((12, 16, 3), 0.5, np.float32) if rgbd else None,
                     np.full((12, 16), 2.0, np.float32) if rgbd else None, np.eye(4), self.events(i))

    def events(self, i):
        return np.full((2, 12, 16), [[[1]], [[3]]], np.int32) * (i > 0)

    def event_coverage(self, i):
        return None if self.cover is None else self.cover.copy()

    rgbd = ground_truth = __getitem__


def _term(cls, ds, **keys):
    """A ``cls`` (SparseEventTerm or a DenseEventTerm) on ``ds`` with the default preset and the
    GT reference image (no map: nothing here renders before the loss)."""
    from evennicer.events.generators import build_generator

    cfg = load_config(None)
    dense = issubclass(cls, el.DenseEventTerm)
    s = preset("default", reference="gt", sparse_pixels=60, scale=0.5,
               loss="dense" if dense else "sparse", **keys)
    extra = (build_generator(cfg.events, torch.device("cpu")),) if dense else ()
    return cls(s, None, ds.camera, cfg.rendering, *extra, ds, torch.device("cpu"), tau=5)


def test_event_window_keeps_the_pixels_every_frame_of_it_covers():
    w = el.EventWindow(5)
    a, b = np.zeros((3, 4), bool), np.zeros((3, 4), bool)
    a[:, :3], b[:, 1:] = True, True
    w.add(1, np.ones((2, 3, 4), np.int32), a)
    w.add(2, np.ones((2, 3, 4), np.int32), b)
    np.testing.assert_array_equal(w.cover, a & b)
    w.end_frame(5, np.zeros((3, 4, 3), np.float32))
    assert w.cover is None and w.acc is None
    w.add(6, np.ones((2, 3, 4), np.int32))  # a co-located camera: no mask
    assert w.cover is None


def test_sparse_rays_only_where_the_event_camera_sees():
    """With an event camera that sees the left 6 of 16 columns, every ray of the sparse loss lies
    there (events and the uniform half); without coverage they spread over the frame."""
    for seen, inside in ((6, True), (None, False)):
        ds = _CoveredFrames(seen)
        term = _term(el.SparseEventTerm, ds)
        term.begin_frame(ds[5], np.eye(4), rgbd=True)
        u = term._su.numpy()
        assert term.active and u.size == 60
        assert bool((u < 6).all()) == inside
        if seen is not None:  # the target mass counts the seen rays' events only: |3 - 1| each
            assert term.target_mass == pytest.approx(2 * 5 * u.size)


def test_dense_target_and_prediction_masked_where_the_event_camera_does_not_see():
    class Flat(el.DenseEventTerm):  # the render replaced by a brighter flat image
        def _render_low(self, c2w, depth, grad):
            rgb = torch.full((self.h, self.w, 3), 0.7, requires_grad=grad)
            return type("Out", (), {"rgb": rgb, "depth": torch.full((self.h, self.w), 2.0)})()

    masses = {}
    for seen in (8, None):
        ds = _CoveredFrames(seen)
        term = _term(Flat, ds)
        term.begin_frame(ds[5], np.eye(4), rgbd=True)
        assert term.active and tuple(term.target.shape) == (2, 6, 8)
        if seen is not None:
            assert float(term.target[..., 4:].abs().sum()) == 0 < float(term.target[..., :4].sum())
            assert tuple(term.mask.shape) == (1, 6, 8) and float(term.mask.sum()) == 6 * 4
        term.loss(torch.eye(4), 0)
        masses[seen] = term.diagnostics()["event_mass_ratio"]
    # masked on both sides, the ratio is the co-located one's (a flat render predicts alike)
    assert masses[8] == pytest.approx(masses[None], rel=1e-5)


def test_no_event_term_where_the_event_camera_sees_nothing():
    ds = _CoveredFrames(0)
    term = _term(el.SparseEventTerm, ds)
    term.begin_frame(ds[5], np.eye(4), rgbd=True)
    assert not term.active
    assert float(term.loss(torch.eye(4), 0)) == 0.0
