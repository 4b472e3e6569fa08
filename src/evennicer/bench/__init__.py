"""Layer 6: benchmark suites, executors (local processes, Ray), tables and charts.

``load_suite(path_or_name)`` -> :class:`Suite`; ``expand_jobs(suite, bench_dir)`` -> jobs;
``run_bench(suite, bench_dir, executor="local"|"ray", jobs=N)`` runs the missing ones and writes
``table1.md/.csv``, ``table2.md/.csv``, ``results.csv``, ``success_rate.png``, ``summary.md`` (and
``compare.md``, the per-scene verdict, with a suite's ``compare``).
Ray is imported only when the Ray executor is used.
"""

from .runner import job_done, run_bench
from .suite import (
                    Job,
                    MethodSpec,
                    SceneSpec,
                    Suite,
                    expand_jobs,
                    load_suite,
                    resolve_suite_path,
                    suite_from_dict,
)

__all__ = ["Job", "MethodSpec", "SceneSpec", "Suite", "expand_jobs", "job_done", "load_suite",
           "resolve_suite_path", "run_bench", "suite_from_dict"]
