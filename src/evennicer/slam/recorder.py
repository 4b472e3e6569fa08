"""The run recorder: what a SLAM run writes into its run directory (docs/design.md, "Run
directory"), every file atomically.

The scheduler (:class:`evennicer.slam.system.SLAM`) decides what happens to each frame; it hands
:class:`RunRecorder` what to write: ``config.yaml`` and the start line (:meth:`~RunRecorder.start`),
``log.txt`` lines (:meth:`~RunRecorder.log`), checkpoints in ``ckpt/`` with ``frames.csv`` so far
(:meth:`~RunRecorder.checkpoint`), and at the end ``traj_est.txt`` / ``traj_gt.txt`` (TUM),
``traj.npz``, ``mesh.ply``, ``frames.csv``, ``summary.json`` and the end line
(:meth:`~RunRecorder.finish`). A recorder without a run directory writes nothing (a SLAM run in
memory, as in tests).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..config import Config
from ..config.loader import dump_yaml
from ..runs import RunDir, atomic_path, atomic_write_text
from .checkpoint import save_checkpoint

FRAME_COLUMNS = ("frame", "timestamp", "rgbd", "iters", "loss", "rgbd_loss", "event_loss",
                 "event_share", "event_mass_ratio", "n_rays", "track_s")


def format_bound(b: np.ndarray) -> str:
    return "[" + ", ".join(f"[{lo:.2f}, {hi:.2f}]" for lo, hi in np.asarray(b).reshape(3, 2)) + "]"


def bound_origin(grows: bool) -> str:
    """How the grids' bound was set, as config.yaml and the start line say it."""
    return ("estimated from frame 0's depth, grows with the map (log.txt, summary.json)" if grows
            else "given")


def frames_csv_text(records: list[dict]) -> str:
    """``frames.csv``: one row per processed frame, columns :data:`FRAME_COLUMNS` (losses at the
    chosen pose; empty where not computed, e.g. frame 0)."""

    def cell(c: str, v) -> str:
        if v is None or (isinstance(v, float) and not np.isfinite(v)):
            return ""
        if c == "timestamp":
            return f"{v:.6f}"
        return f"{v:.6g}" if isinstance(v, float) else str(v)

    lines = [",".join(FRAME_COLUMNS)]
    lines += [",".join(cell(c, r.get(c)) for c in FRAME_COLUMNS) for r in records]
    return "\n".join(lines) + "\n"


def trajectory_arrays(timestamps: np.ndarray, frame_ids: list[int], est: list[np.ndarray],
                      gt: list[np.ndarray | None], rgbd: list[bool]) -> dict[str, np.ndarray]:
    """``traj.npz``'s arrays of the processed frames: ``timestamps`` (the dataset's, by frame
    id), ``est`` (N, 4, 4), ``rgbd``, ``frame_ids``, and ``gt`` when every frame has one."""
    ids = np.asarray(frame_ids, dtype=np.int64)
    out = {
        "timestamps": np.asarray(timestamps, dtype=np.float64)[ids] if len(ids) else np.zeros(0),
        "est": np.asarray(est, dtype=np.float64).reshape(-1, 4, 4),
        "rgbd": np.asarray(rgbd, dtype=bool),
        "frame_ids": ids,
    }
    if gt and all(g is not None for g in gt):
        out["gt"] = np.asarray(gt, dtype=np.float64).reshape(-1, 4, 4)
    return out


class RunRecorder:
    """Writes one run's directory ``run_dir``; with None, writes nothing."""

    def __init__(self, run_dir: RunDir | None):
        self.run_dir = run_dir

    def log(self, line: str) -> None:
        """One line in log.txt."""
        if self.run_dir is not None:
            self.run_dir.log(line)

    def start(self, cfg: Config, method: str, frames: int, device: str, bound: np.ndarray, grows: bool,
              sources: list[str] | None) -> None:
        """config.yaml (the resolved config, the files it was loaded from, the bound in use) and
        the start line of a fresh run."""
        if self.run_dir is None:
            return
        how = bound_origin(grows)
        loaded = f"# loaded from: {' <- '.join(sources)}\n" if sources else ""
        self.run_dir.write_text("config.yaml", dump_yaml(cfg) + loaded +
                                f"# grid.bound in use at the start: {format_bound(bound)} ({how})\n")
        self.log(f"start: {method}, tau={cfg.events.rgbd_every}, {frames} frames, device {device}, "
                 f"bound {format_bound(bound)} ({how})")

    def checkpoint(self, state: Callable[[], dict], frame_ids: list[int], records: list[dict]) -> None:
        """Checkpoint number len(frame_ids) of ``state()`` (called only when there is a run
        directory), frames.csv so far and a log line."""
        if self.run_dir is None:
            return
        n = len(frame_ids)
        save_checkpoint(self.run_dir.path("ckpt"), n, state())
        atomic_write_text(self.run_dir.path("frames.csv"), frames_csv_text(records))
        self.log(f"checkpoint after {n} frames (frame {frame_ids[-1] if frame_ids else -1})")

    def finish(self, trajectory: dict[str, np.ndarray], summary: dict, records: list[dict],
               mesh: Callable[[Path], None] | None) -> dict:
        """traj_est.txt, traj_gt.txt (when ``trajectory`` has ``gt``), traj.npz, mesh.ply
        (``mesh(path)`` writes it; None: no mesh), frames.csv, summary.json and the end line.
        Returns ``summary`` with its ``mesh`` entry when a mesh was asked for. A failed mesh is
        a log line and ``mesh: null``, never a lost trajectory."""
        from ..data.io import write_tum_trajectory

        rd = self.run_dir
        if rd is None:
            return summary
        write_tum_trajectory(rd.path("traj_est.txt"), trajectory["timestamps"], trajectory["est"])
        if "gt" in trajectory:
            write_tum_trajectory(rd.path("traj_gt.txt"), trajectory["timestamps"], trajectory["gt"])
        with atomic_path(rd.path("traj.npz")) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, **trajectory)
        if mesh is not None:
            try:
                mesh(rd.path("mesh.ply"))
                summary["mesh"] = "mesh.ply"
            except Exception as e:  # noqa: BLE001 - a failed mesh must not lose the trajectory
                self.log(f"mesh extraction failed: {type(e).__name__}: {e}")
                summary["mesh"] = None
        atomic_write_text(rd.path("frames.csv"), frames_csv_text(records))
        rd.write_json("summary.json", summary)
        self.log(f"end: {summary['status']}, {summary['frames_processed']}/{summary['frames_total']} "
                 f"frames, {summary['seconds']:.1f} s")
        return summary
