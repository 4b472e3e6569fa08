"""Time `evennicer demo` end to end and print its table, the wall time and the machine load.

    python benchmarks/demo.py [--tiny] [--out DIR] [--cache DIR] [--set KEY=VALUE ...]

A fresh --cache measures scene generation and event simulation too (the default is a new
temporary folder, so nothing cached is reused)."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--tiny", action="store_true")
    ap.add_argument("--out", default=None)
    ap.add_argument("--cache", default=None)
    ap.add_argument("--set", action="append", default=[], help="passed to evennicer demo --set")
    a = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="evennicer-demo-bench-")
    out = a.out or os.path.join(tmp, "demo")
    cache = a.cache or os.path.join(tmp, "cache")
    cmd = [sys.executable, "-m", "evennicer", "demo", "--out", out, "--cache", cache, "--json", "--force"]
    if a.tiny:
        cmd.append("--tiny")
    for kv in a.set:
        cmd += ["--set", kv]
    print(f"load average before: {os.getloadavg()}")
    t0 = time.time()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.time() - t0
    if r.returncode != 0:
        print(r.stderr.strip(), file=sys.stderr)
        return r.returncode
    res = json.loads(r.stdout)
    with open(res["table"]) as fh:
        print(fh.read().strip())
    print(f"demo wall time: {wall:.0f} s (demo's own total {res['seconds_total']:.0f} s); "
          f"load average after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
