"""What a second local worker buys a sweep: the same spec with 1 and with N workers, in one run.

Runs a grid (by default the lab, oql, 4 values of gamma x 4 of explore.delta x --seeds seeds,
the paper's full protocol) into a fresh results table once with one worker (this process) and
once with ``--jobs`` worker processes, then prints runs per second for each, their ratio, and
whether the two tables hold the same rows (everything but the wall time). The machine's load
slows both alike, which is why only the ratio is reported as the figure.

    python bench/sweep_speed.py [--seeds 10] [--jobs 2] [--spec SPEC.toml]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from maggie_hw.sweep.backends import LocalBackend
from maggie_hw.sweep.execute import run_grid
from maggie_hw.sweep.spec import load_spec
from maggie_hw.sweep.table import ResultsTable, read_table

GRID = """\
[sweep]
name = "sweep-speed"
scenarios = ["lab"]
policies = ["oql"]
seeds = {seeds}

[grid.personality]
gamma = [0.6, 0.7, 0.8, 0.9]
explore.delta = [2.0, 5.0, 10.0, 20.0]
"""


def timed(spec_path: Path, out: Path, jobs: int) -> tuple[float, list[dict]]:
    spec = load_spec(spec_path)
    with ResultsTable(out, spec.keys) as table, LocalBackend(jobs) as backend:
        start = time.perf_counter()
        tasks = run_grid(spec, table, backend)
        wall = time.perf_counter() - start
    rows = sorted(({k: v for k, v in r.items() if k != "wall_s"} for r in read_table(out).rows),
                  key=lambda r: (r["run_id"], r["phase"]))
    return len(tasks) / wall, rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=10, help="seeds per grid point (default: 10)")
    ap.add_argument("--jobs", type=int, default=2, help="workers of the parallel run (default: 2)")
    ap.add_argument("--spec", type=Path, help="a spec of your own instead of the default grid")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        spec_path = args.spec
        if spec_path is None:
            spec_path = Path(tmp) / "grid.toml"
            spec_path.write_text(GRID.format(seeds=args.seeds))
        runs = len(load_spec(spec_path).tasks())
        print(f"{runs} runs of {spec_path.name}, once with 1 worker and once with {args.jobs}",
              file=sys.stderr)
        serial, serial_rows = timed(spec_path, Path(tmp) / "serial.csv", 1)
        parallel, parallel_rows = timed(spec_path, Path(tmp) / "parallel.csv", args.jobs)
    same = serial_rows == parallel_rows
    print(f"| workers | runs / s |\n|---|---|\n| 1 | {serial:.1f} |\n| {args.jobs} | {parallel:.1f} |")
    print(f"ratio {parallel / serial:.2f} ({args.jobs} workers against 1); "
          f"rows identical: {'yes' if same else 'NO'} ({len(serial_rows)} rows)")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
