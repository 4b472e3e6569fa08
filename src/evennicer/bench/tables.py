"""Collect finished jobs' metrics into the paper's tables (Markdown + CSV) and the success chart.

Table 1: ATE RMSE (cm, SE(3)-aligned) per method x tau (rows) and scene (columns); a run that lost
track shows F(n) instead, n = frames processed. With several seeds a cell is the mean over the
seeds that completed, followed by the failures. Table 2: mapping metrics (Depth L1, Acc., Comp. in
cm, Comp. ratio in %) of completed runs, mean over seeds. Success rate = completed / finished runs.
With a suite's ``compare: [OURS, BASE]``, a per-scene verdict of OURS against BASE (:func:`verdict`).
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from ..markdown import fmt, markdown_table
from ..runs import atomic_path, atomic_write_text

COLUMNS = ("scene", "method", "tau", "seed", "status", "failed_at", "frames_processed", "frames_total",
           "ate_rmse_cm", "ate_unaligned_rmse_cm", "depth_l1_cm", "accuracy_cm", "completion_cm",
           "completion_ratio_pct", "psnr", "ssim", "rpe_trans_cm", "rpe_rot_deg", "seconds_per_frame",
           "track_s_rgbd", "track_s_event", "run_dir")
MAP_KEYS = (("depth_l1_cm", "Depth L1 [cm]"), ("accuracy_cm", "Acc. [cm]"), ("completion_cm", "Comp. [cm]"),
            ("completion_ratio_pct", "Comp. ratio [%]"))


def row_from_metrics(job: dict, metrics: dict) -> dict:
    m, d, r = metrics.get("mesh", {}), metrics.get("depth_l1", {}), metrics.get("render", {})
    rp = metrics.get("rpe") or {}
    return {
        "scene": job["scene"], "method": job["method"], "tau": job["tau"], "seed": job["seed"],
        "status": metrics.get("status"), "failed_at": metrics.get("failed_at"),
        "frames_processed": metrics.get("frames_processed"), "frames_total": metrics.get("frames_total"),
        "ate_rmse_cm": metrics.get("ate_rmse_cm"),
        "ate_unaligned_rmse_cm": metrics.get("ate_unaligned_rmse_cm"),
        "depth_l1_cm": d.get("depth_l1_cm"), "accuracy_cm": m.get("accuracy_cm"),
        "completion_cm": m.get("completion_cm"), "completion_ratio_pct": m.get("completion_ratio_pct"),
        "psnr": r.get("psnr"), "ssim": r.get("ssim"), "rpe_trans_cm": rp.get("trans_rmse_cm"),
        "rpe_rot_deg": rp.get("rot_rmse_deg"), "seconds_per_frame": metrics.get("seconds_per_frame"),
        "track_s_rgbd": metrics.get("track_s_rgbd"), "track_s_event": metrics.get("track_s_event"),
        "run_dir": job["run_dir"],
    }


def collect(jobs: list[dict]) -> list[dict]:
    """Rows of the jobs whose run directory holds metrics.json."""
    rows = []
    for j in jobs:
        p = Path(j["run_dir"]) / "metrics.json"
        if p.is_file():
            try:
                rows.append(row_from_metrics(j, json.loads(p.read_text())))
            except ValueError:
                continue
    return rows


def _order(values) -> list:
    seen: list = []
    for v in values:
        if v not in seen:
            seen.append(v)
    return seen


def _ok(r: dict) -> bool:
    return r["status"] == "completed"


def ate_cell(rows: list[dict]) -> str:
    if not rows:
        return "-"
    good = [r["ate_rmse_cm"] for r in rows if _ok(r) and r["ate_rmse_cm"] is not None]
    fails = [f"F({r['failed_at']})" for r in rows if not _ok(r)]
    parts = []
    if good:
        s = f"{np.mean(good):.2f}"
        if len(good) > 1:
            s += f" ± {np.std(good):.2f}"
        parts.append(s)
    return ", ".join(parts + fails)


def table1(rows: list[dict], scenes: list[str], methods: list[str], taus: list[int]) -> list[list[str]]:
    header = ["method", "τ"] + scenes + ["success"]
    out = [header]
    for me in methods:
        for tau in taus:
            sel = [r for r in rows if r["method"] == me and r["tau"] == tau]
            if not sel:
                continue
            line = [me, str(tau)]
            for sc in scenes:
                line.append(ate_cell([r for r in sel if r["scene"] == sc]))
            line.append(f"{sum(map(_ok, sel))}/{len(sel)}")
            out.append(line)
    return out


def table2(rows: list[dict], scenes: list[str], methods: list[str], taus: list[int]) -> list[list[str]]:
    out = [["scene", "method", "τ", "runs"] + [h for _, h in MAP_KEYS]]
    for sc in scenes:
        for me in methods:
            for tau in taus:
                sel = [r for r in rows
                       if r["scene"] == sc and r["method"] == me and r["tau"] == tau and _ok(r)]
                if not sel:
                    continue
                line = [sc, me, str(tau), str(len(sel))]
                for k, _ in MAP_KEYS:
                    vals = [r[k] for r in sel if r[k] is not None]
                    line.append(f"{np.mean(vals):.2f}" if vals else "-")
                out.append(line)
    return out


def _mean_std(vals: list[float], nd: int = 2) -> str:
    if not vals:
        return "-"
    return f"{np.mean(vals):.{nd}f}" + (f" ± {np.std(vals):.{nd}f}" if len(vals) > 1 else "")


def _run_cells(sel: list[dict]) -> list[str]:
    """Cells over runs ``sel``: completed / all, ATE mean ± std and median (completed runs), RPE
    cm and deg, s/frame (mean ± std), tracking seconds of an RGB-D / event-only frame (means)."""
    ok = [r for r in sel if _ok(r) and r["ate_rmse_cm"] is not None]
    ate = [r["ate_rmse_cm"] for r in ok]

    def vals(k):
        return [r[k] for r in sel if r.get(k) is not None]
    tr = "/".join(f"{np.mean(vals(k)):.2f}" if vals(k) else "-" for k in ("track_s_rgbd", "track_s_event"))
    return [f"{sum(map(_ok, sel))}/{len(sel)}", _mean_std(ate), f"{np.median(ate):.2f}" if ate else "-",
            _mean_std(vals("rpe_trans_cm")), _mean_std(vals("rpe_rot_deg")),
            _mean_std(vals("seconds_per_frame")), tr]


def table3(rows: list[dict], scenes: list[str], methods: list[str], taus: list[int]) -> list[list[str]]:
    """Per scene, method and tau over seeds: ATE mean ± std and median (completed runs), the
    completed share and F(n) of the others, RPE (translation cm, rotation deg) and s/frame, all
    runs (mean ± std)."""
    out = [["scene", "method", "τ", "completed", "ATE [cm]", "ATE median [cm]", "F(n)",
            "RPE [cm]", "RPE [deg]", "s/frame", "track s: RGB-D / event-only"]]
    for sc in scenes:
        for me in methods:
            for tau in taus:
                sel = [r for r in rows if r["scene"] == sc and r["method"] == me and r["tau"] == tau]
                if not sel:
                    continue
                fails = ", ".join(f"F({r['failed_at']})" for r in sel if not _ok(r)) or "-"
                c = _run_cells(sel)
                out.append([sc, me, str(tau), *c[:3], fails, *c[3:]])
    return out


def group_table(rows: list[dict], groups: dict[str, list[str]], methods: list[str],
                taus: list[int]) -> list[list[str]]:
    """Per scene group (e.g. the scenes defaults were chosen on, and the held-out ones), method and
    tau, over every run of the group's scenes: completed share, ATE mean ± std and median
    (completed runs), the per-scene mean ATEs, F(n) of the others, RPE, s/frame, and the mean
    tracking seconds of an RGB-D and of an event-only frame."""
    out = [["scenes", "method", "τ", "completed", "ATE [cm]", "ATE median [cm]", "ATE per scene [cm]", "F(n)",
            "RPE [cm]", "RPE [deg]", "s/frame", "track s: RGB-D / event-only"]]
    for gname, scenes in groups.items():
        for me in methods:
            for tau in taus:
                sel = [r for r in rows if r["scene"] in scenes and r["method"] == me and r["tau"] == tau]
                if not sel:
                    continue
                ok = [r for r in sel if _ok(r) and r["ate_rmse_cm"] is not None]
                per = []
                for sc in scenes:
                    v = [r["ate_rmse_cm"] for r in ok if r["scene"] == sc]
                    per.append(f"{np.mean(v):.1f}" if v else "-")
                fails = ", ".join(f"{r['scene']} F({r['failed_at']})" for r in sel if not _ok(r)) or "-"
                c = _run_cells(sel)
                out.append([gname, me, str(tau), *c[:3], " / ".join(per), fails, *c[3:]])
    return out


def verdict(ours: list[dict], base: list[dict]) -> str:
    """OURS's runs against BASE's on one scene and tau: ``lost`` when OURS lost a run, else
    ``win`` / ``loss`` by the mean ATE of the completed runs (``win`` when BASE completed none),
    followed by how many runs BASE lost; ``-`` when either has no run."""
    if not ours or not base:
        return "-"
    if not all(_ok(r) for r in ours):
        return "lost"
    good = [r["ate_rmse_cm"] for r in base if _ok(r) and r["ate_rmse_cm"] is not None]
    lost = f" (base lost {len(base) - len(good)})" if len(good) < len(base) else ""
    if not good:
        return "win" + lost
    mine = [r["ate_rmse_cm"] for r in ours if r["ate_rmse_cm"] is not None]
    if not mine:
        return "-"
    return ("win" if np.mean(mine) < np.mean(good) else "loss") + lost


def compare_table(rows: list[dict], scenes: list[str], ours: str, base: str,
                  taus: list[int]) -> tuple[list[list[str]], list[str]]:
    """Per scene and each tau both methods ran: both ATE cells (:func:`ate_cell`) and the
    :func:`verdict`; and one line per tau, how many scenes OURS wins."""
    out = [["scene", "τ", f"{ours} ATE [cm]", f"{base} ATE [cm]", "verdict"]]
    lines = []
    for tau in taus:
        sel = {me: [r for r in rows if r["method"] == me and r["tau"] == tau] for me in (ours, base)}
        if not sel[ours] or not sel[base]:
            continue
        got = []
        for sc in scenes:
            a = [r for r in sel[ours] if r["scene"] == sc]
            b = [r for r in sel[base] if r["scene"] == sc]
            v = verdict(a, b)
            out.append([sc, str(tau), ate_cell(a), ate_cell(b), v])
            if v != "-":
                got.append(v)
        missing = len(scenes) - len(got)
        lines.append(f"{ours} beats {base} on {sum(v.startswith('win') for v in got)} of {len(got)} "
                     f"scenes at τ = {tau}" + (f" ({missing} without runs of both)" if missing else ""))
    return out, lines


def run_row(run_dir: str | Path, method: str, tau: int) -> dict:
    """One finished run's row for :func:`runs_table`, from its metrics.json and summary.json."""
    rd = Path(run_dir)
    m = json.loads((rd / "metrics.json").read_text())
    summ = json.loads((rd / "summary.json").read_text())
    return {"method": method, "tau": tau, "run_dir": str(rd), "status": summ.get("status"),
            "failed_at": summ.get("failed_at"), "ate_rmse_cm": m.get("ate_rmse_cm"),
            "completion_ratio_pct": (m.get("mesh") or {}).get("completion_ratio_pct"),
            "seconds": summ.get("seconds")}


def run_label(row: dict) -> str:
    """A :func:`run_row`'s legend label: method, τ and F(n) of a lost run."""
    lost = f" F({row['failed_at']})" if row["status"] == "lost" else ""
    return f"{row['method']} tau={row['tau']}{lost}"


def runs_table(rows: list[dict]) -> list[list]:
    """One line per run (the demo's table): method, τ, ATE RMSE [cm], F(n) of a lost run,
    completion ratio [%], seconds (rows of :func:`run_row`)."""
    table: list[list] = [["method", "tau", "ATE RMSE [cm]", "F(n)", "Comp. ratio [%]", "seconds"]]
    for r in rows:
        fn = f"F({r['failed_at']})" if r["status"] == "lost" else "-"
        table.append([r["method"], r["tau"], fmt(r["ate_rmse_cm"]), fn,
                      fmt(r["completion_ratio_pct"], 1), fmt(r["seconds"], 0)])
    return table


def markdown(table: list[list[str]]) -> str:
    """A table file's text: :func:`evennicer.markdown.markdown_table` and a final newline."""
    return markdown_table(table) + "\n"


def to_csv(table: list[list]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    for r in table:
        w.writerow(["" if v is None else v for v in r])
    return buf.getvalue()


def success_rates(rows: list[dict], methods: list[str], taus: list[int]) -> dict[str, list[float | None]]:
    out = {}
    for me in methods:
        vals = []
        for tau in taus:
            sel = [r for r in rows if r["method"] == me and r["tau"] == tau]
            vals.append(100.0 * sum(map(_ok, sel)) / len(sel) if sel else None)
        out[me] = vals
    return out


def success_chart(path: Path, rates: dict[str, list[float | None]], taus: list[int], title: str = "") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    k = max(len(rates), 1)
    width = 0.8 / k
    x = np.arange(len(taus))
    for i, (me, vals) in enumerate(rates.items()):
        v = [np.nan if a is None else a for a in vals]
        bars = ax.bar(x + (i - (k - 1) / 2) * width, v, width, label=me)
        for b, a in zip(bars, vals):
            if a is not None:
                ax.text(b.get_x() + b.get_width() / 2, a + 1, f"{a:.0f}", ha="center", fontsize=7)
    ax.set_xticks(x, [f"τ = {t}" for t in taus])
    ax.set_ylabel("success rate [%]")
    ax.set_ylim(0, 110)
    ax.legend(fontsize=8)
    ax.set_title(title or "success rate over τ")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    plt.close(fig)
    return path


def write_outputs(bench_dir: Path, rows: list[dict], scenes: list[str], methods: list[str], taus: list[int],
                  title: str = "", failed: list[dict] | None = None,
                  held_out: list[str] | None = None, compare: list[str] | None = None) -> dict[str, Path]:
    """results.csv, table1-3.md/.csv, success_rate.png, summary.md in ``bench_dir``; with
    ``held_out`` scenes also groups.md/.csv (:func:`group_table`: the other scenes, then those);
    with ``compare`` = [OURS, BASE] also compare.md/.csv (:func:`compare_table`, its lines below
    the table)."""
    bench_dir = Path(bench_dir)
    t1, t2 = table1(rows, scenes, methods, taus), table2(rows, scenes, methods, taus)
    t3 = table3(rows, scenes, methods, taus)
    files = {}
    long = [list(COLUMNS)] + [[r[c] for c in COLUMNS] for r in rows]
    for name, text in (("results.csv", to_csv(long)), ("table1.md", markdown(t1)), ("table1.csv", to_csv(t1)),
                       ("table2.md", markdown(t2)), ("table2.csv", to_csv(t2)),
                       ("table3.md", markdown(t3)), ("table3.csv", to_csv(t3))):
        atomic_write_text(bench_dir / name, text)
        files[name] = bench_dir / name
    groups_md = []
    if held_out:
        groups = {"tuning: " + ", ".join(sc for sc in scenes if sc not in held_out):
                  [sc for sc in scenes if sc not in held_out],
                  "held out: " + ", ".join(held_out): list(held_out)}
        tg = group_table(rows, groups, methods, taus)
        for name, text in (("groups.md", markdown(tg)), ("groups.csv", to_csv(tg))):
            atomic_write_text(bench_dir / name, text)
            files[name] = bench_dir / name
        groups_md = ["## Scene groups: defaults chosen on the first, the second held out", "", markdown(tg)]
    compare_md = []
    if compare:
        tc, lines = compare_table(rows, scenes, compare[0], compare[1], taus)
        text = markdown(tc) + "".join(f"\n{ln}\n" for ln in lines)
        for name, t in (("compare.md", text), ("compare.csv", to_csv(tc))):
            atomic_write_text(bench_dir / name, t)
            files[name] = bench_dir / name
        compare_md = [f"## {compare[0]} against {compare[1]} per scene (mean ATE of the completed runs)",
                      "", text]
    rates = success_rates(rows, methods, taus)
    files["success_rate.png"] = success_chart(bench_dir / "success_rate.png", rates, taus, title)
    summary = [f"# Benchmark {title}", "", "## Table 1: ATE RMSE [cm] (F(n): lost track after n frames)", "",
               markdown(t1), "## Table 2: mapping (completed runs, mean over seeds)", "", markdown(t2),
               "## Table 3: tracking per run (mean ± std over seeds)", "", markdown(t3), *groups_md,
               *compare_md,
               "![success rate](success_rate.png)", ""]
    if failed:
        summary += ["## Failed jobs", ""] + [f"- `{f['id']}`: {f['error']}" for f in failed] + [""]
    atomic_write_text(bench_dir / "summary.md", "\n".join(summary))
    files["summary.md"] = bench_dir / "summary.md"
    return files
