"""``run_bench``: prepare scenes, run the missing jobs on an executor, write tables and chart.

Resumable: a job whose run directory holds ``metrics.json`` is skipped; a failed job leaves its
error in ``status.json`` (and its commands' output in ``logs/``) and is retried on the next call.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

from ..runs import atomic_write_json, atomic_write_text
from .jobs import default_commands, make_executor, prepare_scene, run_job, threads_per_job
from .suite import Job, Suite, all_taus, dump_suite, expand_jobs, scene_events_dir
from .tables import collect, write_outputs


def job_done(job: Job) -> bool:
    return (Path(job.run_dir) / "metrics.json").is_file()


def check_jobs(suite: Suite, jobs: list[Job]) -> list[dict]:
    """What can be checked without running: each job's config with its overrides (a bad key or
    value), NICE-SLAM's weight file where the config loads it (``decoders.geometry: nice``), and
    that a real scene's dataset folder exists. Returns [{id, error}]."""
    from ..config import load_config
    from ..errors import EvennicerError
    from ..slam.model import nice_weight_files

    real = {s.name for s in suite.scenes if s.synth is None}
    seen: dict[tuple, str | None] = {}
    bad = []
    for j in jobs:
        key = (j.config, tuple(j.overrides))
        if key not in seen:
            try:
                cfg = load_config(j.config, j.overrides)
                if cfg.decoders.geometry == "nice":
                    nice_weight_files(cfg.decoders, cfg.grid.use_coarse)
                seen[key] = None
            except EvennicerError as e:
                seen[key] = str(e)
        err = seen[key]
        if err is None and j.scene in real and not Path(j.dataset_dir).is_dir():
            err = f"{j.dataset_dir}: dataset folder is missing"
        if err is not None:
            bad.append({"id": j.id, "error": err})
    return bad


def _log_name(text: str) -> str:
    return text.replace("/", "__")


def run_bench(suite: Suite, bench_dir: str | Path, *, executor: str = "local", jobs: int | None = None,
              address: str | None = None, root: str | None = None, dry_run: bool = False,
              commands: dict[str, list[str]] | None = None, timeout: float | None = None,
              progress: Callable[[str], None] | None = None, report_only: bool = False) -> dict:
    """Run ``suite`` into ``bench_dir``. Returns {jobs, done, skipped, failed (list of {id, error}),
    files, seconds}. ``commands`` replaces the per-step command prefix (default
    ``python -m evennicer``) — e.g. an injected ``run`` for tests. ``report_only`` runs nothing
    and writes the tables of the jobs finished so far (while a sweep is still going, say)."""
    t0 = time.time()
    bench_dir = Path(bench_dir)
    all_jobs = expand_jobs(suite, bench_dir, root)
    cmds = default_commands()
    cmds.update(commands or {})
    todo = [] if report_only else [j for j in all_jobs if not job_done(j)]
    skipped = [j.id for j in all_jobs if job_done(j)]
    say = progress or (lambda s: None)
    result: dict = {"suite": suite.name, "bench_dir": str(bench_dir), "jobs": len(all_jobs),
                    "skipped": skipped, "todo": [j.id for j in todo], "failed": [], "done": [],
                    "dry_run": dry_run}
    if dry_run:
        result["plan"] = [{"id": j.id, "done": job_done(j), "run_dir": j.run_dir,
                           "command": cmds["run"] + ["run", j.config, "--out", j.run_dir]
                           + [a for o in j.overrides for a in ("--set", o)]} for j in all_jobs]
        result["invalid"] = check_jobs(suite, [j for j in all_jobs if not job_done(j)])
        return result
    bench_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(bench_dir / "suite.yaml", dump_suite(suite))
    logs = bench_dir / "logs"
    status_path = bench_dir / "status.json"
    status = json.loads(status_path.read_text()) if status_path.is_file() else {}
    ex = make_executor(executor, jobs, address) if todo else None  # nothing to run: no Ray start
    threads = threads_per_job(jobs or 1) if executor == "local" else None
    try:
        # 1) scenes that a job still needs: synthesize, simulate events
        needed = {j.scene for j in todo}
        by_name = {s.name: s for s in suite.scenes}
        needs_events = {s: any(m.events for m in suite.methods) for s in needed}
        scene_tasks = []
        for name in sorted(needed):
            sc = by_name[name]
            ddir = next(j.dataset_dir for j in todo if j.scene == name)
            scene_tasks.append({"name": name, "dataset_dir": ddir, "synth": sc.synth,
                                "events": needs_events[name], "events_args": list(suite.events_args),
                                "events_config": sc.events_config,
                                "events_dir": str(scene_events_dir(bench_dir, sc)),
                                "commands": cmds,
                                "log": str(logs / f"scene__{name}.log"), "timeout": timeout,
                                "threads": threads})
        bad_scenes: dict[str, str] = {}
        for task, res in (ex.map(prepare_scene, scene_tasks) if ex else ()):
            say(f"scene {task['name']}: {'ready' if res['ok'] else res['error']}")
            if not res["ok"]:
                bad_scenes[task["name"]] = res["error"]
        # 2) jobs
        tasks = []
        for j in todo:
            if j.scene in bad_scenes:
                err = f"scene {j.scene}: {bad_scenes[j.scene]}"
                result["failed"].append({"id": j.id, "error": err})
                status[j.id] = {"ok": False, "error": err, "time": time.time()}
                continue
            tasks.append({"id": j.id, "job": j.to_dict(), "commands": cmds,
                          "log": str(logs / f"{_log_name(j.id)}.log"), "timeout": timeout,
                          "threads": threads})
        for task, res in (ex.map(run_job, tasks) if ex else ()):
            status[task["id"]] = {"ok": res["ok"], "error": res.get("error"), "status": res.get("status"),
                                  "seconds": res.get("seconds"), "time": time.time()}
            atomic_write_json(status_path, status)
            if res["ok"]:
                result["done"].append(task["id"])
                say(f"done   {task['id']} ({res.get('status')}, {res.get('seconds', 0):.0f} s)")
            else:
                result["failed"].append({"id": task["id"], "error": res.get("error")})
                say(f"FAILED {task['id']}: {res.get('error')}")
    finally:
        if ex is not None:
            ex.close()
    atomic_write_json(status_path, status)
    rows = collect([j.to_dict() for j in all_jobs])
    files = write_outputs(bench_dir, rows, [s.name for s in suite.scenes], [m.name for m in suite.methods],
                          all_taus(suite), suite.name, result["failed"], suite.held_out,
                          suite.compare)
    result["files"] = {k: str(v) for k, v in files.items()}
    result["rows"] = len(rows)
    result["seconds"] = time.time() - t0
    return result
