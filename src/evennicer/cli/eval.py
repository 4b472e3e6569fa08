"""``evennicer eval RUN_DIR``: ATE, mesh metrics, depth L1 and PSNR/SSIM of a run directory."""

from __future__ import annotations

import argparse

from .common import add_output_args, emit


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", help="run directory written by `evennicer run`")
    p.add_argument("--gt", default=None, metavar="DATASET",
                   help="ground-truth dataset folder (default: the run's data.path)")
    p.add_argument("--gt-mesh", default=None, metavar="FILE",
                   help="ground-truth mesh (default: DATASET/mesh.ply for synthetic scenes)")
    p.add_argument("--no-mesh", action="store_true", help="skip mesh metrics and depth L1")
    p.add_argument("--no-render", action="store_true", help="skip PSNR/SSIM (needs the checkpoint)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set eval.depth_views=20 (repeatable)")
    add_output_args(p)


def _line(res: dict) -> str:
    parts = [f"{res['status']}" + (f" F({res['failed_at']})" if res["status"] != "completed" else ""),
             f"ATE {res['ate_rmse_cm']:.2f} cm (unaligned {res['ate_unaligned_rmse_cm']:.2f})"]
    m, d, r = res["mesh"], res["depth_l1"], res["render"]
    if "skipped" not in m:
        parts.append(f"acc {m['accuracy_cm']:.2f} cm, comp {m['completion_cm']:.2f} cm, "
                     f"ratio {m['completion_ratio_pct']:.1f} %")
    if "skipped" not in d:
        parts.append(f"depth L1 {d['depth_l1_cm']:.2f} cm ({d['views']} views)")
    if "skipped" not in r:
        parts.append(f"PSNR {r['psnr']:.2f} dB, SSIM {r['ssim']:.3f}")
    e = res.get("event_term", {})
    if "skipped" not in e and e.get("event_mass_ratio_median") is not None:
        rgbd = e.get("event_share_rgbd_median")
        on_rgbd = f" ({100 * rgbd:.1f} % on RGB-D frames)" if rgbd is not None else ""
        parts.append(f"event term (medians): {100 * e['event_share_median']:.1f} % of the loss"
                     f"{on_rgbd}, predicted / target event mass {e['event_mass_ratio_median']:.3g}")
    return "; ".join(parts) + f"\nwrote {res['run']}/metrics.json, report.md, plots/"


def main(args: argparse.Namespace) -> int:
    from ..eval import evaluate_run

    res = evaluate_run(args.run_dir, gt=args.gt, gt_mesh=args.gt_mesh, mesh=not args.no_mesh,
                       render=not args.no_render, overrides=args.overrides)
    brief = {k: v for k, v in res.items() if k not in ("ate_curve",)}
    emit(args, brief, _line(res))
    return 0
