#!/usr/bin/env python3
"""A campaign's runs.csv read by polars (a reader we did not write) against what the controller
said of it: per law the count inside the tolerance and the joint error's median, 95th percentile
(linear, as the report's) and worst, recomputed from the file and compared with the console's
summary lines (`campaign: LAW: N runs, ...`) and report.html's share. The bounds are the
campaign file's [tolerance] (as DIR/campaign.json keeps it).

usage: check_campaign.py DIR CONSOLE_LOG
"""
import json, re, sys, tomllib
from pathlib import Path

import polars as pl


def main(directory, console):
    d = Path(directory)
    stored = json.loads((d / "campaign.json").read_text())
    bounds = tomllib.loads(stored["spec"]).get("tolerance", {})
    runs = pl.read_csv(d / "runs.csv")
    page = (d / "report.html").read_text()
    said = {m[0]: m for m in re.findall(r"campaign: ([\w-]+): (\d+) runs, (\d+) ran to the end, (\d+) inside the tolerance .*?max joint error \(mm\) median ([\d.]+), p95 ([\d.]+), worst ([\d.]+)", Path(console).read_text())}
    if not said:
        sys.exit(f"check_campaign: no summary lines in {console}")
    for law, group in runs.group_by("law", maintain_order=True):
        law = law[0]
        inside = group.filter(pl.col("completed") & pl.all_horizontal([pl.col(m) <= b for m, b in bounds.items()] or [pl.lit(True)]))
        errors = group["max_joint_error_m"] * 1e3
        mine = (str(group.height), str(int(group["completed"].sum())), str(inside.height), f"{errors.median():.2f}", f"{errors.quantile(0.95, 'linear'):.2f}", f"{errors.max():.2f}")
        if said[law][1:] != mine:
            sys.exit(f"check_campaign: {law}: the controller said {said[law][1:]}, polars reads {mine} from runs.csv")
        share = f"{law} {100 * inside.height / group.height:.1f} %"
        if share not in page:
            sys.exit(f"check_campaign: {law}: report.html has no '{share}'")
        print(f"check_campaign: {law}: {inside.height} of {group.height} inside, joint error median {mine[3]} mm, p95 {mine[4]}, worst {mine[5]}: as the controller said")


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
