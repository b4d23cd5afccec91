#!/usr/bin/env python3
"""`controller sweep` spread over machines with HyperQueue: one task per grid point, each
writing its CSV row, then one merge task that depends on them all.

    scripts/sweep-hq.py [--server-dir DIR] [--workdir DIR] [--controller PATH] -- SWEEP-FLAGS

SWEEP-FLAGS are `controller sweep`'s grid flags (--laws, --delays, --mass-scales, --duration,
--rig, --gains). The grid is numbered by `controller sweep --list`; task K runs
`controller sweep FLAGS --point K --csv rows/K.csv`; the merge task runs
`controller sweep --merge rows/0.csv ... --csv sweep.csv --plot .` (the one-process sweep's CSV to
the byte: `a_sweep_run_point_by_point_and_merged_equals_the_sweep_run_at_once`).

Without --server-dir a HyperQueue server and one worker on all local cores start in this process
(HyperQueue's Python API from PyPI, `pip install hyperqueue`, carries the engine). With
--server-dir the job goes to a running server (`hq server start`, workers on other machines with
`hq worker start`, by hand or from Slurm/PBS with `hq alloc`): then the work directory and the
controller binary must be at the same path on every worker (a shared file system).
"""
import argparse
import os
import subprocess
import sys
from pathlib import Path

from hyperqueue import Job

from hq_run import run_job


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--server-dir", help="a running HyperQueue server's directory (default: start one here)")
    ap.add_argument("--workdir", default="out/sweep-hq", help="rows/, sweep.csv, sweep.svg|png go here")
    ap.add_argument("--controller", default="target/release/controller")
    ap.add_argument("--cores", type=int, default=None, help="the local worker's cores (default: all)")
    ap.add_argument("grid", nargs=argparse.REMAINDER, help="-- then controller sweep's grid flags")
    a = ap.parse_args()
    grid = [g for g in a.grid if g != "--"] if a.grid[:1] == ["--"] else a.grid
    controller = str(Path(a.controller).resolve())
    work = Path(a.workdir).resolve()
    (work / "rows").mkdir(parents=True, exist_ok=True)

    listed = subprocess.run([controller, "sweep", *grid, "--list"], check=True, capture_output=True, text=True).stdout.splitlines()
    n = len(listed)
    rows = [str(work / "rows" / f"{k}.csv") for k in range(n)]
    job = Job()
    tasks = [job.program([controller, "sweep", *grid, "--point", str(k), "--csv", rows[k]], name=f"point {listed[k]}",
                         stdout=str(work / "rows" / f"{k}.out"), stderr=str(work / "rows" / f"{k}.err")) for k in range(n)]
    job.program([controller, "sweep", "--merge", *rows, "--csv", str(work / "sweep.csv"), "--plot", str(work)], deps=tasks, name="merge",
                stdout=str(work / "merge.out"), stderr=str(work / "merge.err"))

    print(f"sweep-hq: {n} grid points as {n} tasks and one merge task", file=sys.stderr)
    run_job(job, a.server_dir, work / "hq-server", workers=1, cores=a.cores or os.cpu_count())
    print((work / "merge.out").read_text(), end="")
    print(f"sweep-hq: {work / 'sweep.csv'}, {work / 'sweep.svg'}", file=sys.stderr)


if __name__ == "__main__":
    main()
