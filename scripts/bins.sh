# Sourced by the scripts that run the project's binaries: sets $bin to their folder.
# HIL_BIN_DIR when set (scripts/test.sh points it at the binaries its one test build made, so CI
# compiles the workspace once); else one release build of every binary of the workspace, the same
# selection in every script, so no script's build invalidates another's.
if [ -n "${HIL_BIN_DIR:-}" ]; then
  bin=$HIL_BIN_DIR
  for b in controller plant-emulator hil-bridge; do
    [ -x "$bin/$b" ] || { echo "$(basename "$0"): HIL_BIN_DIR=$bin has no $b" >&2; exit 1; }
  done
else
  cargo build --release --locked -q --workspace --bins
  bin=target/release
fi
