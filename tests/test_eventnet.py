"""Event-Net (U-Net), the analytic event generator, training and the shipped weights."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from evennicer.config.schema import EventsConfig
from evennicer.errors import ConfigError, DataError
from evennicer.events.generators import (
    AnalyticEventGenerator,
    available_bundled,
    build_generator,
    bundled_weights,
    load_unet,
    save_weights,
)
from evennicer.events.unet import EventUNet, count_parameters, load_authors_state_dict

# --------------------------------------------------------------------------- fixtures


@pytest.fixture(autouse=True)
def _one_thread():
    """One torch thread: on the shared 2-core machine two threads thrash (measured 5-10x slower)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A smooth random colour texture (h, w, 3) float32 in [0.05, 0.95]."""
    base = rng.random((h // 5 + 2, w // 5 + 2, 3)).astype(np.float32)
    t = cv2.resize(base, (w, h), interpolation=cv2.INTER_CUBIC)
    fine = cv2.resize(rng.random((h // 3 + 2, w // 3 + 2, 3)).astype(np.float32), (w, h),
                      interpolation=cv2.INTER_LINEAR)
    return np.clip(0.6 * t + 0.4 * fine, 0.05, 0.95)


def write_shift_scene(root: Path, frames: int = 16, h: int = 48, w: int = 64, seed: int = 0,
                      speed: float = 2.0) -> Path:
    """A tiny Replica-layout scene: a texture sliding by ``speed`` px per frame (PNG frames)."""
    rng = np.random.default_rng(seed)
    tex = _texture(rng, h + 40, w + 40)
    (root / "results").mkdir(parents=True, exist_ok=True)
    for k in range(frames):
        M = np.float32([[1, 0, -(10 + speed * k)], [0, 1, -(10 + 0.4 * speed * k)]])
        img = cv2.warpAffine(tex, M, (w, h), flags=cv2.INTER_LINEAR)
        u8 = np.clip(np.round(img * 255), 0, 255).astype(np.uint8)
        cv2.imwrite(str(root / "results" / f"frame{k:06d}.png"), cv2.cvtColor(u8, cv2.COLOR_RGB2BGR))
    return root


def authors_state_dict(base: int = 64, heads: int = 2, seed: int = 0) -> dict[str, torch.Tensor]:
    """Key names and shapes of milesial's UNet / the authors' UNet_2heads, written out from
    milesial's U-Net (not from our module), with random values."""
    g = torch.Generator().manual_seed(seed)
    sd: dict[str, torch.Tensor] = {}

    def double_conv(prefix: str, cin: int, cout: int, mid: int | None = None):
        mid = cout if mid is None else mid
        for i, (co, ci) in ((0, (mid, cin)), (3, (cout, mid))):
            sd[f"{prefix}.double_conv.{i}.weight"] = torch.randn(co, ci, 3, 3, generator=g)
            bn = f"{prefix}.double_conv.{i + 1}"
            sd[f"{bn}.weight"] = torch.rand(co, generator=g) + 0.5
            sd[f"{bn}.bias"] = torch.randn(co, generator=g)
            sd[f"{bn}.running_mean"] = torch.randn(co, generator=g)
            sd[f"{bn}.running_var"] = torch.rand(co, generator=g) + 0.5
            sd[f"{bn}.num_batches_tracked"] = torch.tensor(1234)

    b = base
    double_conv("inc", 6, b)
    for i, (ci, co) in enumerate([(b, 2 * b), (2 * b, 4 * b), (4 * b, 8 * b), (8 * b, 8 * b)], 1):
        double_conv(f"down{i}.maxpool_conv.1", ci, co)
    for suffix in ([""] if heads == 1 else ["", "_2"]):
        for i, (ci, co) in enumerate([(16 * b, 4 * b), (8 * b, 2 * b), (4 * b, b), (2 * b, b)], 1):
            double_conv(f"up{i}{suffix}.conv", ci, co, ci // 2)
        sd[f"outc{suffix}.conv.weight"] = torch.randn(2, b, 1, 1, generator=g)
        sd[f"outc{suffix}.conv.bias"] = torch.randn(2, generator=g)
    return sd


# --------------------------------------------------------------------------- U-Net


@pytest.mark.parametrize("heads", [1, 2])
@pytest.mark.parametrize("hw", [(102, 180), (27, 48)])
def test_unet_odd_sizes(heads, hw):
    torch.manual_seed(0)
    net = EventUNet(base=8, heads=heads)
    ref, cur = torch.rand(2, 3, *hw), torch.rand(2, 3, *hw)
    for mode in (True, False):
        net.train(mode)
        out = net(ref, cur)
        assert out.shape == (2, 2, *hw)
        assert torch.isfinite(out).all()
    ev, lg = net.raw(torch.cat([ref, cur], 1))
    assert ev.shape == (2, 2, *hw)
    assert (lg is None) == (heads == 1)


def test_unet_too_small_raises():
    net = EventUNet(base=4, heads=1).eval()
    with pytest.raises(ValueError, match="smaller than 16x16"):
        net(torch.rand(1, 3, 12, 40), torch.rand(1, 3, 12, 40))


def test_unet_paper_size_matches_reference():
    net = EventUNet(base=64, heads=2)
    enc = sum(count_parameters(getattr(net, n)) for n in ("inc", "down1", "down2", "down3", "down4"))
    head = sum(count_parameters(getattr(net, n)) for n in ("up1", "up2", "up3", "up4", "outc"))
    assert abs(count_parameters(net) / 1e6 - 25.1) < 0.05  # the base-64 2-head U-Net: about 25.1 M
    assert abs(enc / 1e6 - 9.4) < 0.05 and abs(head / 1e6 - 7.85) < 0.05


@pytest.mark.parametrize("heads", [1, 2])
def test_gradient_reaches_current_image(heads):
    torch.manual_seed(1)
    net = EventUNet(base=8, heads=heads).eval().requires_grad_(False)
    ref = torch.rand(1, 3, 27, 48)
    cur = torch.rand(1, 3, 27, 48, requires_grad=True)
    net(ref, cur).square().sum().backward()
    assert cur.grad is not None and torch.isfinite(cur.grad).all()
    assert cur.grad.abs().sum() > 0
    assert all(p.grad is None for p in net.parameters())


def test_authors_state_dict_loads_strictly_into_base64():
    sd = authors_state_dict(64, 2)
    net = EventUNet(base=64, heads=2)
    assert set(net.state_dict()) == set(sd)  # the exact key set, nothing renamed
    load_authors_state_dict(net, sd)
    for k in ("inc.double_conv.0.weight", "down4.maxpool_conv.1.double_conv.4.running_var",
              "up1.conv.double_conv.0.weight", "up4_2.conv.double_conv.4.bias", "outc_2.conv.bias"):
        assert torch.equal(net.state_dict()[k], sd[k]), k
    assert int(net.state_dict()["inc.double_conv.1.num_batches_tracked"]) == 1234
    # single-head milesial UNet too
    net1 = EventUNet(base=64, heads=1)
    net1.load_state_dict(authors_state_dict(64, 1), strict=True)


def test_authors_state_dict_alternative_names_and_prefix(tmp_path):
    sd = authors_state_dict(16, 2, seed=3)
    alt = {}
    for k, v in sd.items():
        k2 = k.replace("_2.", "2.") if k.startswith(("up", "outc")) else k  # up1_2 -> up12, outc_2 -> outc2
        alt["module." + k2] = v
    assert "module.up12.conv.double_conv.0.weight" in alt
    net = EventUNet(base=16, heads=2)
    load_authors_state_dict(net, alt)
    k = "up1_2.conv.double_conv.0.weight"
    assert torch.equal(net.state_dict()[k], sd[k])
    # a bare state dict file (as the authors' .pth) loads through load_unet with its architecture
    p = tmp_path / "authors.pth"
    torch.save(alt, p)
    m = load_unet(p)
    assert (m.base, m.heads, m.out_scale) == (16, 2, 1.0)
    # in the tracker the target's down-sampling decides the gain, the authors' weights included
    g = build_generator(EventsConfig(generator="unet", weights=str(p), scale=0.5), "cpu")
    assert math.isclose(g.out_scale, 4.0, rel_tol=1e-6)


def test_wrong_architecture_is_a_one_line_error(tmp_path):
    net = EventUNet(base=16, heads=2)
    with pytest.raises(DataError, match="base 64"):
        load_authors_state_dict(net, authors_state_dict(64, 2))
    sd = authors_state_dict(16, 2)
    sd["up2.conv.double_conv.0.weight"] = torch.zeros(3, 3, 3, 3)
    with pytest.raises(DataError, match="shape mismatch"):
        load_authors_state_dict(net, sd)
    bad = tmp_path / "bad.pt"
    torch.save({"foo": torch.zeros(3)}, bad)
    with pytest.raises(DataError) as ei:
        load_unet(bad)
    assert str(bad) in str(ei.value) and "\n" not in str(ei.value)
    junk = tmp_path / "junk.pt"
    junk.write_text("not a torch file")
    with pytest.raises(DataError, match="not a PyTorch weights file"):
        load_unet(junk)
    with pytest.raises(DataError, match="missing"):
        load_unet(tmp_path / "nope.pt")


def test_save_and_load_roundtrip_keeps_out_scale(tmp_path):
    torch.manual_seed(0)
    net = EventUNet(base=8, heads=2).eval()
    net.out_scale = 44.4
    p = tmp_path / "w.pt"
    save_weights(p, net, {"scale": 0.15})
    m = load_unet(p).eval()
    x = torch.rand(1, 3, 27, 48), torch.rand(1, 3, 27, 48)
    assert torch.allclose(m(*x), net(*x))
    m2 = load_unet(p, area_factor=1.0).eval()  # per-pixel (NEAREST) GT: density units
    assert m2.out_scale == 1.0 and torch.allclose(m2(*x) * 44.4, net(*x), rtol=1e-5, atol=1e-5)
    g = build_generator(EventsConfig(generator="unet", weights=str(p), unet_base=8, scale=0.3), "cpu")
    assert math.isclose(g.out_scale, 1 / 0.09, rel_tol=1e-6)  # a quarter of the area at 2x scale
    g = build_generator(EventsConfig(generator="unet", weights=str(p), unet_base=8, scale=0.3,
                                     downsample="nearest"), "cpu")
    assert g.out_scale == 1.0  # the file's 44.4 does not decide what the target holds
    with pytest.raises(DataError, match="expected base 16"):
        load_unet(p, base=16)


# --------------------------------------------------------------------------- analytic model


def test_analytic_formula_and_gradient():
    g = torch.Generator().manual_seed(0)
    ref = torch.rand(2, 3, 10, 12, generator=g)
    cur = torch.rand(2, 3, 10, 12, generator=g)
    gen = AnalyticEventGenerator(contrast=0.1, eps=1e-3)
    out = gen(ref, cur)
    w = torch.tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)
    d = torch.log((cur * w).sum(1) + 1e-3) - torch.log((ref * w).sum(1) + 1e-3)
    assert torch.allclose(out[:, 1], torch.relu(d) / 0.1, atol=1e-5)
    assert torch.allclose(out[:, 0], torch.relu(-d) / 0.1, atol=1e-5)
    assert ((out[:, 0] > 0) & (out[:, 1] > 0)).sum() == 0  # one polarity per pixel
    cur = cur.clone().requires_grad_(True)
    gen(ref, cur).sum().backward()
    assert cur.grad.abs().sum() > 0
    assert list(gen.parameters()) == []


def test_analytic_clamps_straight_through():
    gen = AnalyticEventGenerator()
    ref = torch.full((1, 3, 4, 4), 0.5)
    cur = torch.full((1, 3, 4, 4), 1.3, requires_grad=True)  # a render outside [0, 1]
    out = gen(ref, cur)
    expect = math.log(1.0 + 1e-3) - math.log(0.5 + 1e-3)
    assert torch.allclose(out[:, 1], torch.full((1, 4, 4), expect / 0.1), atol=1e-4)  # value as if 1.0
    out.sum().backward()
    assert (cur.grad > 0).all() and torch.isfinite(cur.grad).all()  # still pushed, finite
    cur2 = torch.full((1, 3, 2, 2), -0.2, requires_grad=True)
    gen(ref[..., :2, :2], cur2).sum().backward()
    assert torch.isfinite(cur2.grad).all() and cur2.grad.abs().max() <= 1.0 / (1e-3 * 0.1) + 1


def test_analytic_equals_per_pair_simulator_before_flooring():
    from evennicer.events.pairs import pair_counts

    rng = np.random.default_rng(2)
    a = (rng.random((30, 40, 3)) * 255).astype(np.uint8)
    b = np.clip(a.astype(np.int32) + rng.integers(-60, 61, a.shape), 0, 255).astype(np.uint8)
    sim = pair_counts(a, b)  # (2, H, W) [neg, pos], floored
    t = [torch.from_numpy(x).permute(2, 0, 1)[None].float() / 255.0 for x in (a, b)]
    ana = AnalyticEventGenerator(contrast=0.1, eps=1e-3)(*t)[0].numpy()
    assert sim.shape == ana.shape
    diff = ana - sim
    assert diff.min() > -1e-3 and diff.max() < 1 + 1e-3  # floor(analytic) = simulator
    assert (np.floor(ana + 1e-5) == sim).mean() > 0.999
    assert sim.sum() > 100


# --------------------------------------------------------------------------- build_generator


def test_build_generator_analytic_and_errors(tmp_path):
    gen = build_generator(EventsConfig(generator="analytic", contrast=0.2), "cpu")
    assert isinstance(gen, AnalyticEventGenerator) and gen.contrast == 0.2
    assert math.isclose(gen.gain, 1 / 0.15 ** 2, rel_tol=1e-6)  # area-summed GT at scale 0.15
    g1 = build_generator(EventsConfig(generator="analytic", downsample="nearest"), "cpu")
    assert g1.gain == 1.0  # point-sampled GT: one full-resolution pixel per count
    x = torch.rand(1, 3, 8, 8), torch.rand(1, 3, 8, 8)
    assert torch.allclose(gen(*x) * 0.2, g1(*x) * 0.1 * gen.gain, rtol=1e-5)
    assert build_generator(EventsConfig(generator="analytic", scale=1.0), "cpu").gain == 1.0
    with pytest.raises(ConfigError, match="no bundled Event-Net"):
        build_generator(EventsConfig(generator="unet", unet_base=7), "cpu")
    with pytest.raises(DataError, match="missing"):
        build_generator(EventsConfig(generator="unet", weights=str(tmp_path / "x.pt")), "cpu")


def test_build_generator_unet_from_package_is_frozen():
    cfg = EventsConfig(generator="unet")
    assert bundled_weights(cfg.unet_base, cfg.unet_heads).is_file()
    assert sum(p.stat().st_size for p in available_bundled()) <= 10 * 2 ** 20
    gen = build_generator(cfg, torch.device("cpu"))
    assert isinstance(gen, EventUNet) and not gen.training
    assert all(not p.requires_grad for p in gen.parameters())
    assert gen.out_scale > 1
    cur = torch.rand(1, 3, 27, 48, requires_grad=True)
    gen(torch.rand(1, 3, 27, 48), cur).sum().backward()
    assert cur.grad.abs().sum() > 0


# --------------------------------------------------------------------------- training


def _opts(tmp_path, scene, **kw):
    from evennicer.events.train import TrainOptions

    base = dict(data=[str(scene)], out=str(tmp_path / "w.pt"), val=[str(scene)], tau_max=3, scale=1.0,
                base=8, heads=2, steps=40, batch=8, lr=3e-3, seed=0, ckpt_every=20, val_every=20,
                val_pairs=24, progress=False)
    base.update(kw)
    return TrainOptions(**base)


def test_training_lowers_the_loss(tmp_path):
    from evennicer.events.train import evaluate, prepare_scene, train, val_rows

    scene = write_shift_scene(tmp_path / "scene", frames=14)
    opts = _opts(tmp_path, scene)
    sc = [prepare_scene(scene, opts.scale)]
    assert sc[0].source == "pairs" and sc[0].cum[-1].sum() > 0
    rows = val_rows(sc, opts.tau_max, 24, seed=123)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(opts.seed)
        init = EventUNet(base=8, heads=2)
    before = evaluate(init, sc, rows)
    summary = train(opts, log=lambda m: None)
    after = evaluate(load_unet(opts.out), sc, rows)
    # stated margin: at least 20 % below both the untrained net and "predict zero"
    assert after["unet"] <= 0.8 * min(before["unet"], before["zero"]), (before, after)
    assert summary["steps"] == 40 and summary["sources"] == {"scene": "pairs"}
    assert Path(opts.out + ".ckpt").is_file()


def test_training_resume_matches_uninterrupted(tmp_path):
    from evennicer.events.train import train

    scene = write_shift_scene(tmp_path / "scene", frames=10, h=32, w=48)
    kw = dict(steps=12, ckpt_every=5, val=[], augment=True, batch=4)
    a = _opts(tmp_path, scene, out=str(tmp_path / "a.pt"), **kw)
    train(a, log=lambda m: None)
    b = _opts(tmp_path, scene, out=str(tmp_path / "b.pt"), stop_after=7, **kw)
    s1 = train(b, log=lambda m: None)
    assert s1["stopped"] and s1["steps"] == 7 and not Path(b.out).exists()
    assert torch.load(tmp_path / "b.pt.ckpt", weights_only=True)["step"] == 7
    b.resume, b.stop_after = True, None
    s2 = train(b, log=lambda m: None)
    assert s2["steps"] == 12 and not s2["stopped"]
    sa, sb = load_unet(a.out).state_dict(), load_unet(b.out).state_dict()
    for k in sa:  # same optimiser, RNG and BN state: the same weights as without interruption
        assert torch.allclose(sa[k].float(), sb[k].float(), atol=1e-6), k


def test_training_is_seeded(tmp_path):
    from evennicer.events.train import train

    scene = write_shift_scene(tmp_path / "scene", frames=8, h=32, w=48)
    outs = []
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        o = _opts(tmp_path, scene, out=str(tmp_path / f"{name}.pt"), steps=4, val=[], batch=4,
                  augment=True, seed=seed)
        train(o, log=lambda m: None)
        outs.append(load_unet(o.out).state_dict()["outc.conv.weight"])
    assert torch.equal(outs[0], outs[1]) and not torch.equal(outs[0], outs[2])


def test_augment_batch_shapes_and_polarity_swap():
    from evennicer.events.train import augment_batch

    g = torch.Generator().manual_seed(0)
    ref, cur = torch.rand(16, 3, 20, 24), torch.rand(16, 3, 20, 24)
    tgt = torch.zeros(16, 2, 20, 24)
    tgt[:, 1] = 1.0  # all positive
    r2, c2, t2 = augment_batch(ref, cur, tgt, g)
    assert r2.shape == ref.shape and c2.shape == cur.shape and t2.shape == tgt.shape
    swapped = t2[:, 0].amax((1, 2)) > 0
    assert 0 < int(swapped.sum()) < 16  # some samples reversed in time: polarity swapped
    # a reversed sample's reference is its (degradation-free) former current image, flipped or not
    i = int(torch.nonzero(swapped)[0])
    cands = [cur[i], cur[i].flip(-1), cur[i].flip(-2), cur[i].flip(-1).flip(-2)]
    assert any(torch.equal(r2[i], c) for c in cands)


def test_cli_errors_are_one_line(tmp_path, capsys):
    from evennicer.cli.main import main

    rc = main(["train-eventnet", "--data", str(tmp_path / "missing"), "--out", str(tmp_path / "w.pt"),
               "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "missing" in err and err.count("\n") == 1
    (tmp_path / "empty" / "results").mkdir(parents=True)
    rc = main(["train-eventnet", "--data", str(tmp_path / "empty"), "--out", str(tmp_path / "w.pt"),
               "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "frame" in err and err.count("\n") == 1
    rc = main(["train-eventnet", "--data", str(tmp_path / "empty"), "--out", str(tmp_path / "w.pt"),
               "--scale", "0", "--quiet"])
    assert rc == 2 and "--scale" in capsys.readouterr().err
    assert not (tmp_path / "w.pt").exists()


def test_cli_trains_and_resume_rejects_wrong_architecture(tmp_path, capsys):
    from evennicer.cli.main import main

    scene = write_shift_scene(tmp_path / "scene", frames=8, h=32, w=48)
    out = tmp_path / "w.pt"
    args = ["train-eventnet", "--data", str(scene), "--out", str(out), "--scale", "1", "--base", "4",
            "--steps", "3", "--batch", "2", "--tau-max", "2", "--quiet"]
    assert main(args) == 0 and out.is_file()
    rc = main(args[:-1] + ["--base", "8", "--resume", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "base 4" in err and err.count("\n") == 1
    # a weights file of the wrong architecture in the config: one-line error, not a traceback
    with pytest.raises(DataError, match="base 4"):
        build_generator(EventsConfig(generator="unet", weights=str(out), unet_base=16), "cpu")


@pytest.fixture(scope="module")
def synth_scene(tmp_path_factory) -> Path:
    """Six frames of a synthetic preset that the shipped weights were NOT trained on."""
    from evennicer.data.synth import generate

    out = tmp_path_factory.mktemp("synth") / "room2"
    return generate("room2", out, frames=6, width=320, height=180, seed=11, progress=False, supersample=1)


def test_shipped_weights_beat_predicting_zero_on_a_synthetic_pair(synth_scene):
    from evennicer.events.train import prepare_scene

    sc = prepare_scene(synth_scene, 0.15)  # per-pair events in memory, 48x27 like the SLAM
    assert sc.imgs.shape[-2:] == (27, 48)
    gen = build_generator(EventsConfig(generator="unet", scale=0.15), "cpu")
    with torch.no_grad():
        ref = sc.imgs[0:1].expand(5, -1, -1, -1)
        cur = sc.imgs[1:6]
        tgt = sc.cum[1:6] - sc.cum[0:1]  # gaps 1..5 from frame 0
        pred = gen(ref, cur)
    mse_net = torch.mean((pred - tgt) ** 2).item()
    mse_zero = torch.mean(tgt ** 2).item()
    assert tgt.sum() > 0
    assert mse_net < 0.9 * mse_zero, (mse_net, mse_zero)
