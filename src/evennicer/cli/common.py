"""Options shared by subcommands: ``--set``, ``--device``, ``--quiet``, ``--json``."""

from __future__ import annotations

import argparse
import json
import math
import sys

from ..config import Config, load_config


def add_config_args(p: argparse.ArgumentParser, config_positional: bool = False) -> None:
    if config_positional:
        p.add_argument("config", help="YAML config file, or the name of a bundled config")
    else:
        p.add_argument("--config", default=None, help="YAML config file, or a bundled config name")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set tracking.iters=20 (repeatable)")


def add_output_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true", help="no progress bars or chatter")
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout")


def load(args: argparse.Namespace, path: str | None = None) -> Config:
    return load_config(path if path is not None else getattr(args, "config", None), args.overrides)


def emit(args: argparse.Namespace, result: dict, text: str | None = None) -> None:
    """Print ``result`` as JSON with --json, else ``text`` unless --quiet."""
    if getattr(args, "json", False):
        json.dump(result, sys.stdout, indent=2, default=str)
        sys.stdout.write("\n")
    elif text and not getattr(args, "quiet", False):
        print(text)


def _number(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number (not NaN or inf), got {text!r}")
    return v


def finite_float(text: str) -> float:
    """argparse type: a finite float (NaN and inf are refused)."""
    return _number(text)


def positive_float(text: str) -> float:
    """argparse type: a finite float > 0 (learning rates, timeouts)."""
    v = _number(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v


def nonnegative_float(text: str) -> float:
    """argparse type: a finite float >= 0."""
    v = _number(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v
