//! SocketCAN for real, on vcan0. This kernel may have no CAN at all: these tests are ignored on
//! the host and run with `--ignored` inside a guest kernel (QEMU) by scripts/vcan-tests.sh.

use std::time::{Duration, SystemTime};

use bridge::canopen::{BusConfig, Message, NodeId};
use bridge::frame::Frame;
use bridge::transport::{BusSpec, IdFilter, Transport};

fn open() -> Box<dyn Transport + Send> {
    BusSpec::parse("socketcan:vcan0").unwrap().open().expect("vcan0 must exist (scripts/vcan-tests.sh creates it)")
}

#[test]
#[ignore = "needs vcan0: run by scripts/vcan-tests.sh in a guest kernel"]
fn classic_and_fd_frames_cross_vcan_with_kernel_timestamps() {
    let mut a = open();
    let mut b = open();
    for text in ["181#0011223344556677", "12345678#CAFE", "124##1000102030405060708090A0B"] {
        let f = Frame::parse_candump(text).unwrap();
        a.send(&f).unwrap();
        let rx = b.recv(Duration::from_secs(1)).unwrap().expect(text);
        assert_eq!(rx.frame, f, "{text}");
        let age = SystemTime::now().duration_since(rx.timestamp).unwrap();
        assert!(age < Duration::from_secs(5), "kernel timestamp {age:?} old");
    }
}

#[test]
#[ignore = "needs vcan0: run by scripts/vcan-tests.sh in a guest kernel"]
fn kernel_filters_pass_only_the_ids_asked_for() {
    let mut a = open();
    let mut b = open();
    b.set_filters(&[IdFilter::exact(0x181), IdFilter::exact(0x182)]).unwrap();
    for text in ["201#00", "181#01", "701#05", "182#02"] {
        a.send(&Frame::parse_candump(text).unwrap()).unwrap();
    }
    let got: Vec<u32> = std::iter::from_fn(|| b.recv(Duration::from_millis(200)).unwrap().map(|r| r.frame.id)).collect();
    assert_eq!(got, vec![0x181, 0x182]);
}

#[test]
#[ignore = "needs vcan0: run by scripts/vcan-tests.sh in a guest kernel"]
fn canopen_messages_cross_vcan_and_decode() {
    let config = BusConfig::default_six();
    let mut a = open();
    let mut b = open();
    let m = Message::Feedback { node: NodeId::new(4).unwrap(), position: 2_547_474, velocity: -12 };
    a.send(&config.encode(&m)).unwrap();
    let rx = b.recv(Duration::from_secs(1)).unwrap().unwrap();
    assert_eq!(config.decode(&rx.frame).unwrap(), m);
}
