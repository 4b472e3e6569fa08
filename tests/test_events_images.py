"""Event images: window integration, area sum / mean, NEAREST, torchvision-formula blur."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from evennicer.events.images import (
    area_mean,
    area_sum,
    gaussian_blur,
    gaussian_blur_uint8,
    gaussian_kernel,
    integrate,
    integrate_windows,
    nearest_downsample,
)
from evennicer.geometry import PinholeCamera


def random_events(n=500, h=6, w=8, seed=0):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.random(n))
    t[10:14] = t[10]  # repeated timestamps
    return rng.integers(0, w, n), rng.integers(0, h, n), t, rng.integers(0, 2, n)


def test_integrate_window_is_half_open_and_counts_by_polarity():
    x, y, t, p = random_events()
    t0, t1 = t[10], t[300]
    c = integrate(x, y, t, p, t0, t1, 6, 8)
    sel = (t >= t0) & (t < t1)
    assert c.dtype == np.int32 and c.shape == (2, 6, 8)
    assert c[1].sum() == (sel & (p == 1)).sum() and c[0].sum() == (sel & (p == 0)).sum()
    ref = np.zeros((2, 6, 8), np.int32)
    np.add.at(ref, (p[sel], y[sel], x[sel]), 1)
    np.testing.assert_array_equal(c, ref)
    cr = integrate(x, y, t, p, t0, t1, 6, 8, right=True)
    selr = (t > t0) & (t <= t1)
    assert cr.sum() == selr.sum()
    # -1/+1 polarities give the same image as 0/1
    np.testing.assert_array_equal(integrate(x, y, t, 2 * p - 1, t0, t1, 6, 8), c)


def test_integrate_windows_equals_single_windows():
    x, y, t, p = random_events(seed=1)
    edges = np.array([0.0, 0.1, 0.35, t[200], 0.9, 1.0])
    for right in (False, True):
        batch = integrate_windows(x, y, t, p, edges, 6, 8, right=right)
        assert batch.shape == (5, 2, 6, 8)
        for k in range(5):
            np.testing.assert_array_equal(batch[k], integrate(x, y, t, p, edges[k], edges[k + 1], 6, 8,
                                                              right=right))


def area_sum_by_replication(a, h, w):
    """Direct check: split every input pixel into h x w sub-pixels, then sum integer blocks."""
    H, W = a.shape[-2:]
    fine = np.repeat(np.repeat(a.astype(np.float64), h, -2), w, -1) / (h * w)
    return fine.reshape(*a.shape[:-2], h, H, w, W).sum(axis=(-3, -1))


@pytest.mark.parametrize("hw", [(7, 11), (3, 4), (20, 30)])
def test_area_sum_preserves_totals_and_matches_direct(hw):
    rng = np.random.default_rng(2)
    a = rng.integers(0, 9, (2, 2, 20, 30)).astype(np.int32)
    out = area_sum(a, *hw)
    assert out.shape == (2, 2, *hw)
    np.testing.assert_allclose(out.sum((-2, -1)), a.sum((-2, -1)), rtol=1e-6)
    np.testing.assert_allclose(out, area_sum_by_replication(a, *hw), rtol=1e-5, atol=1e-5)
    t = area_sum(torch.from_numpy(a), *hw)
    assert isinstance(t, torch.Tensor)
    np.testing.assert_allclose(t.numpy(), out, rtol=1e-5, atol=1e-5)


def test_area_sum_integer_factor_is_exact_integer():
    a = np.arange(2 * 6 * 8, dtype=np.int32).reshape(2, 6, 8)
    out = area_sum(a, 3, 2)
    assert out.dtype == np.int32
    assert out[1, 2, 1] == a[1, 4:6, 4:8].sum()


def test_area_grid_is_the_camera_pixel_grid():
    # output pixel i covers [i*W/w, (i+1)*W/w), centred on pixel_grid's (i + 0.5) * W / w - 0.5
    cam = PinholeCamera(20, 30, 10, 10, 14.5, 9.5)
    u, _ = cam.pixel_grid(7, 11)
    half = 0.5 * 30 / 11
    for j in range(30):
        a = np.zeros((1, 30))
        a[0, j] = 1.0
        out = area_sum(a, 1, 11)[0]
        dist = np.abs(u[0] - j)
        assert np.all(out[dist >= half + 0.5] == 0)
        np.testing.assert_allclose(out[dist <= half - 0.5], 1.0)
        assert abs(out.sum() - 1.0) < 1e-12


def test_area_mean_of_constant_is_constant():
    img = torch.full((1, 3, 17, 23), 0.25)
    out = area_mean(img, 5, 7)
    assert torch.allclose(out, torch.full((1, 3, 5, 7), 0.25))


@pytest.mark.parametrize("sizes", [(680, 102), (1200, 180), (48, 7), (10, 10)])
def test_nearest_samples_the_pixel_nearest_each_render_ray(sizes):
    """NEAREST point sampling picks, per low-resolution pixel, the full-resolution pixel nearest
    to its centre on ``PinholeCamera.pixel_grid`` (where the low-resolution render's ray goes),
    not torchvision's floor(i H / h), half a low-resolution pixel off."""
    n_in, n_out = sizes
    x = torch.arange(n_in, dtype=torch.float32).reshape(1, 1, n_in, 1).expand(1, 1, n_in, 3)
    got = nearest_downsample(x, n_out, 3)
    _, v = PinholeCamera(n_in, 3, 1.0, 1.0, 1.0, 1.0).pixel_grid(n_out, 3)
    assert np.abs(got[0, 0, :, 0].numpy() - v[:, 0]).max() <= 0.5
    np.testing.assert_array_equal(nearest_downsample(x.numpy(), n_out, 3), got.numpy())
    if n_in != n_out:
        floor = F.interpolate(x, size=(n_out, 3), mode="nearest")
        assert not torch.equal(got, floor)
    else:
        assert torch.equal(got, x)


def test_gaussian_kernel_is_torchvisions_formula():
    k = gaussian_kernel(9)
    sigma = 0.3 * ((9 - 1) * 0.5 - 1) + 0.8
    assert abs(sigma - 1.7) < 1e-12
    xs = np.arange(9) - 4.0
    g = np.exp(-0.5 * (xs / sigma) ** 2)
    g /= g.sum()
    np.testing.assert_allclose(k.numpy(), np.outer(g, g), rtol=1e-6)
    assert abs(float(k.sum()) - 1.0) < 1e-6
    np.testing.assert_allclose(gaussian_kernel(5, 2.0).numpy().sum(), 1.0, rtol=1e-6)


def test_gaussian_blur_reflect_padding_and_gradient():
    rng = np.random.default_rng(3)
    x = rng.random((2, 11, 13))
    got = gaussian_blur(torch.from_numpy(x).float(), 5).numpy()
    k = gaussian_kernel(5).double().numpy()
    pad = np.pad(x, ((0, 0), (2, 2), (2, 2)), mode="reflect")
    ref = np.zeros_like(x)
    for c in range(2):
        for i in range(11):
            for j in range(13):
                ref[c, i, j] = (pad[c, i:i + 5, j:j + 5] * k).sum()
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-6)
    xt = torch.rand(1, 1, 5, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda z: gaussian_blur(z, 3, 0.8), (xt,))


def test_gaussian_blur_kernel_larger_than_image_replicates_edges():
    x = np.random.default_rng(4).random((2, 7, 9))
    got = gaussian_blur(torch.from_numpy(x).float(), 15).numpy()
    k = gaussian_kernel(15).double().numpy()
    pad = np.pad(x, ((0, 0), (7, 7), (7, 7)), mode="edge")
    ref = np.array([[[(pad[c, i:i + 15, j:j + 15] * k).sum() for j in range(9)] for i in range(7)]
                    for c in range(2)])
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-6)


def test_gaussian_blur_uint8_rounds_like_torchvision():
    k1 = gaussian_kernel(9)[4] / gaussian_kernel(9)[4].sum()  # the 1D kernel
    centre = float(k1[4])
    e = torch.zeros(2, 15, 15, dtype=torch.uint8)
    e[0, 7, 7] = 1  # an isolated event blurs to centre**2 ~ 0.056 -> 0
    for c in (1, 2, 3, 5):
        e[1] = 0
        e[1, :, 7] = c  # a vertical line of count c blurs to c * centre ~ 0.236 c
        out = gaussian_blur_uint8(e, 9)
        assert out.dtype == torch.uint8
        assert out[0].max() == 0
        assert int(out[1, 7, 7]) == round(c * centre)
    assert round(3 * centre) == 1 and round(2 * centre) == 0
    big = torch.full((1, 2, 10, 10), 300, dtype=torch.int32)
    assert gaussian_blur_uint8(big, 3).dtype == torch.int32
    assert int(gaussian_blur_uint8(big, 3).max()) == 300
