"""Plots of an evaluated run (matplotlib, Agg backend, written atomically as PNG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..runs import atomic_path


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    _plt().close(fig)
    return path


def top_down_axes(up: np.ndarray | None, positions: np.ndarray) -> tuple[int, int]:
    """The two world axes of a top-down view: all but the up axis (or the least-spread one)."""
    k = int(np.argmax(np.abs(up))) if up is not None else int(np.argmin(np.ptp(positions, axis=0)))
    a, b = [i for i in range(3) if i != k]
    return a, b


def plot_trajectory(path: Path, gt_xyz: np.ndarray, est_xyz: np.ndarray, up: np.ndarray | None = None,
                    title: str = "", lost_at: int | None = None) -> Path:
    """Top-down trajectory, GT (black) against the aligned estimate (red), as the paper's figure."""
    plt = _plt()
    a, b = top_down_axes(up, gt_xyz)
    names = "xyz"
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot(gt_xyz[:, a], gt_xyz[:, b], "k-", lw=1.5, label="ground truth")
    ax.plot(est_xyz[:, a], est_xyz[:, b], "r-", lw=1.0, label="estimate (aligned)")
    ax.plot(gt_xyz[:1, a], gt_xyz[:1, b], "ko", ms=4)
    if lost_at is not None:
        ax.plot(est_xyz[-1:, a], est_xyz[-1:, b], "rx", ms=8, label=f"lost, F({lost_at})")
    ax.set_xlabel(f"{names[a]} [m]")
    ax.set_ylabel(f"{names[b]} [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or "trajectory (top-down)")
    return _save(fig, path)


def plot_runs_top_down(path: Path, runs: list[tuple[str, str | Path]],
                       title: str = "top-down trajectories") -> Path | None:
    """Top-down view of the ground truth and the estimated trajectories of several runs of one
    scene: ``runs`` = [(label, run directory)], each read from its ``traj.npz`` (unaligned: frame 0
    is the GT pose). None when no run has a trajectory with ground truth."""
    data = []
    for label, run_dir in runs:
        p = Path(run_dir) / "traj.npz"
        if not p.is_file():
            continue
        z = np.load(p)
        data.append((label, z["est"][:, :3, 3], z["gt"][:, :3, 3] if "gt" in z.files else None))
    gts = [g for _, _, g in data if g is not None]
    if not data or not gts:
        return None
    gt = max(gts, key=len)
    plt = _plt()
    a, b = top_down_axes(None, gt)
    fig, ax = plt.subplots(figsize=(6, 5))
    ax.plot(gt[:, a], gt[:, b], "k-", lw=2.5, label="ground truth")
    styles = ("C0-", "C3--", "C2-")
    for i, (label, est, _) in enumerate(data):
        ax.plot(est[:, a], est[:, b], styles[i % len(styles)], lw=1.5, label=label)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(f"axis {a} [m]")
    ax.set_ylabel(f"axis {b} [m]")
    ax.legend(fontsize=8)
    ax.set_title(title)
    return _save(fig, path)


def plot_error(path: Path, t: np.ndarray, err_cm: np.ndarray, err_unaligned_cm: np.ndarray | None = None,
               rgbd: np.ndarray | None = None) -> Path:
    """ATE per frame over time (cm), with the RGB-D frames marked when τ > 1."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3))
    ax.plot(t, err_cm, "r-", lw=1.0, label="aligned")
    if err_unaligned_cm is not None:
        ax.plot(t, err_unaligned_cm, "b--", lw=0.8, label="unaligned")
    if rgbd is not None and len(rgbd) == len(t) and not np.all(rgbd):
        ax.plot(t[rgbd], np.asarray(err_cm)[rgbd], "k.", ms=3, label="RGB-D frames")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("position error [cm]")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_render_strip(path: Path, pairs: list[tuple[int, np.ndarray, np.ndarray]]) -> Path:
    """Rows: rendered frame over ground truth, one column per (frame id, render, gt)."""
    plt = _plt()
    n = max(len(pairs), 1)
    fig, axes = plt.subplots(2, n, figsize=(2.4 * n, 4.0), squeeze=False)
    for j, (fid, pred, gt) in enumerate(pairs):
        axes[0, j].imshow(np.clip(pred, 0, 1))
        axes[1, j].imshow(np.clip(gt, 0, 1))
        axes[0, j].set_title(f"frame {fid}", fontsize=8)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0, 0].set_ylabel("render")
    axes[1, 0].set_ylabel("ground truth")
    return _save(fig, path)
