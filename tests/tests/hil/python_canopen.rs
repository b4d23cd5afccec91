//! The controller against CANopen drives it did not write: six python-canopen `LocalNode`s
//! (`scripts/canopen_drives.py`) on the UDP bus, rotary drives behind 10 mm screws that power up
//! with CiA 402's predefined mappings. The dry run describes them, the boot configures them from
//! `protocol/bus-rotary.toml`, 300 lockstep cycles run, and the positions the controller saw are
//! the python plant's to the encoder's resolution; the python plant moved as the commanded
//! torques (in the drive's own units) say it must.
//!
//! Needs python-canopen: `scripts/test.sh` makes a venv and runs this with `--ignored`, passing
//! its interpreter in HIL_PYTHON. Without HIL_PYTHON the test fails loudly rather than pass.

use std::process::{Child, Command};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use bridge::bus_file::BusSetup;
use bridge::transport::BusSpec;
use bridge::Rig;
use controller::bus_port::{self, RunOptions};
use controller::cycle::ControlCycle;
use controller::gains::Gains;
use controller::laws::{Law, LawKind};
use controller::startup;
use controller::trajectory::PaperTrajectory;
use hil_tests::private_udp_bus;

const CYCLES: u64 = 300;
/// The python plant's moving mass per leg (kg).
const MASS_KG: f64 = 20.0;
/// One encoder increment of the rotary drives: 10 mm lead / 2^17.
const INCREMENT_M: f64 = 0.01 / 131072.0;

struct Drives {
    child: Child,
    /// Removed when the drives are dropped.
    log: tempfile::TempPath,
}

impl Drives {
    fn spawn(bus: &str, lengths: &[f64; 6]) -> Drives {
        let python = std::env::var("HIL_PYTHON").expect("HIL_PYTHON must name a python with python-canopen (scripts/test.sh sets it)");
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../scripts/canopen_drives.py");
        let (group, port) = bus.trim_start_matches("udp:").rsplit_once(':').expect("udp:GROUP:PORT");
        let log = tempfile::Builder::new().prefix("canopen-drives-").suffix(".json").tempfile().expect("a temporary file").into_temp_path();
        let lengths = lengths.iter().map(|l| format!("{l:.17e}")).collect::<Vec<_>>().join(",");
        let child = Command::new(python)
            .args([script, "--channel", group, "--port", port, "--lengths", &lengths, "--mass", &MASS_KG.to_string(), "--timeout", "60"])
            .arg("--log")
            .arg(log.as_os_str())
            .spawn()
            .expect("start the python-canopen drives");
        Drives { child, log }
    }

    /// Waits for the drives to exit (they do on NMT stop) and reads their log: per SYNC the
    /// true leg positions.
    fn finish(mut self) -> Vec<[f64; 6]> {
        let deadline = Instant::now() + Duration::from_secs(30);
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                panic!("the python-canopen drives did not exit within 30 s of NMT stop");
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        assert!(status.success(), "the python-canopen drives were not stopped by NMT ({status})");
        let text = std::fs::read_to_string(&self.log).unwrap();
        let log: serde_json::Value = serde_json::from_str(&text).unwrap();
        log["positions_m"].as_array().unwrap().iter().map(|row| std::array::from_fn(|i| row[i].as_f64().unwrap())).collect()
    }
}

/// The dry run, the boot and `CYCLES` lockstep cycles against the python drives; returns the
/// controller's cycle (with its trace), the drives' positions per SYNC, and the survey's text.
fn run_against_python_drives(salt: u16, setup: &BusSetup) -> (ControlCycle, Vec<[f64; 6]>, String) {
    let bus = private_udp_bus(salt);
    let rig = Rig::paper();
    // The law's joint PID: the python plant is six free masses, not the platform, and PID
    // needs no model of it.
    let mut cycle = ControlCycle::new(rig.clone(), Law::new(LawKind::Pid, &Gains::paper(), &rig), PaperTrajectory::new(None), 1e-3, 1.0).with_trace(CYCLES as usize);
    let start: [f64; 6] = bus_port::initial_measurement(&cycle).q.into();
    let drives = Drives::spawn(&bus, &start);
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    // The python interpreter takes a second or two to import python-canopen.
    let opts = RunOptions { lockstep: true, boot_timeout: Duration::from_secs(20), commands_act_at_sync: setup.transmission.rpdo1 <= 240, ..Default::default() };
    let survey = startup::survey(t.as_mut(), setup, &opts).unwrap();
    let text = startup::describe_survey(setup, &survey);
    println!("{text}");
    let mut session = controller::session::BusSession::start(t.as_mut(), setup, rig.max_force_n, cycle.period_s, &opts).unwrap();
    let mut outcome = controller::control_loop::LoopOutcome::new();
    session.cyclic(&mut cycle, &opts, CYCLES, &AtomicBool::new(false), &mut outcome, &mut |_| {}).unwrap();
    session.safe_stop();
    let positions = drives.finish();
    assert_eq!(outcome.stop_reason(), None);
    assert_eq!((outcome.cycles_run, outcome.counts.missed_feedback), (CYCLES, 0));
    // Every SYNC of the cyclic phase, and the safe stop's two.
    assert_eq!(positions.len() as u64, CYCLES + 2);
    (cycle, positions, text)
}

/// The positions the controller saw are the drives' to the encoder's resolution, and the
/// drives' masses moved as the commanded torques say: F = 2π·η·T/lead on 20 kg, integrated
/// like the drive's plant, with the command acting `lag` SYNCs after it was computed.
fn check_positions_and_physics(setup: &BusSetup, cycle: &ControlCycle, positions: &[[f64; 6]], lag: usize) {
    let trace = cycle.trace();
    let scaling = setup.scaling();
    let mut worst = 0.0f64;
    for (record, seen) in trace.iter().zip(positions) {
        for leg in 0..6 {
            worst = worst.max((record.q[leg] - seen[leg]).abs());
        }
    }
    println!("worst |controller's q - python plant's x| = {worst:.3e} m (one increment {INCREMENT_M:.3e} m)");
    assert!(worst <= 0.5 * INCREMENT_M * (1.0 + 1e-9), "{worst:e} m");
    // The drives' physics from the controller's commands, in the drive's own units.
    let (mut x, mut v) = (positions[0], [0.0f64; 6]);
    let mut worst_model = 0.0f64;
    for k in 0..trace.len() - 1 {
        for leg in 0..6 {
            if k >= lag {
                let per_mille = scaling[leg].encode_force(trace[k - lag].forces[leg]) as f64;
                let torque_nm = per_mille / 1000.0 * 2500.0 / 1000.0;
                let force_n = 2.0 * std::f64::consts::PI * 0.9 * torque_nm / 0.01;
                v[leg] += force_n / MASS_KG * 1e-3;
                x[leg] += v[leg] * 1e-3;
            }
            worst_model = worst_model.max((x[leg] - positions[k + 1][leg]).abs());
        }
    }
    let moved = (0..6).map(|l| (positions[trace.len() - 1][l] - positions[0][l]).abs()).fold(f64::INFINITY, f64::min);
    println!("python plant vs m·a = F from the commanded torques: worst {worst_model:.3e} m; every leg moved at least {moved:.4} m");
    assert!(worst_model < 1e-9, "{worst_model:e} m");
    assert!(moved > 0.01, "the legs hardly moved ({moved} m): the commands did not drive the plant");
}

#[test]
#[ignore = "needs python-canopen: run by scripts/test.sh with HIL_PYTHON set"]
fn python_canopen_drives_are_configured_at_boot_and_follow_the_controller_in_lockstep() {
    let _beside = hil_tests::beside_other_tests();
    let file = concat!(env!("CARGO_MANIFEST_DIR"), "/../protocol/bus-rotary.toml");
    let setup = BusSetup::load(std::path::Path::new(file)).unwrap();
    let (cycle, positions, survey) = run_against_python_drives(40, &setup);
    // The dry run saw them out of the box.
    assert!(survey.contains("python-canopen CiA 402 test drive (LocalNode)"), "{survey}");
    assert!(survey.contains("TPDO1: COB-ID 0x181 (enabled), transmission 255, mapped [0x6041:0/16]"), "{survey}");
    assert!(survey.contains("boot would write [0x6064:0/32 0x606c:0/32], transmission 1"), "{survey}");
    assert!(survey.contains("rated 0x6076 = 2500 mNm (as the bus file says)"), "{survey}");
    assert!(survey.contains("nothing was written"), "{survey}");
    // RPDO1 of type 255: a command acts on arrival, over the period that follows its SYNC.
    check_positions_and_physics(&setup, &cycle, &positions, 0);
}

/// The same drives with a synchronous RPDO1 (type 1): the boot's SDO state machine walk and the
/// safe stop's SYNCs work with it, and each command acts one SYNC later, as CiA 301 says.
#[test]
#[ignore = "needs python-canopen: run by scripts/test.sh with HIL_PYTHON set"]
fn python_canopen_drives_with_a_synchronous_rpdo1_act_one_sync_later() {
    let _beside = hil_tests::beside_other_tests();
    let file = concat!(env!("CARGO_MANIFEST_DIR"), "/../protocol/bus-rotary.toml");
    let mut setup = BusSetup::load(std::path::Path::new(file)).unwrap();
    setup.transmission.rpdo1 = 1;
    let (cycle, positions, _) = run_against_python_drives(41, &setup);
    check_positions_and_physics(&setup, &cycle, &positions, 1);
}

/// python-canopen's LSS master commissions six of our emulated drives that power up without node
/// ids (an LSS implementation we did not write against our LSS slaves): its fast_scan finds each
/// by identity, configure_node_id and store_configuration give it the node id its serial maps
/// to; afterwards the dry run finds all six at those ids, each with its serial. Each drive answers
/// LSS after its own delay (up to 5 ms), and python-canopen pauses 10 ms between fastscan steps.
#[test]
#[ignore = "needs python-canopen: run by scripts/test.sh"]
fn python_canopens_lss_master_commissions_six_unconfigured_emulated_drives() {
    let _beside = hil_tests::beside_other_tests();
    let python = std::env::var("HIL_PYTHON").expect("HIL_PYTHON must name a python with python-canopen (scripts/test.sh sets it)");
    let bus = private_udp_bus(60);
    let serials: Vec<u32> = (0..6).map(|k| 0x1001 + k).collect();
    // Each drive answers LSS in its own time, up to 5 ms late, as real slaves do.
    let quirks = plant_emulator::quirks::DriveProfile::every_drive(plant_emulator::quirks::parse_list("lss-spread:5").unwrap());
    let cfg = plant_emulator::emulator::EmulatorConfig { unconfigured: true, serials: serials.clone(), exit_on_nmt_stop: false, quirks, ..hil_tests::emulator_config(&[1, 2, 3, 4, 5, 6], false) };
    let (emulator, stop) = hil_tests::spawn_emulator(&bus, cfg);
    let (group, port) = bus.trim_start_matches("udp:").rsplit_once(':').unwrap();
    // Nodes 21..26 in leg order.
    let assign = serials.iter().enumerate().map(|(k, s)| format!("{s:#x}={}", 21 + k)).collect::<Vec<_>>().join(",");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../scripts/canopen_lss_master.py");
    let out = Command::new(&python).args([script, "--channel", group, "--port", port, "--assign", &assign]).output().expect("run the python LSS master");
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "python-canopen's LSS master: {stdout}");
    assert_eq!(stdout.lines().count(), 6, "six drives found: {stdout}");
    let mut text = bridge::bus_file::DEFAULT_BUS_TOML.replacen("nodes = [1, 2, 3, 4, 5, 6]", "nodes = [21, 22, 23, 24, 25, 26]", 1);
    for (k, s) in serials.iter().enumerate() {
        text.push_str(&format!("\n[node.{}]\nserial = {s:#x}\n", 21 + k));
    }
    let setup = BusSetup::from_toml_str(&text, "lss.toml").unwrap();
    let mut t = BusSpec::parse(&bus).unwrap().open().unwrap();
    let drives = startup::survey(t.as_mut(), &setup, &RunOptions::default()).expect("the dry run finds every drive at its new node id");
    assert_eq!(drives.iter().map(|d| (d.identity.node, d.identity.serial)).collect::<Vec<_>>(), (0..6).map(|k| (21 + k as u8, serials[k])).collect::<Vec<_>>());
    // And ours finds nothing left to do.
    let again = controller::commission::commission(t.as_mut(), &setup, &controller::commission::CommissionOptions::default()).unwrap();
    assert!(again.drives.iter().all(|c| !c.assigned), "{again:?}");
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    assert_eq!(emulator.join().unwrap().unwrap().node_ids, vec![21, 22, 23, 24, 25, 26]);
}
