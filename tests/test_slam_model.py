"""Scene model: grids (bound rule, shapes, coordinate order), trilinear lookup (both backends),
decoders (parameter counts, stage semantics, NICE-SLAM checkpoint layout)."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest
import torch

from evennicer.config.schema import DecodersConfig, GridConfig
from evennicer.errors import ConfigError, DataError
from evennicer.geometry import PinholeCamera
from evennicer.slam.model import (
    OUTSIDE_RAW,
    FeatureGrids,
    NiceDecoders,
    SceneModel,
    count_parameters,
    enlarge_bound,
    estimate_bound,
    load_nice_checkpoint,
    normalise,
    scene_bound,
    trilinear,
)

BACKENDS = ["numba", "grid_sample"]

# NICE-SLAM's Replica grids: config bound, enlarged hi, (z, y, x) shapes of middle, fine/color, coarse
REPLICA = {
    "room0": ([[-2.9, 8.9], [-3.2, 5.5], [-3.5, 3.3]], [8.94, 5.76, 3.54], (22, 28, 37), (44, 56, 74),
              (7, 8, 11)),
    "room1": ([[-7.0, 2.8], [-4.6, 4.3], [-3.0, 2.9]], [2.92, 4.36, 3.08], (19, 28, 31), (38, 56, 62),
              (6, 8, 9)),
    "room2": ([[-4.3, 9.5], [-6.7, 5.2], [-6.4, 4.2]], [9.78, 5.46, 4.48], (34, 38, 44), (68, 76, 88),
              (10, 12, 14)),
    "office0": ([[-5.5, 5.9], [-6.7, 5.4], [-4.7, 5.3]], [6.02, 5.46, 5.54], (32, 38, 36), (64, 76, 72),
                (10, 12, 11)),
    "office1": ([[-5.3, 6.5], [-5.1, 6.0], [-4.5, 5.2]], [6.54, 6.10, 5.42], (31, 35, 37), (62, 70, 74),
                (9, 11, 11)),
    "office2": ([[-5.0, 4.6], [-4.4, 6.9], [-2.8, 3.1]], [4.92, 7.12, 3.28], (19, 36, 31), (38, 72, 62),
                (6, 11, 9)),
    "office3": ([[-6.7, 5.1], [-7.5, 4.9], [-2.8, 3.5]], [5.14, 4.98, 3.60], (20, 39, 37), (40, 78, 74),
                (6, 12, 11)),
    "office4": ([[-3.7, 7.8], [-4.8, 6.7], [-3.7, 4.1]], [7.82, 6.72, 4.30], (25, 36, 36), (50, 72, 72),
                (8, 11, 11)),
}


def direct_trilinear(grid: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Textbook trilinear interpolation with border clamping, written independently:
    grid (D, H, W, C), p (N, 3) in [-1, 1] (x -> W, y -> H, z -> D)."""
    d, h, w, _ = grid.shape
    sizes = torch.tensor([w, h, d], dtype=p.dtype)
    x = ((p + 1) / 2 * (sizes - 1)).clamp(torch.zeros(3, dtype=p.dtype), sizes - 1)
    i0 = torch.minimum(torch.floor(x.detach()), sizes - 2).long()
    f = x - i0.to(p.dtype)
    out = 0
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                wgt = ((f[:, 0] if dx else 1 - f[:, 0]) * (f[:, 1] if dy else 1 - f[:, 1])
                       * (f[:, 2] if dz else 1 - f[:, 2]))
                out = out + wgt[:, None] * grid[i0[:, 2] + dz, i0[:, 1] + dy, i0[:, 0] + dx]
    return out


@pytest.mark.parametrize("backend", BACKENDS)
def test_lookup_matches_direct_formula_values_and_gradients(backend):
    g = torch.Generator().manual_seed(1)
    grid = torch.randn(4, 5, 6, 3, generator=g, dtype=torch.float64, requires_grad=True)
    inside = torch.rand(40, 3, generator=g, dtype=torch.float64) * 1.96 - 0.98
    outside = torch.tensor([[1.3, 0.2, -0.1], [-1.4, -1.2, 0.5], [0.1, 0.3, 2.0]], dtype=torch.float64)
    p = torch.cat([inside, outside]).requires_grad_()
    w_out = torch.randn(p.shape[0], 3, generator=g, dtype=torch.float64)

    ours = trilinear(grid, p, backend)
    ref = direct_trilinear(grid, p)
    torch.testing.assert_close(ours, ref, atol=1e-12, rtol=1e-10)
    g_ours = torch.autograd.grad((ours * w_out).sum(), [grid, p])
    g_ref = torch.autograd.grad((ref * w_out).sum(), [grid, p])
    torch.testing.assert_close(g_ours[0], g_ref[0], atol=1e-12, rtol=1e-10)
    torch.testing.assert_close(g_ours[1], g_ref[1], atol=1e-10, rtol=1e-8)
    assert torch.all(g_ours[1][-3:][torch.abs(p[-3:]) > 1] == 0)  # clamped axes: no gradient


@pytest.mark.parametrize("backend", BACKENDS)
def test_lookup_gradcheck(backend):
    g = torch.Generator().manual_seed(2)
    grid = torch.randn(3, 4, 5, 2, generator=g, dtype=torch.float64, requires_grad=True)
    p = (torch.rand(12, 3, generator=g, dtype=torch.float64) * 1.8 - 0.9).requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b: trilinear(a, b, backend), (grid, p))


def test_numba_matches_grid_sample_float32_and_only_point_grad_when_frozen():
    g = torch.Generator().manual_seed(3)
    grid = torch.randn(9, 10, 11, 32, generator=g)
    p = (torch.rand(500, 3, generator=g) * 2.2 - 1.1).requires_grad_()
    a = trilinear(grid, p, "numba")
    b = trilinear(grid, p, "grid_sample")
    torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)
    (ga,) = torch.autograd.grad(a.sum(), [p])
    (gb,) = torch.autograd.grad(b.sum(), [p])
    torch.testing.assert_close(ga, gb, atol=1e-3, rtol=1e-4)
    assert grid.grad is None


@pytest.mark.parametrize("backend", BACKENDS)
def test_coordinate_order_one_hot(backend):
    cfg = GridConfig(bound=[[0.0, 1.0], [0.0, 1.5], [0.0, 2.0]], bound_divisible=0.0, c_dim=4, lookup=backend)
    grids = FeatureGrids(cfg, scene_bound(cfg))
    nz, ny, nx = grids.shape_of("middle")
    assert (nx, ny, nz) == (3, 4, 6)  # int(L / 0.32)
    k, j, i = 4, 1, 2  # (z, y, x) voxel
    with torch.no_grad():
        grids.middle.zero_()
        grids.middle[k, j, i, 3] = 1.0
    pos = grids.node_positions("middle")[k, j, i]
    lo, hi = grids.bound[:, 0], grids.bound[:, 1]
    spacing = (hi - lo) / torch.tensor([nx - 1, ny - 1, nz - 1])
    torch.testing.assert_close(pos, lo + torch.tensor([i, j, k]) * spacing)
    f = trilinear(grids.middle.detach(), normalise(pos[None], grids.bound), backend)
    torch.testing.assert_close(f[0], torch.tensor([0.0, 0.0, 0.0, 1.0]), atol=1e-5, rtol=0)
    # a neighbouring node sees nothing
    f2 = trilinear(grids.middle.detach(), normalise(grids.node_positions("middle")[k - 1, j, i][None],
                                                    grids.bound), backend)
    assert f2.abs().max() < 1e-5


@pytest.mark.parametrize("scene", sorted(REPLICA))
def test_replica_grid_shapes(scene):
    bound, hi, middle, fine, coarse = REPLICA[scene]
    cfg = GridConfig(bound=bound, use_coarse=True, c_dim=1)
    b = scene_bound(cfg)
    np.testing.assert_allclose(b[:, 1].numpy(), hi, atol=1e-5)
    np.testing.assert_allclose(b[:, 0].numpy(), np.array(bound)[:, 0], atol=1e-6)
    grids = FeatureGrids(cfg, b)
    assert grids.shape_of("middle") == middle
    assert grids.shape_of("fine") == fine
    assert grids.shape_of("color") == fine
    assert grids.shape_of("coarse") == coarse


def test_bound_rule_and_errors():
    b = enlarge_bound([[0, 0.64], [0, 0.5], [1, 1.1]], 0.32)
    np.testing.assert_allclose(b[:, 1], [0.96, 0.64, 1.32])  # always strictly grows
    with pytest.raises(ConfigError, match="grid.bound"):
        scene_bound(GridConfig())
    with pytest.raises(ConfigError, match="grid.bound"):
        scene_bound(GridConfig(bound=[[1, 0], [0, 1], [0, 1]]))
    b2 = scene_bound(GridConfig(), fallback_bound=[[0, 1], [0, 1], [0, 1]])
    assert b2.dtype == torch.float32 and b2.shape == (3, 2)


def test_grid_init_std():
    cfg = GridConfig(bound=[[0, 3.2], [0, 3.2], [0, 3.2]])
    grids = FeatureGrids(cfg, scene_bound(cfg), torch.Generator().manual_seed(0))
    assert abs(grids.middle.std().item() - 0.01) < 1e-3
    assert abs(grids.fine.std().item() - 1e-4) < 1e-5
    assert abs(grids.color.std().item() - 0.01) < 1e-3
    assert all(isinstance(p, torch.nn.Parameter) for _, p in grids.items())


def test_estimate_bound_from_depth():
    cam = PinholeCamera(48, 64, 40.0, 40.0, 31.5, 23.5)
    depth = np.full((48, 64), 2.0, np.float32)
    depth[0, 0] = 0.0
    c2w = np.eye(4)
    c2w[:3, 3] = [1.0, 0.5, -1.0]
    b = np.array(estimate_bound([depth], [c2w], cam, margin=0.1, percentile=0.0))
    # the plane z = 2 in camera: x in [-31.5/40*2, 32.5/40*2] around the camera
    np.testing.assert_allclose(b[2], [-1.0 - 0.1, 1.0 + 0.1], atol=1e-6)
    np.testing.assert_allclose(b[0], [1.0 - 31.5 / 20 - 0.1, 1.0 + 31.5 / 20 + 0.1], atol=1e-6)
    with pytest.raises(ConfigError):
        estimate_bound([np.zeros((4, 4), np.float32)], [c2w], cam)


def test_decoder_parameter_counts():
    cfg = DecodersConfig()
    dec = NiceDecoders(cfg, 32, coarse=True)
    assert count_parameters(dec.middle) == 15800
    assert count_parameters(dec.fine) == 20920
    assert count_parameters(dec.color) == 15899
    assert count_parameters(dec.coarse) == 6337
    assert dec.middle.embedder._B.shape == (3, 93)


def _tiny_model(backend="numba", **dec):
    gcfg = GridConfig(bound=[[0, 1.0], [0, 1.0], [0, 1.0]], lookup=backend, c_dim=8)
    return SceneModel(gcfg, DecodersConfig(fourier_scale=3.0, **dec), scene_bound(gcfg), seed=0)


def _random_grids_model(backend):
    m = _tiny_model(backend)
    with torch.no_grad():
        for _, p in m.grids.items():
            p.normal_(0, 0.5)
    return m


@pytest.mark.parametrize("backend", BACKENDS)
def test_stage_semantics(backend):
    m = _random_grids_model(backend)
    pts = torch.rand(64, 3) * 0.9 + 0.05
    r_mid, c_mid = m.query(pts, "middle")
    r_fine, _ = m.query(pts, "fine")
    r_col, c_col = m.query(pts, "color")
    f_mid = m.features(pts, "middle")
    f_fine = m.features(pts, "fine")
    residual = m.decoders.fine(pts, torch.cat([f_fine, f_mid], -1))[:, 0]
    torch.testing.assert_close(r_fine, r_mid + residual, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(r_col, r_fine)
    assert torch.all(c_mid == 0) and c_col.abs().sum() > 0
    torch.testing.assert_close(c_col, m.decoders.color(pts, m.features(pts, "color"))[:, :3])

    # no gradient reaches grid_middle through the fine decoder
    g_fine = torch.autograd.grad(r_fine.sum(), m.grids.middle, retain_graph=True)[0]
    g_mid = torch.autograd.grad(r_mid.sum(), m.grids.middle)[0]
    torch.testing.assert_close(g_fine, g_mid, atol=1e-6, rtol=1e-5)
    assert g_mid.abs().sum() > 0
    r_res = m.query(pts, "fine")[0] - m.query(pts, "middle")[0]
    g_res = torch.autograd.grad(r_res.sum(), [m.grids.middle, m.grids.fine], allow_unused=True)
    assert g_res[0] is None or g_res[0].abs().max() < 1e-6
    assert g_res[1].abs().sum() > 0


def test_outside_points_are_empty():
    """Space outside the bound is empty (alpha 0), not a wall a camera could sit inside."""
    m = _tiny_model()
    np.testing.assert_allclose(m.bound[:, 1].numpy(), 1.28, atol=1e-6)  # [0, 1] enlarged to 4 * 0.32
    pts = torch.tensor([[0.5, 0.5, 0.5], [1.3, 0.5, 0.5], [0.5, -0.2, 0.5], [0.5, 0.5, 1.2]])
    raw, _ = m.query(pts, "color")
    assert raw[0] != OUTSIDE_RAW and raw[3] != OUTSIDE_RAW
    assert torch.all(raw[1:3] == OUTSIDE_RAW) and OUTSIDE_RAW <= -50.0


@pytest.mark.parametrize("backend", BACKENDS)
def test_grow_keeps_values_in_place_and_extends_the_bound(backend):
    m = _random_grids_model(backend)
    pts = torch.rand(200, 3, generator=torch.Generator().manual_seed(3)) * 1.2 + 0.03
    before = {lv: m.features(pts, lv).clone() for lv in ("middle", "fine", "color")}
    raw0, rgb0 = m.query(pts, "color")
    spacing = {lv: m.grids.spacing(lv) for lv in ("middle", "fine", "color")}
    shapes = {lv: m.grids.shape_of(lv) for lv in ("middle", "fine", "color")}
    assert m.grids.grow([[-0.5, 1.0], [0.0, 2.0], [0.2, 0.3]])
    np.testing.assert_allclose(m.bound.numpy(), [[-0.5, 1.28], [0.0, 2.0], [0.0, 1.28]], atol=1e-6)
    for lv in ("middle", "fine", "color"):
        np.testing.assert_allclose(m.grids.spacing(lv), spacing[lv], rtol=1e-5)  # spacing kept
        lb = m.grids.level_bound(lv).numpy()
        assert np.all(lb[:, 0] <= m.bound[:, 0].numpy() + 1e-6)
        assert np.all(lb[:, 1] >= m.bound[:, 1].numpy() - 1e-6)
        nz, ny, nx = m.grids.shape_of(lv)
        assert nx > shapes[lv][2] and ny > shapes[lv][1] and nz == shapes[lv][0]
        torch.testing.assert_close(m.features(pts, lv), before[lv], atol=2e-5, rtol=1e-4)
    raw1, rgb1 = m.query(pts, "color")
    torch.testing.assert_close(raw1, raw0, atol=1e-4, rtol=1e-4)
    assert not m.grids.grow([[0.0, 1.0], [0.5, 1.5], [0.2, 0.3]])  # inside already: nothing
    outside_before = torch.tensor([[-0.3, 1.9, 0.5]])
    assert m.query(outside_before, "color")[0][0] != OUTSIDE_RAW  # now inside


def test_grown_model_state_roundtrip():
    m = _tiny_model()
    m.grids.grow([[-1.0, 1.0], [0.0, 1.0], [0.0, 1.0]])
    state = m.state_dict()
    m2 = SceneModel.from_state_dict(state, m.grid_cfg, m.dec_cfg)
    for lv in ("middle", "fine", "color"):
        assert m2.grids[lv].shape == m.grids[lv].shape
        torch.testing.assert_close(m2.grids.level_bound(lv), m.grids.level_bound(lv))
    pts = torch.rand(50, 3) * 0.9
    torch.testing.assert_close(m2.query(pts, "color")[0], m.query(pts, "color")[0])


def test_frozen_context_and_state_roundtrip(tmp_path):
    m = _tiny_model()
    with m.frozen():
        assert not any(p.requires_grad for p in m.parameters())
        pts = torch.rand(10, 3, requires_grad=True)
        raw, rgb = m.query(pts, "color")
        (g,) = torch.autograd.grad(raw.sum() + rgb.sum(), [pts])
        assert torch.isfinite(g).all() and g.abs().sum() > 0
    assert all(p.requires_grad for p in m.parameters())
    torch.save(m.state_dict(), tmp_path / "m.pt")
    m2 = SceneModel.from_state_dict(torch.load(tmp_path / "m.pt"), m.grid_cfg, m.dec_cfg)
    pts = torch.rand(20, 3)
    torch.testing.assert_close(m2.query(pts, "color")[0], m.query(pts, "color")[0])
    m3 = _tiny_model()  # same seed -> same init; different seed -> different
    assert torch.equal(m3.grids.middle, m.grids.middle)
    gcfg = m.grid_cfg
    m4 = SceneModel(gcfg, m.dec_cfg, scene_bound(gcfg), seed=1)
    assert not torch.equal(m4.grids.middle, m.grids.middle)


def test_bf16_autocast_close_to_float32():
    m = _tiny_model()
    pts = torch.rand(200, 3)
    r32, c32 = m.query(pts, "color")
    r16, c16 = m.query(pts, "color", autocast_bf16=True)
    assert r16.dtype == torch.float32
    assert (r16 - r32).abs().max() < 0.05 * (r32.abs().max() + 1)
    assert not torch.equal(r16, r32)


def test_bf16_autocast_keeps_the_fourier_embedding_float32():
    """Over a room-sized bound with the paper's Fourier scale (25) the embedding's arguments
    reach tens of radians; in bf16 they would be off by ~0.1 rad (the occupancies by ~35 %)."""
    g = GridConfig(bound=[[-3, 3], [-3, 3], [-2, 2]])
    m = SceneModel(g, DecodersConfig(geometry="online", fourier_scale=25.0), scene_bound(g), seed=0)
    with torch.no_grad():
        for _, v in m.grids.items():
            v.normal_(0, 0.5, generator=torch.Generator().manual_seed(1))
    p = (torch.rand(5000, 3, generator=torch.Generator().manual_seed(2)) * 2 - 1) \
        * torch.tensor([2.9, 2.9, 1.9])
    with torch.no_grad():
        r32, _ = m.query(p, "color")
        r16, _ = m.query(p, "color", autocast_bf16=True)
    assert float((r16 - r32).abs().max() / r32.abs().max()) < 0.02


def _nice_mlp_reference(m, p, c):
    """NICE-SLAM's MLP loop, literally: h = relu(L_i(h)) + fc_c[i](c), concat [gamma(p), h]
    after block 2."""
    e = m.embedder(p)
    h = e
    for i, layer in enumerate(m.pts_linears):
        h = torch.relu(layer(h)) + m.fc_c[i](c)
        if i == 2:
            h = torch.cat([e, h], -1)
    return m.output_linear(h)


def test_fused_mlp_equals_nice_loop():
    """The fused forward (feature terms accumulated by addmm, their biases carried into the next
    layer) computes NICE-SLAM's function, with the same gradients to points, features and every
    weight (float64)."""
    dec = NiceDecoders(DecodersConfig(), 32, generator=torch.Generator().manual_seed(3)).double()
    with torch.no_grad():
        for m in (dec.fine, dec.color):
            for lin in m.fc_c:
                lin.bias.normal_(0, 0.5, generator=torch.Generator().manual_seed(4))
    g = torch.Generator().manual_seed(5)
    p = torch.randn(50, 3, generator=g, dtype=torch.float64).requires_grad_()
    f_fine = torch.randn(50, 32, generator=g, dtype=torch.float64).requires_grad_()
    f_mid = torch.randn(50, 32, generator=g, dtype=torch.float64).requires_grad_()
    for m, args, cat in ((dec.fine, (f_fine, f_mid), torch.cat([f_fine, f_mid], -1)),
                         (dec.color, f_fine, f_fine)):
        out = m(p, args)
        ref = _nice_mlp_reference(m, p, cat)
        torch.testing.assert_close(out, ref)
        params = [p, f_fine, f_mid] + list(m.parameters())
        g_out = torch.autograd.grad(out.sum(), params, allow_unused=True)
        g_ref = torch.autograd.grad(ref.sum(), params, allow_unused=True)
        for a, b in zip(g_out, g_ref):
            assert (a is None) == (b is None)
            if a is not None:
                torch.testing.assert_close(a, b)


def test_screened_fine_query():
    """``query(p, 'fine', screen=s)``: the fine occupancy where the middle one is >= s, the
    middle one below it (the fine decoder sees only the points above), 100 outside the bound."""
    m = _tiny_model()
    with torch.no_grad():
        for _, v in m.grids.items():
            v.normal_(0, 0.5, generator=torch.Generator().manual_seed(1))
    pts = torch.rand(300, 3, generator=torch.Generator().manual_seed(2)) * 0.9 + 0.05
    seen = []
    fine_fwd = m.decoders.fine.forward
    m.decoders.fine.forward = lambda p, *a, **k: (seen.append(len(p)), fine_fwd(p, *a, **k))[1]
    with torch.no_grad():
        r_mid, _ = m.query(pts, "middle")
        r_fine, _ = m.query(pts, "fine")
        screen = float(r_mid.median())
        seen.clear()
        r_scr, c_scr = m.query(pts, "fine", screen=screen)
        r_out, _ = m.query(torch.tensor([[1.3, 0.5, 0.5]]), "fine", screen=screen)
    above = r_mid >= screen
    assert 0 < int(above.sum()) < len(pts) and seen[0] == int(above.sum())
    torch.testing.assert_close(r_scr[above], r_fine[above], rtol=1e-6, atol=1e-6)
    assert torch.equal(r_scr[~above], r_mid[~above]) and not torch.equal(r_scr, r_fine)
    assert r_out.item() == OUTSIDE_RAW and torch.all(c_scr == 0)
    with pytest.raises(ValueError, match="screen"):
        m.query(pts, "color", screen=screen)


def test_mlp_without_autograd_and_cached_plan_give_the_same_bits():
    """The in-place accumulation without autograd and the plan kept by ``MLP.cached`` (entered
    by ``SceneModel.frozen``) change no bit of the output; the plan is made once per feature
    layout, dropped on exit, and a weight changed afterwards is seen."""
    m = _tiny_model()
    g = torch.Generator().manual_seed(3)
    p = torch.rand(40, 3, generator=g)
    f_fine, f_mid = torch.randn(40, 8, generator=g), torch.randn(40, 8, generator=g)
    fine = m.decoders.fine
    ref = fine(p, (f_fine, f_mid))
    with torch.no_grad():
        assert torch.equal(fine(p, (f_fine, f_mid)), ref)
    made = []
    plan = fine.plan
    fine.plan = lambda widths: (made.append(widths), plan(widths))[1]
    with m.frozen():
        assert all(d._plan == {} for d in (m.decoders.middle, fine, m.decoders.color))
        for _ in range(3):
            assert torch.equal(fine(p, (f_fine, f_mid)), ref.detach())
        with torch.no_grad():
            assert torch.equal(fine(p, (f_fine, f_mid)), ref.detach())
        torch.testing.assert_close(fine(p, torch.cat([f_fine, f_mid], -1)), ref.detach())
    assert made == [(8, 8), (16,)] and fine._plan is None
    with torch.no_grad():
        fine.output_linear.bias.add_(1.0)
    torch.testing.assert_close(fine(p, (f_fine, f_mid)), ref + 1.0)


NUMPY1_SCALAR = b"numpy.core.multiarray\nscalar\n"
NUMPY2_SCALAR = b"numpy._core.multiarray\nscalar\n"


def _numpy1_pickle(data: bytes) -> bytes:
    """A protocol-2 pickle as numpy 1 writes it: the scalar constructor under its numpy-1 name."""
    data = data.replace(b"c" + NUMPY2_SCALAR, b"c" + NUMPY1_SCALAR)
    assert b"c" + NUMPY1_SCALAR in data
    return data


def convonet_checkpoint(path, decoder: torch.nn.Module, zip_format: bool, scalar_type) -> None:
    """A file laid out as NICE-SLAM's pretrained/middle_fine.pt (or coarse.pt): a ConvONet
    training checkpoint (ConvONet's CheckpointIO.save). 'model' is the whole model's state dict,
    the point encoder's 'encoder.*' beside 'decoder.*' (middle_fine: 'decoder.coarse.*' = NICE-SLAM's
    middle decoder, 'decoder.fine.*'), float32 tensors; 'optimizer' its Adam state; 'epoch_it',
    'it' ints; 'loss_val_best' a numpy float (np.mean of the validation metric). Pickled as with
    numpy 1 (the published files predate numpy 2), in torch's zip or legacy format."""
    import io
    import zipfile

    from torch import nn

    model = nn.Module()
    model.encoder = nn.ModuleDict({"fc_pos": nn.Linear(3, 64), "fc_c": nn.Linear(32, 32)})
    model.decoder = decoder
    before = {k: v.clone() for k, v in model.state_dict().items()}
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    for p in model.parameters():
        p.grad = torch.zeros_like(p)
    opt.step()  # zero gradients: Adam state, parameters unchanged
    assert all(torch.equal(v, before[k]) for k, v in model.state_dict().items())
    ckpt = {"epoch_it": 412, "it": 300000, "loss_val_best": scalar_type(0.8731),
            "model": model.state_dict(), "optimizer": opt.state_dict()}
    if not zip_format:
        buf = io.BytesIO()
        torch.save(ckpt, buf, _use_new_zipfile_serialization=False)
        path.write_bytes(_numpy1_pickle(buf.getvalue()))
        return
    torch.save(ckpt, path)
    with zipfile.ZipFile(path) as z:
        entries = [(info, z.read(info)) for info in z.infolist()]
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as z:
        for info, data in entries:
            z.writestr(info, _numpy1_pickle(data) if info.filename.endswith("/data.pkl") else data)


@pytest.mark.parametrize("zip_format", [True, False], ids=["zip", "legacy"])
@pytest.mark.parametrize("scalar_type", [np.float64, np.float32])
def test_load_nice_checkpoint_as_published(tmp_path, zip_format, scalar_type):
    from torch import nn

    cfg = DecodersConfig()
    src = NiceDecoders(cfg, 32, coarse=True, generator=torch.Generator().manual_seed(5))
    convonet_checkpoint(tmp_path / "middle_fine.pt", nn.ModuleDict({"coarse": src.middle, "fine": src.fine}),
                        zip_format, scalar_type)
    convonet_checkpoint(tmp_path / "coarse.pt", src.coarse, zip_format, scalar_type)
    # a plain weights_only load refuses the numpy scalar: the file really carries one
    with pytest.raises(pickle.UnpicklingError, match="numpy.core.multiarray.scalar"):
        torch.load(tmp_path / "middle_fine.pt", weights_only=True)
    dst = NiceDecoders(cfg, 32, coarse=True, generator=torch.Generator().manual_seed(6))
    assert not torch.equal(dst.middle.embedder._B, src.middle.embedder._B)
    load_nice_checkpoint(dst, tmp_path / "middle_fine.pt", tmp_path / "coarse.pt")
    for name in ("middle", "fine", "coarse"):
        for (k, a), (_, b) in zip(getattr(src, name).state_dict().items(),
                                  getattr(dst, name).state_dict().items()):
            assert torch.equal(a, b), (name, k)
    assert not torch.equal(dst.color.embedder._B, src.color.embedder._B)  # colour stays online
    assert np.dtype not in torch.serialization.get_safe_globals()  # allowed for that load only

    # through SceneModel's config switch (a folder holding middle_fine.pt)
    gcfg = GridConfig(bound=[[0, 1], [0, 1], [0, 1]])
    m = SceneModel(gcfg, dataclasses.replace(cfg, geometry="nice", weights=str(tmp_path)), scene_bound(gcfg))
    assert torch.equal(m.decoders.fine.pts_linears[3].weight, src.fine.pts_linears[3].weight)


def test_load_nice_checkpoint_errors(tmp_path):
    dst = NiceDecoders(DecodersConfig(), 32)
    bad = tmp_path / "bad.pt"
    torch.save({"model": {"decoder.foo.weight": torch.zeros(1)}}, bad)
    with pytest.raises(DataError, match="bad.pt"):
        load_nice_checkpoint(dst, bad)
    (tmp_path / "junk.pt").write_text("not a checkpoint")
    with pytest.raises(DataError, match="junk.pt"):
        load_nice_checkpoint(dst, tmp_path / "junk.pt")
    with pytest.raises(DataError, match="missing.pt: NICE-SLAM's decoder weights not found .*"
                       "github.com/cvg/nice-slam.*--set decoders.geometry=pretrained"):
        load_nice_checkpoint(dst, tmp_path / "missing.pt")
    # numpy scalars are allowed, nothing else of numpy (an array needs numpy's _reconstruct)
    torch.save({"model": {}, "extra": np.zeros(3)}, tmp_path / "array.pt")
    with pytest.raises(DataError, match="array.pt: not a readable torch checkpoint .*_reconstruct"):
        load_nice_checkpoint(dst, tmp_path / "array.pt")
