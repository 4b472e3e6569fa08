"""EvenNICER-SLAM against NICE-SLAM at frame gap τ on synthetic presets (issue 7).

For every scene: generate it (``evennicer.data.synth.generate``, CPU size, a speed giving at
least 5 cm between RGB-D frames), simulate its events (``evennicer events``, ESIM stream), then
run each method from the same code and decoders and print ATE (evo, SE(3) Umeyama, no scale),
the frame-to-frame relative pose error (evo RPE, translation cm / rotation degrees, mean over the
runs that have it), F(n) when tracking is lost, seconds per frame, and the tracker's seconds per
RGB-D frame and per event-only frame. Results are appended to a JSON-lines file as they come (a rerun skips
what is done), and the markdown table is printed at the end.

    python benchmarks/evennicer_vs_nice.py                        # 4 scenes x all methods
    python benchmarks/evennicer_vs_nice.py --scenes room0 --methods nice_x default --frames 21
    python benchmarks/evennicer_vs_nice.py --frames 40 --speed 2 --seeds 0 1 2 --methods nice_x default

With several ``--seeds`` (the run seed: pixel sampling, network init) a cell is the mean ± std
of the completed runs plus F(n) for each lost one, and a verdict line per scene says whether
``default`` beats ``nice_x``: it must complete every seed and have the lower mean ATE over the
completed seeds (the seeds ``nice_x`` lost are counted beside it).

Methods (``--methods``; presets in src/evennicer/configs/synthetic/):
  nice_x    NICE-SLAM, τ = 5, intermediate frames by constant-speed extrapolation
  nice_s    NICE-SLAM, τ = 5, the sub-sampled stream 0, τ, 2τ, ...
  default   EvenNICER, our default mode (sparse log-intensity loss, map-rendered reference,
            rotation only on event-only frames, samples placed by the last RGB-D depth warped
            to the guess, the pruning pass of every 4th iteration reused by the next three)
  paper     EvenNICER, the paper's equations (dense)
  faithful  EvenNICER, the authors' code (GT-depth leak, uint8 target, NEAREST, ...)
  dense     EvenNICER, default mode with the dense loss (paper + coarse-to-fine kernels)
  sparse_gtref  default with the GT reference image instead of the rendered one
  abl_*, dense_*, sparse_gtref_*  one change each on top of a method (see ABLATIONS)
"""

from __future__ import annotations

import os

# On a shared, oversubscribed CPU, OpenMP's spinning barriers make 2-thread torch many times slower
# than 1 thread. Passive waiting must be set before torch loads.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

METHODS = {
    "nice_x": ("synthetic/nice_tau5", []),
    "nice_s": ("synthetic/nice_tau5", ["events.baseline=subsample"]),
    # sparse log-intensity loss, reference image rendered from the map
    "default": ("synthetic/evennicer_tau5", ["events.mode=default"]),
    "paper": ("synthetic/evennicer_tau5", ["events.mode=paper"]),
    "faithful": ("synthetic/evennicer_tau5", ["events.mode=faithful"]),
    # the dense loss of the default mode: paper + coarse-to-fine kernels [15, 9, 5] (the default
    # before the sparse one), and the sparse loss against the GT reference image
    "dense": ("synthetic/evennicer_tau5",
              ["events.mode=default", "events.loss=dense", "events.reference=gt"]),
    "sparse_gtref": ("synthetic/evennicer_tau5", ["events.mode=default", "events.reference=gt"]),
}
#: one change each on top of a base method: (base, overrides)
ABLATIONS = {
    "abl_lr3x": ("default", ["events.event_only_lr=0.003"]),
    # a third of the lr on event-only frames: Adam's steps have the lr's size however flat the
    # event loss is, so a smaller lr means less jitter (and less reach)
    "abl_ev03": ("default", ["events.event_only_lr=0.0003"]),
    # translation lr on event-only frames (default 0: translation from the constant-speed guess)
    "abl_tf03": ("default", ["events.event_only_trans_lr_factor=0.3"]),
    "abl_tf1": ("default", ["events.event_only_trans_lr_factor=1"]),
    # where the event-render samples go on event-only frames, and how often the renderer's
    # pruning pass runs (explicit keys, so the rows keep their meaning whatever the preset):
    # the previous default (two gradient-free depth renders at the guess, pruning every
    # iteration), the last RGB-D frame's depth warped to the guess, and the warp with the pruning
    # pass of every 2nd / 4th iteration reused by the next ones (abl_warp_pr4 = today's default)
    "abl_depth_initial": ("default", ["events.render_depth=initial", "events.prune_refresh=1"]),
    "abl_warp": ("default", ["events.render_depth=warp", "events.prune_refresh=1"]),
    "abl_warp_pr2": ("default", ["events.render_depth=warp", "events.prune_refresh=2"]),
    "abl_warp_pr4": ("default", ["events.render_depth=warp", "events.prune_refresh=4"]),
    # fewer sparse rays (cost of an event-only frame)
    "abl_px250": ("default", ["events.sparse_pixels=250"]),
    # tracking lr 3e-3 on every frame, for both methods: 8 iterations at 1e-3 move a pose by at
    # most ~8 mm per frame, less than the 2 cm per frame of --speed 2
    "nice_x_lr3": ("nice_x", ["tracking.lr=0.003"]),
    "abl_lr3": ("default", ["tracking.lr=0.003"]),
    "abl_lr3_ev1": ("default", ["tracking.lr=0.003", "events.event_only_lr=0.001"]),
    "dense_ref_render": ("dense", ["events.reference=render"]),
    "dense_k9": ("dense", ["events.kernel_sizes=[9]", "events.kernel_schedule=sum"]),
}
for _k, (_base, _v) in ABLATIONS.items():
    METHODS[_k] = (METHODS[_base][0], METHODS[_base][1] + _v)

SCENES = ["room0", "room1", "office0", "office2"]

#: CPU sizing of every run (on top of the presets, which are sized for 320x180): 160x90 frames,
#: the demo preset's iterations, the event render at s = 0.3 (48x27 rays, the size the paper's
#: s = 0.15 gives at 320x180).
BENCH_SETS = ["tracking.iters=8", "tracking.pixels=150", "tracking.ignore_edge_w=10",
              "tracking.ignore_edge_h=10", "mapping.iters=15", "mapping.iters_first=300",
              "mapping.pixels=300", "mapping.refine_iters=50", "events.scale=0.3"]


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def make_scene(name: str, root: Path, frames: int, width: int, height: int, speed: float,
               seed: int) -> Path:
    """Generate the scene and its events once (reused when present)."""
    from evennicer.data.synth import generate

    d = root / f"{name}_{width}x{height}_{frames}f_s{speed:g}"
    if not (d / "meta.json").is_file():
        log(f"generate {d.name}")
        generate(name, d, frames=frames, width=width, height=height, speed=speed, seed=seed,
                 force=True, progress=False)
    if not (d / "events" / "event_images.h5").is_file():
        log(f"events {d.name}")
        subprocess.run([sys.executable, "-m", "evennicer", "events", str(d), "--quiet", "--force",
                        "--upsample", "4"], check=True)
    return d


def motion(d: Path, tau: int) -> dict:
    """Camera motion between RGB-D frames and per frame (mean translation and rotation angle),
    and the fewest pixels with events in an event-loss window (frames t_GT+1..t; the sparse
    loss draws up to half of its rays from them)."""
    from evennicer.events.event_images_h5 import EventImages

    poses = np.loadtxt(d / "traj.txt").reshape(-1, 4, 4)
    dt = np.linalg.norm(poses[tau::tau, :3, 3] - poses[:-tau:tau, :3, 3], axis=1)
    rel = np.linalg.inv(poses[:-1]) @ poses[1:]  # frame-to-frame motion
    deg = np.degrees(np.arccos(np.clip((np.trace(rel[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1, 1)))
    ev = EventImages(d / "events" / "event_images.h5")
    fewest, window = None, None
    for t in range(1, len(ev)):
        e = ev[t].sum(0)  # (H, W) events of frame t
        window = e if (t - 1) % tau == 0 else window + e  # frames t_GT+1..t
        n = int((window > 0).sum())
        fewest = n if fewest is None else min(fewest, n)
    return {"min_cm_between_rgbd": float(100 * dt.min()), "mean_cm_between_rgbd": float(100 * dt.mean()),
            "mean_cm_per_frame": float(100 * np.linalg.norm(rel[:, :3, 3], axis=1).mean()),
            "mean_deg_per_frame": float(deg.mean()), "min_event_pixels_per_window": fewest}


class TimedTracker:
    """Wraps ``Tracker.track`` to time RGB-D and event-only frames separately."""

    def __init__(self, tracker):
        self.inner = tracker.track
        self.times = {"rgbd": [], "event": []}
        tracker.track = self

    def __call__(self, model, rgb, depth, init, extra_terms=None, **kw):
        t0 = time.perf_counter()
        res = self.inner(model, rgb, depth, init, extra_terms, **kw)
        kind = "rgbd" if rgb is not None else "event"
        self.times[kind].append(time.perf_counter() - t0)
        return res


def run_one(method: str, data: Path, out: Path, extra: list[str], seed: int = 0) -> dict:
    from evennicer.config.loader import load_config
    from evennicer.data import open_dataset
    from evennicer.eval.ate import ate
    from evennicer.runs import RunDir
    from evennicer.slam.system import SLAM

    preset, sets = METHODS[method]
    cfg = load_config(preset, BENCH_SETS + sets + [f"data.path={data}", "output.mesh=false",
                                                   "device=cpu", f"seed={seed}"] + extra)
    ds = open_dataset(cfg.camera, cfg.data)
    if cfg.events.enabled:
        from evennicer.events.attach import attach_events

        attach_events(ds)
    rd = RunDir.create(out, force=True)
    slam = SLAM(cfg, ds, torch.device("cpu"), rd)
    timer = TimedTracker(slam.tracker)
    t0 = time.perf_counter()
    summary = slam.run(progress=False)
    wall = time.perf_counter() - t0
    slam.write_outputs(mesh=False)
    tr = slam.trajectory()
    n_total = len(slam.schedule)
    res = {"method": method, "scene": data.name, "seed": seed, "status": summary["status"],
           "frames_processed": summary["frames_processed"], "frames_total": n_total,
           "failed_at": summary["failed_at"], "seconds": wall,
           "s_per_frame": wall / max(1, summary["frames_processed"]),
           "track_s_rgbd": float(np.mean(timer.times["rgbd"])) if timer.times["rgbd"] else None,
           "track_s_event": float(np.mean(timer.times["event"])) if timer.times["event"] else None,
           "load": os.getloadavg()[0]}
    if "gt" in tr and len(tr["est"]) >= 3:
        a = ate(tr["est"], tr["gt"], tr["timestamps"])
        res["ate_cm"] = 100 * a["rmse"]
        err = np.linalg.norm(tr["est"][:, :3, 3] - tr["gt"][:, :3, 3], axis=1)
        res["unaligned_cm"] = float(100 * np.sqrt((err ** 2).mean()))
        res["max_err_cm"] = float(100 * err.max())
        res.update(rpe_fields(tr["est"], tr["gt"], tr["timestamps"]))
    return res


def run_path(root: Path, scene: str, method: str, seed: int) -> Path:
    return root / "runs" / (f"{scene}_{method}" + (f"_seed{seed}" if seed else ""))


def rpe_fields(est: np.ndarray, gt: np.ndarray, timestamps: np.ndarray) -> dict:
    """``rpe_cm`` / ``rpe_deg``: frame-to-frame RPE RMSE (evo) of a trajectory."""
    from evennicer.eval.ate import rpe

    rp = rpe(est, gt, timestamps)
    return {"rpe_cm": 100 * rp["trans_rmse"], "rpe_deg": rp["rot_rmse_deg"]}


def add_rpe(rows: list[dict], root: Path) -> None:
    """Fill ``rpe_cm`` / ``rpe_deg`` of completed rows written before the RPE was recorded, from
    the run directory's ``traj.npz`` when it is still there."""
    for r in rows:
        f = run_path(root, r["scene"], r["method"], r.get("seed", 0)) / "traj.npz"
        if "rpe_cm" not in r and r.get("status") == "completed" and f.is_file():
            z = np.load(f)
            r.update(rpe_fields(z["est"], z["gt"], z["timestamps"]))


def cell(rs: list[dict], multi: bool = False) -> str:
    """One seed: aligned / unaligned ATE or F(n) (aligned only in a table with several seeds).
    Several: mean ± std of the completed runs' aligned ATE and F(n) per lost run."""
    if not rs:
        return "—"
    if len(rs) == 1 and not multi:
        r = rs[0]
        if r["status"] != "completed":
            return f"F({r['failed_at']})"
        return f"{r['ate_cm']:.2f} / {r['unaligned_cm']:.1f}"
    ok = [r["ate_cm"] for r in rs if r["status"] == "completed"]
    parts = [f"{np.mean(ok):.2f} ± {np.std(ok):.2f}" if len(ok) > 1 else f"{ok[0]:.2f}"] if ok else []
    parts += [f"F({r['failed_at']})" for r in rs if r["status"] != "completed"]
    return ", ".join(parts)


def verdict(ours: list[dict], base: list[dict]) -> str:
    """``ours`` against ``base`` on one scene: 'lost' when ours lost a seed, else 'win' / 'loss'
    by the mean ATE of the completed seeds (with how many seeds ``base`` lost)."""
    if not ours or not base:
        return "—"
    if any(r["status"] != "completed" for r in ours):
        return "lost"
    ok = [r["ate_cm"] for r in base if r["status"] == "completed"]
    lost = f" (base lost {len(base) - len(ok)})" if len(ok) < len(base) else ""
    if not ok:
        return "win" + lost
    return ("win" if np.mean([r["ate_cm"] for r in ours]) < np.mean(ok) else "loss") + lost


def table(rows: list[dict], scenes: list[str], methods: list[str],
          compare: tuple[str, str] = ("default", "nice_x")) -> str:
    by: dict = {}
    for r in rows:
        by.setdefault((r["scene"], r["method"]), []).append(r)
    multi = any(len(v) > 1 for v in by.values())
    what = ("aligned ATE RMSE, mean ± std over the completed seeds, F(n) = a seed lost after n frames"
            if multi else "ATE RMSE aligned / unaligned (cm; F(n) = lost after n frames)")
    lines = [f"{what}, per scene (cm):", "",
             "| method | seeds | " + " | ".join(scenes)
             + " | all runs: mean / median | RPE cm / deg | s/frame | track s: RGB-D / event-only frame |",
             "|---|---|" + "---|" * (len(scenes) + 4)]
    for m in methods:
        rs = [by.get((s, m), []) for s in scenes]
        done = [r for c in rs for r in c]
        n_seeds = len({r.get("seed", 0) for r in done})
        spf = np.mean([r["s_per_frame"] for r in done]) if done else float("nan")
        tr = [r["track_s_rgbd"] for r in done if r.get("track_s_rgbd")]
        te = [r["track_s_event"] for r in done if r.get("track_s_event")]
        trk = (f"{np.mean(tr):.2f} / {np.mean(te):.2f}" if tr and te else
               (f"{np.mean(tr):.2f} / —" if tr else "—"))
        rp = [(r["rpe_cm"], r["rpe_deg"]) for r in done if "rpe_cm" in r]
        rpe = f"{np.mean([a for a, _ in rp]):.2f} / {np.mean([b for _, b in rp]):.2f}" if rp else "—"
        ates = [r["ate_cm"] for r in done if r["status"] == "completed"]
        pooled = f"{np.mean(ates):.2f} / {np.median(ates):.2f}" if ates else "—"
        lines.append(f"| {m} | {n_seeds} | " + " | ".join(cell(c, multi) for c in rs)
                     + f" | {pooled} | {rpe} | {spf:.2f} | {trk} |")
    ours, base = compare
    if ours in methods and base in methods:
        vs = [verdict(by.get((s, ours), []), by.get((s, base), [])) for s in scenes]
        lines += ["", f"{ours} vs {base} per scene (mean ATE): " + "; ".join(
            f"{s}: {v}" for s, v in zip(scenes, vs))]
        wins = sum(v.startswith("win") for v in vs)
        lines.append(f"{ours} beats {base} on {wins} of {len(scenes)} scenes")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=SCENES)
    ap.add_argument("--methods", nargs="+",
                    default=["nice_x", "nice_s", "default", "paper", "faithful"], choices=sorted(METHODS))
    ap.add_argument("--frames", type=int, default=31)
    ap.add_argument("--width", type=int, default=160)
    ap.add_argument("--height", type=int, default=90)
    ap.add_argument("--speed", type=float, default=1.3, help="camera speed factor (1 = 1 cm/frame)")
    ap.add_argument("--seed", type=int, default=0, help="scene generation seed")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0], help="run seeds (config key seed)")
    ap.add_argument("--root", type=Path, default=Path("/tmp/evennicer_bench"))
    ap.add_argument("--results", type=Path, default=None, help="JSON lines (default ROOT/results.jsonl)")
    ap.add_argument("--set", action="append", default=[], help="extra config override for every run")
    ap.add_argument("--table-only", action="store_true")
    ap.add_argument("--compare", nargs=2, default=["default", "nice_x"], metavar=("OURS", "BASE"),
                    help="the per-scene verdict: OURS against BASE")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (1 on a shared CPU)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    args.root.mkdir(parents=True, exist_ok=True)
    res_path = args.results or args.root / "results.jsonl"
    rows = [json.loads(x) for x in res_path.read_text().splitlines() if x.strip()] \
        if res_path.is_file() else []
    tag = f"{args.width}x{args.height}_{args.frames}f_s{args.speed:g}"
    if not args.table_only:
        log(f"load {os.getloadavg()}; torch threads {torch.get_num_threads()}; "
            f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}; sets {BENCH_SETS + args.set}")
        for scene in args.scenes:
            d = make_scene(scene, args.root / "data", args.frames, args.width, args.height,
                           args.speed, args.seed)
            mo = motion(d, 5)
            log(f"{d.name}: {mo}")
            for seed in args.seeds:
                for m in args.methods:
                    if res_path.is_file():  # another process may have done it meanwhile
                        rows = [json.loads(x) for x in res_path.read_text().splitlines() if x.strip()]
                    if any(r["scene"] == d.name and r["method"] == m and r.get("seed", 0) == seed
                           for r in rows):
                        continue
                    log(f"run {m} seed {seed} on {d.name}")
                    run_dir = run_path(args.root, d.name, m, seed)
                    try:
                        r = run_one(m, d, run_dir, args.set, seed)
                    except Exception as e:  # noqa: BLE001 - a crash is a result too
                        r = {"method": m, "scene": d.name, "seed": seed, "status": "error",
                             "failed_at": None, "error": f"{type(e).__name__}: {e}",
                             "s_per_frame": float("nan")}
                    r.update(mo)
                    r["sets"] = args.set
                    rows.append(r)
                    with open(res_path, "a") as fh:
                        fh.write(json.dumps(r) + "\n")
                    log(json.dumps({k: (round(v, 3) if isinstance(v, float) else v)
                                    for k, v in r.items()}))
    names = sorted({r["scene"] for r in rows if r["scene"].endswith(tag)},
                   key=lambda s: args.scenes.index(s.split("_")[0]) if s.split("_")[0] in args.scenes else 99)
    methods = [m for m in METHODS if any(r["method"] == m for r in rows)]
    add_rpe(rows, args.root)
    print(table([r for r in rows if r["scene"] in names], names, methods, tuple(args.compare)))
    print(f"\nload {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
