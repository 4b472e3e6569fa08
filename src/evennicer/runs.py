"""Run directories and atomic file writes.

A run directory holds: ``config.yaml`` (resolved; ``evennicer run RUN/config.yaml`` repeats the
run), ``log.txt``, ``traj_est.txt`` / ``traj_gt.txt`` (TUM), ``traj.npz``, ``mesh.ply``,
``ckpt/``, ``metrics.json``, ``plots/``. Every file is written to a temporary name in the same
folder and renamed, so a killed run never leaves a half-written file.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from .errors import RunError


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it over ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix or ".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def atomic_write_text(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def atomic_write_json(path: str | Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, default=_json_default) + "\n")


def _json_default(o: Any) -> Any:
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


class RunDir:
    """One folder per run."""

    def __init__(self, root: str | Path):
        self.root = Path(root)

    @classmethod
    def create(cls, root: str | Path, *, force: bool = False, resume: bool = False) -> RunDir:
        root = Path(root)
        if root.exists() and any(root.iterdir()) and not (force or resume):
            raise RunError(f"{root}: run directory exists and is not empty (use --force to overwrite "
                           "or --resume to continue)")
        if resume and not (root / "ckpt").is_dir():
            raise RunError(f"{root}: nothing to resume (no ckpt/ folder)")
        root.mkdir(parents=True, exist_ok=True)
        (root / "plots").mkdir(exist_ok=True)
        (root / "ckpt").mkdir(exist_ok=True)
        return cls(root)

    def path(self, name: str) -> Path:
        return self.root / name

    def write_text(self, name: str, text: str) -> Path:
        atomic_write_text(self.root / name, text)
        return self.root / name

    def write_json(self, name: str, data: Any) -> Path:
        atomic_write_json(self.root / name, data)
        return self.root / name

    def log(self, msg: str) -> None:
        with open(self.root / "log.txt", "a") as fh:
            fh.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {msg}\n")
