"""``evennicer synth SCENE --out DIR``: write a procedural Replica-like dataset with ground truth."""

from __future__ import annotations

from .common import add_output_args, emit, finite_float, positive_float

BLUR_EXPOSURE_MS = 20.0


def configure(p):
    from ..data.synth.presets import BARE, PRESETS

    p.add_argument("scene", help=f"preset name: {', '.join(PRESETS)} (or '{BARE}', an empty box room)")
    p.add_argument("--out", required=True, help="output dataset folder (must be empty unless --force)")
    p.add_argument("--frames", type=int, default=300, help="number of frames at 30 fps (default 300)")
    p.add_argument("--width", type=int, default=320, help="image width (default 320)")
    p.add_argument("--height", type=int, default=180, help="image height (default 180)")
    p.add_argument(
        "--speed",
        type=positive_float,
        default=1.0,
        help="camera speed factor; 1 = Replica-like 1 cm/frame (default 1); "
        ">= 1.7 keeps every 5th frame >= 5 cm apart",
    )
    p.add_argument(
        "--fast",
        action="store_true",
        help="4x faster camera (the hard case); every 5th frame is then >= 5 cm apart",
    )
    p.add_argument(
        "--motion",
        choices=("smooth", "handheld"),
        default="smooth",
        help="smooth: a spline at constant speed (the paper-like benchmark, default); handheld: "
        "TUM fr1/rpy-like swings of rotation and a centre that speeds up, stops and turns back",
    )
    p.add_argument(
        "--angular-speed",
        type=positive_float,
        default=70.0,
        help="--motion handheld: median angular speed in deg/s at 30 fps (default 70; fr1/rpy: 67); "
        "--speed then scales the centre's top speed of 0.3 m/s",
    )
    p.add_argument("--seed", type=int, default=0, help="layout/texture/trajectory seed (default 0)")
    p.add_argument("--supersample", type=int, default=2, help="k x k rays per pixel for anti-aliasing")
    p.add_argument("--force", action="store_true", help="replace an existing non-empty output folder")
    p.add_argument("--preview", action="store_true", help="also write preview.png (contact sheet)")
    p.add_argument(
        "--sensor",
        choices=("ideal", "kinect"),
        default="ideal",
        help="depth sensor: ideal (exact z-depth, default) or kinect (Kinect v1 noise, disparity "
        "steps and holes, seeded by --seed)",
    )
    p.add_argument(
        "--blur",
        action="store_true",
        help="motion-blur the RGB frames: each the mean of renders over the exposure (depth stays at t)",
    )
    p.add_argument(
        "--exposure-ms",
        type=finite_float,
        default=None,
        metavar="MS",
        help=f"exposure time of --blur in ms, more than 0 and below the 33.3 ms frame interval "
        f"(default {BLUR_EXPOSURE_MS:g})",
    )
    add_output_args(p)


def blur_exposure(blur: bool, exposure_ms: float | None) -> float:
    """The ``blur_exposure`` (s) of ``generate`` for ``--blur`` and ``--exposure-ms`` (0: no blur)."""
    from ..errors import DataError

    if not blur:
        if exposure_ms is not None:
            raise DataError("--exposure-ms: only applies with --blur")
        return 0.0
    ms = BLUR_EXPOSURE_MS if exposure_ms is None else float(exposure_ms)
    if not ms > 0:
        raise DataError(f"--exposure-ms: expected more than 0 ms, got {ms:g}")
    return ms / 1000.0


def main(args) -> int:
    import json

    from ..data.synth import generate

    out = generate(
        args.scene,
        args.out,
        frames=args.frames,
        width=args.width,
        height=args.height,
        speed=args.speed,
        fast=args.fast,
        motion=args.motion,
        angular_speed=args.angular_speed,
        seed=args.seed,
        force=args.force,
        preview=args.preview,
        progress=not (args.quiet or args.json),
        supersample=args.supersample,
        sensor=args.sensor,
        blur_exposure=blur_exposure(args.blur, args.exposure_ms),
    )
    meta = json.loads((out / "meta.json").read_text())
    result = {
        "out": str(out),
        "preset": meta["preset"],
        "seed": meta["seed"],
        "frames": meta["n_frames"],
        "width": meta["width"],
        "height": meta["height"],
        "room": meta["room"],
        "bound": meta["bound"],
        "motion": meta["motion"],
    }
    m = meta["motion"]
    text = (
        f"wrote {out}: {meta['preset']} seed {meta['seed']}, {meta['n_frames']} frames "
        f"{meta['width']}x{meta['height']}, room {' x '.join(f'{v:.2f}' for v in meta['room'])} m"
    )
    if "mean_translation_per_frame_m" in m:
        text += (
            f"\n  motion: {100 * m['mean_translation_per_frame_m']:.2f} cm/frame, "
            f"{m['mean_rotation_per_frame_deg']:.2f} deg/frame (median {m['angular_speed_median_dps']:.0f}, "
            f"90th percentile {m['angular_speed_p90_dps']:.0f} deg/s); min 5-frame step "
            f"{100 * m.get('min_translation_5_frames_m', 0):.1f} cm; min distance to surfaces "
            f"{m['min_distance_to_surface_m']:.2f} m"
        )
    emit(args, result, text)
    return 0
