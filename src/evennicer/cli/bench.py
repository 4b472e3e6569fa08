"""``evennicer bench SUITE``: a grid of scenes x methods x tau x seeds, resumable, local or Ray."""

from __future__ import annotations

import argparse
import sys

from .common import add_output_args, emit, positive_float


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("suite", help="suite YAML file or bundled suite name "
                   "(smoke, paper-synthetic, evennicer-vs-nice, hard, hard-room0, accuracy-room0, "
                   "real-tum, replica)")
    p.add_argument("--out", default=None, help="bench directory (default: bench/<suite name>)")
    p.add_argument("--executor", default="local", choices=("local", "ray"),
                   help="local subprocesses (default) or Ray tasks")
    p.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray)")
    p.add_argument("--jobs", type=int, default=None,
                   help="parallel jobs (local: default 1; ray: CPUs of a local cluster)")
    p.add_argument("--root", default=None, help="value of {root} in the suite's scene paths (replica)")
    p.add_argument("--timeout", type=positive_float, default=None,
                   help="seconds per command before it is killed")
    p.add_argument("--dry-run", action="store_true", help="list the jobs and what is done; run nothing")
    p.add_argument("--report-only", action="store_true",
                   help="run nothing; write the tables and chart of the jobs finished so far")
    add_output_args(p)


def main(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..bench import load_suite, run_bench
    from ..errors import ConfigError

    if args.jobs is not None and args.jobs < 1:
        raise ConfigError(f"--jobs: expected an integer >= 1, got {args.jobs}")
    suite = load_suite(args.suite)
    out = Path(args.out) if args.out else Path("bench") / suite.name
    from ..runs import check_output_path

    check_output_path(out, folder=True)
    quiet = args.quiet or args.json

    def say(s: str) -> None:
        if not quiet:
            print(s, file=sys.stderr, flush=True)

    res = run_bench(suite, out, executor=args.executor, jobs=args.jobs, address=args.address, root=args.root,
                    dry_run=args.dry_run, timeout=args.timeout, progress=say, report_only=args.report_only)
    if args.dry_run:
        lines = [f"{suite.name}: {res['jobs']} jobs, {len(res['skipped'])} done, {len(res['todo'])} to run"]
        lines += [f"  [{'x' if p['done'] else ' '}] {p['id']}: {' '.join(p['command'])}" for p in res["plan"]]
        emit(args, res, "\n".join(lines))
        bad = res.get("invalid", [])
        if bad:  # the jobs that would fail at their start: bad input, as `run` would say
            print(f"evennicer bench: error: {len(bad)} of {len(res['todo'])} jobs to run will fail: "
                  f"{bad[0]['id']}: {bad[0]['error']}", file=sys.stderr)
            return 2
        return 0
    text = [f"{suite.name}: {res['jobs']} jobs: {len(res['done'])} run, {len(res['skipped'])} skipped "
            f"(already finished), {len(res['failed'])} failed; {res['seconds']:.0f} s",
            f"tables: {out}/table1.md, {out}/table2.md (and .csv), chart: {out}/success_rate.png"]
    if "compare.md" in res.get("files", {}):
        text.append(f"per-scene verdict ({' against '.join(suite.compare)}): {out}/compare.md")
    if res["failed"]:
        text.append("failed jobs:")
        text += [f"  {f['id']}: {f['error']}" for f in res["failed"]]
    emit(args, res, "\n".join(text))
    return 1 if res["failed"] else 0
