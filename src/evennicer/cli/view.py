"""``evennicer view RUN_DIR [--save FILE.rrd] [--web] [--frames A:B]``: replay a run directory
(finished, lost or still running) into the rerun viewer (:mod:`evennicer.eval.viewer`)."""

from __future__ import annotations

import argparse
import signal
import time

from .common import add_output_args, emit


def _frames(spec: str):
    from ..eval.viewer import parse_frame_range

    try:
        return parse_frame_range(spec)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_sink_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--save", default=None, metavar="FILE.rrd",
                   help="write a recording to FILE.rrd without any display (open it with `rerun FILE.rrd`)")
    g.add_argument("--web", action="store_true", help="serve the web viewer (prints its address)")
    p.add_argument("--web-port", type=int, default=None, help="web viewer port (default 9090)")
    p.add_argument("--grpc-port", type=int, default=None,
                   help="port of the data server the web viewer reads (default 9876)")


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", help="run directory written by `evennicer run`")
    add_sink_args(p)
    p.add_argument("--frames", type=_frames, default=(None, None), metavar="A:B",
                   help="only frames A <= f < B (either side may be left out, e.g. 10:)")
    p.add_argument("--no-maps", action="store_true",
                   help="skip the checkpoints' renders and meshes (they need the dataset and time)")
    add_output_args(p)


def main(args: argparse.Namespace) -> int:
    from ..eval.viewer import Sink, close_recording, import_rerun, replay

    import_rerun()  # the install hint before any work
    say = (lambda s: None) if (args.quiet or args.json) else (lambda s: print(s, flush=True))
    sink = Sink(save=args.save, web=args.web, web_port=args.web_port, grpc_port=args.grpc_port)
    res = replay(args.run_dir, sink, frames=args.frames, maps=not args.no_maps, say=say)
    rec = res.pop("rec")
    where = args.save or ("the web viewer" if args.web else "the rerun viewer")
    text = (("still running: up to its last checkpoint, " if res["status"] == "running" else "")
            + f"{res['frames']} frames, {res['checkpoints']} checkpoint render(s)"
            + (", final mesh" if res["final_mesh"] else "")
            + (f", lost at frame {res['lost_at']}" if res["lost_at"] is not None else "")
            + f" -> {where}" + "".join(f"\nnote: {n}" for n in res["notes"]))
    emit(args, res, text)
    if args.web:
        # "Ctrl-C stops" must hold even when the parent ignored or blocked SIGINT (both are
        # inherited, e.g. by a background job of a non-interactive shell)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        say("serving; Ctrl-C stops")
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            return 0  # the served recording lives in this process: no viewer to flush it to
    close_recording(rec)
    return 0
