"""Renderer: box exit, sample layout, compositing, out-of-box occupancy, pose gradients, images."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from evennicer.config.schema import DecodersConfig, GridConfig, RenderingConfig
from evennicer.geometry import PinholeCamera, camera_rays, se3_exp
from evennicer.slam import render
from evennicer.slam.model import SceneModel, scene_bound
from evennicer.slam.render import composite, ray_box_exit, render_image, render_rays, sample_depths


def test_ray_box_exit():
    bound = torch.tensor([[0.0, 2.0], [0.0, 1.0], [-1.0, 4.0]])
    o = torch.tensor([[1.0, 0.5, 0.0], [1.0, 0.5, 0.0], [1.0, 0.5, 0.0]])
    d = torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [-0.5, 0.25, 0.0]])
    t = ray_box_exit(o, d, bound, pad=0.0)
    torch.testing.assert_close(t, torch.tensor([4.0, 1.0, 2.0]))
    assert torch.allclose(ray_box_exit(o, d, bound), t + 0.01)


def test_sample_layout_with_depth():
    cfg = RenderingConfig()
    depth = torch.tensor([2.0, 1.0, 0.0])
    far_bb = torch.tensor([10.0, 1.5, 3.0])
    z = sample_depths(far_bb, depth, cfg)
    assert z.shape == (3, 48) and z.dtype == torch.float32
    assert torch.all(z[:, 1:] >= z[:, :-1])
    # ray 0: uniform 0.02 .. min(10, 1.2 * 2 = 2.4); surface 1.9 .. 2.1
    exp0 = torch.cat([torch.linspace(0.02, 2.4, 32), torch.linspace(1.9, 2.1, 16)]).sort().values
    torch.testing.assert_close(z[0], exp0)
    # ray 1: far = min(box exit 1.5, 2.4) = 1.5; near = 0.01
    exp1 = torch.cat([torch.linspace(0.01, 1.5, 32), torch.linspace(0.95, 1.05, 16)]).sort().values
    torch.testing.assert_close(z[1], exp1)
    # ray 2 (d = 0): uniform 0 .. 2.4, surface in [0.001, max d = 2]
    exp2 = torch.cat([torch.linspace(0.0, 2.4, 32), torch.linspace(0.001, 2.0, 16)]).sort().values
    torch.testing.assert_close(z[2], exp2)


def test_sample_layout_without_depth_and_perturb():
    cfg = RenderingConfig()
    z = sample_depths(torch.tensor([3.0, 5.0]), None, cfg)
    assert z.shape == (2, 32)
    torch.testing.assert_close(z[1], torch.linspace(0.01, 5.0, 32))
    cfg_p = RenderingConfig(perturb=True)
    z1 = sample_depths(torch.tensor([3.0]), None, cfg_p, generator=torch.Generator().manual_seed(0))
    z2 = sample_depths(torch.tensor([3.0]), None, cfg_p, generator=torch.Generator().manual_seed(0))
    assert torch.equal(z1, z2) and not torch.allclose(z1, z[:1] * 0 + torch.linspace(0.01, 3.0, 32))
    assert z1.min() >= 0.01 - 1e-6 and z1.max() <= 3.0 + 1e-6


def test_composite_hand_computed():
    alpha = torch.tensor([[0.5, 0.2, 0.9], [0.0, 1.0, 0.3]], dtype=torch.float64)
    raw = torch.log(alpha / (1 - alpha)) / 10.0  # sigmoid(10 raw) = alpha
    z = torch.tensor([[1.0, 2.0, 3.0], [1.0, 2.0, 4.0]], dtype=torch.float64)
    rgb = torch.rand(2, 3, 3, dtype=torch.float64)
    out = composite(raw, rgb, z)
    e = 1e-10
    w0 = [0.5, 0.2 * (0.5 + e), 0.9 * (0.5 + e) * (0.8 + e)]
    w1 = [0.0, 1.0 * (1 + e), 0.3 * (1 + e) * (0 + e)]
    w = torch.tensor([w0, w1], dtype=torch.float64)
    torch.testing.assert_close(out.weights, w)
    d = (w * z).sum(-1)
    torch.testing.assert_close(out.depth, d)
    torch.testing.assert_close(out.rgb, (w[..., None] * rgb).sum(1))
    torch.testing.assert_close(out.depth_var, (w * (z - d[:, None]) ** 2).sum(-1))
    assert abs(out.depth[1].item() - 2.0) < 1e-6


def _model(backend="numba", dtype=torch.float32, c_dim=8):
    gcfg = GridConfig(bound=[[-1.0, 1.0], [-1.0, 1.0], [-1.0, 1.0]], lookup=backend, c_dim=c_dim,
                      bound_divisible=0.0, middle=0.5, fine=0.25, color=0.25)
    m = SceneModel(gcfg, DecodersConfig(fourier_scale=2.0, hidden=16), scene_bound(gcfg), seed=3)
    with torch.no_grad():
        for _, p in m.grids.items():
            p.normal_(0, 0.3, generator=torch.Generator().manual_seed(4))
    return m.to(dtype)


def _plane_model(backend="numba", dtype=torch.float64, z0=0.3, slope=4.0):
    """Occupancy raw = slope * (z - z0) through the middle grid (a plane at world z = z0; occupied
    beyond), fine residual zero, colour decoder random."""
    m = _model(backend, torch.float32)
    mid = m.decoders.middle
    with torch.no_grad():
        for p in mid.parameters():
            p.zero_()
        mid.fc_c[4].weight[0, 0] = 1.0
        mid.output_linear.weight[0, 0] = 1.0
        m.decoders.fine.output_linear.weight.zero_()
        m.decoders.fine.output_linear.bias.zero_()
        m.grids.middle[..., 0] = slope * (m.grids.node_positions("middle")[..., 2] - z0)
    return m.to(dtype)


def test_out_of_box_points_are_empty():
    """Outside the bound nothing is solid: a ray from outside, looking away, sees nothing."""
    m = _model()
    cfg = RenderingConfig(n_samples=8, n_surface=0)
    o = torch.tensor([[3.0, 0.0, 0.0]])  # starts outside the box, looking away
    d = torch.tensor([[1.0, 0.0, 0.0]])
    out = render_rays(m, o, d, None, cfg)
    assert out.weights.abs().max().item() < 1e-6 and torch.isfinite(out.depth).all()
    raw, _ = m.query(torch.tensor([[1.5, 0.0, 0.0]]), "color")
    assert torch.sigmoid(10 * raw).item() == 0.0


def test_ray_ends_where_it_leaves_the_bound():
    """A ray from inside that meets nothing ends at the bound's far wall (all its weight on the
    first sample past the exit); a ray from outside passes the space before the bound."""
    m = _model().freeze()
    with torch.no_grad():  # a map without surfaces: raw = -1 (alpha 5e-5) everywhere inside
        for dec, bias in ((m.decoders.middle, -1.0), (m.decoders.fine, 0.0)):
            dec.output_linear.weight.zero_()
            dec.output_linear.bias.fill_(bias)
    cfg = RenderingConfig(n_samples=32, n_surface=0)
    o = torch.tensor([[0.0, 0.0, 0.0], [-3.0, 0.3, 0.0]])
    d = torch.tensor([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    out = render_rays(m, o, d, None, cfg)
    z, w = out.z, out.weights
    first_past = [int((o[i, 0] + z[i] >= 1.0).nonzero()[0]) for i in range(2)]
    for i in range(2):
        assert w[i, first_past[i]] > 0.5 and w[i, first_past[i] + 1:].sum() < 1e-6
        before = o[i, 0] + z[i] <= -1.0  # the outside ray's samples before it enters
        assert w[i][before].sum() < 1e-6
    assert torch.allclose(w.sum(-1), torch.ones(2), atol=1e-5)


def test_past_exit_marks_samples_after_the_last_inside_one():
    inside = torch.tensor([[True, True, False, False], [False, True, False, True],
                           [False, False, False, False]])
    past = render.past_exit(inside)
    assert past.tolist() == [[False, False, True, True], [False, False, True, False],
                             [False, False, False, False]]
    raw = torch.zeros(3, 4)
    assert torch.equal(render.backstop(raw, past), torch.where(past, 100.0, 0.0))


def _pose(xi: torch.Tensor, base: torch.Tensor) -> torch.Tensor:
    return se3_exp(xi) @ base


@pytest.mark.parametrize("backend", ["numba", "grid_sample"])
def test_pose_gradient_matches_finite_differences(backend):
    m = _plane_model(backend).freeze()
    # narrow view: every ray stays inside the box up to far = 1.2 max depth, so the (detached,
    # pose-dependent) box exit never moves the samples and finite differences see a smooth function
    cam = PinholeCamera(12, 16, 40.0, 40.0, 7.5, 5.5)
    base = torch.eye(4, dtype=torch.float64)
    base[:3, 3] = torch.tensor([0.1, -0.2, -0.9], dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    u = torch.randint(0, 16, (6,), generator=g).double()
    v = torch.randint(0, 12, (6,), generator=g).double()
    depth = torch.rand(6, generator=g, dtype=torch.float64) * 0.2 + 1.1
    cfg = RenderingConfig(n_samples=16, n_surface=8)

    def f(xi):
        o, d = camera_rays(cam, _pose(xi, base), u, v)
        out = render_rays(m, o, d, depth, cfg)
        return out.depth, out.rgb

    xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(f, (xi,), eps=1e-6, atol=1e-5)
    dep, rgb = f(xi)
    assert torch.all((dep - 1.2).abs() < 0.05)  # the plane z = 0.3 seen from z = -0.9
    (gd,) = torch.autograd.grad(dep.sum(), xi, retain_graph=True)
    assert torch.isfinite(gd).all()
    # moving 1 m towards the plane shortens 6 depths by about 1 m each (the fixed samples make
    # the rendered depth only approximately linear in the pose)
    assert -7.5 < gd[2].item() < -4.5
    (gc,) = torch.autograd.grad(rgb.sum(), xi)
    assert torch.isfinite(gc).all() and gc.abs().sum() > 0


def test_pose_gradient_float32_finite_nonzero():
    m = _model()
    m.freeze()
    cam = PinholeCamera(24, 32, 20.0, 20.0, 15.5, 11.5)
    c2w = torch.eye(4)
    c2w[2, 3] = -0.9
    c2w.requires_grad_()
    u = torch.arange(0, 32, 3).float()
    v = torch.full_like(u, 11.0)
    o, d = camera_rays(cam, c2w, u, v)
    out = render_rays(m, o, d, torch.full_like(u, 1.2), RenderingConfig())
    (g,) = torch.autograd.grad(out.depth.sum() + out.rgb.sum(), c2w)
    assert torch.isfinite(g).all() and g.abs().sum() > 0


def test_render_image_scales_chunks_and_grad():
    m = _model()
    m.freeze()
    cam = PinholeCamera(24, 32, 20.0, 20.0, 15.5, 11.5)
    c2w = torch.eye(4)
    c2w[2, 3] = -0.9
    depth = torch.full((24, 32), 1.3)
    rc = RenderingConfig(n_samples=12, n_surface=4)
    full = render_image(m, cam, c2w, dataclasses.replace(rc, ray_batch=10_000), depth=depth)
    assert full.depth.shape == (24, 32) and full.rgb.shape == (24, 32, 3)
    chunked = render_image(m, cam, c2w, dataclasses.replace(rc, ray_batch=100), depth=depth)
    torch.testing.assert_close(chunked.depth, full.depth)
    small = render_image(m, cam, c2w, dataclasses.replace(rc, ray_batch=10), depth=depth, scale=0.25)
    assert small.depth.shape == (6, 8)
    # the low-res pixel (0, 0) sits at full-res (1.5, 1.5): compare with a direct ray
    o, d = camera_rays(cam, c2w, torch.tensor([1.5]), torch.tensor([1.5]))
    ref = render_rays(m, o, d, torch.tensor([1.3]), rc, depth_max=1.3)
    torch.testing.assert_close(small.depth[0, 0], ref.depth[0], atol=1e-5, rtol=1e-5)
    assert not small.depth.requires_grad

    # gradient to the pose through checkpointed chunks equals the plain (one-chunk) gradient
    grads = []
    for rb in (10, 10_000):
        pose = c2w.clone().requires_grad_()
        out = render_image(m, cam, pose, dataclasses.replace(rc, ray_batch=rb), depth=depth, scale=0.25,
                           grad=True)
        (g,) = torch.autograd.grad(out.depth.sum() + out.rgb.sum(), pose)
        grads.append(g)
    assert torch.isfinite(grads[0]).all() and grads[0].abs().sum() > 0
    torch.testing.assert_close(grads[0], grads[1], atol=1e-4, rtol=1e-4)


def test_render_image_accepts_numpy_pose_and_lowres_depth():
    m = _model()
    cam = PinholeCamera(48, 64, 40.0, 40.0, 31.5, 23.5)
    c2w = np.eye(4)
    c2w[2, 3] = -0.9
    out = render_image(m, cam, c2w, RenderingConfig(), depth=np.full((24, 32), 1.3, np.float32), scale=0.5)
    assert out.depth.shape == (24, 32) and torch.isfinite(out.depth).all()
    with pytest.raises(ValueError):
        render_image(m, cam, c2w, RenderingConfig(), depth=np.ones((5, 5), np.float32), scale=0.5)


def _pruning_case():
    """A frozen tilted-plane model whose ``query`` logs the size of each call in ``calls``, a
    small camera, 40 rays (pixels u, v with depths) and 16 + 8 samples."""
    m = _plane_model("numba", torch.float32, slope=4.0).freeze()
    cam = PinholeCamera(12, 16, 40.0, 40.0, 7.5, 5.5)
    g = torch.Generator().manual_seed(1)
    u = torch.randint(0, 16, (40,), generator=g).float()
    v = torch.randint(0, 12, (40,), generator=g).float()
    depth = torch.rand(40, generator=g) * 0.2 + 1.1
    calls = []
    query = m.query
    m.query = lambda p, *a, **k: (calls.append(len(p)), query(p, *a, **k))[1]
    return m, cam, u, v, depth, RenderingConfig(n_samples=16, n_surface=8), calls


@pytest.mark.parametrize("eps", [1e-4, 1e-3])
def test_pruned_rendering_matches_the_full_one(eps):
    """The tracker's pruned pass (differentiable query only where a gradient can come from) gives
    the full render's outputs and pose gradient, while querying far fewer samples."""
    m, cam, u, v, depth, cfg, calls = _pruning_case()
    res = []
    for prune in (0.0, eps):
        calls.clear()
        c2w = torch.eye(4)
        c2w[:3, 3] = torch.tensor([0.1, -0.2, -0.9])
        c2w.requires_grad_()
        o, d = camera_rays(cam, c2w, u, v)
        out = render_rays(m, o, d, depth, cfg, prune=prune)
        loss = (out.depth - depth).abs().sum() + out.rgb.sum()
        (gr,) = torch.autograd.grad(loss, c2w)
        res.append((out, gr, list(calls)))
    (full, g_full, c_full), (pr, g_pr, c_pr) = res
    assert c_full == [40 * 24] and len(c_pr) == 2 and c_pr[1] < 0.6 * c_pr[0]
    torch.testing.assert_close(pr.depth, full.depth, atol=50 * eps, rtol=0)
    torch.testing.assert_close(pr.rgb, full.rgb, atol=50 * eps, rtol=0)
    assert g_full.abs().sum() > 0
    assert float((g_pr - g_full).abs().max()) < 0.02 * float(g_full.abs().max())


def test_reused_pruning_pass_same_rays():
    """``render_rays(..., pruned=out.pruned)``: the same rays at the same pose give the fresh
    pruned render and pose gradient exactly, with one query instead of two; after a 0.2 degree
    turn the reused pass stays within 2 % of the fresh one."""
    m, cam, u, v, depth, cfg, calls = _pruning_case()
    base = torch.eye(4)
    base[:3, 3] = torch.tensor([0.1, -0.2, -0.9])
    turn = torch.eye(4)
    turn[:3, :3] = torch.as_tensor(Rotation.from_rotvec([0.0, np.radians(0.2), 0.0]).as_matrix(),
                                   dtype=torch.float32)

    def render(c2w, pruned=None):
        calls.clear()
        c2w = c2w.clone().requires_grad_()
        o, d = camera_rays(cam, c2w, u, v)
        out = render_rays(m, o, d, depth, cfg, prune=1e-4, pruned=pruned)
        loss = (out.depth - depth).abs().sum() + out.rgb.sum()
        (gr,) = torch.autograd.grad(loss, c2w)
        return out, gr, list(calls)

    fresh, g_fresh, c_fresh = render(base)
    again, g_again, c_again = render(base, fresh.pruned)
    assert len(c_fresh) == 2 and c_again == c_fresh[1:]
    torch.testing.assert_close(again.depth, fresh.depth, rtol=0, atol=0)
    torch.testing.assert_close(g_again, g_fresh, rtol=0, atol=0)
    new, g_new, _ = render(base @ turn)
    old, g_old, _ = render(base @ turn, fresh.pruned)
    scale = float(new.depth.detach().abs().max())
    torch.testing.assert_close(old.depth, new.depth, atol=0.02 * scale, rtol=0)
    assert float((g_old - g_new).abs().max()) < 0.02 * float(g_new.abs().max())
    o, d = camera_rays(cam, base.clone().requires_grad_(), u[:10], v[:10])
    with pytest.raises(ValueError, match="pruned"):  # a pass of other rays is refused
        render_rays(m, o, d, depth[:10], cfg, prune=1e-4, pruned=fresh.pruned)


def test_screened_pruning_pass_skips_the_fine_decoder_in_free_space():
    """``rendering.prune_screen``: the pruning pass runs the fine decoder only where the middle
    occupancy reaches the screen. On the plane model (no fine residual) the pruned render and
    its pose gradient are the same bits with and without it, while the fine decoder sees only
    the samples within 0.5 m of the plane (middle raw = 4 (z - 0.3) >= -2)."""
    m, cam, u, v, depth, cfg, _ = _pruning_case()
    sizes = []
    fine_fwd = m.decoders.fine.forward
    m.decoders.fine.forward = lambda p, *a, **k: (sizes.append(len(p)), fine_fwd(p, *a, **k))[1]
    res = []
    for screen in (None, -2.0):
        sizes.clear()
        c2w = torch.eye(4)
        c2w[:3, 3] = torch.tensor([0.1, -0.2, -0.9])
        c2w.requires_grad_()
        o, d = camera_rays(cam, c2w, u, v)
        out = render_rays(m, o, d, depth, dataclasses.replace(cfg, prune_screen=screen), prune=1e-4)
        (gr,) = torch.autograd.grad((out.depth - depth).abs().sum() + out.rgb.sum(), c2w)
        pts = (o[:, None] + d[:, None] * out.z[..., None]).reshape(-1, 3).detach()
        res.append((out, gr, list(sizes), int((4.0 * (pts[:, 2] - 0.3) >= -2.0).sum())))
    (full, g_full, s_full, _), (scr, g_scr, s_scr, near) = res
    assert s_full[0] == 40 * 24 and s_scr[0] == near < 0.8 * 40 * 24
    assert s_scr[1:] == s_full[1:]  # the differentiable pass is not screened
    torch.testing.assert_close(scr.depth, full.depth, rtol=0, atol=0)
    torch.testing.assert_close(g_scr, g_full, rtol=0, atol=0)


def test_prune_mask_hand_computed():
    from evennicer.slam.render import prune_mask

    # alpha = sigmoid(10 raw): ~4e-44 (free space), 0.5 (on the surface), ~1 (opaque), then
    # behind the opaque sample the transmittance is ~5e-11
    raw = torch.tensor([[-10.0, 0.0, 5.0, 0.0]], dtype=torch.float64)
    assert prune_mask(raw, 1e-4).tolist() == [[False, True, True, False]]
    # free space in front of the surface is kept once eps is below its alpha (1 - alpha)
    assert prune_mask(raw, 1e-50).tolist() == [[True, True, True, True]]
    # a ray of free space only: nothing carries a gradient
    assert not prune_mask(torch.full((2, 5), -3.0), 1e-4).any()


def test_mapping_loss_hand_computed():
    from evennicer.slam.losses import mapping_loss

    gt_depth = torch.tensor([1.0, 0.0, 2.0])
    depth = torch.tensor([1.5, 3.0, 1.0])
    gt_rgb = torch.zeros(3, 3)
    rgb = torch.full((3, 3), 0.1)
    # depth: |1 - 1.5| + |2 - 1| over the rays with D > 0 (the middle one is left out) = 1.5
    assert mapping_loss(gt_depth, gt_rgb, depth, rgb, 0.2, use_color=False).item() == pytest.approx(1.5)
    # colour stage: + 0.2 * sum over every ray and channel of |c - c_hat| = 0.2 * 9 * 0.1
    assert mapping_loss(gt_depth, gt_rgb, depth, rgb, 0.2, use_color=True).item() == pytest.approx(1.68)
    assert mapping_loss(gt_depth, gt_rgb, depth, rgb, 0.0, use_color=True).item() == pytest.approx(1.5)
