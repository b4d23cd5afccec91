//! Every drive answers an LSS request with its own frame after its own delay, as the slaves of a
//! real bus do; what the request changes, it changes when it is heard.

use bridge::canopen::{BusConfig, Message};
use bridge::lss::{cs as command, Part, Request, FASTSCAN_RESET, SLAVE_TO_MASTER};

use crate::emulator::{Emulator, EmulatorConfig};
use crate::quirks::{Quirk, LSS_ANSWER_MAX, LSS_ANSWER_MIN};
use crate::test_rig::{config, TestBus};

/// When the test asks (bus clock, ns).
const ASKED_NS: u64 = 1_000_000_000;

/// Six drives out of the box (no node id), serials 0x1001.., each with `quirks`, started.
fn unconfigured(quirks: &[Quirk], seed: u64) -> (Emulator, TestBus) {
    let cfg = EmulatorConfig { unconfigured: true, serials: (0..6).map(|k| 0x1001 + k).collect(), lss_answer_seed: seed, ..config(quirks) };
    let mut bus = TestBus { now_ns: ASKED_NS, sent: Vec::new() };
    let mut emu = Emulator::new(cfg);
    emu.start(&mut bus).unwrap();
    (emu, bus)
}

fn ask(emu: &mut Emulator, bus: &mut TestBus, request: Request) {
    let frame = BusConfig::default_six().encode(&Message::LssRequest { payload: request.encode() });
    emu.on_frame(bus, &frame).unwrap();
}

/// Runs the drives' timers at every instant they ask for, up to `ms` after the request.
fn wait_ms(emu: &mut Emulator, bus: &mut TestBus, ms: u64) {
    let end = ASKED_NS + ms * 1_000_000;
    while bus.now_ns < end {
        bus.now_ns = emu.next_timer_ns().clamp(bus.now_ns + 1, end);
        emu.on_timer(bus).unwrap();
    }
}

/// The LSS answers sent: (ns after the request, the answer's command byte), in order.
fn answers(bus: &TestBus) -> Vec<(u64, u8)> {
    bus.sent.iter().filter(|(_, f)| f.id == SLAVE_TO_MASTER as u32).map(|(at, f)| (at - ASKED_NS, f.data()[0])).collect()
}

/// The instants (ns after the request) of the six drives' answers to one fastscan reset.
fn fastscan_reset_answers(quirks: &[Quirk], seed: u64) -> Vec<u64> {
    let (mut emu, mut bus) = unconfigured(quirks, seed);
    ask(&mut emu, &mut bus, Request::Fastscan { id: 0, bit_checked: FASTSCAN_RESET, sub: 0, next: 0 });
    wait_ms(&mut emu, &mut bus, 10);
    let answers = answers(&bus);
    assert!(answers.iter().all(|(_, c)| *c == command::IDENTIFY_SLAVE), "{answers:?}");
    answers.into_iter().map(|(at, _)| at).collect()
}

#[test]
fn six_unconfigured_drives_answer_one_fastscan_reset_with_six_frames_at_six_instants_within_the_spread() {
    let instants = fastscan_reset_answers(&[], 7);
    assert_eq!(instants.len(), 6, "{instants:?}");
    let (min, max) = (LSS_ANSWER_MIN.as_nanos() as u64, LSS_ANSWER_MAX.as_nanos() as u64);
    assert!(instants.iter().all(|at| (min..=max).contains(at)), "{instants:?}");
    let mut distinct = instants.clone();
    distinct.dedup();
    assert_eq!(distinct.len(), 6, "six instants, in order: {instants:?}");
    assert!(instants.windows(2).all(|w| w[0] < w[1]), "{instants:?}");
    // The quirk narrows the spread.
    let narrow = fastscan_reset_answers(&[Quirk::LssSpread(1)], 7);
    assert!(narrow.len() == 6 && narrow.iter().all(|at| (min..=1_000_000).contains(at)), "{narrow:?}");
}

#[test]
fn with_lss_spread_0_every_drive_answers_at_once() {
    assert_eq!(fastscan_reset_answers(&[Quirk::LssSpread(0)], 7), vec![0; 6]);
}

#[test]
fn the_seed_makes_the_answers_instants_reproducible() {
    assert_eq!(fastscan_reset_answers(&[], 7), fastscan_reset_answers(&[], 7));
    assert_ne!(fastscan_reset_answers(&[], 7), fastscan_reset_answers(&[], 8));
}

#[test]
fn a_request_acts_when_heard_only_its_answer_waits() {
    let (mut emu, mut bus) = unconfigured(&[], 7);
    // Leg 2's address: the emulated drive's identity and its serial.
    let address = [crate::dictionary::VENDOR_ID, crate::dictionary::PRODUCT_CODE, crate::dictionary::REVISION, 0x1003];
    for (part, value) in Part::ALL.into_iter().zip(address) {
        ask(&mut emu, &mut bus, Request::SwitchSelective { part, value });
    }
    ask(&mut emu, &mut bus, Request::ConfigureNodeId { node: 20 });
    // Back to waiting before any answer came: the drive takes node 20 now and boots with it.
    ask(&mut emu, &mut bus, Request::SwitchGlobal { configuration: false });
    assert!(bus.sent.iter().any(|(at, f)| *at == ASKED_NS && f.id == 0x700 + 20), "boot-up at once: {:?}", bus.sent);
    assert!(answers(&bus).is_empty(), "{:?}", answers(&bus));
    wait_ms(&mut emu, &mut bus, 10);
    let answered: Vec<u8> = answers(&bus).into_iter().map(|(_, c)| c).collect();
    assert_eq!(answered, vec![command::SWITCH_STATE_SELECTIVE_ANSWER, command::CONFIGURE_NODE_ID]);
}

/// On the modelled bus in virtual time the delayed answers go out through the drives' timers as
/// they do threaded: six frames on the wire, one after another, each after its drive's delay.
#[test]
fn on_the_modelled_bus_the_six_answers_arrive_one_by_one_in_virtual_time() {
    use bridge::transport::{ModelledBus, ModelledBusOptions, Transport};
    let cfg = EmulatorConfig { unconfigured: true, serials: (0..6).map(|k| 0x1001 + k).collect(), lss_answer_seed: 7, ..config(&[]) };
    let options = ModelledBusOptions {
        profile: bridge::bus_timeline::BusProfile::parse("classic:1000000").unwrap(),
        drive_nodes: vec![1, 2, 3, 4, 5, 6],
        drive_response: bridge::latency_model::LatencyModel::fixed_s(50e-6),
        drive_tx_order: bridge::bus_model::TxOrder::ByIdentifier,
        tx_queue_frames: 32,
        keep_frames: false,
        bit_errors: None,
    };
    let mut bus = ModelledBus::new(options, Emulator::new(cfg)).unwrap();
    let request = Request::Fastscan { id: 0, bit_checked: FASTSCAN_RESET, sub: 0, next: 0 }.encode();
    bus.send(&bridge::frame::Frame::standard(bridge::lss::MASTER_TO_SLAVE, &request)).unwrap();
    let asked = bus.now_ns();
    let mut arrivals = Vec::new();
    while let Some(rx) = bus.recv(std::time::Duration::from_millis(10)).unwrap() {
        if rx.frame.id == SLAVE_TO_MASTER as u32 {
            arrivals.push(rx.stamp_ns - asked);
        }
    }
    assert_eq!(arrivals.len(), 6, "{arrivals:?}");
    assert!(arrivals.windows(2).all(|w| w[0] < w[1]), "one by one: {arrivals:?}");
    // Within the spread, plus the request's and the answers' time on the wire.
    let (min, max) = (LSS_ANSWER_MIN.as_nanos() as u64, LSS_ANSWER_MAX.as_nanos() as u64 + 1_000_000);
    assert!(arrivals.iter().all(|at| (min..=max).contains(at)), "{arrivals:?}");
}

/// Threaded in real time the drives' loop wakes for each delayed answer: six frames, one by one,
/// none before the spread's start (the host's scheduling may only make them later).
#[test]
fn in_real_time_the_drives_loop_sends_the_six_answers_one_by_one() {
    use bridge::transport::Transport;
    use std::sync::atomic::{AtomicBool, Ordering};
    let mut ends = bridge::transport::memory_bus(2);
    let (mut master, mut drives_end) = (ends.remove(0), ends.remove(0));
    let cfg = EmulatorConfig { unconfigured: true, serials: (0..6).map(|k| 0x1001 + k).collect(), lss_answer_seed: 7, ..config(&[]) };
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let drives = std::thread::spawn(move || Emulator::new(cfg).run(&mut drives_end, &flag).map(|r| r.lss_answers));
    // The drives' loop starts before it hears anything (nothing is sent without a node id).
    std::thread::sleep(std::time::Duration::from_millis(50));
    let request = Request::Fastscan { id: 0, bit_checked: FASTSCAN_RESET, sub: 0, next: 0 }.encode();
    let asked = master.now_ns();
    master.send(&bridge::frame::Frame::standard(bridge::lss::MASTER_TO_SLAVE, &request)).unwrap();
    let mut arrivals = Vec::new();
    while let Some(rx) = master.recv(std::time::Duration::from_millis(200)).unwrap() {
        if rx.frame.id == SLAVE_TO_MASTER as u32 {
            arrivals.push(master.now_ns() - asked);
        }
    }
    stop.store(true, Ordering::Relaxed);
    assert_eq!(drives.join().unwrap().unwrap(), 6);
    assert_eq!(arrivals.len(), 6, "{arrivals:?}");
    assert!(arrivals.iter().all(|at| *at >= LSS_ANSWER_MIN.as_nanos() as u64), "{arrivals:?}");
}
