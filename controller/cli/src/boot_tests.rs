//! The boot's machine on the modelled bus, in virtual time (deterministic: the times asserted
//! are the model's, not the host's): drives that answer late, fault and reset, hold a fixed
//! mapping, and six at once whose exchanges overlap.

use bridge::bus_timeline::BusProfile;
use bridge::Rig;
use plant_emulator::quirks::{parse_list, DriveProfile};

use controller::bus_port::RunOptions;
use controller::cycle::ControlCycle;
use controller::gains::Gains;
use controller::laws::{Law, LawKind};
use crate::modelled_run::{run_modelled, ModelledOutcome, ModelledRig, ModelledRunError};
use controller::trajectory::PaperTrajectory;

/// The default bus file with these `[drive]` lines, drives out of the box (CiA 402's predefined
/// mappings: every PDO remapped) with these behaviours, booted and run for 20 cycles.
fn boot(profile: DriveProfile, drive_lines: &[&str], predefined: bool) -> Result<ModelledOutcome, ModelledRunError> {
    boot_with(profile, drive_lines, predefined, |_| {})
}

/// As `boot`, the modelled rig changed by `change` first.
fn boot_with(profile: DriveProfile, drive_lines: &[&str], predefined: bool, change: impl FnOnce(&mut ModelledRig)) -> Result<ModelledOutcome, ModelledRunError> {
    let mut text = bridge::bus_file::DEFAULT_BUS_TOML.to_string();
    for line in drive_lines {
        text = text.replacen("\n[drive]", &format!("\n[drive]\n{line}"), 1);
    }
    let setup = bridge::bus_file::BusSetup::from_toml_str(&text, "test.toml").unwrap();
    let mut rig = ModelledRig {
        quirks: profile,
        power_up_mapping: predefined.then(plant_emulator::dictionary::cia402_predefined_mapping),
        setup: Some(setup),
        ..ModelledRig::defaults(BusProfile::parse("fd:1000000:5000000").unwrap(), PaperTrajectory::new(None).pose(0.0).pose)
    };
    change(&mut rig);
    let paper = Rig::paper();
    let mut cycle = ControlCycle::new(paper.clone(), Law::new(LawKind::Pid, &Gains::paper(), &paper), PaperTrajectory::new(None), 1e-3, 1.0);
    run_modelled(&paper, &rig, &mut cycle, &RunOptions::default(), 20, &mut |_| {})
}

fn every(quirks: &str) -> DriveProfile {
    DriveProfile::every_drive(parse_list(quirks).unwrap())
}

fn on_node(node: u8, quirks: &str) -> DriveProfile {
    let list = quirks.split(',').map(|q| format!("{q:?}")).collect::<Vec<_>>().join(", ");
    DriveProfile::from_toml_str(&format!("[node.{node}]\nquirks = [{list}]\n"), "test.toml").unwrap()
}

fn refusal(r: Result<ModelledOutcome, ModelledRunError>) -> String {
    match r {
        Err(ModelledRunError::StartUp { source, .. }) => source.to_string(),
        Err(e) => panic!("failed otherwise: {e}"),
        Ok(out) => panic!("booted and ran {} cycles", out.outcome.cycles_run),
    }
}

fn ran(r: Result<ModelledOutcome, ModelledRunError>) -> ModelledOutcome {
    let out = r.unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((out.outcome.cycles_run, out.outcome.stop_cause()), (20, None), "{:?}", out.outcome.stop_reason());
    out
}

/// Six drives that each answer 25 ms late boot in about the time of one such drive among five
/// prompt ones: the six drives' SDO exchanges overlap.
#[test]
fn six_slow_drives_boot_together_in_about_the_time_of_one() {
    let one = ran(boot(on_node(1, "slow-sdo:25"), &[], true)).startup_s;
    let six = ran(boot(every("slow-sdo:25"), &[], true)).startup_s;
    let ideal = ran(boot(DriveProfile::default(), &[], true)).startup_s;
    println!("boot in virtual time: ideal drives {ideal:.3} s, one drive slow-sdo:25 {one:.3} s, six {six:.3} s");
    assert!(six < 1.5 * one, "six slow drives {six:.3} s, one {one:.3} s: not in parallel");
    assert!(one > 1.0 && six < 2.5, "one {one:.3} s, six {six:.3} s");
    assert!(ideal < one / 5.0, "ideal {ideal:.3} s");
}

/// A drive answering later than its node's `sdo_timeout_ms` is refused naming it, the object
/// and the field; with the field raised it boots, the others meanwhile going on.
#[test]
fn a_drive_that_answers_late_is_refused_naming_the_field_and_boots_with_it_raised() {
    let e = refusal(boot(on_node(2, "slow-sdo:400"), &[], true));
    assert!(e.contains("node 2") && e.contains("no answer within 300 ms") && e.contains("raise sdo_timeout_ms"), "{e}");
    ran(boot(on_node(2, "slow-sdo:400"), &["sdo_timeout_ms = 600"], true));
}

/// A drive in Fault at power-up whose reset takes 300 ms is reset and walked on while the other
/// five are already done; one whose reset takes longer than the attempts is refused with 0x603F.
#[test]
fn a_drive_that_faults_is_reset_and_one_that_stays_in_fault_is_refused_with_its_error_code() {
    let ideal = ran(boot(DriveProfile::default(), &[], true)).startup_s;
    let reset = ran(boot(on_node(3, "fault-at-boot,fault-reset-delay:300"), &[], true)).startup_s;
    assert!(reset > ideal + 0.3 && reset < ideal + 0.45, "ideal {ideal:.3} s, with the reset {reset:.3} s");
    let e = refusal(boot(on_node(3, "fault-at-boot,fault-reset-delay:5000"), &["fault_reset_timeout_ms = 200", "fault_reset_attempts = 2"], true));
    assert!(e.contains("node 3") && e.contains("still in Fault after 2 fault reset") && e.contains("0x603F 0x3220") && e.contains("fault_reset_timeout_ms"), "{e}");
}

/// A fixed TPDO mapping equal to the bus file's is left alone; one that differs is refused
/// naming the drive's mapping and `pdo.tpdo1`.
#[test]
fn a_fixed_mapping_is_left_alone_when_equal_and_refused_when_not() {
    ran(boot(on_node(4, "fixed-tpdo-mapping"), &[], false));
    let e = refusal(boot(on_node(4, "fixed-tpdo-mapping"), &[], true));
    assert!(e.contains("node 4") && e.contains("TPDO1 mapping 0x1a00 is fixed") && e.contains("pdo.tpdo1"), "{e}");
}

/// Every drive slow to switch modes is awaited at once, each up to its own deadline: six take
/// as long as one.
#[test]
fn slow_mode_switches_are_awaited_together() {
    let six = ran(boot(every("slow-mode-switch:1000"), &[], true)).startup_s;
    assert!(six > 1.0 && six < 1.2, "{six:.3} s");
    let e = refusal(boot(on_node(5, "slow-mode-switch:1500"), &["mode_switch_timeout_ms = 1000"], true));
    assert!(e.contains("node 5") && e.contains("0x6061 is -1") && e.contains("mode_switch_timeout_ms"), "{e}");
}

/// For each node of the default bus: when the controller's NMT reset communication of it was
/// queued, when the node's first boot-up after it was received, and when the controller queued
/// its first SDO request to it after the reset (s, virtual time).
fn reset_boot_up_and_first_request(out: &ModelledOutcome) -> Vec<(f64, Option<f64>, f64)> {
    let frames: Vec<_> = out.frames.iter().map(|(_, d)| d).filter(|d| d.bit_error_at.is_none()).collect();
    (1..=6u32)
        .map(|node| {
            let reset = frames.iter().find(|d| d.frame.id == 0 && d.frame.data() == [0x82, node as u8]).unwrap_or_else(|| panic!("node {node}: no NMT reset communication sent")).queued_s;
            let boot_up = frames.iter().find(|d| d.frame.id == 0x700 + node && d.frame.data() == [0] && d.received_s > reset).map(|d| d.received_s);
            let request = frames.iter().find(|d| d.frame.id == 0x600 + node && d.queued_s > reset).unwrap_or_else(|| panic!("node {node}: no SDO request after the reset")).queued_s;
            (reset, boot_up, request)
        })
        .collect()
}

/// CiA 302-2's boot: each drive's communication is reset, and its boot-up, not its next
/// heartbeat (1 s here), lets the boot go on. (A boot-up waits behind the other drives' SDO
/// traffic: 0x700 + node loses every arbitration to 0x580 and 0x600.)
#[test]
fn each_drive_is_reset_and_its_boot_up_heard_at_once() {
    let out = ran(boot_with(DriveProfile::default(), &[], true, |rig| {
        rig.heartbeat_ms = 1000;
        rig.keep_frames = true;
    }));
    for (node, (reset, boot_up, request)) in (1..).zip(reset_boot_up_and_first_request(&out)) {
        let boot_up = boot_up.unwrap_or_else(|| panic!("node {node}: no boot-up after its reset"));
        assert!(request >= boot_up - 1e-9 && request - reset < 0.1, "node {node}: reset at {reset:.4} s, boot-up {boot_up:.4} s, first request {request:.4} s");
    }
    assert!(out.startup_s < 0.5, "boot {:.3} s: the heartbeat was awaited", out.startup_s);
}

/// Drives whose reset takes 300 ms (off the bus meanwhile) are awaited to their reset's boot-up.
/// Their power-up boot-ups (the controller starts with them here) come after the reset was
/// sent and are taken first; each drive's boot starts over at its reset's boot-up, with a
/// request right after it, and the boot ends soon after the 300 ms.
#[test]
fn drives_whose_reset_takes_time_are_awaited_to_their_boot_ups() {
    let out = ran(boot_with(every("slow-reset:300"), &[], true, |rig| rig.keep_frames = true));
    let frames: Vec<_> = out.frames.iter().map(|(_, d)| d).filter(|d| d.bit_error_at.is_none()).collect();
    for node in 1..=6u32 {
        let reset = frames.iter().find(|d| d.frame.id == 0 && d.frame.data() == [0x82, node as u8]).expect("a reset").queued_s;
        let last_boot_up = frames.iter().filter(|d| d.frame.id == 0x700 + node && d.frame.data() == [0]).map(|d| d.received_s).fold(0.0, f64::max);
        let request = frames.iter().find(|d| d.frame.id == 0x600 + node && d.queued_s >= last_boot_up - 1e-9).map(|d| d.queued_s);
        assert!(last_boot_up - reset >= 0.3, "node {node}: the reset's boot-up {:.4} s after it", last_boot_up - reset);
        assert!(request.is_some_and(|r| r - last_boot_up < 0.05), "node {node}: first request after the boot-up at {last_boot_up:.4} s: {request:?}");
    }
    assert!(out.startup_s > 0.3 && out.startup_s < 0.6, "boot {:.3} s", out.startup_s);
}

/// A drive that sends no boot-up even after a reset is heard by a heartbeat `GUARD_PROBE`
/// (100 ms) after it (one sent before the reset could still be on its way); the others do not
/// wait for it.
#[test]
fn a_drive_without_boot_up_is_heard_by_its_heartbeat_from_the_guard_probe_on() {
    let out = ran(boot_with(on_node(3, "no-boot-up"), &[], true, |rig| {
        rig.heartbeat_ms = 30;
        rig.keep_frames = true;
    }));
    for (node, (reset, boot_up, request)) in (1..).zip(reset_boot_up_and_first_request(&out)) {
        match node {
            3 => assert!(boot_up.is_none() && request - reset >= 0.1 && request - reset < 0.14, "node 3: reset at {reset:.4} s, first request {request:.4} s"),
            _ => assert!(boot_up.is_some_and(|b| request >= b - 1e-9) && request - reset < 0.1, "node {node}: reset at {reset:.4} s, boot-up {boot_up:?}, first request {request:.4} s"),
        }
    }
}
