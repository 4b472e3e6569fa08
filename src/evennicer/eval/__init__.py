"""Layer 5: metrics (ATE, mesh, depth L1, PSNR/SSIM), reports and plots over run directories.

Plain functions: ``ate(est (N,4,4), gt (N,4,4)) -> dict`` and ``rpe`` (evo), ``mesh_metrics(rec, gt)``,
``cull_mesh``, ``depth_l1``, ``psnr``/``ssim``; and ``evaluate_run(run_dir)`` which writes
metrics.json, report.md and plots/ into a run directory. Heavy libraries are imported lazily.
"""

from .ate import ate, ate_summary, rpe
from .evaluate import evaluate_run, load_run, report_markdown
from .images import psnr, ssim
from .mesh import cull_mesh, frustum_visible, load_mesh, mesh_metrics, point_metrics, sample_points

__all__ = ["ate", "ate_summary", "cull_mesh", "evaluate_run", "frustum_visible", "load_mesh", "load_run",
           "mesh_metrics", "point_metrics", "psnr", "report_markdown", "rpe", "sample_points", "ssim"]
