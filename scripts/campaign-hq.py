#!/usr/bin/env python3
"""`controller campaign` spread over machines with HyperQueue: one task per chunk of runs, each
writing its rows, then one merge task that depends on them all.

    scripts/campaign-hq.py [--server-dir DIR] [--workers N] [--chunk RUNS] [--controller PATH]
                           --out DIR -- CAMPAIGN-FLAGS

CAMPAIGN-FLAGS are `controller campaign`'s (--spec FILE, --runs, --seed, --duration). Task K runs
`controller campaign FLAGS --out DIR --chunk FIRST:RUNS` (rows to DIR/rows/FIRST.csv); the merge
task runs `controller campaign FLAGS --out DIR --merge`: every run exactly once (a rerun task's
equal rows dropped, a gap or a differing duplicate refused), DIR/runs.csv the one-process
campaign's file to the byte (scripts/test.sh compares them).

Without --server-dir a HyperQueue server and --workers local workers (one core each by default,
so the chunks spread) start in this process (HyperQueue's Python API from PyPI, `pip install
hyperqueue`, carries the engine). With --server-dir the job goes to a running server (`hq server
start`, workers on other machines with `hq worker start`): then DIR and the controller binary
must be at the same path on every worker (a shared file system).

--lose-worker-after K (local workers only): once K chunks have written their rows, one worker's
connection to the server is cut (`ss -K`, as a node that dies or drops off the network: the
PyPI package runs its workers inside this process, so none can be killed alone). The server
reruns that worker's task elsewhere; each task logs its starts in DIR/rows/FIRST.starts, and the
script fails unless some chunk started twice (the loss did happen mid-task) and the merge still
gives every run once.
"""
import argparse
import json
import shlex
import subprocess
import sys
import threading
import time
from pathlib import Path

from hyperqueue import Job

from hq_run import run_job


def lose_a_worker(server_dir, rows, after, said):
    """Waits for `after` chunks' rows, then cuts the first worker connection to the server."""
    while len(list(rows.glob("*.csv"))) < after:
        time.sleep(0.01)
    access = json.loads(next(Path(server_dir).glob("*/access.json")).read_text())
    port = access["worker"]["port"]
    listing = subprocess.run(["ss", "-tnH", "state", "established", f"( dport = :{port} )"], capture_output=True, text=True, check=True).stdout.split()
    locals_ = [w for w in listing if w.count(":") == 1 and not w.endswith(f":{port}")]
    if not locals_:
        said.append(f"no worker connection to port {port} found")
        return
    sport = locals_[0].rsplit(":", 1)[1]
    cut = subprocess.run(["ss", "-K", "state", "established", f"( sport = :{sport} and dport = :{port} )"], capture_output=True, text=True)
    said.append(f"after {after} chunks, cut the worker connection from port {sport} to the server's {port} ({len(locals_)} workers connected; ss -K exit {cut.returncode})")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--server-dir", help="a running HyperQueue server's directory (default: start one here)")
    ap.add_argument("--workers", type=int, default=2, help="local workers (without --server-dir)")
    ap.add_argument("--cores", type=int, default=1, help="each local worker's cores")
    ap.add_argument("--chunk", type=int, default=25, help="runs per task")
    ap.add_argument("--controller", default="target/release/controller")
    ap.add_argument("--out", required=True, help="rows/, runs.csv and campaign.json go here")
    ap.add_argument("--lose-worker-after", type=int, metavar="K", help="cut one local worker's connection once K chunks are done")
    ap.add_argument("flags", nargs=argparse.REMAINDER, help="-- then controller campaign's flags")
    a = ap.parse_args()
    flags = [f for f in a.flags if f != "--"] if a.flags[:1] == ["--"] else a.flags
    controller = str(Path(a.controller).resolve())
    out = Path(a.out).resolve()
    (out / "rows").mkdir(parents=True, exist_ok=True)
    for old in [*(out / "rows").glob("*.csv"), *(out / "rows").glob("*.starts")]:
        old.unlink()
    # The campaign's runs as the controller reads them (the file's, or --runs): a one-run chunk
    # writes campaign.json, which says.
    subprocess.run([controller, "campaign", *flags, "--out", str(out), "--chunk", "0:1"], check=True, capture_output=True)
    runs = json.loads((out / "campaign.json").read_text())["runs"]
    (out / "rows" / "0.csv").unlink()
    firsts = list(range(0, runs, a.chunk))
    job = Job()

    def chunk_task(f):
        command = [controller, "campaign", *flags, "--out", str(out), "--chunk", f"{f}:{a.chunk}"]
        if a.lose_worker_after is not None:
            command = ["sh", "-c", f"echo started >> {shlex.quote(str(out / 'rows' / f'{f}.starts'))} && exec {shlex.join(command)}"]
        return command

    tasks = [job.program(chunk_task(f), name=f"runs {f}..{min(f + a.chunk, runs) - 1}",
                         stdout=str(out / "rows" / f"{f}.out"), stderr=str(out / "rows" / f"{f}.err")) for f in firsts]
    job.program([controller, "campaign", *flags, "--out", str(out), "--merge"], deps=tasks, name="merge",
                stdout=str(out / "merge.out"), stderr=str(out / "merge.err"))

    print(f"campaign-hq: {runs} runs as {len(firsts)} tasks of {a.chunk} runs and one merge task", file=sys.stderr)
    said = []
    if a.lose_worker_after is not None:
        if a.server_dir or a.workers < 2:
            sys.exit("campaign-hq: --lose-worker-after needs two or more local workers (no --server-dir)")
        threading.Thread(target=lose_a_worker, args=(out / "hq-server", out / "rows", a.lose_worker_after, said), daemon=True).start()
    run_job(job, a.server_dir, out / "hq-server", workers=a.workers, cores=a.cores)
    print((out / "merge.out").read_text(), end="")
    if a.lose_worker_after is not None:
        twice = [f for f in firsts if len((out / "rows" / f"{f}.starts").read_text().split()) > 1]
        print(f"campaign-hq: {said[0] if said else 'no worker lost'}; chunks started twice: {twice or 'none'}", file=sys.stderr)
        if not twice:
            sys.exit("campaign-hq: no chunk was rerun: the lost worker was running none (nothing tested)")


if __name__ == "__main__":
    main()
