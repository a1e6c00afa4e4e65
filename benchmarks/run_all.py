"""Every benchmark at its defaults, one after another: ``python -m benchmarks.run_all [--only a,b] [--skip a,b]``
(``make bench``).

Each runs in its own process (``python -m benchmarks.<name>``) so that one's imports, threads or failure do not
touch the next; its output streams through, and a table of exit codes and wall times ends the run. Exit code 1
when any benchmark missed its targets or failed. ``mplib_compare`` needs MPlib's own virtual environment
(see its docstring) and runs only where that exists or ``--only`` names it.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

from h2a_drake.paths import REPO_ROOT

#: In order: the cheap ones first.
BENCHMARKS = ("bench_priors", "bench_planning", "bench_compose", "bench_station", "bench_fit_tracks",
              "bench_grasp_prior", "bench_hang_prior", "bench_extract", "bench_grasps", "mplib_compare")
MPLIB_VENV = Path.home() / ".cache" / "h2a" / "mplib-venv" / "bin" / "python"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", default="", help="comma-separated benchmark names (default: all)")
    ap.add_argument("--skip", default="", help="comma-separated benchmark names to leave out")
    args = ap.parse_args(argv)
    only = [n for n in args.only.split(",") if n]
    skip = {n for n in args.skip.split(",") if n}
    unknown = [n for n in only + sorted(skip) if n not in BENCHMARKS]
    if unknown:
        print(f"error: unknown benchmark(s) {', '.join(unknown)} (have {', '.join(BENCHMARKS)})", file=sys.stderr)
        return 2
    names = [n for n in (only or BENCHMARKS) if n not in skip]
    if not only and "mplib_compare" in names and not MPLIB_VENV.exists():
        print(f"[run_all] mplib_compare left out: no MPlib environment at {MPLIB_VENV}", flush=True)
        names.remove("mplib_compare")
    rows = []
    for name in names:
        print(f"\n[run_all] === {name} ===", flush=True)
        t = time.perf_counter()
        rc = subprocess.call([sys.executable, "-m", f"benchmarks.{name}"], cwd=REPO_ROOT)
        rows.append((name, rc, time.perf_counter() - t))
    print("\n[run_all] benchmark            exit   wall")
    for name, rc, dt in rows:
        print(f"[run_all] {name:<20} {rc:>4} {dt:>7.1f} s")
    return 0 if all(rc == 0 for _, rc, _ in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
