"""Compiled texturing and rendering (``synth.textures.shade_grouped``, ``Scene.render``) against
the NumPy reference (``textures.albedo``, ``Scene._colour_numpy``)."""

from __future__ import annotations

import numpy as np
import pytest

from evennicer.data.synth import Scene, bare_spec, build_scene
from evennicer.data.synth import scene as scene_mod
from evennicer.data.synth.textures import albedo, pack_textures, shade_grouped
from evennicer.geometry import PinholeCamera

TEXTURES = [
    {"type": "plain", "c": [0.8, 0.7, 0.6], "seed": 3},
    {"type": "plain", "c": [0.2, 0.3, 0.9], "amp": 0.3, "scale": 0.2, "seed": 11},
    {"type": "noise", "c1": [0.1, 0.2, 0.3], "c2": [0.9, 0.8, 0.5], "seed": 5},
    {"type": "noise", "c1": [0.6, 0.1, 0.1], "c2": [0.2, 0.9, 0.4], "octaves": 5, "contrast": 4.0,
     "scale": 0.07, "seed": 12},
    {"type": "wood", "c1": [0.55, 0.35, 0.2], "c2": [0.3, 0.18, 0.1], "seed": 7},
    {"type": "wood", "c1": [0.7, 0.5, 0.3], "c2": [0.4, 0.25, 0.1], "along": "t", "plank": 0.1,
     "grain": 50.0, "length": 0.6, "gap": 0.08, "seed": 8},
    {"type": "tiles", "c1": [0.9, 0.9, 0.85], "c2": [0.7, 0.7, 0.75], "seed": 2},
    {"type": "tiles", "c1": [0.1, 0.1, 0.1], "c2": [0.9, 0.9, 0.9], "checker": True, "size": 0.2,
     "grout": 0.02, "cg": [0.5, 0.4, 0.3], "seed": 4},
    {"type": "stripes", "c1": [0.2, 0.4, 0.6], "c2": [0.9, 0.9, 0.2], "angle": 0.7, "seed": 9},
    {"type": "checker", "c1": [0.1, 0.1, 0.2], "c2": [0.95, 0.9, 0.9], "size": 0.15, "seed": 10},
    {"type": "speckle", "c1": [0.4, 0.4, 0.4], "c2": [0.6, 0.55, 0.5], "c3": [0.05, 0.05, 0.05],
     "seed": 13},
    {"type": "poster", "half": [0.4, 0.3], "bg": [0.9, 0.85, 0.7], "bg2": [0.3, 0.5, 0.8],
     "shapes": [{"kind": "disc", "x": 0.3, "y": 0.6, "r": 0.3, "c": [0.9, 0.1, 0.1]},
                {"kind": "rect", "x": 0.6, "y": 0.4, "w": 0.3, "h": 0.5, "c": [0.1, 0.6, 0.2]},
                {"kind": "band", "fx": 3.0, "fy": 1.0, "w": 0.2, "c": [0.1, 0.1, 0.7]},
                {"kind": "wave", "c": [1.0, 1.0, 1.0]}],
     "seed": 14},
]


def _compiled_albedo(tex: dict, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    code, par, shp, nshp, table = pack_textures([tex])
    col = np.full((len(s), 3), -1.0, dtype=np.float32)
    one = np.ones(len(s), np.float32)
    shade_grouped(np.zeros(len(s), np.int64), s, t, one, code, par, shp, nshp, table, col)
    return col


@pytest.mark.parametrize("tex", TEXTURES, ids=[f"{t['type']}{i}" for i, t in enumerate(TEXTURES)])
def test_compiled_texture_equals_numpy_reference(tex):
    rng = np.random.default_rng(0)
    s = rng.uniform(-3.0, 3.0, 40000).astype(np.float32)
    t = rng.uniform(-2.0, 2.0, 40000).astype(np.float32)
    if tex["type"] == "poster":
        s *= np.float32(0.15)
        t *= np.float32(0.16)
    ref = albedo(tex, s, t).astype(np.float32)
    got = _compiled_albedo(tex, s, t)
    d = np.abs(got - ref).max(1)
    assert ref.std(0).max() > 0.005  # the sample shows the texture's variation (plain: low)
    # the same float32 operations: equal up to last-bit differences of sin/atan2/pow between
    # NumPy's SIMD code and libm, which can flip a point on a painted edge now and then
    assert np.mean(d == 0) > 0.8
    assert np.quantile(d, 0.999) < 1e-5
    assert np.mean(d > 1e-3) < 1e-3


def test_compiled_texture_skips_unmarked_points():
    s = np.zeros(4, np.float32)
    code, par, shp, nshp, table = pack_textures(TEXTURES[:2])
    col = np.full((4, 3), 7.0, dtype=np.float32)
    slot = np.array([0, -1, 1, -1])
    shade_grouped(slot, s, s, np.ones(4, np.float32), code, par, shp, nshp, table, col)
    assert np.all(col[[1, 3]] == 7.0) and np.all(col[[0, 2]] <= 1.0)
    np.testing.assert_allclose(col[2], albedo(TEXTURES[1], s[:1], s[:1])[0], atol=1e-6)


def test_pack_textures_rejects_unknown_types():
    with pytest.raises(ValueError, match="unknown texture"):
        pack_textures([{"type": "marble"}])
    with pytest.raises(ValueError, match="octaves"):
        pack_textures([{"type": "noise", "c1": [0, 0, 0], "c2": [1, 1, 1], "octaves": 12}])


@pytest.mark.parametrize("name", ["room0", "office2"])
def test_scene_colour_equals_numpy_reference(name):
    scene = build_scene(name, seed=1, frames=30)
    cam = PinholeCamera(48, 64, 40.0, 40.0, 31.5, 23.5)
    pts, tri = [], []
    for tm in (0.1, 0.6):
        c2w = scene.pose_at(tm)
        v, u = np.mgrid[0:48, 0:64].reshape(2, -1).astype(np.float32)
        d = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], 1)
        t, ids, dw = scene.cast(c2w, d)
        ok = ids >= 0
        pts.append(c2w[:3, 3].astype(np.float32) + t[ok, None] * dw[ok])
        tri.append(ids[ok])
    pts, tri = np.concatenate(pts), np.concatenate(tri)
    slot, part = scene.tri_slot[tri], scene.tri_part[tri]
    got = scene._colour(pts, slot, part)
    ref = scene._colour_numpy(pts, slot, part)
    d = np.abs(got - ref).max(1)
    assert np.mean(d == 0) > 0.8
    assert np.quantile(d, 0.999) < 1e-5
    assert np.mean(d > 1e-3) < 2e-3
    np.testing.assert_array_equal(scene.surface_colour(pts, tri), got)


def _reference_render(scene: Scene, c2w: np.ndarray, cam: PinholeCamera, k: int) -> np.ndarray:
    """Colour as the NumPy renderer made it: mean over the k x k sub-rays of the reference colours."""
    dirs, _, _ = scene._dirs(cam, k)
    t, ids, dw = scene.cast(c2w, dirs)
    hw = cam.height * cam.width
    n = k * k * hw
    col = np.zeros((n, 3), np.float32)
    ok = np.flatnonzero(ids[:n] >= 0)
    p = c2w[:3, 3].astype(np.float32) + t[ok, None] * dw[ok]
    col[ok] = scene._colour_numpy(p, scene.tri_slot[ids[ok]], scene.tri_part[ids[ok]])
    return col.reshape(k * k, hw, 3).mean(0).reshape(cam.height, cam.width, 3)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_render_equals_mean_of_reference_colours(k):
    scene = build_scene("office1", seed=0, frames=30, width=96, height=54)
    c2w = scene.pose_at(0.4)
    rgb, depth = scene.render(c2w, supersample=k)
    ref = _reference_render(scene, c2w, scene.camera, k)
    d = np.abs(rgb - ref).max(-1)
    assert np.quantile(d, 0.999) < 1e-5
    assert np.mean(d > 1e-3) < 2e-3
    assert rgb.dtype == np.float32 and depth.dtype == np.float32


def test_render_does_not_depend_on_the_split(monkeypatch):
    scene = build_scene("room2", seed=3, frames=30, width=160, height=90)
    c2w = scene.pose_at(0.5)
    monkeypatch.setattr(scene_mod, "CHUNKS_PER_THREAD", 1)
    monkeypatch.setattr(scene_mod, "COLOUR_THREADS", 1)
    scene._tls.cache = {}
    rgb1, d1 = scene.render(c2w)
    monkeypatch.setattr(scene_mod, "CHUNKS_PER_THREAD", 5)
    monkeypatch.setattr(scene_mod, "COLOUR_THREADS", 2)
    scene._tls.cache = {}
    assert len(scene._chunks(scene.camera, 2)) == 10
    rgb2, d2 = scene.render(c2w)
    np.testing.assert_array_equal(rgb1, rgb2)
    np.testing.assert_array_equal(d1, d2)


def test_misses_are_black_with_zero_depth():
    from evennicer.data.synth.trajectory import look_at

    scene = Scene(bare_spec(size=(4.0, 4.0, 2.6)))
    cam = PinholeCamera(48, 64, 30.0, 30.0, 31.5, 23.5)
    eye = np.array([[-2.5, 0.0, 1.3]])  # 0.5 m outside the -x wall
    c2w = look_at(eye, np.array([[0.0, 0.0, 1.3]]), np.zeros(1))[0]  # at the room from outside
    rgb, depth = scene.render(c2w, cam, supersample=2)
    assert np.all(depth > 0) and rgb.min() > 0  # the outer side of the -x wall fills the view
    c2w = look_at(eye, np.array([[-9.0, 0.0, 1.3]]), np.zeros(1))[0]  # away from the room
    rgb, depth = scene.render(c2w, cam, supersample=2)
    assert np.all(depth == 0) and np.all(rgb == 0)
    t, ids, _ = scene.cast(c2w, np.array([[0.0, 0.0, 1.0]], np.float32))
    assert ids[0] == -1 and not np.isfinite(t[0])
