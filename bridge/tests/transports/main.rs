//! The transports' tests against real peers and kernels: one test binary, a module per subject
//! (`cargo test -p bridge --test transports socketcan_vcan::`). All are `#[ignore]` in the plain
//! cargo run (they need python-can or a CAN kernel): scripts/test.sh runs `python_can::`,
//! scripts/vcan-tests.sh the SocketCAN ones in a guest kernel.

mod python_can;
mod socketcan_sja1000;
mod socketcan_vcan;
