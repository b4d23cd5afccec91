//! Frames both ways with a real python-can peer on the UDP multicast bus (python-can's defaults).
//!
//! Needs python-can: `scripts/test.sh` makes a venv and runs this with `--ignored`, passing its
//! interpreter in HIL_PYTHON. Without HIL_PYTHON the test fails loudly rather than pass.

use std::process::Command;
use std::time::{Duration, Instant};

use bridge::frame::Frame;
use bridge::transport::{BusSpec, Transport};

#[test]
#[ignore = "needs python-can: run by scripts/test.sh with HIL_PYTHON set"]
fn frames_cross_both_ways_with_python_can() {
    let python = std::env::var("HIL_PYTHON").expect("HIL_PYTHON must name a python with python-can (scripts/test.sh sets it)");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../scripts/python_can_peer.py");
    let mut bus = BusSpec::parse("udp").unwrap().open().unwrap();
    let mut peer = Command::new(python).arg(script).spawn().expect("start the python-can peer");

    let wait_for = |bus: &mut Box<dyn Transport + Send>, id: u32, what: &str| -> Frame {
        let deadline = Instant::now() + Duration::from_secs(20);
        while Instant::now() < deadline {
            if let Some(rx) = bus.recv(Duration::from_millis(100)).unwrap() {
                if rx.frame.id == id {
                    return rx.frame;
                }
            }
        }
        panic!("no {what} (id {id:#x}) from the python-can peer within 20 s");
    };
    let hello = wait_for(&mut bus, 0x123, "classic frame");
    assert_eq!(hello.data(), &[0xDE, 0xAD, 0xBE, 0xEF]);
    assert!(!hello.extended && !hello.fd);
    let hello_fd = wait_for(&mut bus, 0x124, "CAN FD frame");
    assert!(hello_fd.fd && hello_fd.bitrate_switch);
    assert_eq!(hello_fd.data(), &(0u8..12).collect::<Vec<_>>()[..]);

    bus.send(&Frame::parse_candump("321#0102030405").unwrap()).unwrap();
    let reply = wait_for(&mut bus, 0x322, "reply to a classic frame");
    assert_eq!(reply.data(), &[5, 4, 3, 2, 1]);
    bus.send(&Frame::parse_candump("1ABCDEF0#CAFE").unwrap()).unwrap();
    let reply = wait_for(&mut bus, 0x1ABCDEF1, "reply to an extended frame");
    assert!(reply.extended);
    assert_eq!(reply.data(), &[0xFE, 0xCA]);
    assert!(peer.wait().unwrap().success(), "the python-can peer saw both of our frames");
}
