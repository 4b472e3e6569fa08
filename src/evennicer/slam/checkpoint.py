"""Checkpoints of a SLAM run (``RUN/ckpt/ckpt_NNNNNN.pt``), written atomically.

A checkpoint holds everything a resumed run needs to continue *bit-identically* on the same
machine: the scene model's ``state_dict`` (grids, decoders), the keyframes (images, depths,
poses), the trajectory so far, the position in the frame schedule, every generator state
(tracker, mapper, extra terms), the lost-tracking counter, the mapper's call count (it decides
when online decoders freeze) and the run time so far. No optimiser state: the tracker and the
mapper create a fresh Adam per frame / per call.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import torch

from ..config import Config
from ..errors import RunError
from ..runs import atomic_path

PATTERN = re.compile(r"^ckpt_(\d{6,})\.pt$")
KEEP = 2


def ckpt_path(folder: str | Path, step: int) -> Path:
    return Path(folder) / f"ckpt_{step:06d}.pt"


def save_checkpoint(folder: str | Path, step: int, state: dict[str, Any], keep: int = KEEP) -> Path:
    """Write ``state`` as checkpoint number ``step`` (frames processed) and keep the newest ``keep``."""
    path = ckpt_path(folder, step)
    with atomic_path(path) as tmp:
        torch.save(state, tmp)
    for old in list_checkpoints(folder)[:-keep]:
        old.unlink(missing_ok=True)
    return path


def list_checkpoints(folder: str | Path) -> list[Path]:
    """Checkpoint files in ``folder``, oldest first."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := PATTERN.match(p.name))]
    return [p for _, p in sorted(found)]


def load_latest(folder: str | Path) -> dict[str, Any]:
    """The newest readable checkpoint's state (:func:`load_latest_valid`). Raises RunError when
    there is none or none is readable."""
    return load_latest_valid(folder)[0]


def load_latest_valid(folder: str | Path) -> tuple[dict[str, Any], Path, list[str]]:
    """(state, path, skipped): the newest checkpoint that reads; ``skipped`` says why each newer
    one was passed over (a corrupt file). Raises RunError when none reads."""
    ckpts = list_checkpoints(folder)
    if not ckpts:
        raise RunError(f"{folder}: no checkpoint to resume from (expected ckpt_NNNNNN.pt)")
    skipped: list[str] = []
    for path in reversed(ckpts):
        try:
            return load_checkpoint(path), path, skipped
        except RunError as e:
            skipped.append(str(e))
    raise RunError(skipped[0] + (f" (and {len(skipped) - 1} older checkpoints unreadable)"
                                 if len(skipped) > 1 else ""))


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """One checkpoint file's state. Raises RunError when it is unreadable."""
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 - any unpickling problem is a bad file
        raise RunError(f"{path}: cannot read checkpoint ({type(e).__name__}: {e})") from None


def load_scene_model(run_dir: str | Path, ckpt: str | Path | None = None, cfg: Config | None = None):
    """The scene model (grids and decoders) of run directory ``run_dir`` as checkpoint ``ckpt``
    saved it (default: the newest readable one in ``RUN/ckpt``), for ``cfg`` (default: the run's
    ``config.yaml``; eval passes it with its ``--set`` values), on ``cfg.device``. The bound and
    grid shapes come from the checkpoint, so a run whose grids grew loads as it ended. Raises
    RunError (one line) when there is no config or checkpoint, or they do not match."""
    from ..config import load_config
    from ..device import select_device
    from .model import SceneModel

    root = Path(run_dir)
    if cfg is None:
        if not (root / "config.yaml").is_file():
            raise RunError(f"{root}: no config.yaml in the run directory")
        cfg = load_config(root / "config.yaml", None)
    if ckpt is None:
        ck, path, _ = load_latest_valid(root / "ckpt")
    else:
        ck, path = load_checkpoint(ckpt), Path(ckpt)
    if not isinstance(ck, dict) or "model" not in ck:
        raise RunError(f"{path}: not a run checkpoint (missing model)")
    try:
        return SceneModel.from_state_dict(ck["model"], cfg.grid, cfg.decoders, select_device(cfg.device))
    except (KeyError, RuntimeError) as e:
        raise RunError(f"{path}: checkpoint does not match the config "
                       f"({type(e).__name__}: {str(e)[:200]})") from None
