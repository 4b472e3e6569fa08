"""An offset event camera against the co-located one: how well do its events, read through the rig
model onto the RGB-D camera's grid, agree with the events a camera at the RGB camera would see?

    python benchmarks/rig.py [--frames 15] [--width 64] [--height 48] [--out DIR]

A synthetic scene (``bare``, the camera at 2x speed) is simulated twice: co-located (the truth on
the frame grid) and by an event camera 4 cm to the side, rotated 2 degrees, with its own
resolution (1.25x), focal length (1.125x the RGB camera's in pixels per radian), radtan distortion and a
10 ms clock offset. Its stream is then read back (``attach_events``) with the calibration
(``rig.yaml``) and with parts of it deliberately ignored. Per variant it prints the event mass
ratio (rig / truth, over the frame pixels the event camera sees) and the median over frames of the
Pearson correlation of the two images blurred as the dense event loss's 5x5 kernel does.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

RIG = {  # the offset camera of the benchmark and of tests/test_rig.py (times the RGB camera's f)
    "scale": 1.25, "focal": 1.125, "distortion": [-0.12, 0.02, 0.001, -0.0008, 0.0],
    "baseline": [0.04, 0.005, 0.0], "yaw_deg": 2.0, "time_offset": -0.01,
}


def rig_overrides(width: int, height: int, f: float) -> list[str]:
    """``--set`` lines of the benchmark's offset event camera beside an RGB camera of f px."""
    w, h = round(width * RIG["scale"]), round(height * RIG["scale"])
    fe = f * RIG["focal"]
    a = np.deg2rad(RIG["yaw_deg"])
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T[:3, 3] = RIG["baseline"]
    return [f"event_camera.height={h}", f"event_camera.width={w}", f"event_camera.fx={fe!r}",
            f"event_camera.fy={fe!r}", f"event_camera.cx={(w - 1) / 2!r}", f"event_camera.cy={(h - 1) / 2!r}",
            f"event_camera.distortion={RIG['distortion']}", f"event_camera.T_rgb_event={T.tolist()}",
            f"event_camera.time_offset={RIG['time_offset']!r}"]


def agreement(truth: list[np.ndarray], test: list[np.ndarray], masks: list[np.ndarray] | None,
              k: int = 5) -> tuple[float, float]:
    """(event mass ratio sum(test) / sum(truth), median Pearson correlation of the k x k blurred
    images) over frames; images (2, h, w), masks (h, w) bool of the pixels compared (None: all)."""
    from evennicer.events.images import gaussian_blur

    num = den = 0.0
    corr = []
    for i, (a, b) in enumerate(zip(truth, test)):
        m = np.ones(a.shape[-2:], bool) if masks is None else masks[i]
        num += float(np.asarray(b)[:, m].sum())
        den += float(np.asarray(a)[:, m].sum())
        ba = gaussian_blur(np.asarray(a, np.float32), k).numpy()[:, m].ravel()
        bb = gaussian_blur(np.asarray(b, np.float32), k).numpy()[:, m].ravel()
        if ba.std() > 0 and bb.std() > 0:
            corr.append(float(np.corrcoef(ba, bb)[0, 1]))
    return num / max(den, 1e-12), float(np.median(corr)) if corr else float("nan")


def simulate_pair(root: Path, frames: int, width: int, height: int) -> tuple[Path, list[str]]:
    """The scene, its co-located events (root/events) and the offset camera's (root/events_rig).
    Returns the scene folder and the rig's ``--set`` lines."""
    from evennicer.config import SimulatorConfig, load_config
    from evennicer.data import synth
    from evennicer.events import simulate_dataset

    scene = synth.generate(synth.BARE, root / "scene", frames=frames, width=width, height=height,
                           progress=False, supersample=2, speed=2.0)
    sim = SimulatorConfig(c_pos=0.05, c_neg=0.05)
    simulate_dataset(scene, sim, upsample=8, progress=False)
    f = synth.default_camera(width, height).fx
    sets = rig_overrides(width, height, f)
    simulate_dataset(scene, sim, upsample=8, progress=False, rig=load_config(None, sets).event_camera)
    lens = [s for s in sets if not s.startswith(("event_camera.T_rgb_event", "event_camera.time_offset"))]
    simulate_dataset(scene, sim, upsample=8, progress=False, out=scene / "events_lens",
                     rig=load_config(None, lens).event_camera)  # its lens at the RGB camera: the floor
    return scene, sets


def read_variant(scene: Path, events_h5: Path, sets: list[str], rgbd_every: int = 1):
    """(event images, coverage masks) of frames 1.. of ``scene`` read from ``events_h5`` with the
    event camera of ``sets`` (``--set`` lines)."""
    from evennicer.config import CameraConfig, DataConfig, load_config
    from evennicer.data import SyntheticDataset
    from evennicer.events.attach import attach_events

    cfg = load_config(None, sets)
    ds = SyntheticDataset(CameraConfig(), DataConfig(dataset="synthetic", path=str(scene)))
    attach_events(ds, events_h5, rig=cfg.event_camera, rgbd_every=rgbd_every)
    n = len(ds)
    masks = [ds.event_coverage(i) for i in range(1, n)]
    masks = None if masks[0] is None else masks  # None: the co-located camera sees every pixel
    return [ds.event_source(i) for i in range(1, n)], masks


def measure(scene: Path) -> list[tuple[str, float, float]]:
    """The table's rows: (variant, mass ratio, median correlation)."""
    from evennicer.config import load_config
    from evennicer.data import synth
    from evennicer.events.event_images_h5 import EventImages

    imgs = EventImages(scene / "events" / "event_images.h5")
    truth = [imgs[i] for i in range(1, len(imgs))]
    h_rgb, w_rgb = truth[0].shape[-2:]
    f = synth.default_camera(w_rgb, h_rgb).fx
    rig_h5 = scene / "events_rig" / "events.h5"
    calib = [f"event_camera.calib={scene / 'events_rig' / 'rig.yaml'}"]
    ec = load_config(None, calib).event_camera
    cal, masks = read_variant(scene, rig_h5, calib)
    ratio = ec.fx * ec.fy / f ** 2
    lens = read_variant(scene, scene / "events_lens" / "events.h5",
                        [f"event_camera.calib={scene / 'events_lens' / 'rig.yaml'}"])[0]
    rows = [("floor: its lens and sensor at the RGB camera (no offset)", *agreement(truth, lens, masks)),
            ("calibrated (depth of the frame)", *agreement(truth, cal, masks)),
            ("calibrated, depth of the last RGB-D frame (tau 5)",
             *agreement(truth, read_variant(scene, rig_h5, calib, rgbd_every=5)[0], masks)),
            ("calibrated, a plane at 2 m instead of depth",
             *agreement(truth, read_variant(scene, rig_h5, calib + ["event_camera.warp_depth=plane"])[0],
                        masks)),
            (f"calibrated, counts x pixel-area ratio {ratio:.2f}",
             *agreement(truth, [c * ratio for c in cal], masks))]
    eye = "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]"
    for what, extra in (("extrinsic ignored (T = I)", [f"event_camera.T_rgb_event={eye}"]),
                        ("time offset ignored", ["event_camera.time_offset=0"]),
                        ("distortion ignored", ["event_camera.distortion=[]"])):
        rows.append((what, *agreement(truth, read_variant(scene, rig_h5, calib + extra)[0], masks)))
    h, w = ec.height, ec.width  # the sensor laid over the frames: same field of view, no calibration
    naive = [f"event_camera.height={h}", f"event_camera.width={w}", f"event_camera.fx={f * w / w_rgb!r}",
             f"event_camera.fy={f * h / h_rgb!r}", f"event_camera.cx={(w - 1) / 2!r}",
             f"event_camera.cy={(h - 1) / 2!r}", "event_camera.distortion=[]"]
    rows.append(("calibration ignored (the sensor resized onto the frames)",
                 *agreement(truth, read_variant(scene, rig_h5, naive)[0], masks)))
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=15)
    p.add_argument("--width", type=int, default=64)
    p.add_argument("--height", type=int, default=48)
    p.add_argument("--out", default=None, help="keep the scene and streams here (default: a temporary "
                                               "folder)")
    a = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(a.out) if a.out else Path(tmp)
        scene, _ = simulate_pair(root, a.frames, a.width, a.height)
        rows = measure(scene)
    print(f"{a.frames} frames {a.width}x{a.height}; offset camera: " + ", ".join(
        f"{k} {v}" for k, v in RIG.items()))
    print(f"{'variant':56s} {'mass ratio':>10s} {'corr':>6s}")
    for name, m, c in rows:
        print(f"{name:56s} {m:10.3f} {c:6.3f}")


if __name__ == "__main__":
    main()
