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


RUN_FILES = ("config.yaml", "log.txt", "traj_est.txt", "traj_gt.txt", "traj.npz", "summary.json",
             "frames.csv", "mesh.ply", "metrics.json", "report.md")  # a run's and its eval's files
RUN_FOLDERS = ("ckpt", "plots")


def os_error_message(path: str | Path, e: OSError) -> str:
    """One line for an OS error on ``path``: the path, the system's reason and the likely fix."""
    import errno

    where = e.filename if getattr(e, "filename", None) else path
    why = e.strerror or type(e).__name__
    hint = {errno.ENAMETOOLONG: "use a shorter name", errno.EACCES: "choose a writable place",
            errno.EPERM: "choose a writable place", errno.EROFS: "choose a writable place",
            errno.ENOTDIR: "a part of the path is a file, not a folder",
            errno.EEXIST: "a file of that name is in the way", errno.ENOSPC: "free some space",
            errno.EISDIR: "a folder of that name is in the way"}.get(e.errno)
    return f"{where}: {why}" + (f" ({hint})" if hint else "")


def check_output_path(path: str | Path, *, folder: bool) -> None:
    """Raise RunError (one line naming the path) when ``path`` cannot become an output folder
    (``folder``) or file: a part of it is a file, a name is too long, the place is not
    writable, or a folder / file of that name is in the way. Creates nothing."""
    path = Path(path)
    full = Path(os.path.abspath(path))
    for part in full.parts:
        if len(os.fsencode(part)) > 255:
            raise RunError(f"{path}: the name {part[:40]!r}... is {len(os.fsencode(part))} bytes, "
                           "longer than a file name may be (255)")
    if full.exists() or full.is_symlink():
        if folder and not full.is_dir():
            raise RunError(f"{path}: exists and is a file, expected a folder")
        if not folder and full.is_dir():
            raise RunError(f"{path}: is a folder, expected a file name")
        where = full if full.is_dir() else full.parent
        if not os.access(where, os.W_OK | os.X_OK):
            raise RunError(f"{where}: not writable (choose a writable place)")
        return
    anc = full.parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise RunError(f"{path}: cannot be created, {anc} is a file, not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise RunError(f"{path}: cannot be created, {anc} is not writable (choose a writable place)")


class RunDir:
    """One folder per run. :meth:`create` makes only the folder; ``ckpt/`` appears with the
    first checkpoint and ``plots/`` with ``evennicer eval``. :meth:`discard` removes what this
    invocation created (a start that failed leaves nothing that blocks the corrected rerun)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self._made: Path | None = None   # the topmost folder this invocation created
        self._was_empty = False          # root existed and was empty
        self.started = False             # set once the run wrote its first file

    @staticmethod
    def check(root: str | Path, *, force: bool = False, resume: bool = False) -> None:
        """The checks of :meth:`create`, creating nothing (a command runs them before its work)."""
        root = Path(root)
        check_output_path(root, folder=True)
        if root.is_dir() and any(root.iterdir()) and not (force or resume):
            raise RunError(f"{root}: run directory exists and is not empty (use --force to overwrite "
                           "or --resume to continue)")
        if resume and not (root / "ckpt").is_dir():
            raise RunError(f"{root}: nothing to resume (no ckpt/ folder)")
        for name in RUN_FILES:
            if (root / name).is_dir():
                raise RunError(f"{root / name}: is a folder, expected the run's file {name} "
                               "(move it away)")
        for name in RUN_FOLDERS:
            q = root / name
            if (q.exists() or q.is_symlink()) and not q.is_dir():
                raise RunError(f"{q}: is a file, expected the run's folder {name}/ (move it away)")

    @classmethod
    def create(cls, root: str | Path, *, force: bool = False, resume: bool = False) -> RunDir:
        root = Path(root)
        cls.check(root, force=force, resume=resume)
        existed = root.is_dir()
        if force and existed:  # start afresh: nothing of an earlier run (or its eval) survives
            import shutil

            try:
                for name in RUN_FILES:
                    (root / name).unlink(missing_ok=True)
                for name in RUN_FOLDERS:
                    shutil.rmtree(root / name, ignore_errors=True)
            except OSError as e:
                raise RunError(os_error_message(root, e)) from None
        rd = cls(root)
        rd._was_empty = existed and not any(root.iterdir())
        if not existed:
            top = Path(os.path.abspath(root))
            while not top.parent.exists():
                top = top.parent
            rd._made = top
        try:
            root.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise RunError(os_error_message(root, e)) from None
        if resume:
            rd.clean_temporaries()
        return rd

    def discard(self) -> None:
        """Remove what this invocation created (nothing when it reused a non-empty folder)."""
        import shutil

        if self._made is not None:
            shutil.rmtree(self._made, ignore_errors=True)
        elif self._was_empty:
            for p in list(self.root.iterdir()):
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p, ignore_errors=True)
                else:
                    p.unlink(missing_ok=True)

    def clean_temporaries(self) -> list[Path]:
        """Remove the temporary files a killed write left (``.NAME.XXXXXXXX.ext`` beside the
        run's files and checkpoints). Returns what was removed."""
        gone = []
        for folder in (self.root, self.root / "ckpt"):
            if not folder.is_dir():
                continue
            for p in folder.iterdir():
                n = p.name
                if p.is_file() and n.startswith(".") and (
                        n.startswith(".ckpt_") or any(n.startswith(f".{f}.") for f in RUN_FILES)):
                    p.unlink(missing_ok=True)
                    gone.append(p)
        return gone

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
