//! SocketCAN on real CAN controller drivers, not vcan: two SJA1000 controllers (QEMU's Kvaser PCI
//! cards on one QEMU CAN bus, Linux's `kvaser_pci` + `sja1000` drivers) as can0 and can1 at
//! 1 Mbit/s. Unlike vcan such an interface has a bitrate, classic frames only, a receive FIFO
//! that overflows and a transmit queue (qlen 10). These tests are ignored on the host and run
//! with `--ignored` inside a guest kernel by scripts/vcan-tests.sh.
//!
//! QEMU's CAN bus does not model acknowledgement or bit errors (a lone controller's frames
//! "succeed", its error counters stay 0), so error passive and bus-off cannot be provoked here;
//! the controller's reaction to the error frames SocketCAN delivers for them is tested with
//! injected frames (tests/tests/hil/faults.rs).

use std::time::{Duration, Instant};

use bridge::frame::Frame;
use bridge::transport::{BusSpec, Transport, TransportError};

fn open(interface: &str) -> Box<dyn Transport + Send> {
    BusSpec::parse(&format!("socketcan:{interface}")).unwrap().open().unwrap_or_else(|e| panic!("{interface} must be up (scripts/vcan-tests.sh brings it up): {e}"))
}

fn driver_of(interface: &str) -> String {
    std::fs::read_link(format!("/sys/class/net/{interface}/device/driver")).map(|p| p.display().to_string()).unwrap_or_else(|e| format!("no driver ({e})"))
}

#[test]
#[ignore = "needs can0 and can1 (emulated SJA1000s): run by scripts/vcan-tests.sh in a guest kernel"]
fn can0_and_can1_are_real_controllers_and_frames_cross_both_ways() {
    for interface in ["can0", "can1"] {
        let driver = driver_of(interface);
        assert!(driver.ends_with("kvaser_pci"), "{interface}: driver {driver}, not an SJA1000 on a Kvaser PCI card");
    }
    let mut ends = [open("can0"), open("can1")];
    for (from, text) in [(0, "181#0011223344556677"), (1, "12345678#CAFE"), (0, "701#R")] {
        let f = Frame::parse_candump(text).unwrap();
        ends[from].send(&f).unwrap();
        let rx = ends[1 - from].recv(Duration::from_secs(2)).unwrap().unwrap_or_else(|| panic!("{text} did not arrive"));
        assert_eq!(rx.frame, f, "{text}");
    }
    let a = &mut ends[0];
    // An SJA1000 is a classic controller: a CAN FD frame is refused with an error naming the bus.
    let e = a.send(&Frame::parse_candump("124##1000102030405060708090A0B").unwrap()).unwrap_err().to_string();
    assert!(e.contains("socketcan:can0") && e.contains("send"), "{e}");
}

/// One control cycle's traffic at a time (13 frames as one burst: SYNC, six commands, six
/// answers), 300 frames in all: every frame arrives, intact and in order, through two real
/// drivers. QEMU completes each transmission at once (no bit timing), so the sender's queue does
/// not fill here; its ENOBUFS waits are printed (0 so far). Not asserted, because it is the
/// receiving socket's and not the drivers' behaviour: 300 frames sent as one burst to a socket
/// not read meanwhile leave 278–279 in it (its default receive buffer; the interface counted
/// all 300), and on the guest's one vCPU a reading thread does not keep up either.
#[test]
#[ignore = "needs can0 and can1 (emulated SJA1000s): run by scripts/vcan-tests.sh in a guest kernel"]
fn control_cycle_bursts_arrive_complete_and_in_order() {
    const FRAMES: u16 = 300;
    const BURST: u16 = 13;
    let mut a = open("can0");
    let mut b = open("can1");
    let mut got = Vec::new();
    let mut gave_up = 0;
    for first in (0..FRAMES).step_by(BURST as usize) {
        let burst: Vec<Frame> = (first..(first + BURST).min(FRAMES)).map(|k| Frame::standard(0x300 + k % 8, &k.to_le_bytes())).collect();
        for f in &burst {
            // A wait longer than SEND_WAIT (the guest's vCPU held by the host) is the
            // transport's error; this test is about delivery, so it tries that frame again
            // and says so.
            loop {
                match a.send(f) {
                    Ok(()) => break,
                    Err(TransportError::QueueFull { .. }) => gave_up += 1,
                    Err(e) => panic!("{e}"),
                }
            }
        }
        let deadline = Instant::now() + Duration::from_secs(5);
        let want = got.len() + burst.len();
        while got.len() < want && Instant::now() < deadline {
            if let Some(rx) = b.recv(Duration::from_millis(200)).unwrap() {
                assert!(!rx.frame.error, "error frame {:#x} {:?}", rx.frame.id, rx.frame.data());
                got.push(u16::from_le_bytes([rx.frame.data()[0], rx.frame.data()[1]]));
            }
        }
    }
    println!("{FRAMES} frames sent in bursts of {BURST}, {} received; the sender waited on a full queue {} times ({gave_up} waits past SEND_WAIT)", got.len(), a.queue_full_waits());
    assert_eq!(got, (0..FRAMES).collect::<Vec<_>>(), "every frame, in order");
}
