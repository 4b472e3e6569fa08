"""``evennicer synth --motion handheld``: TUM fr1/rpy-like statistics, collision-free, rebuilt exactly."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evennicer.cli.main import main as cli_main
from evennicer.config import CameraConfig, DataConfig
from evennicer.data import SyntheticDataset
from evennicer.data.synth import build_scene, generate, load_scene, motion_stats
from evennicer.data.synth.trajectory import (
    HANDHELD_BURST,
    HandheldTrajectory,
    Trajectory,
    trajectory_from_dict,
)
from evennicer.errors import DataError
from evennicer.geometry import rotation_angle_deg

FPS = 30.0


def _speeds(poses: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Angular (deg/s) and linear (m/s) speed between consecutive poses (N, 4, 4) dt apart."""
    rel = np.swapaxes(poses[:-1, :3, :3], 1, 2) @ poses[1:, :3, :3]
    return rotation_angle_deg(rel) / dt, np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1) / dt


@pytest.mark.parametrize("preset,seed", [("room0", 0), ("office3", 2)])
def test_handheld_statistics_resemble_fr1_rpy(preset, seed):
    scene = build_scene(preset, seed, frames=150, motion="handheld")
    assert isinstance(scene.trajectory, HandheldTrajectory)
    poses = scene.pose_at(scene.timestamps)
    rot, lin = _speeds(poses, 1 / FPS)
    assert np.median(rot) == pytest.approx(70.0, rel=0.03)  # fr1/rpy: 67 deg/s
    assert np.percentile(rot, 90) >= 100.0  # fr1/rpy: 111
    assert np.percentile(rot, 90) >= HANDHELD_BURST * np.median(rot) - 1e-6
    # the centre speeds up, nearly stops and turns back
    assert lin.max() <= 0.3 + 1e-6 and lin.max() > 0.2 and lin.min() < 0.1
    v = np.diff(scene.trajectory.centres(np.arange(0, 5.0, 0.1)), axis=0)
    turns = int(((v[1:] * v[:-1]).sum(1) < 0).sum())
    assert turns >= 2  # at least one reversal in each 2.5 s
    # the view swings back and forth about the vertical: yaw speed changes sign again and again
    fwd = poses[:, :3, 2]
    yaw = np.unwrap(np.arctan2(fwd[:, 1], fwd[:, 0]))
    assert int((np.diff(np.sign(np.diff(yaw))) != 0).sum()) >= 4
    st = motion_stats(poses, FPS)
    assert st["angular_speed_median_dps"] == pytest.approx(np.median(rot))
    assert st["linear_speed_max_mps"] == pytest.approx(lin.max())


def test_handheld_is_collision_free_between_frames():
    scene = build_scene("office4", 1, frames=150, motion="handheld")
    t = np.linspace(-0.5, scene.timestamps[-1] + 0.5, 1600)  # blur and events sample beyond the frames
    c = scene.trajectory.centres(t)
    assert scene.distance(c).min() >= 0.3
    assert not scene.inside_objects(c).any() and not scene.outside_room(c, 0.3).any()
    R = scene.pose_at(t)[:, :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)


def test_angular_and_translation_speed_can_be_set():
    slow = build_scene("room1", 0, frames=90, motion="handheld", angular_speed=30.0, speed=0.5)
    rot, lin = _speeds(slow.pose_at(slow.timestamps), 1 / FPS)
    assert np.median(rot) == pytest.approx(30.0, rel=0.03)
    assert lin.max() <= 0.15 + 1e-6


def test_handheld_rebuilds_exactly_and_differs_by_preset_and_seed():
    a = build_scene("room0", 0, frames=60, motion="handheld")
    d = json.loads(json.dumps(a.trajectory.to_dict()))
    b = trajectory_from_dict(d)
    t = np.linspace(-0.4, 2.4, 57)
    np.testing.assert_array_equal(b.pose_at(t), a.pose_at(t))
    assert isinstance(trajectory_from_dict({k: v for k, v in build_scene("room0", 0, frames=20)
                                            .trajectory.to_dict().items()}), Trajectory)
    for other in (build_scene("room0", 1, frames=60, motion="handheld"),
                  build_scene("room1", 0, frames=60, motion="handheld")):
        assert np.abs(other.pose_at(t) - a.pose_at(t)).max() > 0.1
    with pytest.raises(ValueError, match="unknown trajectory kind"):
        trajectory_from_dict({"kind": "teleport"})


def test_generate_handheld_files_rebuild_the_scene(tmp_path):
    out = generate("office2", tmp_path / "hh", frames=12, width=64, height=48, motion="handheld", seed=1,
                   progress=False)
    meta = json.loads((out / "meta.json").read_text())
    assert meta["motion_model"] == "handheld" and meta["trajectory"]["kind"] == "handheld"
    assert meta["motion"]["angular_speed_median_dps"] > 40
    ds = SyntheticDataset(CameraConfig(), DataConfig(path=str(out), dataset="synthetic"))
    scene = load_scene(out)
    np.testing.assert_allclose(ds.poses, scene.pose_at(ds.timestamps), atol=1e-8)


def test_handheld_bad_options_are_one_line_errors(tmp_path, capsys):
    with pytest.raises(DataError, match="fast"):
        build_scene("room0", 0, frames=5, motion="handheld", fast=True)
    with pytest.raises(DataError, match="motion"):
        build_scene("room0", 0, frames=5, motion="wobbly")
    with pytest.raises(DataError, match="angular_speed"):
        generate("room0", tmp_path / "a", frames=5, motion="handheld", angular_speed=float("nan"))
    rc = cli_main(["synth", "room0", "--out", str(tmp_path / "x"), "--frames", "5", "--motion", "handheld",
                   "--fast"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "fast" in err
    assert not (tmp_path / "x").exists() and not (tmp_path / "a").exists()
