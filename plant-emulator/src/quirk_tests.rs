//! One test per vendor behaviour: what the drive does with it, against what the ideal drive does.
//! The drives run on a test bus with a clock the test sets, so every delay is exact.

use bridge::canopen::{object, Message, NmtCommand, NodeId};
use bridge::cia402::{command, State};
use bridge::frame::Frame;
use bridge::sdo::{download_request, parse_response, upload_request, SdoResponse};

use crate::emulator::{emcy_code, Emulator, EmulatorConfig};
use crate::quirks::Quirk;
use crate::test_rig::{config, TestBus};

const NODE: u8 = 1;

/// Six drives in real time (not lockstep: the watchdogs run), each with `quirks`, started.
struct Rig {
    emu: Emulator,
    bus: TestBus,
}

impl Rig {
    fn new(quirks: &[Quirk]) -> Rig {
        Rig::with_config(config(quirks))
    }

    fn with_config(cfg: EmulatorConfig) -> Rig {
        let mut rig = Rig { emu: Emulator::new(cfg), bus: TestBus { now_ns: 1_000_000_000, sent: Vec::new() } };
        rig.emu.start(&mut rig.bus).unwrap();
        rig
    }

    fn node() -> NodeId {
        NodeId::new(NODE).unwrap()
    }

    fn frame(&mut self, m: Message) {
        let f = self.emu_bus().encode(&m);
        self.emu.on_frame(&mut self.bus, &f).unwrap();
    }

    fn emu_bus(&self) -> bridge::canopen::BusConfig {
        bridge::canopen::BusConfig::default_six()
    }

    /// Moves the clock on by `ms`, running the drives' timers on the way (every millisecond).
    fn wait_ms(&mut self, ms: u64) {
        let end = self.bus.now_ns + ms * 1_000_000;
        while self.bus.now_ns < end {
            self.bus.now_ns = (self.bus.now_ns + 1_000_000).min(end).min(self.emu.next_timer_ns().max(self.bus.now_ns + 1));
            self.emu.on_timer(&mut self.bus).unwrap();
        }
    }

    /// The drive's answer to one SDO request, if it answered by now.
    fn sdo(&mut self, request: [u8; 8]) -> Option<SdoResponse> {
        let before = self.bus.sent.len();
        self.frame(Message::SdoRequest { node: Rig::node(), payload: request });
        self.answer_since(before)
    }

    fn answer_since(&self, from: usize) -> Option<SdoResponse> {
        self.bus.sent[from..].iter().rev().find(|(_, f)| f.id == 0x580 + NODE as u32).map(|(_, f)| {
            let mut p = [0u8; 8];
            p.copy_from_slice(f.data());
            parse_response(NODE, &p).unwrap()
        })
    }

    fn write(&mut self, index: u16, subindex: u8, data: &[u8]) -> Result<(), u32> {
        match self.sdo(download_request(index, subindex, data)).expect("the drive answers") {
            SdoResponse::Aborted { code, .. } => Err(code),
            _ => Ok(()),
        }
    }

    fn read(&mut self, index: u16, subindex: u8) -> Result<u32, u32> {
        match self.sdo(upload_request(index, subindex)).expect("the drive answers") {
            SdoResponse::Aborted { code, .. } => Err(code),
            SdoResponse::Uploaded { data, len, .. } => {
                let mut b = [0u8; 4];
                b[..len].copy_from_slice(&data[..len]);
                Ok(u32::from_le_bytes(b))
            }
            other => panic!("{other:?}"),
        }
    }

    fn state(&mut self) -> State {
        let sw = self.read(object::STATUSWORD, 0).unwrap() as u16;
        State::from_statusword(sw).unwrap()
    }

    fn controlword(&mut self, cw: u16) {
        self.write(object::CONTROLWORD, 0, &cw.to_le_bytes()).unwrap();
    }

    /// Mode 10 written, then Shutdown, Switch on, Enable operation.
    fn enable(&mut self) {
        self.write(object::MODES_OF_OPERATION, 0, &[10]).unwrap();
        for cw in [command::SHUTDOWN, command::SWITCH_ON, command::ENABLE_OPERATION] {
            self.controlword(cw);
        }
        assert_eq!(self.state(), State::OperationEnabled);
    }

    fn emcy_codes(&self) -> Vec<u16> {
        self.bus.sent.iter().filter(|(_, f)| f.id == 0x080 + NODE as u32).map(|(_, f)| u16::from_le_bytes([f.data()[0], f.data()[1]])).collect()
    }
}

#[test]
fn fault_at_boot_powers_up_in_fault_with_an_emcy_and_a_reset_edge_clears_it() {
    let mut ideal = Rig::new(&[]);
    assert_eq!(ideal.state(), State::SwitchOnDisabled);
    let mut rig = Rig::new(&[Quirk::FaultAtBoot]);
    assert_eq!(rig.state(), State::Fault);
    assert_eq!(rig.emcy_codes(), [emcy_code::DC_LINK_UNDER_VOLTAGE]);
    assert_eq!(rig.read(object::ERROR_REGISTER, 0), Ok(1));
    rig.controlword(command::ENABLE_OPERATION);
    assert_eq!(rig.state(), State::Fault, "no reset without bit 7");
    rig.controlword(command::FAULT_RESET);
    assert_eq!(rig.state(), State::SwitchOnDisabled);
    assert_eq!(rig.read(object::ERROR_REGISTER, 0), Ok(0));
}

#[test]
fn fault_reset_delay_leaves_fault_only_after_its_time_and_a_second_edge_does_not_restart_it() {
    let mut rig = Rig::new(&[Quirk::FaultAtBoot, Quirk::FaultResetDelay(300)]);
    rig.controlword(command::FAULT_RESET);
    assert_eq!(rig.state(), State::Fault);
    rig.wait_ms(150);
    rig.controlword(command::DISABLE_VOLTAGE);
    rig.controlword(command::FAULT_RESET);
    rig.wait_ms(149);
    assert_eq!(rig.state(), State::Fault);
    rig.wait_ms(1);
    assert_eq!(rig.state(), State::SwitchOnDisabled, "300 ms after the first edge");
}

#[test]
fn quick_stop_option_decides_where_a_quick_stop_ends() {
    for (option, right_after, after_ramp) in [(None, State::QuickStopActive, State::QuickStopActive), (Some(6), State::QuickStopActive, State::QuickStopActive), (Some(2), State::QuickStopActive, State::SwitchOnDisabled), (Some(0), State::SwitchOnDisabled, State::SwitchOnDisabled)] {
        let quirks: Vec<Quirk> = option.map(Quirk::QuickStopOption).into_iter().collect();
        let mut rig = Rig::new(&quirks);
        assert_eq!(rig.read(object::QUICK_STOP_OPTION_CODE, 0), Ok(option.unwrap_or(6) as u32));
        rig.enable();
        rig.controlword(command::QUICK_STOP);
        assert_eq!(rig.state(), right_after, "0x605A = {option:?}");
        rig.wait_ms(100);
        assert_eq!(rig.state(), after_ramp, "0x605A = {option:?}, after the ramp");
    }
}

#[test]
fn slow_mode_switch_shows_minus_one_until_done_and_refuses_operation_meanwhile() {
    let mut rig = Rig::new(&[Quirk::SlowModeSwitch(3000)]);
    rig.write(object::MODES_OF_OPERATION, 0, &[10]).unwrap();
    assert_eq!(rig.read(object::MODES_OF_OPERATION_DISPLAY, 0), Ok(0xFF), "-1 while switching");
    for cw in [command::SHUTDOWN, command::SWITCH_ON, command::ENABLE_OPERATION] {
        rig.controlword(cw);
    }
    assert_eq!(rig.state(), State::SwitchedOn, "no operation in a mode not yet run");
    rig.wait_ms(2999);
    assert_eq!(rig.read(object::MODES_OF_OPERATION_DISPLAY, 0), Ok(0xFF));
    rig.wait_ms(1);
    assert_eq!(rig.read(object::MODES_OF_OPERATION_DISPLAY, 0), Ok(10));
    rig.controlword(command::SWITCH_ON);
    rig.controlword(command::ENABLE_OPERATION);
    assert_eq!(rig.state(), State::OperationEnabled);
    let mut ideal = Rig::new(&[]);
    ideal.write(object::MODES_OF_OPERATION, 0, &[10]).unwrap();
    assert_eq!(ideal.read(object::MODES_OF_OPERATION_DISPLAY, 0), Ok(10));
}

#[test]
fn halt_blocks_mode_change_until_the_halt_bit_is_cleared() {
    let mut rig = Rig::new(&[Quirk::HaltBlocksModeChange]);
    assert_eq!(rig.read(object::CONTROLWORD, 0), Ok(0x0100));
    assert_eq!(rig.write(object::MODES_OF_OPERATION, 0, &[10]), Err(0x0800_0022));
    rig.controlword(0);
    assert_eq!(rig.write(object::MODES_OF_OPERATION, 0, &[10]), Ok(()));
    assert_eq!(rig.read(object::MODES_OF_OPERATION_DISPLAY, 0), Ok(10));
    let mut ideal = Rig::new(&[]);
    assert_eq!(ideal.read(object::CONTROLWORD, 0), Ok(0));
}

#[test]
fn mode_before_enable_keeps_switch_on_disabled_until_a_mode_is_written() {
    let mut rig = Rig::new(&[Quirk::ModeBeforeEnable]);
    rig.controlword(command::SHUTDOWN);
    assert_eq!(rig.state(), State::SwitchOnDisabled);
    rig.write(object::MODES_OF_OPERATION, 0, &[10]).unwrap();
    rig.controlword(command::SHUTDOWN);
    assert_eq!(rig.state(), State::ReadyToSwitchOn);
    let mut ideal = Rig::new(&[]);
    ideal.controlword(command::SHUTDOWN);
    assert_eq!(ideal.state(), State::ReadyToSwitchOn);
}

#[test]
fn count_zero_first_aborts_an_entry_written_over_a_nonzero_count_with_its_own_code() {
    for (quirks, code) in [(vec![], 0x0800_0022), (vec![Quirk::CountZeroFirst], 0x0601_0000)] {
        let mut rig = Rig::new(&quirks);
        rig.write(object::TPDO1_COMMUNICATION, 1, &(0x181u32 | 0x8000_0000).to_le_bytes()).unwrap();
        assert_eq!(rig.write(object::TPDO1_MAPPING, 1, &0x6064_0020u32.to_le_bytes()), Err(code), "{quirks:?}");
        rig.write(object::TPDO1_MAPPING, 0, &[0]).unwrap();
        assert_eq!(rig.write(object::TPDO1_MAPPING, 1, &0x6064_0020u32.to_le_bytes()), Ok(()));
    }
}

#[test]
fn fixed_tpdo_mapping_refuses_every_tpdo_mapping_write_but_not_the_rpdo_s() {
    let mut rig = Rig::new(&[Quirk::FixedTpdoMapping]);
    for comm in [object::TPDO1_COMMUNICATION, object::TPDO2_COMMUNICATION, object::RPDO1_COMMUNICATION] {
        let cob = rig.read(comm, 1).unwrap();
        rig.write(comm, 1, &(cob | 0x8000_0000).to_le_bytes()).unwrap();
    }
    assert_eq!(rig.write(object::TPDO1_MAPPING, 0, &[0]), Err(0x0601_0002));
    assert_eq!(rig.write(object::TPDO2_MAPPING, 0, &[0]), Err(0x0601_0002));
    assert_eq!(rig.write(object::RPDO1_MAPPING, 0, &[0]), Ok(()));
    assert_eq!(rig.read(object::TPDO1_MAPPING, 1), Ok(0x6064_0020), "readable as ever");
}

#[test]
fn slow_sdo_answers_each_request_its_time_late_in_order() {
    let mut rig = Rig::new(&[Quirk::SlowSdo(25)]);
    let before = rig.bus.sent.len();
    assert!(rig.sdo(upload_request(object::DEVICE_TYPE, 0)).is_none(), "no answer at once");
    rig.wait_ms(10);
    assert!(rig.sdo(upload_request(object::IDENTITY, 1)).is_none());
    rig.wait_ms(14);
    assert!(rig.answer_since(before).is_none(), "none before 25 ms");
    rig.wait_ms(1);
    let answers: Vec<(u64, Frame)> = rig.bus.sent[before..].iter().filter(|(_, f)| f.id == 0x581).copied().collect();
    assert_eq!(answers.len(), 1);
    rig.wait_ms(25);
    let answers: Vec<(u64, Frame)> = rig.bus.sent[before..].iter().filter(|(_, f)| f.id == 0x581).copied().collect();
    assert_eq!(answers.len(), 2);
    assert_eq!(answers[1].0 - answers[0].0, 25_000_000, "the second waits for the first, then its own 25 ms");
    assert_eq!(u16::from_le_bytes([answers[0].1.data()[1], answers[0].1.data()[2]]), object::DEVICE_TYPE);
}

#[test]
fn identity_revision_is_what_0x1018_3_holds() {
    assert_eq!(Rig::new(&[Quirk::IdentityRevision(0x0002_0000)]).read(object::IDENTITY, 3), Ok(0x0002_0000));
    assert_eq!(Rig::new(&[]).read(object::IDENTITY, 3), Ok(crate::dictionary::REVISION));
}

#[test]
fn late_boot_is_silent_and_deaf_until_it_boots() {
    let mut rig = Rig::new(&[Quirk::LateBoot(1500)]);
    assert!(rig.bus.sent.iter().all(|(_, f)| f.id & 0x780 != 0x700), "no boot-up, no heartbeat yet");
    assert!(rig.sdo(upload_request(object::DEVICE_TYPE, 0)).is_none(), "deaf before its boot");
    rig.wait_ms(1499);
    assert!(rig.bus.sent.is_empty());
    rig.wait_ms(1);
    let boot_ups: Vec<u32> = rig.bus.sent.iter().filter(|(_, f)| f.id & 0x780 == 0x700 && f.data() == [0]).map(|(_, f)| f.id).collect();
    assert_eq!(boot_ups.len(), 6, "{boot_ups:x?}");
    assert_eq!(rig.read(object::DEVICE_TYPE, 0), Ok(crate::dictionary::DEVICE_TYPE_CIA402_SERVO));
    rig.wait_ms(200);
    assert!(rig.bus.sent.iter().any(|(_, f)| f.id == 0x701 && f.data() == [0x7F]), "heartbeats after the boot");
}

#[test]
fn no_boot_up_sends_heartbeats_but_no_boot_up_message() {
    let rig = Rig::new(&[Quirk::NoBootUp]);
    let own: Vec<&[u8]> = rig.bus.sent.iter().filter(|(_, f)| f.id == 0x701).map(|(_, f)| f.data()).collect();
    assert_eq!(own, [&[0x7F][..]], "one pre-operational heartbeat, no boot-up (0x00)");
}

#[test]
fn a_slow_reset_is_silent_and_deaf_until_its_boot_up() {
    let mut rig = Rig::new(&[Quirk::SlowReset(300)]);
    rig.frame(Message::Nmt { command: NmtCommand::ResetCommunication, node: Some(Rig::node()) });
    let reset_at = rig.bus.now_ns;
    rig.wait_ms(100);
    assert!(rig.sdo(upload_request(object::DEVICE_TYPE, 0)).is_none(), "no SDO answer while resetting");
    rig.wait_ms(250);
    let boot_ups: Vec<u64> = rig.bus.sent.iter().filter(|(at, f)| *at > reset_at && f.id == 0x700 + NODE as u32 && f.data() == [0x00]).map(|(at, _)| at - reset_at).collect();
    assert_eq!(boot_ups.len(), 1, "one boot-up after the reset");
    assert!((300_000_000..301_000_000).contains(&boot_ups[0]), "boot-up {} ms after the reset", boot_ups[0] / 1_000_000);
    assert!(rig.read(object::DEVICE_TYPE, 0).is_ok(), "answers once booted");
}

#[test]
fn guarding_only_has_no_heartbeat_producer() {
    let mut rig = Rig::new(&[Quirk::GuardingOnly]);
    assert_eq!(rig.read(object::HEARTBEAT_PRODUCER_TIME, 0), Err(0x0602_0000));
    rig.wait_ms(500);
    let own: Vec<&[u8]> = rig.bus.sent.iter().filter(|(_, f)| f.id == 0x701 && !f.remote).map(|(_, f)| f.data()).collect();
    assert_eq!(own, [&[0x00][..]], "its boot-up and nothing after");
    assert_eq!(rig.read(object::GUARD_TIME, 0), Ok(0));
}

#[test]
fn sync_alarm_faults_an_operational_drive_in_any_state_after_its_periods() {
    for (quirks, faults) in [(vec![], false), (vec![Quirk::SyncAlarm(2)], true)] {
        let mut rig = Rig::new(&quirks);
        rig.frame(Message::Nmt { command: NmtCommand::Start, node: None });
        rig.frame(Message::Sync { counter: None });
        rig.wait_ms(2);
        assert_eq!(rig.state(), State::SwitchOnDisabled);
        rig.wait_ms(3);
        assert_eq!(rig.state() == State::Fault, faults, "{quirks:?}");
        assert_eq!(rig.emcy_codes().contains(&emcy_code::SYNC_TIMEOUT), faults);
    }
}

#[test]
fn rpdo_on_receipt_applies_a_synchronous_command_before_the_sync() {
    for (quirks, at_once) in [(vec![], false), (vec![Quirk::RpdoOnReceipt], true)] {
        let mut rig = Rig::new(&quirks);
        rig.write(object::RPDO1_COMMUNICATION, 2, &[1]).unwrap();
        rig.frame(Message::Nmt { command: NmtCommand::Start, node: None });
        rig.frame(Message::Command { node: Rig::node(), controlword: command::SHUTDOWN, target_torque: 123 });
        assert_eq!(rig.state() == State::ReadyToSwitchOn, at_once, "{quirks:?}: before the SYNC");
        rig.frame(Message::Sync { counter: None });
        assert_eq!(rig.state(), State::ReadyToSwitchOn, "{quirks:?}: after it");
    }
}

#[test]
fn node_guarding_answers_with_alternating_toggle_and_life_guarding_brakes_an_enabled_drive() {
    let mut rig = Rig::new(&[Quirk::GuardingOnly]);
    rig.write(object::GUARD_TIME, 0, &100u16.to_le_bytes()).unwrap();
    rig.write(object::LIFE_TIME_FACTOR, 0, &[3]).unwrap();
    let answers = |rig: &Rig| -> Vec<u8> { rig.bus.sent.iter().filter(|(_, f)| f.id == 0x701 && !f.remote).map(|(_, f)| f.data()[0]).collect() };
    for _ in 0..3 {
        rig.frame(Message::GuardRequest { node: Rig::node() });
        rig.wait_ms(100);
    }
    // The boot-up, then pre-operational (0x7F) with the toggle 0, 1, 0.
    assert_eq!(answers(&rig), [0x00, 0x7F, 0xFF, 0x7F]);
    rig.enable();
    rig.frame(Message::Nmt { command: NmtCommand::Start, node: None });
    rig.frame(Message::GuardRequest { node: Rig::node() });
    rig.frame(Message::Command { node: Rig::node(), controlword: command::ENABLE_OPERATION, target_torque: 0 });
    assert_eq!(rig.state(), State::OperationEnabled);
    // No request for longer than 300 ms: the drive's life guarding trips, though SYNCs and commands keep coming.
    for _ in 0..299 {
        rig.frame(Message::Sync { counter: None });
        rig.frame(Message::Command { node: Rig::node(), controlword: command::ENABLE_OPERATION, target_torque: 0 });
        rig.wait_ms(1);
    }
    assert_eq!(rig.state(), State::OperationEnabled, "within its life time");
    for _ in 0..3 {
        rig.frame(Message::Sync { counter: None });
        rig.frame(Message::Command { node: Rig::node(), controlword: command::ENABLE_OPERATION, target_torque: 0 });
        rig.wait_ms(1);
    }
    assert_eq!(rig.state(), State::Fault);
    assert!(rig.emcy_codes().contains(&emcy_code::HEARTBEAT_LOST));
    assert!(rig.emu.plant.brake_engaged(0));
}

// Hardware-like timing (every drive, not a vendor behaviour): a drive latches at a SYNC's receive
// stamp and applies a command from its RPDO1's, however late its thread handles the frame; a
// stale SYNC or command is reacted to at the instant it went stale.

impl Rig {
    fn with_latch(latch_at: crate::emulator::LatchAt) -> Rig {
        Rig::with_config(EmulatorConfig { latch_at, ..config(&[]) })
    }

    /// A frame that reached the drives at `stamp_ns` and is handled `late_ns` after it.
    fn frame_late(&mut self, m: Message, stamp_ns: u64, late_ns: u64) {
        let f = self.emu_bus().encode(&m);
        self.bus.now_ns = self.bus.now_ns.max(stamp_ns + late_ns);
        self.emu.on_frame_heard_by(&mut self.bus, &f, u64::MAX, stamp_ns).unwrap();
    }

    /// Every drive in cyclic synchronous torque, operational and enabled with zero force.
    fn enable_all(&mut self) {
        for n in 1..=6u8 {
            let node = NodeId::new(n).unwrap();
            self.frame(Message::SdoRequest { node, payload: download_request(object::MODES_OF_OPERATION, 0, &[10]) });
        }
        self.frame(Message::Nmt { command: NmtCommand::Start, node: None });
        for cw in [command::SHUTDOWN, command::SWITCH_ON, command::ENABLE_OPERATION] {
            for n in 1..=6u8 {
                self.frame(Message::Command { node: NodeId::new(n).unwrap(), controlword: cw, target_torque: 0 });
            }
        }
    }

    /// One cycle at `t_ns`: a SYNC, then every drive's command, each handled `late_ns` after it came.
    fn cycle_at(&mut self, t_ns: u64, late_ns: u64, torque: i16) {
        self.frame_late(Message::Sync { counter: None }, t_ns, late_ns);
        for n in 1..=6u8 {
            self.frame_late(Message::Command { node: NodeId::new(n).unwrap(), controlword: command::ENABLE_OPERATION, target_torque: torque }, t_ns + 200_000, late_ns);
        }
    }

    /// The TPDO1s the drives sent, in order.
    fn feedback(&self) -> Vec<Frame> {
        self.bus.sent.iter().filter(|(_, f)| (0x181..=0x186).contains(&f.id)).map(|(_, f)| *f).collect()
    }
}

/// The emulator's own lateness stays out of the plant's timeline: SYNCs and commands handled
/// 0.7 ms after they came give the same feedback, bit for bit, as when handled on arrival;
/// latching at the handling instant instead changes it (the platform falls meanwhile).
#[test]
fn a_drive_latches_at_the_syncs_stamp_and_acts_from_the_commands_however_late_it_handles_them() {
    use crate::emulator::LatchAt;
    let run = |latch_at, late_ns| {
        let mut rig = Rig::with_latch(latch_at);
        rig.enable_all();
        let t0 = rig.bus.now_ns;
        for k in 1..=20u64 {
            rig.cycle_at(t0 + k * 1_000_000, late_ns, -2000);
        }
        (rig.feedback(), rig.emu.finish().stamp_lag)
    };
    let (on_time, _) = run(LatchAt::Stamp, 0);
    let (late, lag) = run(LatchAt::Stamp, 700_000);
    let (late_at_handling, _) = run(LatchAt::Handling, 700_000);
    assert_eq!(on_time.len(), 120);
    assert_eq!(late, on_time, "latched at the stamps");
    assert_ne!(late_at_handling, on_time, "latched when handled");
    assert_eq!(lag.sync.count, 20);
    assert!((lag.sync.p50.unwrap() - 700.0).abs() < 1.0, "stamp to handling {:?} µs", lag.sync.p50);
    assert_eq!(lag.behind_plant, 0);
}

/// Between a cycle's commands and the next SYNC the drives' loop carries the plant on while it
/// waits (the run loop's quiet path, woken `PLANT_LEAD` before the SYNC is due), so every SYNC
/// finds the plant at most the lead and a step behind, and the SYNC's latch and TPDO1 need no
/// period's integration first. The platform moves as it does when the SYNC integrates it all.
#[test]
fn while_the_drives_wait_for_the_sync_the_plant_is_carried_to_just_before_it() {
    use crate::emulator::{LatchAt, PLANT_LEAD};
    let step_ns = (crate::dynamics::DEFAULT_STEP_S * 1e9) as u64;
    let run = |idle_carry: bool| {
        let mut rig = Rig::with_latch(LatchAt::Stamp);
        rig.enable_all();
        let t0 = rig.bus.now_ns;
        let mut worst_behind_ns = 0;
        for k in 1..=20u64 {
            let sync_ns = t0 + k * 1_000_000;
            if idle_carry {
                // The run loop's quiet path: woken at the next timer or the plant's lead.
                let mut wakes = 0;
                while let Some(wake) = [rig.emu.next_timer_ns(), rig.emu.plant_lead_due_ns().unwrap_or(u64::MAX)].into_iter().min().filter(|&w| w < sync_ns) {
                    wakes += 1;
                    assert!(wakes < 100, "the loop's wake-ups do not move on (at {wake} ns)");
                    rig.bus.now_ns = wake.max(rig.bus.now_ns);
                    rig.emu.on_timer(&mut rig.bus).unwrap();
                    rig.emu.keep_plant_current(&mut rig.bus, wake).unwrap();
                }
            }
            if k > 1 {
                let plant_ns = 1_000_000_000 + (rig.emu.finish().simulated_s * 1e9).round() as u64;
                worst_behind_ns = worst_behind_ns.max(sync_ns.saturating_sub(plant_ns));
            }
            rig.cycle_at(sync_ns, 0, -2000);
        }
        (rig.emu.plant.legs().unwrap().q, worst_behind_ns)
    };
    let (q_carried, behind_carried) = run(true);
    let (q_at_sync, behind_at_sync) = run(false);
    assert!(behind_carried <= PLANT_LEAD.as_nanos() as u64 + step_ns, "a SYNC found the plant {behind_carried} ns behind");
    assert!(behind_at_sync >= 700_000, "without the loop's wake-ups the SYNC integrates the period's rest: {behind_at_sync} ns");
    assert!((q_carried - q_at_sync).abs().max() < 1e-9, "legs {q_carried} carried, {q_at_sync} integrated at the SYNCs");
}

/// A host stall holds the drives' thread for 60 ms after the controller's last command: the
/// drives react at the instant their command went stale (3 periods), as they do when their
/// timers run every millisecond, and the platform is braked where it was then.
#[test]
fn a_stale_command_is_reacted_to_at_the_instant_it_went_stale_however_late_the_drive_looks() {
    let run = |stalled: bool| {
        let mut rig = Rig::with_latch(Default::default());
        rig.enable_all();
        let t0 = rig.bus.now_ns;
        for k in 1..=5u64 {
            rig.cycle_at(t0 + k * 1_000_000, 0, -3000);
        }
        if stalled {
            rig.bus.now_ns = t0 + 65_000_000;
            rig.frame(Message::Sync { counter: None });
        } else {
            rig.wait_ms(60);
        }
        let report = rig.emu.finish();
        (report.fault_log.iter().map(|f| (f.leg, f.at_ns - t0, f.code)).collect::<Vec<_>>(), rig.emu.plant.legs().unwrap().q, report.brakes_engaged)
    };
    let (faults, q, brakes) = run(false);
    let (stalled_faults, stalled_q, stalled_brakes) = run(true);
    // The last SYNC came at 5 ms (its commands at 5.2 ms): stale 3 periods later.
    assert_eq!(faults.len(), 6, "{faults:?}");
    assert!(faults.iter().all(|&(_, at, code)| at == 8_000_000 && code == emcy_code::SYNC_TIMEOUT), "{faults:?}");
    assert_eq!(stalled_faults, faults);
    assert_eq!(brakes, [true; 6]);
    assert_eq!(stalled_brakes, brakes);
    assert!((stalled_q - q).abs().max() < 1e-12, "legs {stalled_q} after the stall, {q} without");
}

/// The abort connection option code 0x6007 says what a drive does on a stale command (0
/// nothing: the force stays), and the RPDO1 event timer 0x1400:05 sets when it is stale.
#[test]
fn the_abort_connection_option_and_the_rpdo_event_timer_decide_the_reaction_and_its_instant() {
    for (option, event_timer_ms, after_ms, state) in [
        (1i16, 0u16, 10u64, State::Fault),
        (2, 0, 10, State::SwitchOnDisabled),
        (3, 0, 10, State::QuickStopActive),
        (0, 0, 10, State::OperationEnabled),
        (1, 20, 10, State::OperationEnabled),
        (1, 20, 30, State::Fault),
    ] {
        let mut rig = Rig::with_latch(Default::default());
        rig.write(object::ABORT_CONNECTION_OPTION_CODE, 0, &option.to_le_bytes()).unwrap();
        rig.write(object::RPDO1_COMMUNICATION, object::PDO_EVENT_TIMER, &event_timer_ms.to_le_bytes()).unwrap();
        rig.enable_all();
        let t0 = rig.bus.now_ns;
        // SYNCs keep coming; commands stop after the first cycle.
        rig.cycle_at(t0 + 1_000_000, 0, 0);
        for k in 2..=after_ms {
            rig.frame_late(Message::Sync { counter: None }, t0 + k * 1_000_000, 0);
        }
        // Quick stop with 0x605A = 6 stays in Quick stop active.
        assert_eq!(rig.state(), state, "0x6007 = {option}, event timer {event_timer_ms} ms, {after_ms} ms without a command");
        assert_eq!(rig.emu.plant.brake_engaged(0), state != State::OperationEnabled);
    }
}

/// The fault reaction option 0x605E: 0 shows Fault at once, 1 and 2 (the ramps) show Fault
/// reaction active for the ramp, then Fault; the brake holds the leg from the fault on.
#[test]
fn the_fault_reaction_option_decides_how_a_stale_command_fault_is_shown() {
    for (reaction, right_after, ramp_ms) in [(0i16, State::Fault, 0u64), (2, State::FaultReactionActive, 20)] {
        let mut rig = Rig::with_latch(Default::default());
        rig.write(object::FAULT_REACTION_OPTION_CODE, 0, &reaction.to_le_bytes()).unwrap();
        rig.enable_all();
        let t0 = rig.bus.now_ns;
        rig.cycle_at(t0 + 1_000_000, 0, 0);
        // No SYNC or command after 1.2 ms: stale at 4 ms.
        rig.bus.now_ns = t0 + 4_500_000;
        rig.emu.on_timer(&mut rig.bus).unwrap();
        assert_eq!(rig.state(), right_after, "0x605E = {reaction}");
        assert!(rig.emu.plant.brake_engaged(0));
        rig.wait_ms(ramp_ms + 1);
        assert_eq!(rig.state(), State::Fault, "0x605E = {reaction}, after the ramp");
    }
}

/// A quiet spell (the boot's SDO traffic: seconds without a SYNC) is integrated as it passes,
/// whenever the drives' loop finds nothing queued, not by the first frame after it: that frame
/// would otherwise hold the drives' thread integrating seconds of plant at once.
#[test]
fn a_quiet_spell_is_integrated_as_it_passes_not_by_the_first_frame_after_it() {
    let mut rig = Rig::new(&[]);
    let start_ns = rig.bus.now_ns;
    let end = start_ns + 2_000_000_000;
    while rig.bus.now_ns < end {
        // The run loop's quiet path: a receive timed out at the next timer, nothing queued.
        rig.bus.now_ns = rig.emu.next_timer_ns().max(rig.bus.now_ns + 1).min(end);
        rig.emu.on_timer(&mut rig.bus).unwrap();
        let now = rig.bus.now_ns;
        rig.emu.keep_plant_current(&mut rig.bus, now).unwrap();
        let behind_s = (now - start_ns) as f64 * 1e-9 - rig.emu.finish().simulated_s;
        assert!(behind_s <= crate::dynamics::DEFAULT_STEP_S + 1e-9, "the plant {:.3} ms behind the clock", behind_s * 1e3);
    }
    assert!(rig.emu.finish().simulated_s > 1.99, "carried through the spell: {} s", rig.emu.finish().simulated_s);
}
