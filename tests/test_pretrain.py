"""Decoder pretraining: sample labels, training improves occupancy accuracy, weight file round trip,
CLI argument errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from evennicer.cli.main import main as cli_main
from evennicer.config.schema import DecodersConfig, GridConfig
from evennicer.errors import DataError
from evennicer.slam.model import SceneModel, load_geometry_weights, scene_bound
from evennicer.slam.model.decoders import NiceDecoders
from evennicer.slam.pretrain import (
    PretrainOptions,
    occupancy_samples,
    pretrain,
    save_weights,
)


def test_occupancy_sample_labels():
    opts = PretrainOptions(free_samples=5, near_samples=2, behind_samples=3)
    o = np.zeros((4, 3))
    d = np.tile([0.0, 0.0, 1.0], (4, 1))
    depth = np.array([1.0, 2.0, 0.5, 3.0])
    pts, lab = occupancy_samples(o, d, depth, opts, np.random.default_rng(0))
    assert pts.shape == (40, 3) and lab.shape == (40,)
    z = pts[:, 2].reshape(4, 10)
    lab = lab.reshape(4, 10)
    assert np.all(lab[:, :7] == 0) and np.all(lab[:, 7:] == 1)
    assert np.all(z[:, :7] < depth[:, None]) and np.all(z[:, 7:] > depth[:, None])
    assert np.all(z[:, 7:] <= depth[:, None] + 0.08 + 1e-6)
    assert np.all(z[:, :5] >= 0.05 - 1e-6)


@pytest.fixture(scope="module")
def tiny_run():
    opts = PretrainOptions(presets=["bare"], seeds=[1000], views=2, width=24, height=16,
                           iters_middle=40, iters_fine=20, batch=256, seed=0)
    cfg = DecodersConfig(fourier_scale=5.0)
    dec, report = pretrain(opts, cfg, c_dim=8)
    return opts, cfg, dec, report


def test_pretraining_learns_occupancy(tiny_run):
    _, _, dec, report = tiny_run
    assert report["samples"] > 1000
    assert report["middle"]["accuracy"] > 0.8
    assert report["fine"]["accuracy"] >= report["middle"]["accuracy"] - 0.05
    assert report["fine"]["loss"] < 0.693 / 2  # far below chance BCE


def test_weight_file_roundtrip(tiny_run, tmp_path):
    _, cfg, dec, _ = tiny_run
    path = save_weights(dec, tmp_path / "dec.pt", {"note": "test"})
    gcfg = GridConfig(bound=[[0, 1], [0, 1], [0, 1]], c_dim=8)
    pre = dataclasses.replace(cfg, geometry="pretrained", weights=str(path))
    m = SceneModel(gcfg, pre, scene_bound(gcfg))
    for a, b in zip(dec.middle.state_dict().values(), m.decoders.middle.state_dict().values()):
        assert torch.equal(a, b)
    for a, b in zip(dec.fine.state_dict().values(), m.decoders.fine.state_dict().values()):
        assert torch.equal(a, b)
    fresh = NiceDecoders(cfg, 8)
    assert load_geometry_weights(fresh, path) == {"note": "test"}
    with pytest.raises(DataError, match="shapes"):
        load_geometry_weights(NiceDecoders(cfg, 32), path)  # c_dim mismatch
    torch.save({"model": {}}, tmp_path / "other.pt")
    with pytest.raises(DataError, match="other.pt"):
        load_geometry_weights(fresh, tmp_path / "other.pt")


def test_cli_rejects_bad_arguments(tmp_path, capsys):
    out = str(tmp_path / "x.pt")
    assert cli_main(["pretrain-decoders", "--out", out, "--presets", "nosuchroom", "--quiet"]) == 2
    assert "nosuchroom" in capsys.readouterr().err
    assert cli_main(["pretrain-decoders", "--out", out, "--seeds", "1000", "--held-out", "room0:1000",
                     "--presets", "room0", "--quiet"]) == 2
    assert "held-out" in capsys.readouterr().err
    assert cli_main(["pretrain-decoders", "--out", out, "--size", "axb", "--quiet"]) == 2
    assert not (tmp_path / "x.pt").exists()
