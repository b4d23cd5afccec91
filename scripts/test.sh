#!/usr/bin/env bash
# The project's test command (README, "The two commands"; .ci/run calls exactly this). Everything is
# compiled once: one `cargo test --workspace` build whose binaries every later phase uses (a `-p`
# selection would unify features differently and compile the workspace again).
#  0. first, in a second: the code's shape (no file over 600 lines, no function over 150, no
#     import circle: scripts/code-shape.sh)
#  1. cargo build of every test binary, and beside it what later phases install (Debian's tshark,
#     chromium, qemu and kernel, the python venv from PyPI: scripts/provision.sh); then cargo
#     test --workspace (the SocketCAN and python tests are #[ignore] there: they need a CAN
#     kernel or a python peer, and are run explicitly below, never silently skipped)
#  2. frames both ways with a real python-can peer, the controller against python-canopen
#     LocalNode drives, python-canopen's LSS master commissioning our drives; recordings read by
#     the field's own readers (scripts/recordings-check.sh: MCAP by the Python mcap reader against
#     the CSV trace, pcap by tshark against the bus log); the live view watched by Foxglove's
#     TypeScript client, MCAP read by its reader (scripts/live-check.sh); commissioning a rig by LSS with the
#     binaries (scripts/commission-demo.sh, scripts/commission-repeat.sh); a real-time run's host
#     check and the drives' stamp lag (scripts/preflight-check.sh)
#  3. telemetry relayed over Zenoh between two network namespaces (scripts/remote-tests.sh), and
#     the parameter sweep as HyperQueue tasks against the sweep run at once
#  4. the benchmark scripts, shortened (they run, and fail if a lockstep trace differs from the sim)
#  5. SocketCAN on vcan0 and two emulated SJA1000s for real, in a guest kernel (scripts/vcan-tests.sh)
# Each phase's wall time is printed as it ends and in a table at the end.
set -euo pipefail
cd "$(dirname "$0")/.."

phases=()
t_all=$(date +%s)
t_phase=$t_all
phase_name=
phase() { # ends the running phase (prints its time) and starts the next one, named $1
  local now; now=$(date +%s)
  if [ -n "$phase_name" ]; then
    phases+=("$(printf '%6ds  %s' $((now - t_phase)) "$phase_name")")
    echo "== ($((now - t_phase)) s) done: $phase_name"
  fi
  t_phase=$now; phase_name=$1
  [ -n "$phase_name" ] && echo "== $phase_name"
  return 0
}

phase "the code's shape: file and function lengths, import circles (scripts/code-shape.sh)"
scripts/code-shape.sh

phase "build: every test binary of the workspace (cargo test --no-run); beside it, the Debian packages and the python venv (scripts/provision.sh)"
mkdir -p target
venv=target/pyvenv
# The installs wait on the network and the disk, the build on the CPUs: side by side. Its log is
# printed when it is waited for, after the build.
scripts/provision.sh "$venv" > target/provision.log 2>&1 &
provision=$!
cargo test --workspace --locked --no-run --message-format=json-render-diagnostics > target/test-build.json
# The binaries the integration tests ran are the scripts' too (the test profile is optimised).
export HIL_BIN_DIR="$(pwd)/target/debug"
export HIL_TEST_BUILD_JSON="$(pwd)/target/test-build.json"

# The tests run on a quiet machine: the installs end first.
phase "the Debian packages, the python venv from PyPI (python-can, canopen, hyperqueue, mcap, polars) and the node packages from npm: waiting for scripts/provision.sh"
provision_status=0
wait "$provision" || provision_status=$?
cat target/provision.log
[ "$provision_status" = 0 ] || { echo "provision.sh failed (exit $provision_status)"; exit 1; }

phase "cargo test (workspace)"
# Fault tests that repeat an attempt (only on measured host-stall evidence) log it here.
export HIL_RETRY_LOG="$(pwd)/target/test-retries.log"
: > "$HIL_RETRY_LOG"
cargo test --workspace --locked 2>&1
if [ -s "$HIL_RETRY_LOG" ]; then
  echo "== repeated test attempts (host-stall evidence)"
  cat "$HIL_RETRY_LOG"
  unjudged=$(grep -c '^NOT JUDGED' "$HIL_RETRY_LOG" || true)
  if [ "$unjudged" -gt 0 ]; then
    echo "== $unjudged real-time test(s) NOT JUDGED: the host disturbed every attempt (their behaviour is judged on the modelled bus in virtual time):$(grep '^NOT JUDGED' "$HIL_RETRY_LOG" | cut -d: -f2 | tr '\n' ' ')"
  fi
else
  echo "== no test attempt was repeated"
fi

phase "python-can peer, and python-canopen LocalNode drives (an independent CANopen stack), on the UDP multicast bus"
# The integration tests are one binary per package (`hil`: tests/tests/hil/, `transports`:
# bridge/tests/transports/), a module per file: the filters pick the python modules' tests.
HIL_PYTHON="$(pwd)/$venv/bin/python" cargo test --workspace --locked --test transports --test hil -- --ignored --nocapture python_can:: python_canopen:: 2>&1

phase "recordings read by the field's tools: MCAP (Python mcap reader), pcap (tshark's CANopen dissector)"
scripts/recordings-check.sh "$venv/bin/python"

phase "the live view (--live) watched by Foxglove's own client, recordings read by its reader (scripts/live-check.sh)"
scripts/live-check.sh "$venv/bin/python"

phase "commissioning a rig by LSS with the binaries: commission, again (nothing to do), check, a lockstep run"
scripts/commission-demo.sh
# LSS at a real bus's timing: each drive answers after its own delay, up to 5 ms apart (CI: three
# rounds; scripts/commission-repeat.sh 20 5 is the full check)
scripts/commission-repeat.sh 3 5

phase "a real-time run with the binaries: the host check before it, in its summary, and the drives' stamp lag"
scripts/preflight-check.sh

phase "telemetry between hosts over Zenoh (two network namespaces)"
scripts/remote-tests.sh

phase "the parameter sweep as HyperQueue tasks (one per grid point, then a merge) = the sweep at once"
grid=(--laws ftsm,ftsm-dc --delays 0,1 --mass-scales 0.8,1 --duration 1.5)
rm -rf target/sweep-hq
"$venv/bin/python" scripts/sweep-hq.py --workdir target/sweep-hq --controller "$HIL_BIN_DIR/controller" -- "${grid[@]}" > target/sweep-hq.log 2>&1 || { cat target/sweep-hq.log; exit 1; }
"$HIL_BIN_DIR"/controller sweep "${grid[@]}" --csv target/sweep-direct.csv > /dev/null
cmp target/sweep-hq/sweep.csv target/sweep-direct.csv && echo "sweep-hq: $(($(wc -l < target/sweep-direct.csv) - 1)) rows, equal to the one-process sweep"

phase "a 200-run campaign as HyperQueue tasks on two workers (chunks of 25 runs, then a merge) = the campaign on all cores, also with a worker lost mid-campaign; its report.html in chromium"
rm -rf target/campaign-hq target/campaign-direct
campaign=(--spec protocol/campaigns/timing.toml --runs 200 --duration 1.2)
"$HIL_BIN_DIR"/controller campaign "${campaign[@]}" --out target/campaign-hq --engine hyperqueue --hq-workers 2 --hq-chunk 25 --python "$venv/bin/python" > target/campaign-hq.log 2>&1 || { cat target/campaign-hq.log; exit 1; }
"$HIL_BIN_DIR"/controller campaign "${campaign[@]}" --out target/campaign-direct 2> /dev/null > target/campaign-direct.log
# What the controller said of it against runs.csv read by polars.
"$venv/bin/python" scripts/check_campaign.py target/campaign-direct target/campaign-direct.log
cmp target/campaign-hq/runs.csv target/campaign-direct/runs.csv && echo "campaign-hq: $(($(wc -l < target/campaign-direct/runs.csv) - 1)) rows on two HyperQueue workers, equal to the campaign on all cores"
# Again with a worker lost mid-campaign (its connection to the server cut once two chunks are
# done): the server reruns its task on the other; the script fails unless a chunk started twice.
rm -rf target/campaign-lost
"$venv/bin/python" scripts/campaign-hq.py --workers 2 --chunk 25 --lose-worker-after 2 --out target/campaign-lost --controller "$HIL_BIN_DIR/controller" -- "${campaign[@]}" > target/campaign-lost.log 2>&1 || { cat target/campaign-lost.log; exit 1; }
grep '^campaign-hq: after' target/campaign-lost.log
cmp target/campaign-lost/runs.csv target/campaign-direct/runs.csv && echo "campaign-hq: a worker lost mid-campaign, the rows still complete and equal to the campaign on all cores"
# Its report.html in headless chromium: the shares in view, a table row per law, no request leaving it.
campaign_check='(() => { const v = document.getElementById("verdict"); const r = v.getBoundingClientRect(); if (!(r.width > 0 && r.bottom <= innerHeight)) return "the shares are not in view";
  const rows = document.querySelectorAll("#inside tbody tr").length; if (rows !== 4) return rows + " rows in #inside";
  if (!document.querySelector("figure svg")) return "no plot"; return "ok"; })()'
timeout -k 5 120 "$venv/bin/python" scripts/check_page.py target/campaign-direct/report.html target/campaign-page --expect "Inside the tolerance" --expect "controller sim --campaign" --check "$campaign_check" < /dev/null

phase "the benchmark scripts the docs show, shortened (they run and check themselves; their figures are judged in docs/, not here)"
scripts/campaign-bench.sh --runs 20 --duration 1.2
scripts/lockstep-bench.sh --runs 1 --plant-step 1e-4
scripts/actuator-bench.sh --runs 1

phase "SocketCAN on vcan0 and two SJA1000s (guest kernel)"
scripts/vcan-tests.sh

phase ""
echo "== phase times (wall)"
printf '%s\n' "${phases[@]}"
printf '%6ds  all\n' $(($(date +%s) - t_all))
