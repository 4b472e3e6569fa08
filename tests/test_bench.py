"""Benchmark sweeps: suites, job grid, local and Ray executors, resume, tables and chart.

Executor tests inject fake ``synth`` / ``events`` / ``run`` commands (scripts that write the files
those steps write) and run the real ``evennicer eval``; the end-to-end smoke test uses the real
commands and skips until `evennicer run` exists."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from evennicer.bench import expand_jobs, load_suite, run_bench, suite_from_dict
from evennicer.bench.tables import ate_cell, compare_table, group_table, table1, table2, verdict
from evennicer.cli.main import main as cli_main
from evennicer.errors import ConfigError

TESTS = Path(__file__).resolve().parent

FAKE = r'''
# Stands in for `evennicer synth|events|run`: writes the files those steps write. Light imports
# for `run` (no torch), so a job costs little more than the real `evennicer eval`.
import json, shutil, sys
from pathlib import Path

step, args = sys.argv[1], sys.argv[2:]
if step == "synth":
    sys.path.insert(0, {tests!r})
    from test_eval import make_box_dataset
    out = Path(args[args.index("--out") + 1])
    make_box_dataset(out, n=int(args[args.index("--frames") + 1]))
    (out / "synth_args.txt").write_text(" ".join(args))
elif step == "events":
    d = Path(args[0]) / "events"
    d.mkdir(parents=True, exist_ok=True)
    (d / "event_images.h5").write_bytes(b"")
    (d / "args.txt").write_text(" ".join(args[1:]))
elif step == "run":
    sets = dict(a.split("=", 1) for a in args if "=" in a and not a.startswith("-"))
    if sets.get("fail") == "yes":
        print("evennicer run: error: made to fail", file=sys.stderr)
        sys.exit(2)
    import numpy as np
    import yaml
    out, ds = Path(args[args.index("--out") + 1]), Path(sets["data.path"])
    tau, seed = int(sets["events.rgbd_every"]), int(sets["seed"])
    lost = sets["events.enabled"] == "false" and tau >= 3
    gt = np.loadtxt(ds / "traj.txt").reshape(-1, 4, 4)
    n = len(gt) // 2 if lost else len(gt)
    est = gt[:n].copy()
    est[1:, :3, 3] += np.random.default_rng(seed).normal(scale=0.01 * (1 + seed), size=(n - 1, 3))
    out.mkdir(parents=True, exist_ok=True)
    np.savez(out / "traj.npz", timestamps=np.arange(n) / 30.0, est=est, gt=gt[:n],
             rgbd=np.arange(n) % tau == 0, frame_ids=np.arange(n))
    (out / "config.yaml").write_text(yaml.safe_dump({{"data": {{"dataset": "synthetic", "path": str(ds)}}}}))
    shutil.copy(ds / "mesh.ply", out / "mesh.ply")
    (out / "summary.json").write_text(json.dumps({{
        "status": "lost" if lost else "completed", "frames_total": len(gt), "frames_processed": n,
        "failed_at": n if lost else None, "seconds": 1.0, "seconds_per_frame": 0.1,
        "method": sets["events.enabled"] == "true" and "evennicer" or "nice", "tau": tau, "device": "cpu"}}))
    with open(out.parent / "calls.txt", "a") as fh:
        fh.write(out.name + "\n")
'''


def suite_dict(**kw) -> dict:
    d = {
        "name": "fake",
        "scenes": [{"name": "a", "synth": {"preset": "room0", "frames": 8, "width": 64, "height": 48}},
                   {"name": "b", "synth": {"preset": "office0", "frames": 8, "width": 64, "height": 48}}],
        "methods": [{"name": "nice", "config": "synthetic/tiny", "set": ["events.enabled=false"]},
                    {"name": "evennicer", "config": "synthetic/tiny", "events": True,
                     "set": ["events.enabled=true"]}],
        "tau": [1, 3], "seeds": [0],
        "eval_set": ["eval.mesh_samples=3000", "eval.depth_views=1", "eval.depth_view_size=16"],
        "eval_args": ["--no-render"],
    }
    d.update(kw)
    return d


@pytest.fixture
def fake_commands(tmp_path) -> dict:
    pytest.importorskip("open3d")
    script = tmp_path / "fake_evennicer.py"
    script.write_text(FAKE.format(tests=str(TESTS)))
    fake = [sys.executable, str(script)]
    return {"synth": fake, "events": fake, "run": fake}


# ---------------------------------------------------------------- suites

def test_bundled_suites_load_and_expand(tmp_path):
    s = load_suite("paper-synthetic")
    jobs = expand_jobs(s, tmp_path)
    assert len(jobs) == 8 * 3 * 2 * 3 and s.events_args == ["--upsample", "8"]
    assert len({j.run_dir for j in jobs}) == len(jobs)
    assert {j.tau for j in jobs} == {1, 3, 5} and {j.method for j in jobs} == {"nice", "evennicer"}
    j = jobs[0]
    assert "events.rgbd_every=1" in j.overrides
    assert f"data.path={tmp_path / 'scenes' / 'room0'}" in j.overrides
    smoke = load_suite("smoke")
    assert len(smoke.scenes) == 2 and all(sc.synth["width"] == 64 for sc in smoke.scenes)
    rep = load_suite("replica")
    with pytest.raises(ConfigError, match="--root"):
        expand_jobs(rep, tmp_path)
    rj = expand_jobs(rep, tmp_path, root="/data/Replica")
    assert rj[0].config == "replica/room0" and rj[0].dataset_dir == "/data/Replica/room0"
    assert rj[0].gt_mesh == "/data/Replica/cull_replica_mesh/room0.ply"


def test_replica_dry_run_names_nice_slams_missing_weights(tmp_path, monkeypatch):
    from evennicer.bench.runner import check_jobs

    monkeypatch.chdir(tmp_path)
    rep = load_suite("replica")
    jobs = [j for j in expand_jobs(rep, tmp_path / "bench", root=str(tmp_path)) if j.seed == 0]
    errors = {e["error"] for e in check_jobs(rep, jobs)}
    assert len(errors) == 1 and "pretrained/middle_fine.pt: NICE-SLAM's decoder weights not found" in \
        errors.pop()
    (tmp_path / "pretrained").mkdir()
    (tmp_path / "pretrained" / "middle_fine.pt").write_bytes(b"")
    errors = {e["error"] for e in check_jobs(rep, jobs)}
    assert errors == {f"{tmp_path / sc.name}: dataset folder is missing" for sc in rep.scenes}


def test_hard_suite_is_hand_held_with_four_held_out_presets(tmp_path):
    s = load_suite("hard")
    jobs = expand_jobs(s, tmp_path)
    assert len(jobs) == 8 * 3 * 3  # nice tau 1 and 5, evennicer tau 5; 3 seeds
    assert {(j.method, j.tau) for j in jobs} == {("nice", 1), ("nice", 5), ("evennicer", 5)}
    assert set(s.held_out) == {"room2", "office1", "office3", "office4"}
    assert {sc.name for sc in s.scenes} - set(s.held_out) == {"room0", "room1", "office0", "office2"}
    for sc in s.scenes:
        assert sc.synth["motion"] == "handheld" and sc.synth["sensor"] == "kinect" and sc.synth["blur"]
        assert sc.synth["frames"] >= 150 and sc.synth["width"] >= 160 and sc.synth["height"] >= 90
    with pytest.raises(ConfigError, match="held_out: kitchen"):
        suite_from_dict(suite_dict(held_out=["a", "kitchen"]), "s.yaml")


def test_vs_nice_suite_runs_what_the_tau5_comparison_ran(tmp_path):
    # the 8-preset comparison at tau 5: the CPU presets at the demo's iterations, 5 seeds
    s = load_suite("evennicer-vs-nice")
    jobs = expand_jobs(s, tmp_path)
    assert len(jobs) == 8 * 6 * 5 and {j.tau for j in jobs} == {5}
    assert s.compare == ["default", "nice_x"] and s.events_args == ["--upsample", "4"]
    assert set(s.held_out) == {"room2", "office1", "office3", "office4"}
    assert all(sc.synth == {"preset": sc.name, "frames": 40, "width": 160, "height": 90, "speed": 2.0,
                            "seed": 0} for sc in s.scenes)
    by = {(j.scene, j.method, j.seed): j for j in jobs}
    sizes = ["tracking.iters=8", "tracking.pixels=150", "tracking.ignore_edge_w=10",
             "tracking.ignore_edge_h=10", "mapping.iters=15", "mapping.iters_first=300",
             "mapping.pixels=300", "mapping.refine_iters=50", "events.scale=0.3"]
    nice, ev = by[("office2", "nice_x", 3)], by[("office2", "depth_initial", 3)]
    assert nice.config == "synthetic/nice_tau5" and ev.config == "synthetic/evennicer_tau5"
    for j in (nice, ev):
        assert all(o in j.overrides for o in sizes + ["seed=3", "events.rgbd_every=5", "output.mesh=false"])
        assert j.eval_args == ["--no-mesh", "--no-render"]
    own = ev.overrides[len(s.set):len(s.set) + 2]
    assert own == ["events.render_depth=initial", "events.prune_refresh=1"]
    faithful = by[("room0", "faithful", 0)]  # the authors' loss as it ran (issue #23)
    assert faithful.config == "synthetic/evennicer_tau5_faithful"
    assert all(o in faithful.overrides for o in sizes + ["seed=0", "events.rgbd_every=5"])
    from evennicer.config import load_config

    fe = load_config(faithful.config, [o for o in faithful.overrides if not o.startswith("data.")]).events
    assert (fe.loss, fe.reference, fe.render_depth, fe.downsample, fe.scale, fe.rgbd_every) == \
        ("dense", "gt", "gt", "nearest", 0.3, 5)
    from evennicer.bench.runner import check_jobs

    assert check_jobs(s, [j for j in jobs if j.scene == "room0" and j.seed == 0]) == []  # keys valid


def test_accuracy_suite_is_one_full_rate_run_with_occlusion_culled_mesh_metrics(tmp_path):
    s = load_suite("accuracy-room0")
    (j,) = expand_jobs(s, tmp_path)
    assert (j.config, j.tau, s.scenes[0].synth) == ("synthetic/nice", 1, {"preset": "room0", "frames": 300})
    assert "eval.cull=occlusion" in j.eval_overrides and "--no-mesh" not in j.eval_args
    from evennicer.bench.runner import check_jobs

    assert check_jobs(s, [j]) == []


@pytest.mark.parametrize("bad,match", [
    ({"scenes": []}, "scenes"),
    ({"tau": [0]}, "tau"),
    ({"methods": [{"name": "x"}]}, r"methods\[0\].config"),
    ({"scenes": [{"name": "a", "synth": {"preset": "room0"}, "path": "/x"}]}, "exactly one"),
    ({"bogus": 1}, "bogus"),
    ({"compare": ["nice"]}, "compare"),
    ({"compare": ["nice", "kitchen"]}, "compare: expected two different method names"),
    ({"compare": ["nice", "evennicer"], "methods": [
        {"name": "nice", "config": "synthetic/tiny", "tau": [1]},
        {"name": "evennicer", "config": "synthetic/tiny", "tau": [5]}]}, "share no tau"),
])
def test_bad_suites_give_one_line_errors(bad, match):
    with pytest.raises(ConfigError, match=match) as e:
        suite_from_dict(suite_dict(**bad), "s.yaml")
    assert "\n" not in str(e.value) and str(e.value).startswith("s.yaml")


def test_cli_bad_suite_exit_2(tmp_path, capsys):
    p = tmp_path / "s.yaml"
    p.write_text("name: x\nscenes: [\n")
    assert cli_main(["bench", str(p)]) == 2
    assert cli_main(["bench", "no-such-suite"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "line" in err[0]


# ---------------------------------------------------------------- tables

def test_table_cells_mean_and_failures():
    rows = [{"scene": "a", "method": "m", "tau": 5, "seed": s, "status": st, "failed_at": fa,
             "ate_rmse_cm": v, "depth_l1_cm": 1.0, "accuracy_cm": 2.0, "completion_cm": 3.0,
             "completion_ratio_pct": 90.0}
            for s, st, fa, v in ((0, "completed", None, 2.0), (1, "completed", None, 4.0),
                                 (2, "lost", 57, 9.0))]
    assert ate_cell(rows) == "3.00 ± 1.00, F(57)"
    assert ate_cell(rows[2:]) == "F(57)"
    t1 = table1(rows, ["a"], ["m"], [5])
    assert t1[1] == ["m", "5", "3.00 ± 1.00, F(57)", "2/3"]
    t2 = table2(rows, ["a"], ["m"], [5])
    assert t2[1] == ["a", "m", "5", "2", "1.00", "2.00", "3.00", "90.00"]


def test_group_table_reports_tuning_and_held_out_scenes_apart():
    def row(sc, seed, ate, status="completed", fa=None, ev=None):
        return {"scene": sc, "method": "m", "tau": 5, "seed": seed, "status": status, "failed_at": fa,
                "ate_rmse_cm": ate, "rpe_trans_cm": 1.0, "rpe_rot_deg": 0.5, "seconds_per_frame": 0.8,
                "track_s_rgbd": 0.2, "track_s_event": ev}
    rows = [row("a", 0, 2.0, ev=0.1), row("a", 1, 4.0, ev=0.3), row("b", 0, 6.0),
            row("c", 0, 1.0), row("c", 1, 9.0, "lost", 40)]
    t = group_table(rows, {"tuning": ["a", "b"], "held out": ["c"]}, ["m"], [5])
    assert t[0][:8] == ["scenes", "method", "τ", "completed", "ATE [cm]", "ATE median [cm]",
                        "ATE per scene [cm]", "F(n)"]
    assert t[1][:8] == ["tuning", "m", "5", "3/3", "4.00 ± 1.63", "4.00", "3.0 / 6.0", "-"]
    assert t[1][-1] == "0.20/0.20"  # event-only frames: the mean over the runs that had them
    assert t[2][:8] == ["held out", "m", "5", "1/2", "1.00", "1.00", "1.0", "c F(40)"]
    assert t[2][-1] == "0.20/-"


def test_verdict_per_scene_counts_lost_runs_apart():
    def row(sc, me, seed, ate, status="completed", fa=None, tau=5):
        return {"scene": sc, "method": me, "tau": tau, "seed": seed, "status": status,
                "failed_at": fa, "ate_rmse_cm": ate}
    a = [row("a", "ev", 0, 2.0), row("a", "ev", 1, 4.0)]
    assert verdict(a, [row("a", "nx", 0, 5.0), row("a", "nx", 1, 1.5)]) == "win"  # 3.0 < 3.25
    assert verdict(a, [row("a", "nx", 0, 2.5)]) == "loss"
    assert verdict(a, [row("a", "nx", 0, 3.5), row("a", "nx", 1, None, "lost", 12)]) == "win (base lost 1)"
    assert verdict(a, [row("a", "nx", 0, None, "lost", 7)]) == "win (base lost 1)"
    assert verdict(a + [row("a", "ev", 2, None, "lost", 30)], [row("a", "nx", 0, 9.0)]) == "lost"
    assert verdict([], a) == verdict(a, []) == "-"
    rows = a + [row("a", "nx", 0, 5.0), row("b", "ev", 0, 3.0), row("b", "nx", 0, 1.0),
                row("c", "ev", 0, 1.0), row("a", "ev", 0, 0.1, tau=1)]
    t, lines = compare_table(rows, ["a", "b", "c"], "ev", "nx", [1, 5])
    assert t == [["scene", "τ", "ev ATE [cm]", "nx ATE [cm]", "verdict"],
                 ["a", "5", "3.00 ± 1.00", "5.00", "win"], ["b", "5", "3.00", "1.00", "loss"],
                 ["c", "5", "1.00", "-", "-"]]  # tau 1: no nx run, no verdict
    assert lines == ["ev beats nx on 1 of 2 scenes at τ = 5 (1 without runs of both)"]


# ---------------------------------------------------------------- executors

def _check_outputs(out: Path, n_jobs: int):
    for f in ("table1.md", "table1.csv", "table2.md", "table2.csv", "results.csv", "success_rate.png",
              "summary.md", "status.json", "suite.yaml"):
        assert (out / f).is_file(), f
    rows = (out / "results.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + n_jobs
    t1 = (out / "table1.md").read_text()
    assert "F(" in t1  # nice at tau 3 is made to lose track by the fake run
    assert (out / "runs" / "a" / "nice_tau1_seed0" / "metrics.json").is_file()


def test_local_executor_runs_grid_skips_finished_and_reports_failures(tmp_path, fake_commands):
    scene = dict(suite_dict()["scenes"][0])
    scene["synth"] = dict(scene["synth"], motion="handheld", angular_speed=50, sensor="kinect", blur=True)
    d = suite_dict(scenes=[scene], events_args=["--upsample", "8"], held_out=["a"],
                   compare=["evennicer", "nice"])
    d["methods"].append({"name": "broken", "config": "synthetic/tiny", "set": ["fail=yes"]})
    suite = suite_from_dict(d, "fake.yaml")
    out = tmp_path / "bench"
    res = run_bench(suite, out, commands=fake_commands, jobs=2)
    assert len(res["done"]) == 4 and res["skipped"] == []
    assert sorted(f["id"] for f in res["failed"]) == ["a/broken/tau1/seed0", "a/broken/tau3/seed0"]
    assert all("made to fail" in f["error"] for f in res["failed"])
    _check_outputs(out, 4)
    assert (out / "scenes" / "a" / "events" / "event_images.h5").is_file()
    assert "--upsample 8" in (out / "scenes" / "a" / "events" / "args.txt").read_text()
    synth_args = (out / "scenes" / "a" / "synth_args.txt").read_text()
    assert "--motion handheld --angular-speed 50 --sensor kinect" in synth_args and "--blur" in synth_args
    assert "held out: a" in (out / "groups.md").read_text()
    cmp = (out / "compare.md").read_text()  # nice at tau 3 is lost: evennicer wins there
    assert "| a | 3 |" in cmp and "win (base lost 1)" in cmp and "at τ = 3" in cmp
    assert cmp.split("\n\n")[-1] in (out / "summary.md").read_text()
    st = json.loads((out / "status.json").read_text())
    assert st["a/broken/tau1/seed0"]["ok"] is False and st["a/nice/tau1/seed0"]["ok"] is True
    assert "Failed jobs" in (out / "summary.md").read_text()
    calls = (out / "runs" / "a" / "calls.txt").read_text().split()
    assert len(calls) == 4
    again = run_bench(suite, out, commands=fake_commands)
    assert again["done"] == [] and len(again["skipped"]) == 4 and len(again["failed"]) == 2
    assert (out / "runs" / "a" / "calls.txt").read_text().split() == calls  # nothing re-run
    rep = run_bench(suite, out, commands=fake_commands, report_only=True)
    assert rep["done"] == [] and rep["failed"] == [] and rep["rows"] == 4
    rc = cli_main(["bench", str(_write_suite(tmp_path, d)), "--out", str(out), "--quiet"])
    assert rc == 1  # failed jobs give exit 1 (the real commands; no job left but the broken ones)


def _write_suite(tmp_path: Path, d: dict) -> Path:
    import yaml

    p = tmp_path / "suite.yaml"
    p.write_text(yaml.safe_dump(d))
    return p


def test_ray_executor_local_cluster(tmp_path, fake_commands):
    pytest.importorskip("ray")
    d = suite_dict(scenes=suite_dict()["scenes"][:1], methods=suite_dict()["methods"][:1])
    suite = suite_from_dict(d, "fake.yaml")
    out = tmp_path / "bench"
    res = run_bench(suite, out, executor="ray", jobs=2, commands=fake_commands)
    assert res["failed"] == [] and sorted(res["done"]) == ["a/nice/tau1/seed0", "a/nice/tau3/seed0"]
    _check_outputs(out, 2)
    again = run_bench(suite, out, executor="ray", jobs=2, commands=fake_commands)
    assert len(again["skipped"]) == 2 and again["done"] == []


# ---------------------------------------------------------------- the real thing

def _real_pipeline_ready() -> bool:
    return all(importlib.util.find_spec(f"evennicer.cli.{m}") is not None for m in ("synth", "run", "events"))


@pytest.mark.slow
def test_smoke_suite_end_to_end_real_run(tmp_path):
    """The bundled smoke suite with the real synth, events, run and eval (local executor)."""
    if not _real_pipeline_ready():
        pytest.skip("evennicer synth/events/run not available yet")
    out = tmp_path / "smoke"
    rc = cli_main(["bench", "smoke", "--out", str(out), "--quiet", "--jobs", "2"])
    st = json.loads((out / "status.json").read_text())
    assert rc == 0, st
    assert len((out / "results.csv").read_text().strip().splitlines()) == 1 + 4
    m = json.loads((out / "runs" / "room0_tiny" / "evennicer_tau3_seed0" / "metrics.json").read_text())
    assert m["method"] == "evennicer" and m["tau"] == 3 and m["ate"]["n"] >= 1
    assert "psnr" in m["render"] or "skipped" in m["render"]
    before = sorted(p.stat().st_mtime for p in out.glob("runs/*/*/metrics.json"))
    assert cli_main(["bench", "smoke", "--out", str(out), "--quiet"]) == 0
    assert sorted(p.stat().st_mtime for p in out.glob("runs/*/*/metrics.json")) == before  # all skipped


def test_one_markdown_table_formatter_for_bench_demo_and_report():
    from evennicer.bench.tables import markdown
    from evennicer.markdown import fmt, markdown_table

    assert markdown_table([["a", "b"], [1, "x"]]) == "| a | b |\n|---|---|\n| 1 | x |"
    assert markdown([["a", "b"], ["1", "x"]]) == markdown_table([["a", "b"], ["1", "x"]]) + "\n"
    assert (fmt(None), fmt(1.234), fmt(55.63, 1), fmt(36.4, 0)) == ("-", "1.23", "55.6", "36")


def test_demo_table_of_fixed_runs_is_unchanged(tmp_path):
    # the demo prints markdown_table(runs_table(rows)); the expected text is what the demo's own
    # formatter printed for these rows before it moved to bench.tables
    from evennicer.bench.tables import run_label, run_row, runs_table
    from evennicer.markdown import markdown_table

    rows = []
    for name, tau, status, fa, ate, comp, sec in (
            ("NICE-SLAM", 1, "completed", None, 14.5249, 50.06, 57.4),
            ("NICE-SLAM", 5, "lost", 20, 62.365, 40.45, 20.5),
            ("EvenNICER-SLAM", 5, "completed", None, 5.549, None, 46.0),
            ("NICE-SLAM", 3, "failed", 2, None, 0.0, None)):
        rd = tmp_path / f"{name}_{tau}"
        rd.mkdir()
        (rd / "summary.json").write_text(json.dumps({"status": status, "failed_at": fa, "seconds": sec}))
        mesh = {} if comp is None else {"completion_ratio_pct": comp, "accuracy_cm": 1.0}
        (rd / "metrics.json").write_text(json.dumps({"ate_rmse_cm": ate, "mesh": mesh}))
        rows.append(run_row(rd, name, tau))
    assert rows[1] == {"method": "NICE-SLAM", "tau": 5, "run_dir": str(tmp_path / "NICE-SLAM_5"),
                       "status": "lost", "failed_at": 20, "ate_rmse_cm": 62.365,
                       "completion_ratio_pct": 40.45, "seconds": 20.5}
    assert markdown_table(runs_table(rows)) == (
        "| method | tau | ATE RMSE [cm] | F(n) | Comp. ratio [%] | seconds |\n"
        "|---|---|---|---|---|---|\n"
        "| NICE-SLAM | 1 | 14.52 | - | 50.1 | 57 |\n"
        "| NICE-SLAM | 5 | 62.37 | F(20) | 40.5 | 20 |\n"
        "| EvenNICER-SLAM | 5 | 5.55 | - | - | 46 |\n"
        "| NICE-SLAM | 3 | - | - | 0.0 | - |")
    assert [run_label(r) for r in rows[:2]] == ["NICE-SLAM tau=1", "NICE-SLAM tau=5 F(20)"]
