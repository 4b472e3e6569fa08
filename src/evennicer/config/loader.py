"""YAML loading with NICE-SLAM-style ``inherit_from``, ``--set`` overrides and typed validation.

Merging: the parent is loaded first (recursively), the child is merged over it key by key;
dicts merge recursively, lists and scalars are replaced whole. ``inherit_from`` may name a list
of parents (``[scene.yaml, events/paper.yaml]``): each is loaded in turn over the previous ones,
then the child over all. Every leaf remembers the file that set it, so an error names the file
and the dotted key path.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any

import yaml

from ..errors import ConfigError
from .schema import REMOVED_KEYS, Config

BUNDLED = Path(__file__).resolve().parent.parent / "configs"
_PARENT = "<a parent>"  # a placeholder source while a parent is merged (compared by identity)


def resolve_config_path(name: str | Path) -> Path:
    """A path to an existing YAML file, or the name of a bundled config (``nice_synthetic``)."""
    p = Path(name)
    if p.is_file():
        return p
    for cand in (BUNDLED / p, BUNDLED / f"{p}.yaml"):
        if cand.is_file():
            return cand
    names = sorted(str(q.relative_to(BUNDLED).with_suffix("")) for q in BUNDLED.rglob("*.yaml"))
    raise ConfigError(f"{name}: no such config file or bundled config (bundled: {', '.join(names)})")


def _read_yaml(path: Path) -> dict:
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read config ({e.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}:{where} invalid YAML ({getattr(e, 'problem', e)})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of sections at the top level")
    return data


def _merge(base: dict, over: dict, prov: dict, src: str, prefix: str = "") -> None:
    for k, v in over.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            _merge(base[k], v, prov, src, key + ".")
        else:
            base[k] = v
            for p in [p for p in prov if p.startswith(key + ".")]:
                del prov[p]
            prov[key] = src


def _parent_path(path: Path, parent) -> Path:
    """The file ``inherit_from: parent`` of ``path`` names: beside ``path`` (or absolute), else
    the bundled preset of that name; the neighbour wins."""
    if not isinstance(parent, str):
        raise ConfigError(f"{path}: inherit_from: expected a file name, got {parent!r}")
    ppath = (path.parent / parent) if not Path(parent).is_absolute() else Path(parent)
    if not ppath.is_file() and (BUNDLED / parent).is_file():
        ppath = BUNDLED / parent
    if not ppath.is_file():
        raise ConfigError(f"{path}: inherit_from: no such file {ppath} (nor a bundled config "
                          f"{parent!r})")
    return ppath


def _parent_paths(path: Path, parent) -> list[Path]:
    """The files of ``inherit_from: parent`` (one name or a list of names), in order."""
    if parent is None:
        return []
    names = parent if isinstance(parent, list) else [parent]
    return [_parent_path(path, p).resolve() for p in names]


def inherit_chain(path: str | Path, _seen: tuple = ()) -> list[Path]:
    """The files a config loads, itself first, then each ``inherit_from`` parent with its own
    parents in turn (depth first)."""
    path = resolve_config_path(path).resolve()
    if path in _seen:
        raise ConfigError(f"{_seen[-1]}: inherit_from forms a cycle")
    chain = [path]
    for p in _parent_paths(path, _read_yaml(path).get("inherit_from")):
        chain += [q for q in inherit_chain(p, _seen + (path,)) if q not in chain]
    return chain


def load_raw(path: str | Path, _seen: tuple = ()) -> tuple[dict, dict]:
    """Load one YAML file with its ``inherit_from`` parents. Returns (dict, provenance)."""
    path = resolve_config_path(path).resolve()
    if path in _seen:
        raise ConfigError(f"{path}: inherit_from forms a cycle")
    data = _read_yaml(path)
    merged: dict = {}
    prov: dict = {}
    for ppath in _parent_paths(path, data.pop("inherit_from", None)):
        pdata, pprov = load_raw(ppath, _seen + (path,))
        _merge(merged, pdata, prov, _PARENT)  # then the parent's own sources of what it set
        for key in [k for k, v in prov.items() if v is _PARENT]:
            del prov[key]
            own = {k: v for k, v in pprov.items() if k == key or k.startswith(key + ".")}
            prov.update(own or {key: _source(pprov, key)})
    _merge(merged, data, prov, str(path))
    return merged, prov


def parse_override(text: str) -> tuple[str, Any]:
    """``key.path=value`` -> (key path, YAML-parsed value)."""
    if "=" not in text:
        raise ConfigError(f"--set {text}: expected key.path=value")
    key, val = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ConfigError(f"--set {text}: empty key")
    try:
        value = yaml.safe_load(val) if val.strip() else None
    except yaml.YAMLError:
        value = val
    return key, value


def apply_overrides(data: dict, prov: dict, overrides: list[str]) -> None:
    for text in overrides or []:
        key, value = parse_override(text)
        parts = key.split(".")
        d = data
        for p in parts[:-1]:
            if not isinstance(d.get(p), dict):
                d[p] = {}
            d = d[p]
        d[parts[-1]] = value
        prov[key] = "--set"


def _source(prov: dict, key: str) -> str:
    k = key
    while k:
        if k in prov:
            return prov[k]
        k = k.rpartition(".")[0]
    for p, src in prov.items():
        if p.startswith(key + "."):
            return src
    return "<defaults>"


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return " or ".join(_type_name(a) for a in args) + " or null"
    if origin is list:
        (a,) = typing.get_args(tp)
        return f"a list of {_type_name(a)}"
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any) -> tuple[bool, Any]:
    """Check ``value`` against type ``tp``; ints are accepted for floats. Returns (ok, value)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in typing.get_args(tp):
            return True, None
        for a in typing.get_args(tp):
            if a is type(None):
                continue
            ok, v = _coerce(value, a)
            if ok:
                return True, v
        return False, value
    if origin is list:
        if not isinstance(value, list):
            return False, value
        (a,) = typing.get_args(tp)
        out = []
        for item in value:
            ok, v = _coerce(item, a)
            if not ok:
                return False, value
            out.append(v)
        return True, out
    if tp is bool:
        return isinstance(value, bool), value
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool), value
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return True, float(value)
        if isinstance(value, str):  # YAML 1.1 reads 1e-4 (no dot) as a string
            try:
                return True, float(value.strip())
            except ValueError:
                pass
        return False, value
    if tp is str:
        return isinstance(value, str), value
    return False, value


def _all_finite(v: Any) -> bool:
    """False for a NaN / inf float anywhere in ``v`` (nested lists too)."""
    if isinstance(v, float):
        return math.isfinite(v)
    if isinstance(v, list):
        return all(_all_finite(x) for x in v)
    return True


def build(cls: type, data: dict, prov: dict, prefix: str = "") -> Any:
    """Build dataclass ``cls`` from ``data``, validating every key."""
    if not isinstance(data, dict):
        raise ConfigError(f"{_source(prov, prefix.rstrip('.'))}: {prefix.rstrip('.')}: "
                          f"expected a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        path = f"{prefix}{key}"
        if key not in fields:
            if path in REMOVED_KEYS:
                raise ConfigError(f"{_source(prov, path)}: {path}: removed; {REMOVED_KEYS[path]}")
            known = ", ".join(fields)
            raise ConfigError(f"{_source(prov, path)}: {path}: unknown key (known here: {known})")
        tp = hints[key]
        if dataclasses.is_dataclass(tp):
            kwargs[key] = build(tp, value, prov, path + ".")
            continue
        ok, v = _coerce(value, tp)
        meta = fields[key].metadata
        if not ok:
            raise ConfigError(f"{_source(prov, path)}: {path}: expected {_type_name(tp)}, got {value!r}")
        if not _all_finite(v):
            raise ConfigError(f"{_source(prov, path)}: {path}: expected a finite number (not NaN "
                              f"or inf), got {value!r}")
        if meta.get("positive") and v is not None and not v > 0:
            raise ConfigError(f"{_source(prov, path)}: {path}: expected a value > 0, got {v!r}")
        if v is not None and meta.get("choices") and v not in meta["choices"]:
            raise ConfigError(f"{_source(prov, path)}: {path}: expected one of "
                              f"{', '.join(map(str, meta['choices']))}, got {v!r}")
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            lo, hi = meta.get("lo"), meta.get("hi")
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                rng = f">= {lo}" if hi is None else (f"<= {hi}" if lo is None else f"in [{lo}, {hi}]")
                raise ConfigError(f"{_source(prov, path)}: {path}: expected a value {rng}, got {v!r}")
        kwargs[key] = v
    return cls(**kwargs)


def apply_event_calib(data: dict, prov: dict) -> None:
    """``event_camera.calib: FILE``: the ``event_camera`` section of FILE (a path relative to the
    working directory) fills the ``event_camera`` keys that no file or ``--set`` gave; those
    keys' errors then name FILE."""
    sec = data.get("event_camera")
    if not isinstance(sec, dict) or sec.get("calib") is None:
        return
    where = _source(prov, "event_camera.calib")
    if not isinstance(sec["calib"], str):
        raise ConfigError(f"{where}: event_camera.calib: expected a file name, got {sec['calib']!r}")
    path = Path(sec["calib"])
    if not path.is_file():
        raise ConfigError(f"{where}: event_camera.calib: no such file {path}")
    calib = _read_yaml(path)
    own = calib.get("event_camera")
    if not isinstance(own, dict) or set(calib) != {"event_camera"}:
        raise ConfigError(f"{path}: expected one section, event_camera (a rig calibration file), "
                          f"got {', '.join(map(str, calib)) or 'none'}")
    if own.get("calib") is not None:
        raise ConfigError(f"{path}: event_camera.calib: a calibration file may not name another")
    for k, v in own.items():
        if k not in sec:
            sec[k] = v
            prov[f"event_camera.{k}"] = str(path)


def _checked(cfg: Config, prov: dict) -> Config:
    """Checks across keys of a section (``EventCameraConfig.problems``), errors naming the file.
    ``event_camera.calib`` is consumed: the resolved config holds the file's values and
    ``calib: null``, so a run's config.yaml repeats it without the file."""
    for key, want in cfg.event_camera.problems():
        raise ConfigError(f"{_source(prov, key)}: {key}: expected {want}")
    if cfg.event_camera.calib is None:
        return cfg
    return dataclasses.replace(cfg, event_camera=dataclasses.replace(cfg.event_camera, calib=None))


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> Config:
    """Resolve a config file (or the defaults when ``path`` is None) plus ``--set`` overrides
    (then ``event_camera.calib``, :func:`apply_event_calib`)."""
    data, prov = load_raw(path) if path is not None else ({}, {})
    apply_overrides(data, prov, overrides or [])
    apply_event_calib(data, prov)
    return _checked(build(Config, data, prov), prov)


def config_from_dict(data: dict, source: str = "<dict>") -> Config:
    prov = {k: source for k in data}
    apply_event_calib(data, prov)
    return _checked(build(Config, data, prov), prov)


def to_dict(cfg: Any) -> dict:
    """The resolved config as plain data (``yaml.safe_dump``-able)."""
    return dataclasses.asdict(cfg)


def dump_yaml(cfg: Any) -> str:
    return yaml.safe_dump(to_dict(cfg), sort_keys=False)
