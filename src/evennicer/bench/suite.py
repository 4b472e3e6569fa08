"""Benchmark suites: YAML grids of scenes x methods x tau x seeds, expanded into jobs.

A suite file (bundled ones under ``configs/bench/``)::

    name: smoke
    root: null                    # {root} in paths; `evennicer bench --root DIR` sets it
    scenes:
      - name: tiny_a
        synth: {preset: room0, frames: 12, width: 64, height: 48, seed: 0}   # made if missing
                                  # (any `evennicer synth` option: motion, angular_speed, sensor,
                                  # blur, exposure_ms, speed, fast)
      - name: room0
        path: "{root}/room0"      # an existing dataset instead
        dataset: replica          # reader (default synthetic)
        gt_mesh: "{root}/cull_replica_mesh/room0.ply"
        events_path: null         # given event images; else simulated for synthetic scenes
        events_config: null       # a real scene: simulate its events on the frames as this run
                                  # config reads them (`evennicer events --grid run`) into
                                  # BENCH/events/<scene>/ (the dataset folder is not written)
        set: []                   # overrides for this scene's runs
    methods:
      - name: nice
        config: synthetic/tiny    # bundled run config; may use {scene}
        events: false             # needs events (simulate them for synthetic scenes)
        set: ["events.enabled=false"]
        tau: null                 # this method's own tau list instead of the suite's
    tau: [1, 5]
    seeds: [0]
    set: []                       # overrides for every run
    eval_set: []                  # overrides for every `evennicer eval`
    eval_args: ["--no-render"]    # extra `evennicer eval` arguments
    events_args: []               # extra `evennicer events` arguments (e.g. ["--upsample", "8"])
    held_out: []                  # scenes no default was chosen on: the tables report them apart
    compare: []                   # [OURS, BASE]: a per-scene verdict, OURS against BASE, at
                                  # each tau both run (compare.md)

Every run gets ``data.path``, ``data.dataset``, ``events.rgbd_every=tau`` and ``seed`` set.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import yaml

from ..errors import ConfigError

BUNDLED_SUITES = Path(__file__).resolve().parent.parent / "configs" / "bench"
SYNTH_VALUES = ("frames", "width", "height", "speed", "seed", "motion", "angular_speed", "sensor",
                "exposure_ms")
SYNTH_FLAGS = ("fast", "blur")  # `evennicer synth --key` when true; the others are --key value
SYNTH_KEYS = ("preset", *SYNTH_VALUES, *SYNTH_FLAGS)


@dataclasses.dataclass
class SceneSpec:
    name: str
    synth: dict | None = None
    path: str | None = None
    dataset: str = "synthetic"
    gt_mesh: str | None = None
    events_path: str | None = None
    set: list[str] = dataclasses.field(default_factory=list)
    events_config: str | None = None


@dataclasses.dataclass
class MethodSpec:
    name: str
    config: str
    events: bool = False
    set: list[str] = dataclasses.field(default_factory=list)
    tau: list[int] | None = None


@dataclasses.dataclass
class Suite:
    name: str
    scenes: list[SceneSpec]
    methods: list[MethodSpec]
    tau: list[int]
    seeds: list[int]
    set: list[str] = dataclasses.field(default_factory=list)
    eval_set: list[str] = dataclasses.field(default_factory=list)
    eval_args: list[str] = dataclasses.field(default_factory=list)
    events_args: list[str] = dataclasses.field(default_factory=list)
    root: str | None = None
    source: str = "<dict>"
    description: str = ""
    held_out: list[str] = dataclasses.field(default_factory=list)  # scenes no default was chosen on
    compare: list[str] = dataclasses.field(default_factory=list)  # [ours, base] method names, or []


@dataclasses.dataclass
class Job:
    """One cell of the grid: a run directory and the commands that fill it."""

    scene: str
    method: str
    tau: int
    seed: int
    run_dir: str
    dataset_dir: str
    config: str
    overrides: list[str]
    eval_overrides: list[str]
    eval_args: list[str]
    gt_mesh: str | None = None

    @property
    def id(self) -> str:
        return f"{self.scene}/{self.method}/tau{self.tau}/seed{self.seed}"

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def resolve_suite_path(name: str | Path) -> Path:
    """A suite file path, or a bundled suite name (``smoke``, ``bench/smoke``)."""
    p = Path(name)
    if p.is_file():
        return p
    stem = p.name[:-5] if p.name.endswith(".yaml") else p.name
    cand = BUNDLED_SUITES / f"{stem}.yaml"
    if cand.is_file():
        return cand
    known = ", ".join(sorted(q.stem for q in BUNDLED_SUITES.glob("*.yaml")))
    raise ConfigError(f"{name}: no such suite file or bundled suite (bundled: {known})")


def _list(src: str, key: str, v: Any, typ: type) -> list:
    if v is None:
        return []
    if not isinstance(v, list) or not all(isinstance(x, typ) and not isinstance(x, bool) for x in v):
        raise ConfigError(f"{src}: {key}: expected a list of {typ.__name__}, got {v!r}")
    return list(v)


def _str(src: str, key: str, v: Any, optional: bool = False) -> str | None:
    if v is None and optional:
        return None
    if not isinstance(v, str) or not v:
        raise ConfigError(f"{src}: {key}: expected a non-empty string, got {v!r}")
    return v


def _check_keys(src: str, key: str, d: Any, allowed: tuple) -> dict:
    if not isinstance(d, dict):
        raise ConfigError(f"{src}: {key}: expected a mapping, got {d!r}")
    for k in d:
        if k not in allowed:
            raise ConfigError(f"{src}: {key}.{k}: unknown key (known here: {', '.join(allowed)})")
    return d


def suite_from_dict(data: dict, source: str = "<dict>") -> Suite:
    src = source
    d = _check_keys(src, "suite", data, ("name", "description", "root", "scenes", "methods", "tau", "seeds",
                                          "set", "eval_set", "eval_args", "events_args", "held_out",
                                          "compare"))
    scenes = []
    raw_scenes = d.get("scenes")
    if not isinstance(raw_scenes, list) or not raw_scenes:
        raise ConfigError(f"{src}: scenes: expected a non-empty list of scenes")
    for i, s in enumerate(raw_scenes):
        key = f"scenes[{i}]"
        s = _check_keys(src, key, s, ("name", "synth", "path", "dataset", "gt_mesh", "events_path", "set",
                                      "events_config"))
        name = _str(src, f"{key}.name", s.get("name"))
        synth = s.get("synth")
        if synth is not None:
            _check_keys(src, f"{key}.synth", synth, SYNTH_KEYS)
            _str(src, f"{key}.synth.preset", synth.get("preset"))
        if (synth is None) == (s.get("path") is None):
            raise ConfigError(f"{src}: {key}: expected exactly one of 'synth' (make the scene) or 'path'")
        ds = s.get("dataset", "synthetic")
        if ds not in ("synthetic", "replica", "tum"):
            raise ConfigError(f"{src}: {key}.dataset: expected synthetic, replica or tum, got {ds!r}")
        scenes.append(SceneSpec(name, dict(synth) if synth else None,
                                _str(src, f"{key}.path", s.get("path"), True), ds,
                                _str(src, f"{key}.gt_mesh", s.get("gt_mesh"), True),
                                _str(src, f"{key}.events_path", s.get("events_path"), True),
                                _list(src, f"{key}.set", s.get("set"), str),
                                _str(src, f"{key}.events_config", s.get("events_config"), True)))
    methods = []
    raw_methods = d.get("methods")
    if not isinstance(raw_methods, list) or not raw_methods:
        raise ConfigError(f"{src}: methods: expected a non-empty list of methods")
    for i, m in enumerate(raw_methods):
        key = f"methods[{i}]"
        m = _check_keys(src, key, m, ("name", "config", "events", "set", "tau"))
        ev = m.get("events", False)
        if not isinstance(ev, bool):
            raise ConfigError(f"{src}: {key}.events: expected true or false, got {ev!r}")
        m_tau = None if m.get("tau") is None else _list(src, f"{key}.tau", m.get("tau"), int)
        if m_tau is not None and (not m_tau or any(t < 1 for t in m_tau)):
            raise ConfigError(f"{src}: {key}.tau: expected a non-empty list of integers >= 1, got {m_tau}")
        methods.append(MethodSpec(_str(src, f"{key}.name", m.get("name")), _str(src, f"{key}.config",
                                                                               m.get("config")),
                                  ev, _list(src, f"{key}.set", m.get("set"), str), m_tau))
    for what, items in (("scenes", scenes), ("methods", methods)):
        names = [x.name for x in items]
        if len(set(names)) != len(names):
            raise ConfigError(f"{src}: {what}: names must be unique, got {names}")
    taus = _list(src, "tau", d.get("tau", [1]), int)
    seeds = _list(src, "seeds", d.get("seeds", [0]), int)
    if not taus or any(t < 1 for t in taus):
        raise ConfigError(f"{src}: tau: expected a non-empty list of integers >= 1, got {taus}")
    if not seeds:
        raise ConfigError(f"{src}: seeds: expected a non-empty list of integers")
    held_out = _list(src, "held_out", d.get("held_out"), str)
    unknown = [h for h in held_out if h not in {sc.name for sc in scenes}]
    if unknown:
        raise ConfigError(f"{src}: held_out: {', '.join(unknown)}: not a scene of this suite")
    compare = _list(src, "compare", d.get("compare"), str)
    if compare:
        by_name = {me.name: me for me in methods}
        if len(compare) != 2 or compare[0] == compare[1] or not all(c in by_name for c in compare):
            raise ConfigError(f"{src}: compare: expected two different method names of this suite "
                              f"(known: {', '.join(by_name)}), got {compare}")
        ours, base = (set(by_name[c].tau or taus) for c in compare)
        if not ours & base:
            raise ConfigError(f"{src}: compare: {compare[0]} and {compare[1]} share no tau")
    return Suite(_str(src, "name", d.get("name")), scenes, methods, taus, seeds,
                 _list(src, "set", d.get("set"), str), _list(src, "eval_set", d.get("eval_set"), str),
                 _list(src, "eval_args", d.get("eval_args"), str),
                 _list(src, "events_args", d.get("events_args"), str), d.get("root"), source,
                 str(d.get("description", "")), held_out, compare)


def load_suite(path: str | Path) -> Suite:
    p = resolve_suite_path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" line {mark.line + 1}:" if mark is not None else ""
        raise ConfigError(f"{p}:{where} invalid YAML ({getattr(e, 'problem', e)})") from None
    except OSError as e:
        raise ConfigError(f"{p}: cannot read suite ({e.strerror})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a mapping at the top level")
    return suite_from_dict(data, str(p))


def _fill(text: str | None, **kw: Any) -> str | None:
    if text is None:
        return None
    try:
        return text.format(**kw)
    except (KeyError, IndexError) as e:
        raise ConfigError(f"{text!r}: unknown placeholder {e} (known: {', '.join(kw)})") from None


def scene_dir(suite: Suite, scene: SceneSpec, bench_dir: Path, root: str | None) -> Path:
    """Where the scene's dataset lives: bench_dir/scenes/NAME for made scenes, else its path."""
    if scene.synth is not None:
        return bench_dir / "scenes" / scene.name
    root = root if root is not None else suite.root
    if "{root}" in (scene.path or "") and root is None:
        raise ConfigError(f"{suite.source}: scene {scene.name}: path uses {{root}}; give --root DIR")
    return Path(_fill(scene.path, root=root, scene=scene.name))


def scene_events_dir(bench_dir: str | Path, scene: SceneSpec) -> Path:
    """Where the events of a real scene (``events_config``) are simulated."""
    return Path(bench_dir) / "events" / scene.name


def all_taus(suite: Suite) -> list[int]:
    """Every tau of the grid, in order of first appearance."""
    out: list[int] = []
    for me in suite.methods:
        for t in me.tau or suite.tau:
            if t not in out:
                out.append(t)
    return out


def expand_jobs(suite: Suite, bench_dir: str | Path, root: str | None = None) -> list[Job]:
    """The grid in a fixed order: scene, method, tau, seed."""
    bench_dir = Path(bench_dir)
    root = root if root is not None else suite.root
    jobs = []
    for sc in suite.scenes:
        ddir = scene_dir(suite, sc, bench_dir, root)
        for me in suite.methods:
            for tau in me.tau or suite.tau:
                for seed in suite.seeds:
                    kw = dict(root=root, scene=sc.name, tau=tau, seed=seed, method=me.name)
                    ov = [_fill(o, **kw) for o in suite.set + me.set + sc.set]
                    ov += [f"data.path={ddir}", f"data.dataset={sc.dataset}", f"events.rgbd_every={tau}",
                           f"seed={seed}"]
                    if sc.events_path:
                        ov.append(f"data.events_path={_fill(sc.events_path, **kw)}")
                    elif me.events and sc.synth is None and sc.events_config:
                        ov.append(f"data.events_path={scene_events_dir(bench_dir, sc) / 'event_images.h5'}")
                    rd = bench_dir / "runs" / sc.name / f"{me.name}_tau{tau}_seed{seed}"
                    jobs.append(Job(sc.name, me.name, tau, seed, str(rd), str(ddir), _fill(me.config, **kw),
                                    ov, [_fill(o, **kw) for o in suite.eval_set], list(suite.eval_args),
                                    _fill(sc.gt_mesh, **kw)))
    return jobs


def suite_to_dict(suite: Suite) -> dict:
    d = dataclasses.asdict(suite)
    d.pop("source")
    return d


def dump_suite(suite: Suite) -> str:
    return yaml.safe_dump(suite_to_dict(suite), sort_keys=False)
