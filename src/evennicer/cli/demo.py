"""``evennicer demo``: the whole pipeline on one synthetic scene, in a few minutes on a CPU.

1. generate the default synthetic scene (cached under ``--cache``) and simulate its events: room0
   with hand-held motion (``synth --motion handheld --sensor kinect --blur``: the view swings at
   70 deg/s median, Kinect v1 depth, 20 ms motion blur), the case EvenNICER exists for;
2. run NICE-SLAM with every frame RGB-D (τ = 1), NICE-SLAM with RGB-D every 5th frame (τ = 5), and
   EvenNICER-SLAM at τ = 5 (events every frame);
3. evaluate the three runs and print one table (ATE, F(n), completion ratio, seconds), and write
   ``table.md``, ``results.json`` and ``trajectories.png`` into ``--out``.

The steps are the benchmark's job steps (:mod:`evennicer.bench.jobs`), so a demo run directory is an
ordinary run directory (``evennicer eval`` and ``evennicer run RUN/config.yaml`` work on it).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from ..errors import EvennicerError, RunError
from .common import add_output_args, emit

# (scene, runs) per size. Frames / resolution / iterations are chosen so that the whole demo takes
# a few minutes on 2 CPU cores (docs/benchmarks.md, "Demo").
SIZES = {
    "default": {
        "synth": {"preset": "room0", "frames": 40, "width": 160, "height": 90, "seed": 0,
                  "motion": "handheld", "sensor": "kinect", "blur": True},
        "config": "synthetic/handheld",
        "config_events": "synthetic/evennicer_handheld",
        # ESIM at 8 fixed sub-frames per interval instead of adaptive sampling: several times cheaper
        "events_args": ["--upsample", "8"],
    },
    "tiny": {
        "synth": {"preset": "room0", "frames": 16, "width": 64, "height": 48, "seed": 0, "speed": 2.0},
        "config": "synthetic/tiny",
        "set": ["events.scale=0.5"],  # 0.15 of 64x48 would be a 7x9 event image
    },
}
METHODS = (  # name, tau, events
    ("NICE-SLAM", 1, False),
    ("NICE-SLAM", 5, False),
    ("EvenNICER-SLAM", 5, True),
)
EVAL_SET = {
    "default": ["eval.mesh_samples=30000", "eval.depth_views=10", "eval.depth_view_size=64",
                "eval.psnr_frames=1"],
    "tiny": ["eval.mesh_samples=5000", "eval.depth_views=3", "eval.depth_view_size=32",
             "eval.psnr_frames=1"],
}


def configure(p) -> None:
    p.add_argument("--out", default="evennicer-demo", help="output folder (default ./evennicer-demo)")
    p.add_argument("--cache", default=None,
                   help="where the generated scene is kept (default $XDG_CACHE_HOME/evennicer or "
                        "~/.cache/evennicer)")
    p.add_argument("--tiny", action="store_true", help="a 64x48, 16-frame version (seconds; for CI)")
    p.add_argument("--force", action="store_true", help="redo runs whose results exist in --out")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="config override passed to every run, e.g. --set device=cpu (repeatable)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--viz", action="store_true",
                   help="watch the runs in the rerun viewer as they go (runs finished earlier are replayed)")
    g.add_argument("--viz-save", default=None, metavar="DIR",
                   help="write each run's rerun recording to DIR/RUN.rrd instead (no display)")
    add_output_args(p)


def cache_dir(arg: str | None) -> Path:
    if arg:
        return Path(arg)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "evennicer"


def scene_name(s: dict, events_args: list[str] | None = None) -> str:
    """The cache folder name of the synth options ``s`` (and the events' extra arguments)."""
    name = f"{s['preset']}_{s['width']}x{s['height']}_{s['frames']}f"
    if s.get("motion", "smooth") == "smooth":
        name += f"_speed{s['speed']}"
    else:
        name += f"_{s['motion']}_{s.get('sensor', 'ideal')}" + ("_blur" if s.get("blur") else "")
    name += f"_seed{s['seed']}"
    return name + ("_" + "".join(a.strip("-") for a in events_args) if events_args else "")


def main(args) -> int:
    import shutil

    from ..bench.jobs import default_commands, prepare_scene, run_job
    from ..config import load_config

    size = "tiny" if args.tiny else "default"
    spec = SIZES[size]
    run_cfg = load_config(spec["config"], args.overrides)  # fails early, in one line, on a bad --set
    if "config_events" in spec:
        load_config(spec["config_events"], args.overrides)
    viz_dir = Path(args.viz_save) if args.viz_save else None
    if args.viz or viz_dir is not None:
        from ..eval.viewer import import_rerun, require_display

        import_rerun()
        if args.viz:
            require_display("--viz-save DIR")
        if viz_dir is not None:
            viz_dir.mkdir(parents=True, exist_ok=True)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise RunError(f"{out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    say = (lambda s: None) if (args.quiet or args.json) else (lambda s: print(s, flush=True))
    cmds = default_commands()
    t_start = time.time()

    ddir = cache_dir(args.cache) / "scenes" / scene_name(spec["synth"], spec.get("events_args"))
    say(f"[1/3] scene {spec['synth']['preset']} ({spec['synth']['width']}x{spec['synth']['height']}, "
        f"{spec['synth']['frames']} frames) and its events -> {ddir}")
    res = prepare_scene({"name": "demo", "dataset_dir": str(ddir), "synth": spec["synth"], "events": True,
                         "events_args": spec.get("events_args", []),
                         "commands": cmds, "log": str(out / "logs" / "scene.log"), "timeout": None})
    if not res["ok"]:
        raise EvennicerError(f"demo: {res['error']} (log: {out / 'logs' / 'scene.log'})")

    # the three runs: two at a time in separate processes on a multi-core CPU (one thread each, so
    # they do not oversubscribe the cores), one after the other on a GPU
    from ..bench.jobs import LocalExecutor, threads_per_job
    from ..device import select_device

    device = select_device(run_cfg.device)
    n_par = 1 if device.type != "cpu" or (os.cpu_count() or 1) < 2 else 2
    tasks, cached = [], {}
    for k, (name, tau, events) in enumerate(METHODS):
        rd = out / f"{'evennicer' if events else 'nice'}_tau{tau}"
        if args.force and rd.exists():
            shutil.rmtree(rd)
        overrides = [f"data.path={ddir}", "data.dataset=synthetic", f"events.rgbd_every={tau}",
                     "mapping.every_frame=5", *spec.get("set", []),
                     f"events.enabled={'true' if events else 'false'}"] + list(args.overrides)
        config = spec.get("config_events", spec["config"]) if events else spec["config"]
        job = {"run_dir": str(rd), "config": config, "overrides": overrides,
               "eval_args": [], "eval_overrides": EVAL_SET[size],
               "run_args": ["--viz"] if args.viz else
               ["--viz-save", str(viz_dir / f"{rd.name}.rrd")] if viz_dir is not None else []}
        log = out / "logs" / f"{rd.name}.log"
        done = (rd / "metrics.json").is_file() and (rd / "summary.json").is_file()
        say(f"[2/3] run {k + 1}/{len(METHODS)}: {name} at tau = {tau} -> {rd}"
            + ("  (finished earlier: reused; --force redoes it)" if done else ""))
        cached[k] = done
        tasks.append({"id": k, "job": job, "commands": cmds, "log": str(log), "timeout": None,
                      "threads": threads_per_job(n_par), "name": name, "tau": tau})
    results = {}
    for task, r in LocalExecutor(n_par).map(run_job, [t for t in tasks if not cached[t["id"]]]):
        if not r["ok"]:
            raise EvennicerError(f"demo: {task['name']} tau={task['tau']}: {r['error']} (log: {task['log']})")
        results[task["id"]] = r
        say(f"      {task['name']} at tau = {task['tau']}: done ({r.get('seconds', 0):.0f} s)")
    if args.viz or viz_dir is not None:
        from ..eval.viewer import Sink, close_recording, replay

        for task in tasks:
            if cached[task["id"]]:
                rd = Path(task["job"]["run_dir"])
                sink = Sink(save=str(viz_dir / f"{rd.name}.rrd") if viz_dir is not None else None)
                say(f"      replaying {rd} into {sink.save or 'the rerun viewer'}")
                close_recording(replay(rd, sink)["rec"])
    from ..bench.tables import run_label, run_row, runs_table
    from ..eval.plots import plot_runs_top_down
    from ..markdown import markdown_table

    rows = [run_row(t["job"]["run_dir"], t["name"], t["tau"]) for t in tasks]
    say("[3/3] results")
    table = markdown_table(runs_table(rows))
    traj_png = plot_runs_top_down(out / "trajectories.png", [(run_label(r), r["run_dir"]) for r in rows],
                                  title="evennicer demo: top-down trajectories")
    from ..runs import atomic_write_json, atomic_write_text

    atomic_write_text(out / "table.md", table + "\n")
    total = time.time() - t_start
    result = {"scene": str(ddir), "rows": rows, "table": str(out / "table.md"),
              "trajectories": str(traj_png) if traj_png else None, "seconds_total": total}
    atomic_write_json(out / "results.json", result)
    if args.json:
        emit(args, result)
    elif not args.quiet:
        print()
        print(table)
        print()
        print(f"total {total:.0f} s. Runs (trajectory, mesh.ply, metrics.json, report.md, plots/): "
              + ", ".join(r["run_dir"] for r in rows))
        if traj_png:
            print(f"trajectories: {traj_png}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(1)
