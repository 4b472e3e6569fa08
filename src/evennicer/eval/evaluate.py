"""Evaluate one run directory: ATE, mesh metrics, depth L1, PSNR/SSIM, plots, report.

``evaluate_run(run_dir, cfg)`` reads the files `evennicer run` writes (docs/design.md, "Run
directory") and writes ``metrics.json``, ``report.md`` and ``plots/*.png`` into it, atomically.
The SLAM renderer (for PSNR/SSIM) is imported only when rendering is asked for.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..config import Config, EvalConfig, load_config
from ..errors import DataError, EvennicerError, RunError
from ..geometry import PinholeCamera
from ..markdown import fmt as _fmt
from ..markdown import markdown_table
from ..runs import atomic_write_json, atomic_write_text
from .ate import ate, ate_summary, rpe

# renderer(c2w (4,4) float64, camera) -> rgb (H, W, 3) float32 in [0, 1]
Renderer = Callable[[np.ndarray, PinholeCamera], np.ndarray]


@dataclasses.dataclass
class RunData:
    """What eval needs from a run directory. Poses (N, 4, 4) float64 c2w."""

    root: Path
    timestamps: np.ndarray
    est: np.ndarray
    gt: np.ndarray | None
    rgbd: np.ndarray
    frame_ids: np.ndarray
    summary: dict
    config: Config | None


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DataError(f"{path}: invalid JSON ({e.msg} at line {e.lineno})") from None


def load_run(run_dir: str | Path, overrides: list[str] | None = None) -> RunData:
    """Read a run directory; one-line errors when it is not one or misses its trajectory."""
    root = Path(run_dir)
    if not root.is_dir():
        raise RunError(f"{root}: not a directory (expected a run directory written by `evennicer run`)")
    markers = ("summary.json", "traj.npz", "traj_est.txt", "config.yaml")
    if not any((root / m).exists() for m in markers):
        raise RunError(f"{root}: not a run directory (none of {', '.join(markers)} found)")
    summary = _read_json(root / "summary.json") if (root / "summary.json").is_file() else {}
    cfg = None
    if (root / "config.yaml").is_file():
        cfg = load_config(root / "config.yaml", overrides)
    elif overrides:
        cfg = load_config(None, overrides)
    npz = root / "traj.npz"
    if npz.is_file():
        try:
            with np.load(npz) as z:
                data = {k: z[k] for k in z.files}
        except Exception as e:
            raise DataError(f"{npz}: cannot read ({type(e).__name__}: {e})") from None
        if "est" not in data:
            raise DataError(f"{npz}: no 'est' array (expected timestamps, est, gt, rgbd, frame_ids)")
        est = np.asarray(data["est"], np.float64)
        n = len(est)
        ts = np.asarray(data.get("timestamps", np.arange(n)), np.float64)
        gt = np.asarray(data["gt"], np.float64) if "gt" in data and np.size(data["gt"]) else None
        rgbd = np.asarray(data.get("rgbd", np.ones(n, bool)), bool)
        fids = np.asarray(data.get("frame_ids", np.arange(n)), np.int64)
    elif (root / "traj_est.txt").is_file():
        from ..data.io import read_tum_trajectory

        ts, est = read_tum_trajectory(root / "traj_est.txt")
        gt = None
        if (root / "traj_gt.txt").is_file():
            tg, g = read_tum_trajectory(root / "traj_gt.txt")
            if len(tg) == len(ts) and np.allclose(tg, ts):
                gt = g
        n = len(est)
        rgbd, fids = np.ones(n, bool), np.arange(n)
    else:
        raise DataError(f"{root}: no trajectory (traj.npz or traj_est.txt) in the run directory")
    if est.ndim != 3 or est.shape[1:] != (4, 4) or len(est) == 0:
        raise DataError(f"{root}: estimated trajectory is empty or not (N,4,4), got {est.shape}")
    if gt is not None and gt.shape != est.shape:
        raise DataError(f"{root}/traj.npz: gt has shape {gt.shape}, est {est.shape}; expected the same")
    if gt is not None:  # a run made before the readers re-orthonormalised (evo refuses ~1e-4)
        from ..data.io import RIGID_QUIET, RIGID_TOL, orthonormality_error, orthonormalize

        gt = gt.copy()
        for T in gt:
            if np.isfinite(T).all() and RIGID_QUIET < orthonormality_error(T[:3, :3]) <= RIGID_TOL:
                T[:3, :3] = orthonormalize(T[:3, :3])
    return RunData(root, ts, est, gt, rgbd, fids, summary, cfg)


#: frames.csv columns whose medians ``event_term_summary`` reports
EVENT_COLUMNS = ("event_loss", "event_share", "event_mass_ratio")


def event_term_summary(path: Path) -> dict:
    """Medians of :data:`EVENT_COLUMNS` over the frames of ``frames.csv`` where the event term
    measured a loss (event_loss > 0): ``{"frames": n, "event_loss_median": ..., ...}`` (None for
    a column the file lacks), plus ``event_share_rgbd_median`` over the RGB-D frames among them
    (on event-only frames the share is 1), or ``{"skipped": why}``."""
    from .viewer import read_frames_csv

    rows = read_frames_csv(path)
    if rows is None:
        return {"skipped": "no frames.csv"}
    use = [r for r in rows.values()
           if np.isfinite(r.get("event_loss", np.nan)) and r["event_loss"] > 0]
    if not use:
        return {"skipped": "no frame with an event loss"}
    out: dict = {"frames": len(use)}
    for c in EVENT_COLUMNS:
        v = [r[c] for r in use if np.isfinite(r.get(c, np.nan))]
        out[f"{c}_median"] = float(np.median(v)) if v else None
    v = [r["event_share"] for r in use if r.get("rgbd") == 1 and np.isfinite(r.get("event_share", np.nan))]
    out["event_share_rgbd_median"] = float(np.median(v)) if v else None
    return out


def open_gt_dataset(run: RunData, gt_path: str | Path | None):
    """The dataset the run used (or the one at ``gt_path``, same reader), or None when unknown."""
    from ..data import open_dataset

    cfg = run.config
    if gt_path is not None:
        p = Path(gt_path)
        if not p.is_dir():
            raise DataError(f"{p}: GT dataset folder is missing")
    if cfg is None:
        if gt_path is None:
            return None
        cfg = load_config(None, [])
        kind = "synthetic" if (Path(gt_path) / "meta.json").is_file() else "replica"
        cfg.data.dataset = kind
    data = dataclasses.replace(cfg.data, path=str(gt_path) if gt_path is not None else cfg.data.path)
    if not data.path or not Path(data.path).is_dir():
        if gt_path is None:
            return None
        raise DataError(f"{data.path}: GT dataset folder is missing")
    return open_dataset(cfg.camera, data)


def _gt_mesh_path(ds, gt_mesh: str | Path | None) -> Path | None:
    if gt_mesh is not None:
        p = Path(gt_mesh)
        if not p.is_file():
            raise DataError(f"{p}: GT mesh file is missing")
        return p
    root = getattr(ds, "root", None)
    if root is not None and (Path(root) / "mesh.ply").is_file():
        return Path(root) / "mesh.ply"
    return None


def slam_model(run: RunData, ckpt: str | Path | None = None):
    """(the run's scene model loaded from checkpoint ``ckpt`` (default: the last one), "") or
    (None, why). Imports the SLAM layer only here (eval must not need it at import time)."""
    if run.config is None:
        return None, "no config.yaml in the run directory"
    if not (run.root / "ckpt").is_dir():
        return None, "no ckpt/ folder in the run directory"
    try:
        from ..slam.checkpoint import load_scene_model
    except ImportError as e:  # the SLAM layer is optional for eval
        return None, f"SLAM renderer unavailable ({e})"
    try:
        return load_scene_model(run.root, ckpt, run.config), ""
    except EvennicerError as e:
        return None, f"cannot load the checkpoint ({e})"


def slam_renderer(run: RunData) -> tuple[Renderer | None, str]:
    """The run's scene model from its last checkpoint + the SLAM renderer, or (None, why)."""
    model, why = slam_model(run)
    if model is None:
        return None, why
    import torch

    from ..slam.render import render_image

    cfg = run.config

    def render(c2w: np.ndarray, camera: PinholeCamera) -> np.ndarray:
        with torch.no_grad():
            out = render_image(model, camera, np.asarray(c2w, np.float32), cfg.rendering)
        return out.rgb.reshape(camera.height, camera.width, 3).detach().cpu().float().numpy()

    return render, ""


def _mesh_section(run: RunData, ds, ecfg: EvalConfig, gt_mesh: str | Path | None, notes: list[str],
                  out_rec: dict) -> tuple[dict, dict]:
    from .depth import MeshCaster, depth_l1, estimate_up, sample_views, view_camera
    from .mesh import cull_mesh, keep_faces, load_mesh, mesh_metrics, seen_faces

    rec_path = run.root / "mesh.ply"
    if not rec_path.is_file():
        return {"skipped": "no mesh.ply in the run directory"}, {"skipped": "no reconstruction mesh"}
    gpath = _gt_mesh_path(ds, gt_mesh)
    if gpath is None:
        why = "no GT mesh (give --gt-mesh, or a dataset with mesh.ply)"
        return {"skipped": why}, {"skipped": why}
    poses = ds.poses if ds is not None and ds.poses is not None else run.gt
    camera = ds.camera if ds is not None else None
    if poses is None or camera is None:
        why = "no GT poses/camera to cull by"
        return {"skipped": why}, {"skipped": why}
    gt_full = load_mesh(gpath)
    try:
        rec_full = load_mesh(rec_path)
    except DataError as e:  # an empty mesh of a run lost early is a result, not a user mistake
        notes.append(f"reconstruction not evaluated: {e}")
        return {"skipped": "empty reconstruction mesh"}, {"skipped": "empty reconstruction mesh"}
    gt_c, gt_fine, face_seen = cull_mesh(gt_full, poses, camera, max_edge=ecfg.cull_max_edge,
                                         max_views=ecfg.cull_max_views)
    rec_c, rec_fine, _ = cull_mesh(rec_full, poses, camera, max_edge=ecfg.cull_max_edge,
                                   max_views=ecfg.cull_max_views)
    if gt_c is None:
        why = "no GT face inside any GT camera frustum"
        return {"skipped": why}, {"skipped": why}
    if rec_c is None:
        notes.append("reconstruction has no face inside the GT frustums")
        return {"skipped": "empty culled reconstruction"}, {"skipped": "empty culled reconstruction"}
    gt_m, rec_m = gt_c, rec_c
    if ecfg.cull == "occlusion":
        gt_m, rec_m = (keep_faces(f, seen_faces(f, poses, camera, max_views=ecfg.cull_max_views,
                                                occlusion_tol=ecfg.cull_depth_tol))
                       for f in (gt_fine, rec_fine))
        if gt_m is None or rec_m is None:
            why = "nothing left after occlusion culling"
            return {"skipped": why}, {"skipped": why}
    m = mesh_metrics(rec_m, gt_m, n_samples=ecfg.mesh_samples, threshold=ecfg.completion_threshold,
                     seed=ecfg.seed, icp=ecfg.icp, icp_threshold=ecfg.icp_threshold)
    m["cull"] = ecfg.cull
    m["gt_mesh"] = str(gpath)
    out_rec["gt_culled"] = gt_c
    if ecfg.depth_views <= 0:
        return m, {"skipped": "eval.depth_views = 0"}
    T = np.asarray(m["icp_transform"])
    rec_v = np.asarray(rec_c.vertices) @ T[:3, :3].T + T[:3, 3]
    cam = view_camera(ecfg.depth_view_size)
    up = estimate_up(poses)
    full = MeshCaster(gt_fine.vertices, gt_fine.faces)
    rng = np.random.default_rng(ecfg.seed)
    bmin, bmax = np.asarray(gt_full.bounds[0]), np.asarray(gt_full.bounds[1])
    views, draws = sample_views(full, face_seen, bmin, bmax, up, ecfg.depth_views, cam, rng,
                                unseen_max=ecfg.depth_view_unseen_max, max_tries=ecfg.depth_view_max_tries,
                                far=ecfg.depth_far)
    if not views:
        return m, {"skipped": f"no view accepted in {draws} draws (all see unseen space)"}
    if len(views) < ecfg.depth_views:
        notes.append(f"depth L1: only {len(views)} of {ecfg.depth_views} views accepted in {draws} draws")
    l1, per = depth_l1(MeshCaster(gt_c.vertices, gt_c.faces), MeshCaster(rec_v, rec_c.faces), views, cam,
                       ecfg.depth_far)
    d = {"depth_l1_cm": 100.0 * l1, "views": len(views), "draws": draws, "size": ecfg.depth_view_size,
         "icp": bool(ecfg.icp)}
    return m, d


def _render_section(run: RunData, ds, ecfg: EvalConfig, renderer: Renderer | None, notes: list[str]
                    ) -> tuple[dict, list]:
    from .images import pick_frames, psnr, ssim

    if ecfg.psnr_frames <= 0:
        return {"skipped": "eval.psnr_frames = 0"}, []
    if ds is None:
        return {"skipped": "no GT dataset for images"}, []
    if renderer is None:
        renderer, why = slam_renderer(run)
        if renderer is None:
            notes.append(f"PSNR/SSIM skipped: {why}")
            return {"skipped": why}, []
    idx = pick_frames(len(run.est), ecfg.psnr_frames)
    ps, ss, strip = [], [], []
    for i in idx:
        fid = int(run.frame_ids[i])
        if not 0 <= fid < len(ds):
            continue
        gt = ds[fid].rgb
        pred = np.asarray(renderer(run.est[i], ds.camera), np.float32)
        ps.append(psnr(pred, gt))
        ss.append(ssim(pred, gt))
        strip.append((fid, pred, gt))
    if not ps:
        return {"skipped": "no frame with a GT image"}, []
    return {"psnr": float(np.mean(ps)), "ssim": float(np.mean(ss)), "frames": [s[0] for s in strip],
            "psnr_per_frame": ps, "ssim_per_frame": ss}, strip


def evaluate_run(run_dir: str | Path, ecfg: EvalConfig | None = None, *, gt: str | Path | None = None,
                 gt_mesh: str | Path | None = None, mesh: bool = True, render: bool = True,
                 plots: bool = True, renderer: Renderer | None = None, overrides: list[str] | None = None
                 ) -> dict:
    """Evaluate ``run_dir`` and write metrics.json, report.md and plots/ into it. Returns the metrics.

    ``ecfg`` defaults to the run's own ``eval`` section (config.yaml + ``overrides``); ``gt`` a
    dataset folder replacing the run's ``data.path``; ``gt_mesh`` a GT mesh file (default
    ``DATASET/mesh.ply``); ``renderer`` replaces the SLAM renderer for PSNR/SSIM."""
    t0 = time.time()
    run = load_run(run_dir, overrides)
    if ecfg is None:
        ecfg = run.config.eval if run.config is not None else load_config(None, overrides).eval
    notes: list[str] = []
    ds = open_gt_dataset(run, gt)
    gt_poses = run.gt
    if gt is not None or gt_poses is None:
        if ds is None or ds.poses is None:
            raise DataError(f"{run.root}: no GT trajectory in the run and no GT dataset (give --gt DATASET)")
        if run.frame_ids.max() >= len(ds.poses):
            raise DataError(f"{ds.root}: has {len(ds.poses)} frames, the run used frame "
                            f"{int(run.frame_ids.max())}; expected the run's dataset")
        gt_poses = ds.poses[run.frame_ids]
    s = run.summary
    status = s.get("status", "completed")
    failed_at = s.get("failed_at")
    res: dict = {
        "run": str(run.root), "status": status, "success": status == "completed",
        "failed_at": failed_at, "method": s.get("method"), "tau": s.get("tau"),
        "frames_total": s.get("frames_total"), "frames_processed": s.get("frames_processed", len(run.est)),
        "seconds_per_frame": s.get("seconds_per_frame"),
        "track_s_rgbd": s.get("track_s_rgbd"), "track_s_event": s.get("track_s_event"),
    }
    a = ate_summary(run.est, gt_poses, run.timestamps)
    res["ate_rmse_cm"] = a["aligned"]["rmse_cm"]
    res["ate_unaligned_rmse_cm"] = a["unaligned"]["rmse_cm"]
    res["ate"] = {k: a[k] for k in ("aligned", "unaligned", "n", "alignment")}
    res["ate_curve"] = {"timestamps": a["timestamps"], "errors_cm": a["errors_cm"],
                        "errors_unaligned_cm": a["errors_unaligned_cm"]}
    try:
        rp = rpe(run.est, gt_poses, run.timestamps)
        res["rpe"] = {"trans_rmse_cm": 100 * rp["trans_rmse"], "rot_rmse_deg": rp["rot_rmse_deg"],
                      "n": rp["n"]}
    except DataError as e:  # fewer than 2 finite poses
        notes.append(f"RPE skipped: {e}")
    res["event_term"] = event_term_summary(run.root / "frames.csv")
    extra: dict = {}
    if mesh:
        res["mesh"], res["depth_l1"] = _mesh_section(run, ds, ecfg, gt_mesh, notes, extra)
    else:
        res["mesh"] = res["depth_l1"] = {"skipped": "--no-mesh"}
    strip: list = []
    if render:
        res["render"], strip = _render_section(run, ds, ecfg, renderer, notes)
    else:
        res["render"] = {"skipped": "--no-render"}
    res["notes"] = notes
    res["eval_config"] = dataclasses.asdict(ecfg)
    res["eval_seconds"] = time.time() - t0
    if plots:
        res["plots"] = _write_plots(run, gt_poses, a, res, strip)
    atomic_write_json(run.root / "metrics.json", res)
    atomic_write_text(run.root / "report.md", report_markdown(res))
    return res


def _write_plots(run: RunData, gt_poses: np.ndarray, a: dict, res: dict, strip: list) -> list[str]:
    from .depth import estimate_up
    from .plots import plot_error, plot_render_strip, plot_trajectory

    pdir = run.root / "plots"
    r = ate(run.est, gt_poses, run.timestamps, align=True)
    up = estimate_up(gt_poses[np.all(np.isfinite(gt_poses.reshape(len(gt_poses), -1)), axis=1)])
    lost = res["failed_at"] if res["status"] != "completed" else None
    out = [plot_trajectory(pdir / "trajectory.png", r["gt_positions"], r["aligned_positions"], up,
                           f"ATE {res['ate_rmse_cm']:.2f} cm" + (f", F({lost})" if lost else ""), lost)]
    keep = np.isin(run.timestamps, r["timestamps"])
    rgbd = run.rgbd[keep] if keep.sum() == r["n"] else None
    out.append(plot_error(pdir / "ate_over_time.png", np.asarray(a["timestamps"]),
                          np.asarray(a["errors_cm"]), np.asarray(a["errors_unaligned_cm"]), rgbd))
    if strip:
        out.append(plot_render_strip(pdir / "render_vs_gt.png", strip[:6]))
    return [str(p.relative_to(run.root)) for p in out]


def report_markdown(res: dict) -> str:
    """A short human-readable report of a metrics dict."""
    lines = [f"# Evaluation of `{res['run']}`", ""]
    st = res["status"]
    fa = f" — F({res['failed_at']})" if res.get("failed_at") is not None and st != "completed" else ""
    lines += [f"- status: **{st}**{fa}; method {res.get('method')}, τ = {res.get('tau')}, "
              f"frames {res.get('frames_processed')} / {res.get('frames_total')}", ""]
    al, un = res["ate"]["aligned"], res["ate"]["unaligned"]
    stats = ("rmse", "mean", "median", "std", "min", "max")
    ate_rows = [[name] + [_fmt(d[f"{k}_cm"]) for k in stats]
                for name, d in (("SE(3)-aligned (evo Umeyama, no scale)", al), ("unaligned", un))]
    lines += ["## Trajectory (ATE, cm)", "",
              markdown_table([["alignment", "RMSE", "mean", "median", "std", "min", "max"]] + ate_rows)]
    lines += ["", f"{res['ate']['n']} frames associated."]
    if "rpe" in res:
        lines.append(f"Frame-to-frame relative pose error (RMSE, evo RPE): "
                     f"{_fmt(res['rpe']['trans_rmse_cm'])} cm, {_fmt(res['rpe']['rot_rmse_deg'])} deg.")
    lines.append("")
    e = res.get("event_term")
    if e and "skipped" not in e:
        def med(k: str, f: float = 1.0) -> str:
            return "-" if e.get(k) is None else f"{f * e[k]:.3g}"

        lines += ["## Event term", "",
                  f"Medians over {e['frames']} frames: event loss {med('event_loss_median')}, "
                  f"{med('event_share_median', 100.0)} % of the tracking loss "
                  f"({med('event_share_rgbd_median', 100.0)} % on RGB-D frames), predicted / "
                  f"target event mass {med('event_mass_ratio_median')}.", ""]
    m, d = res.get("mesh", {}), res.get("depth_l1", {})
    lines += ["## Reconstruction", ""]
    if "skipped" in m:
        lines.append(f"- mesh metrics skipped: {m['skipped']}")
    else:
        lines += [markdown_table([
                      ["Depth L1 (cm)", "Acc. (cm)", "Comp. (cm)", "Comp. ratio (%)", "ICP"],
                      [_fmt(d.get("depth_l1_cm")), _fmt(m["accuracy_cm"]), _fmt(m["completion_cm"]),
                       _fmt(m["completion_ratio_pct"]), "on" if m["icp"] else "off"]]), "",
                  f"- {m['n_samples']} points per mesh, both culled to the GT frustums"
                  f"{' and by occlusion' if m.get('cull') == 'occlusion' else ''}; ratio at "
                  f"{_fmt(m['threshold_cm'], 1)} cm."]
        if "skipped" in d:
            lines.append(f"- depth L1 skipped: {d['skipped']}")
        else:
            lines.append(f"- depth L1 over {d['views']} virtual views of {d['size']}x{d['size']} px "
                         f"({d['draws']} drawn), Open3D ray casting.")
    lines.append("")
    r = res.get("render", {})
    lines += ["## Rendering", ""]
    if "skipped" in r:
        lines.append(f"- PSNR/SSIM skipped: {r['skipped']}")
    else:
        lines.append(f"- PSNR {r['psnr']:.2f} dB, SSIM {r['ssim']:.3f} over frames {r['frames']}")
    lines.append("")
    if res.get("plots"):
        lines += ["## Plots", ""] + [f"![{p}]({p})" for p in res["plots"]] + [""]
    if res.get("notes"):
        lines += ["## Notes", ""] + [f"- {n}" for n in res["notes"]] + [""]
    return "\n".join(lines)
