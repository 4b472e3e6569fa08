"""Job steps (prepare a scene; run + eval) as subprocess commands, and the executors.

Every step is ``COMMAND + [step, args...]`` with COMMAND = ``[python, -m, evennicer]`` unless the
caller injects another one per step (tests use a fake ``run``). Step functions take and return
plain dicts, so the same functions run in local threads (each driving its own subprocesses) and
as Ray tasks. Ray is imported only by :class:`RayExecutor`.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from .suite import SYNTH_FLAGS, SYNTH_VALUES

STEPS = ("synth", "events", "run", "eval")


def default_commands() -> dict[str, list[str]]:
    return {s: [sys.executable, "-m", "evennicer"] for s in STEPS}


def _tail(text: str, n: int = 3) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    return " | ".join(lines[-n:])[-400:]


def threads_per_job(jobs: int) -> int | None:
    """CPU threads for each of ``jobs`` concurrent local jobs (None = leave torch's default).
    Without it every subprocess starts one OpenMP thread per core and they oversubscribe the
    machine, which on 2 cores makes torch many times slower."""
    if jobs <= 1:
        return None
    return max(1, (os.cpu_count() or 1) // jobs)


def _call(cmd: list[str], log: Path, timeout: float | None, threads: int | None = None
          ) -> tuple[int, str]:
    """Run ``cmd``; append its output to ``log``. Returns (exit code, last lines of stderr/stdout).
    ``threads`` sets OMP_NUM_THREADS (torch's intra-op threads, Numba's too) for the subprocess."""
    log.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    if threads:
        env["OMP_NUM_THREADS"] = str(threads)
        env["NUMBA_NUM_THREADS"] = str(threads)
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
        rc, out, err = p.returncode, p.stdout, p.stderr
    except subprocess.TimeoutExpired as e:
        rc, out, err = -9, (e.stdout or b"").decode() if isinstance(e.stdout, bytes) else (e.stdout or ""), \
            f"timed out after {timeout} s"
    with open(log, "a") as fh:
        fh.write(f"$ {' '.join(cmd)}\n{out}{err}[exit {rc}]\n")
    return rc, _tail(err) or _tail(out)


def prepare_scene(task: dict) -> dict:
    """Make a synthetic scene (``evennicer synth``) and its events (``evennicer events``) if missing.

    task: name, dataset_dir, synth (dict | None), events (bool), events_args (list, optional extra
    ``evennicer events`` arguments, e.g. ``["--upsample", "4"]``), commands, log, timeout."""
    t0 = time.time()
    ddir = Path(task["dataset_dir"])
    log = Path(task["log"])
    cmds = task["commands"]
    synth = task.get("synth")
    if synth is not None and not (ddir / "meta.json").is_file():
        args = [synth["preset"], "--out", str(ddir), "--force", "--quiet"]
        for k in SYNTH_VALUES:
            if synth.get(k) is not None:
                args += [f"--{k.replace('_', '-')}", str(synth[k])]
        args += [f"--{k}" for k in SYNTH_FLAGS if synth.get(k)]
        rc, msg = _call(cmds["synth"] + ["synth"] + args, log, task.get("timeout"), task.get("threads"))
        if rc != 0:
            return {"name": task["name"], "ok": False, "error": f"synth failed (exit {rc}): {msg}",
                    "seconds": time.time() - t0}
    if not ddir.is_dir():
        return {"name": task["name"], "ok": False, "error": f"{ddir}: dataset folder is missing",
                "seconds": time.time() - t0}
    if task.get("events") and synth is not None and not (ddir / "events" / "event_images.h5").is_file():
        cmd = cmds["events"] + ["events", str(ddir), "--force", "--quiet", *task.get("events_args", [])]
        rc, msg = _call(cmd, log, task.get("timeout"), task.get("threads"))
        if rc != 0:
            return {"name": task["name"], "ok": False, "error": f"events failed (exit {rc}): {msg}",
                    "seconds": time.time() - t0}
    ev_dir = Path(task["events_dir"]) if task.get("events_dir") else None
    if (task.get("events") and synth is None and task.get("events_config") and ev_dir is not None
            and not (ev_dir / "event_images.h5").is_file()):
        cmd = cmds["events"] + ["events", str(ddir), "--out", str(ev_dir), "--grid", "run",
                                "--config", task["events_config"], "--force",
                                "--quiet", *task.get("events_args", [])]
        rc, msg = _call(cmd, log, task.get("timeout"), task.get("threads"))
        if rc != 0:
            return {"name": task["name"], "ok": False, "error": f"events failed (exit {rc}): {msg}",
                    "seconds": time.time() - t0}
    return {"name": task["name"], "ok": True, "error": None, "seconds": time.time() - t0}


def run_job(task: dict) -> dict:
    """``evennicer run`` then ``evennicer eval`` into task['run_dir'].

    A run that lost track still counts as done (its summary says ``lost``; eval reports F(n)); a
    ``failed`` one (bad input found mid-run, a tracker that never moved) is a failed job, and is
    run afresh on the next call."""
    import json

    t0 = time.time()
    job = task["job"]
    cmds = task["commands"]
    rd = Path(job["run_dir"])
    log = Path(task["log"])
    out = {"id": task["id"], "ok": False, "error": None, "seconds": 0.0}

    def status_of() -> tuple[str | None, str | None]:
        try:
            s = json.loads((rd / "summary.json").read_text())
            return s.get("status"), s.get("fail_reason")
        except (OSError, ValueError):
            return None, None

    if (not (rd / "summary.json").is_file() or not (rd / "traj.npz").is_file()
            or status_of()[0] == "failed"):
        args = [job["config"], "--out", str(rd), "--quiet"]
        if status_of()[0] == "failed":
            args.append("--force")  # a failed attempt (e.g. a bad frame since fixed): afresh
        elif any((rd / "ckpt").glob("ckpt_*.pt")):
            args.append("--resume")  # an interrupted earlier attempt: continue it
        elif rd.exists() and any(rd.iterdir()):
            args.append("--force")  # a failed earlier attempt without a checkpoint
        for o in job["overrides"]:
            args += ["--set", o]
        args += list(job.get("run_args", []))  # e.g. the demo's --viz
        rc, msg = _call(cmds["run"] + ["run"] + args, log, task.get("timeout"), task.get("threads"))
        summary_ok = (rd / "summary.json").is_file()
        if rc != 0 and not summary_ok:
            out.update(error=f"run failed (exit {rc}): {msg}", seconds=time.time() - t0)
            return out
        st, why = status_of()
        if st == "failed":
            out.update(error=f"run failed (exit {rc}): {why or msg}", seconds=time.time() - t0)
            return out
    try:
        status = json.loads((rd / "summary.json").read_text()).get("status")
    except (OSError, ValueError) as e:
        out.update(error=f"{rd}/summary.json unreadable: {e}", seconds=time.time() - t0)
        return out
    args = [str(rd), "--quiet"] + list(job["eval_args"])
    if job.get("gt_mesh"):
        args += ["--gt-mesh", job["gt_mesh"]]
    for o in job["eval_overrides"]:
        args += ["--set", o]
    rc, msg = _call(cmds["eval"] + ["eval"] + args, log, task.get("timeout"), task.get("threads"))
    if rc != 0 or not (rd / "metrics.json").is_file():
        out.update(error=f"eval failed (exit {rc}): {msg}", seconds=time.time() - t0)
        return out
    out.update(ok=True, status=status, seconds=time.time() - t0)
    return out


class LocalExecutor:
    """Up to ``jobs`` tasks at once, each in a thread that drives its own subprocesses."""

    name = "local"

    def __init__(self, jobs: int = 1):
        self.jobs = max(1, int(jobs))

    def map(self, fn: Callable[[dict], dict], tasks: Iterable[dict]) -> Iterator[tuple[dict, dict]]:
        tasks = list(tasks)
        if self.jobs == 1:
            for t in tasks:
                yield t, fn(t)
            return
        with ThreadPoolExecutor(self.jobs) as pool:
            futs = {pool.submit(fn, t): t for t in tasks}
            for f in as_completed(futs):
                yield futs[f], f.result()

    def close(self) -> None:
        pass


class RayExecutor:
    """Tasks as ``ray.remote`` functions (1 CPU each). Without ``address`` a local Ray is started
    (``ray.init()``) and stopped at :meth:`close`; with one, the cluster at that address is used."""

    name = "ray"

    def __init__(self, address: str | None = None, jobs: int | None = None):
        try:
            import ray
        except ImportError:
            raise ConfigError("--executor ray: Ray is not installed (pip install 'evennicer[ray]')") from None
        self.ray = ray
        self._started = False
        if not ray.is_initialized():
            kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                  "configure_logging": False}
            if address:
                kw["address"] = address
            else:  # a private local cluster, on the loopback address only
                kw["_node_ip_address"] = "127.0.0.1"
                if jobs:
                    kw["num_cpus"] = int(jobs)
            try:
                ray.init(**kw)
            except ConnectionError as e:
                raise ConfigError(f"--address {address}: cannot connect to a Ray cluster ({e})") from None
            self._started = True

    def map(self, fn: Callable[[dict], dict], tasks: Iterable[dict]) -> Iterator[tuple[dict, dict]]:
        ray = self.ray
        remote = ray.remote(num_cpus=1, max_retries=0)(fn)
        pending = {remote.remote(t): t for t in tasks}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                t = pending.pop(ref)
                try:
                    res = ray.get(ref)
                except Exception as e:  # a worker crash: report, don't stop the sweep
                    res = {"id": t.get("id", t.get("name")), "name": t.get("name"), "ok": False,
                           "error": f"ray task failed: {type(e).__name__}: {e}"[:400], "seconds": 0.0}
                yield t, res

    def close(self) -> None:
        if self._started:
            self.ray.shutdown()


def make_executor(kind: str, jobs: int | None = None, address: str | None = None):
    if kind == "local":
        if address:
            raise ConfigError("--address is for --executor ray")
        return LocalExecutor(jobs or 1)
    if kind == "ray":
        return RayExecutor(address, jobs)
    raise ConfigError(f"--executor: expected local or ray, got {kind!r}")
