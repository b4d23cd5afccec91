#!/usr/bin/env bash
# The 6 s paper scenario on the modelled bus (whole protocol stack, virtual time) beside the
# offline simulation without a bus: criterion's mean wall time of each, and their ratio.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo bench -p controller-cli --bench modelled_bus -- --noplot "$@"
python3 - <<'PY'
import json, glob, os
base = "target/criterion/paper_scenario_6s_ftsm"
means = {}
for d in sorted(glob.glob(base + "/*/new/estimates.json")):
    name = d.split("/")[-3]
    means[name] = json.load(open(d))["mean"]["point_estimate"] / 1e9
sim = means.get("sim_without_bus")
for name, s in means.items():
    ratio = f"{s / sim:.2f}x the simulation without a bus" if sim else ""
    print(f"{name:<42} {s:6.3f} s  {ratio}")
PY
