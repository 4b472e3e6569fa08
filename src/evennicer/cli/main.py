"""``evennicer`` entry point. Each subcommand lives in its own module under ``evennicer.cli``
with ``configure(parser)`` and ``main(args) -> int``; only the chosen one is imported."""

from __future__ import annotations

import argparse
import importlib
import sys

from .. import __version__
from ..errors import EvennicerError

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "info": ("info", "show versions, the compute device and whether CUDA is usable"),
    "synth": ("synth", "generate a procedural Replica-like scene with ground truth"),
    "events": ("events", "simulate the events of a sequence (ESIM) and store them beside it, or "
                         "convert a recording (ROS bag, AEDAT4) into a dataset folder"),
    "train-eventnet": ("train_eventnet", "train the Event-Net U-Net on simulated events"),
    "pretrain-decoders": ("pretrain_decoders", "pretrain the middle/fine geometry decoders"),
    "run": ("run", "run NICE-SLAM / EvenNICER-SLAM on a dataset, writing a run directory"),
    "eval": ("eval", "evaluate a run directory (ATE, mesh metrics, depth L1, PSNR)"),
    "view": ("view", "replay a run directory into the rerun viewer (or a .rrd recording)"),
    "bench": ("bench", "run a benchmark suite (scenes x methods x tau x seeds)"),
    "demo": ("demo", "the end-to-end demo: synthetic scene, events, three runs, one table"),
}


def _top_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="evennicer",
        description="Event-aided dense neural RGB-D SLAM (EvenNICER-SLAM).",
        epilog="commands:\n" + "\n".join(f"  {n:<18} {h}" for n, (_, h) in COMMANDS.items())
        + "\n\n'evennicer COMMAND --help' shows a command's options.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"evennicer {__version__}")
    p.add_argument("command", nargs="?", help="one of the commands below")
    return p


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser(name: str) -> tuple[argparse.ArgumentParser, object]:
    module_name, help_text = COMMANDS[name]
    mod = importlib.import_module(f"evennicer.cli.{module_name}")
    p = _Parser(prog=f"evennicer {name}", description=help_text,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    mod.configure(p)
    return p, mod


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "--version") or argv[0] not in COMMANDS:
        top = _top_parser()
        if argv and argv[0] not in ("-h", "--help", "--version") and not argv[0].startswith("-"):
            print(f"evennicer: error: unknown command {argv[0]!r} (one of: {', '.join(COMMANDS)})",
                  file=sys.stderr)
            return 2
        top.parse_args(argv[:1] or ["--help"])
        return 0
    parser, mod = build_parser(argv[0])
    args = parser.parse_args(argv[1:])
    try:
        return int(mod.main(args) or 0)
    except EvennicerError as e:
        print(f"evennicer {argv[0]}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # an output (or input) path the system refuses: one line, no traceback
        if getattr(e, "filename", None) is None:
            raise
        from ..runs import os_error_message

        print(f"evennicer {argv[0]}: error: {os_error_message(e.filename, e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("evennicer: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
