"""The event term at the paper's scale s = 0.15 (issue 23), every preset (``events/default``,
``paper``, ``faithful``) built by the real builder ``slam.event_loss.build_terms``.

Scene: the synthetic room0 (``data.synth.build_scene``) at 160 x 120 (so that s = 0.15 gives an
18 x 24 event render, which the U-Net accepts), 10 frames, τ = 5, tested on the event-only frame 6
(reference frame 5). Events: the ESIM stream simulator on the frames.

* Event mass: the frames are rendered by test_evennicer's GT stand-in (a voxelised copy of the
  scene), which is also the model, so no map error enters. Predicted / target mass on the two
  whole τ windows (tracked at t = 5 and 10), analytic generator: default 1.12 / 1.07, paper
  1.00 / 1.74, faithful 1.21 / 1.33; the faithful preset gave 72 / 150 with the area-sum gain
  it had before issue 23 and 1.62 / 3.38 with NEAREST on torchvision's floor grid. The bundled
  U-Net (not asserted): paper 1.24 / 2.43, faithful 1.60 / 2.49.
* Lowest at the true pose: a *fitted* NICE map. The frames are the scene's own ray-cast renders
  (2x supersampled); the map is fitted by the real ``Mapper`` on the two RGB-D frames a τ = 5
  run has mapped before frame 6 (0 and 5, at their GT poses, no bundle adjustment), with the
  synthetic preset's settings but fewer iterations (:data:`FIT`).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

import slam_toy
from evennicer.config import load_config
from evennicer.data import Dataset, Frame, SparseRGBD
from evennicer.geometry import PinholeCamera, backproject
from evennicer.slam import event_loss as el
from evennicer.slam.render import render_image
from test_evennicer import GTStandIn

CPU = torch.device("cpu")
# the field of view of test_evennicer's 64 x 48 camera (fx 80), at 2.5x the pixels
CAM = PinholeCamera(120, 160, 200.0, 200.0, 79.5, 59.5)
N_FRAMES, TAU, T_TEST, SCALE = 11, 5, 6, 0.15
MODES = ("default", "paper", "faithful")
#: the fitted map: the synthetic preset with fewer iterations and rays, no bundle adjustment
FIT = ["mapping.iters_first=150", "mapping.iters=60", "mapping.pixels=500", "mapping.ba=false"]


class EventFrames(Dataset):
    """Frames (rgb (H, W, 3) float32, depth) at GT poses, with ESIM stream events."""

    def __init__(self, rgbs, depths, poses, timestamps):
        self.camera = CAM
        self.timestamps = np.asarray(timestamps, dtype=np.float64)
        self.poses = np.asarray(poses, dtype=np.float64)
        self.rgb = [np.asarray(r, np.float32) for r in rgbs]
        self.depth = [np.asarray(d, np.float32) for d in depths]
        self.ev = slam_toy.stream_event_counts(self.rgb, self.timestamps, CAM.height, CAM.width)
        self.event_source = lambda i: self.ev[i]

    def __len__(self) -> int:
        return len(self.timestamps)

    def __getitem__(self, i: int) -> Frame:
        return Frame(i, float(self.timestamps[i]), self.rgb[i], self.depth[i],
                     self.poses[i].copy(), self.ev[i])


def make_scene():
    """(the synthetic scene, its GT poses (N, 4, 4), its ray-cast (rgb, depth) at them)."""
    from evennicer.data.synth import build_scene

    sc = build_scene("room0", 0, frames=N_FRAMES, width=CAM.width, height=CAM.height, speed=1.5)
    poses = sc.pose_at(sc.timestamps)
    views = [sc.render(P, CAM, supersample=2) for P in poses]
    return sc, poses, views


def make_standin_world(scene):
    """(GT stand-in model, frames rendered by it with their events)."""
    sc, poses, views = scene
    depths = [d for _, d in views]
    pts = np.concatenate([backproject(CAM, d, P) for d, P in zip(depths, poses)])
    model = GTStandIn(sc, np.stack([pts.min(0) - 0.25, pts.max(0) + 0.25], 1))
    rc = load_config(None, ["rendering.n_samples=16", "rendering.n_surface=8"]).rendering
    rgbs = []
    with torch.no_grad():
        for P, d in zip(poses, depths):
            out = render_image(model, CAM, torch.as_tensor(P, dtype=torch.float32), rc,
                               depth=torch.as_tensor(d))
            rgbs.append(out.rgb.clamp(0, 1).numpy())
    return model, EventFrames(rgbs, depths, poses, sc.timestamps)


def fit_map(ds: EventFrames, frames: list[int]):
    """A NICE map fitted by the real mapper on ``frames`` at their GT poses (:data:`FIT`)."""
    from evennicer.slam.keyframes import Keyframe
    from evennicer.slam.mapper import Mapper
    from evennicer.slam.model import SceneModel
    from evennicer.slam.model.grids import estimate_bound, scene_bound

    cfg = load_config("synthetic/synthetic", FIT)
    raw = estimate_bound([ds.depth[t] for t in frames], [ds.poses[t] for t in frames], CAM,
                         cfg.grid.bound_margin)
    model = SceneModel(cfg.grid, cfg.decoders, scene_bound(cfg.grid, raw), CPU, seed=0)
    mp = Mapper(cfg.mapping, cfg.decoders, cfg.rendering, CAM, CPU, seed=0)
    kfs: list[Keyframe] = []
    for i, t in enumerate(frames):
        mp.map_frame(model, ds.rgb[t], ds.depth[t], ds.poses[t], kfs, first=i == 0)
        kfs.append(Keyframe(t, ds.rgb[t], ds.depth[t], ds.poses[t].copy(), ds.poses[t].copy()))
    return model


def make_fitted_world(scene):
    """(fitted map, the scene's own frames with their events)."""
    _, poses, views = scene
    ds = EventFrames([r for r, _ in views], [d for _, d in views], poses, scene[0].timestamps)
    return fit_map(ds, [0, TAU]), ds


@pytest.fixture(scope="module")
def scene():
    return make_scene()


@pytest.fixture(scope="module")
def standin_world(scene):
    return make_standin_world(scene)


@pytest.fixture(scope="module")
def fitted_world(scene):
    return make_fitted_world(scene)


def preset_config(mode: str, *extra: str):
    """The whole config of ``events/MODE.yaml`` at s = 0.15, τ = 5, with the synthetic preset's
    rendering samples."""
    return load_config(f"events/{mode}", ["events.enabled=true", f"events.rgbd_every={TAU}",
                                          f"events.scale={SCALE}", "rendering.n_samples=16",
                                          "rendering.n_surface=8", *extra])


def built_term(cfg, model, ds: EventFrames, t_end: int = T_TEST) -> el.EventTerm:
    """``build_terms``'s term, run through frames 1..t_end at the true poses in the system's
    order (frame 0 not tracked; every frame ends with end_frame)."""
    sparse = SparseRGBD(ds, TAU, strict=True)
    (term,) = el.build_terms(cfg, model, sparse, CPU)
    term.end_frame(sparse[0], ds.poses[0])
    for t in range(1, t_end + 1):
        term.begin_frame(sparse[t], ds.poses[t], None, sparse.is_rgbd(t))
        if t < t_end:
            term.end_frame(sparse[t], ds.poses[t])
    return term


def value(term, P) -> float:
    with torch.no_grad():
        return float(term.loss(torch.as_tensor(P, dtype=torch.float32), 10**6))


# ---------------------------------------------------------------------------- event mass


def independent_mass_ratio(term: el.EventTerm, P: np.ndarray) -> float:
    """Predicted / target event mass at pose P, computed here from the term's prepared inputs:
    dense, Σ f(↓I_ref, Î) / Σ ↓E over the event render; sparse, the net events the render implies
    at the frame's rays, Σ |ln gray(Î) − ln gray(I_ref)| / C, against Σ |pos − neg| there."""
    c2w = torch.as_tensor(P, dtype=torch.float32)
    with torch.no_grad():
        if isinstance(term, el.DenseEventTerm):
            cur = term._render_low(c2w, term.depth_low, grad=False).rgb.permute(2, 0, 1)[None]
            return float(term.generator(term.ref_low, cur).sum() / term.target.sum())
        acc = np.asarray(term.window.acc)
        vi, ui = term._sv.long().numpy(), term._su.long().numpy()
        net = torch.as_tensor(acc[1, vi, ui] - acc[0, vi, ui], dtype=torch.float64)
        C = term.s.contrast
        ref_log = term.sparse_target.double() - C * net
        cur_log = el.log_gray_rgb(term._render(c2w, term._su, term._sv, term.sparse_depth).rgb)
        return float((cur_log.double() - ref_log).abs().sum() / C / net.abs().sum())


@pytest.mark.parametrize("mode", MODES)
def test_predicted_and_target_event_mass_agree_at_the_true_poses(standin_world, mode):
    """Each complete τ window (frames 1..5, tracked at t = 5, and 6..10 at t = 10) at its true
    pose: predicted / target event mass within a factor of 2 (see the module docs for the
    numbers before the gain followed ``events.downsample``), and the term's own record of it
    (``diagnostics``, what frames.csv gets) equal to this independent one. Shorter windows do
    not test the gain: a change below the contrast threshold fires no event but counts in full
    in the analytic model, which over-predicts one frame's events several times over."""
    model, ds = standin_world
    cfg = preset_config(mode)
    if mode == "default":
        assert cfg.events.loss == "sparse"
    else:
        assert cfg.events.downsample == ("nearest" if mode == "faithful" else "area")
    terms = {t: built_term(cfg, model, ds, t) for t in (TAU, 2 * TAU)}
    assert all(term.active for term in terms.values())
    ratios = [independent_mass_ratio(term, ds.poses[t]) for t, term in terms.items()]
    assert all(0.5 <= r <= 2.0 for r in ratios), (mode, np.round(ratios, 3).tolist())
    recorded = []
    for t, term in terms.items():
        value(term, ds.poses[t])
        recorded.append(term.diagnostics()["event_mass_ratio"])
    np.testing.assert_allclose(recorded, ratios, rtol=1e-4)


# ---------------------------------------------------------------------------- lowest at the truth



NOT_LOWEST = {
    # measured on this fixture: the loss at the perturbed pose / at the true pose, below 1
    "paper": "not lowest at s = 0.15 on the fitted map: tx+1 0.881, ty+1 0.743, tz-1 0.932, "
             "rz+1 0.939; with events.reference=render too (issue 23)",
    "faithful": "not lowest at s = 0.15 on the fitted map: ty+1 0.995 (issue 23)",
}


def perturbation_ratios(cfg, model, ds: EventFrames) -> dict[str, float]:
    """Frame 6's loss at each of 12 perturbations (±2 cm, ±1 degree) / at the true pose."""
    term = built_term(cfg, model, ds)
    assert term.active and term.window.ref_index == TAU
    P = ds.poses[T_TEST]
    l0 = value(term, P)
    return {name: round(value(term, P @ T) / l0, 4) for name, T in slam_toy.pose_perturbations()}


@pytest.mark.parametrize("mode", [
    pytest.param(m, marks=pytest.mark.xfail(strict=True, reason=NOT_LOWEST[m]))
    if m in NOT_LOWEST else m for m in MODES])
def test_event_loss_lowest_at_true_pose_on_a_fitted_map(fitted_world, mode):
    """Frame 6 (reference 5) on the fitted map: the loss at the true pose below the loss at
    every one of 12 perturbations. The paper and faithful losses are not (:data:`NOT_LOWEST`,
    strict xfail): their reference is the GT image, and the map's render differs from it by more
    than the frames differ from each other (measured once on this fixture, not asserted): the
    render fits well (32.6 dB PSNR at frames 5 and 6), but its mean |log-gray error| is 0.035
    while the true change from frame 5 to 6 is 0.006, so at
    the true pose the predicted events are 6.7x (paper) and 6.0x (faithful) the target mass, most
    of them the map's error. A finer fit does not change this (measured, not tested): with a 4 cm
    colour grid (mass 7.7x / 5.9x) or 600 / 200 mapping iterations (5.8x / 5.4x) the paper loss is
    still lower at tx+1 (ratio 0.72, 0.60) and the faithful one at tz-1 (0.98, 0.98)."""
    worse = perturbation_ratios(preset_config(mode), *fitted_world)
    assert all(r > 1.0 for r in worse.values()), worse


def test_faithful_loss_with_a_rendered_reference_is_lowest_at_true_pose(fitted_world):
    """The faithful loss with the map's render at the reference pose as its reference
    (``events.reference: render``, as in the default mode): the map's appearance error is in
    both renders and cancels, the predicted mass falls to about 1.4x the target and the loss is
    lowest at the true pose. What the faithful preset misses here is the reference image."""
    worse = perturbation_ratios(preset_config("faithful", "events.reference=render"), *fitted_world)
    assert all(r > 1.0 for r in worse.values()), worse


# ---------------------------------------------------------------------------- a run records it


def test_unet_run_records_the_event_term_and_eval_reports_its_medians(standin_world, tmp_path):
    """A short EvenNICER run (10 frames, τ 5, the tiny synthetic sizes) with the paper preset and
    ``events.generator: unet`` (the bundled weights) at s = 0.15 completes; every tracked frame's
    row of frames.csv has its event loss, share of the tracking loss and mass ratio, log.txt a
    line for it, and ``evaluate_run`` (``evennicer eval``) reports their medians."""
    from evennicer.eval.evaluate import evaluate_run
    from evennicer.eval.viewer import read_frames_csv
    from evennicer.events.unet import EventUNet
    from evennicer.runs import RunDir
    from evennicer.slam.system import run_slam

    model, ds = standin_world
    (tmp_path / "run.yaml").write_text("inherit_from: [synthetic/tiny.yaml, events/paper.yaml]\n")
    b = model.bound.numpy().round(3).tolist()
    cfg = load_config(tmp_path / "run.yaml", [
        "events.enabled=true", f"events.rgbd_every={TAU}", f"mapping.every_frame={TAU}",
        f"events.scale={SCALE}", "events.generator=unet", f"grid.bound={b}", "output.mesh=false",
        "device=cpu", f"data.path={tmp_path / 'absent'}"])
    gens = []
    summary = run_slam(cfg, ds, CPU, RunDir.create(tmp_path / "run"),
                       on_frame=lambda slam, t: gens.append(slam.terms[0].generator))
    assert summary["status"] == "completed" and summary["frames_processed"] == N_FRAMES
    assert isinstance(gens[0], EventUNet) and gens[0].out_scale == pytest.approx(1 / SCALE ** 2)
    rd = RunDir(tmp_path / "run")
    rows = read_frames_csv(rd.root / "frames.csv")
    tracked = [rows[t] for t in range(1, N_FRAMES)]
    for t, r in enumerate(tracked, start=1):
        assert r["event_loss"] > 0 and np.isfinite(r["event_mass_ratio"]), (t, r)
        assert 0 < r["event_share"] <= 1 and r["event_mass_ratio"] > 0, (t, r)
        if t % TAU:  # event-only frames: the event loss is the whole loss
            assert r["event_share"] == pytest.approx(1.0)
    log = (rd.root / "log.txt").read_text()
    assert all(f"frame {t}: event loss" in log for t in range(1, N_FRAMES))
    assert "frame 0: event loss" not in log
    res = evaluate_run(rd.root, mesh=False, render=False, plots=False)
    e = res["event_term"]
    assert e["frames"] == N_FRAMES - 1
    for c in ("event_loss", "event_share", "event_mass_ratio"):
        assert e[f"{c}_median"] == pytest.approx(float(np.median([r[c] for r in tracked])),
                                                 rel=1e-4)
    assert e["event_share_rgbd_median"] == pytest.approx(
        float(np.median([rows[t]["event_share"] for t in (TAU, 2 * TAU)])), rel=1e-4)
    assert e["event_share_rgbd_median"] < 1.0  # the RGB-D loss takes part there
    assert "## Event term" in (rd.root / "report.md").read_text()


def test_eval_event_term_medians(tmp_path):
    from evennicer.eval.evaluate import event_term_summary
    from evennicer.slam.recorder import FRAME_COLUMNS

    p = tmp_path / "frames.csv"
    assert event_term_summary(p) == {"skipped": "no frames.csv"}
    rows = [dict(frame=0, loss=""), dict(frame=1, rgbd=1, loss=2.0, event_loss=1.0,
                                         event_share=0.5, event_mass_ratio=40.0),
            dict(frame=2, rgbd=0, loss=3.0, event_loss=3.0, event_share=1.0, event_mass_ratio=50.0),
            dict(frame=3, loss=1.0, event_loss=0.0, event_share=0.0, event_mass_ratio="")]
    p.write_text(",".join(FRAME_COLUMNS) + "\n" + "".join(
        ",".join(str(r.get(c, "")) for c in FRAME_COLUMNS) + "\n" for r in rows))
    e = event_term_summary(p)
    assert e == {"frames": 2, "event_loss_median": 2.0, "event_share_median": 0.75,
                 "event_mass_ratio_median": 45.0, "event_share_rgbd_median": 0.5}
