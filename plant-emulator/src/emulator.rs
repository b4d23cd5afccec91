//! Six emulated CiA 402 drives on a bus, with the platform behind them.
//!
//! Each drive: NMT (boot-up, pre-operational, operational, stopped, resets), heartbeat producer,
//! SDO server over its object dictionary, the CiA 402 state machine in cyclic synchronous torque
//! mode, EMCY on faults, a holding brake engaged whenever it is not in Operation enabled.
//! On SYNC every operational drive latches its position and velocity and sends TPDO1; its
//! statusword goes out in TPDO2 whenever it changes.
//!
//! Time: in real time the plant follows CLOCK_MONOTONIC and a force acts from the instant its
//! RPDO arrives, or its SYNC for a synchronous RPDO, taken at the kernel's receive stamps (the
//! plant is integrated piecewise between them). In lockstep the plant advances exactly one
//! communication cycle period (0x1006) per SYNC, with the forces received during the previous
//! cycle acting over it, whatever the wall clock does; it is carried over that period as soon as
//! the sixth command is in, so that the step overlaps the rest of the controller's cycle.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use bridge::loop_timing::DriveSyncTiming;
use bridge::canopen::{object, BusConfig, DecodeCounters, Message, NmtCommand, NmtState, NodeId, PdoMapping};
use bridge::cia402::{self, State};
use bridge::sdo::ObjectDictionary;
use bridge::telemetry::{PlantSample, TelemetryPublisher};
use bridge::transport::Transport;
use bridge::Rig;
use nalgebra::Vector6;

use crate::dynamics::PlantState;
use hexapod_plant::Plant;
use crate::quirks::{DriveProfile, Quirks};

/// Every drive heard the frame (one bus).
pub const ALL_DRIVES: u64 = u64::MAX;

/// Most queued frames a drive reads before it judges its watchdogs.
pub const MAX_CATCH_UP_FRAMES: usize = 256;

/// Real time, drives enabled: how long before the next SYNC is due the drives' loop wakes to
/// carry the plant up to then, so the SYNC finds it at most this far behind (latch and TPDO1
/// follow the SYNC at once, like a drive latching in hardware, not after a period of plant).
pub(crate) const PLANT_LEAD: Duration = Duration::from_micros(150);

/// EMCY error codes (CiA 301 / CiA 402).
pub mod emcy_code {
    /// Reference limit: a leg left its stroke limits.
    pub const STROKE_LIMIT: u16 = 0x8612;
    /// Communication: no SYNC for N periods.
    pub const SYNC_TIMEOUT: u16 = 0x8100;
    /// RPDO timeout: no RPDO1 for N periods.
    pub const RPDO_TIMEOUT: u16 = 0x8250;
    /// Heartbeat consumer: the controller's heartbeat was lost.
    pub const HEARTBEAT_LOST: u16 = 0x8130;
    /// Excess force: the command exceeded the maximum force (0x6072) for N periods.
    pub const OVER_FORCE: u16 = 0x8311;
    /// CAN in error passive mode (CiA 301).
    pub const CAN_ERROR_PASSIVE: u16 = 0x8120;
    /// Device software, parameter error: told to start with a mapping it cannot run.
    pub const PARAMETER_ERROR: u16 = 0x6320;
    /// DC link under-voltage: a drive whose power stage came up after its logic (fault-at-boot).
    pub const DC_LINK_UNDER_VOLTAGE: u16 = 0x3220;
    /// Protocol: a SYNC's length does not match 0x1019 (a counter expected or not).
    pub const SYNC_LENGTH: u16 = 0x8240;
}

/// Why the emulator stopped: the bus failed it, or the plant did.
#[derive(Debug, thiserror::Error)]
pub enum EmulatorError {
    #[error("bus: {0}")]
    Bus(#[from] bridge::transport::TransportError),
    #[error("plant: {0}")]
    Plant(#[from] crate::dynamics::DynamicsError),
}

#[derive(Debug, Clone)]
pub struct EmulatorConfig {
    pub rig: Rig,
    pub bus: BusConfig,
    pub mapping: PdoMapping,
    pub lockstep: bool,
    pub initial_pose: Vector6<f64>,
    pub heartbeat_ms: u16,
    pub integrator_step_s: f64,
    /// Stop when every drive has been started and then stopped by NMT.
    pub exit_on_nmt_stop: bool,
    /// A drive in Operation enabled faults after this many periods without SYNC or RPDO1, or of
    /// commands above its maximum force (real time only: lockstep time is the controller's).
    pub watchdog_periods: u32,
    /// The mappings the drives have at power-up (None: `mapping`, ready for the controller;
    /// CiA 402's predefined ones for a drive out of the box). A controller may rewrite them in
    /// pre-operational; a drive uses what its dictionary holds when it is started.
    pub power_up_mapping: Option<PdoMapping>,
    /// The drives' vendor behaviours, per node (default: every drive the ideal one).
    pub quirks: DriveProfile,
    /// Each drive's serial number 0x1018:4, in leg order (empty: its node id).
    pub serials: Vec<u32>,
    /// The drives power up without a node id (LSS: 0xFF) and answer only LSS until a master
    /// gives them one (CiA 305); `bus.nodes` are then only placeholders.
    pub unconfigured: bool,
    /// Where on the plant's timeline a drive latches its SYNC and applies a command.
    pub latch_at: LatchAt,
    /// Seeds the drives' LSS answer delays (`lss-spread`): the same seed, the same delays.
    pub lss_answer_seed: u64,
}

/// Where on the plant's timeline a drive latches its feedback at a SYNC and applies an RPDO1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LatchAt {
    /// At the frame's receive stamp (the kernel's, or the modelled bus's end of EOF), as a drive
    /// that latches in hardware: the emulator's own scheduling stays out of the plant's timeline.
    #[default]
    Stamp,
    /// When the emulator's thread handles the frame: its scheduling jitter enters the plant's
    /// timeline (how the drives worked before; kept to measure the difference).
    Handling,
}

impl std::str::FromStr for LatchAt {
    type Err = String;
    fn from_str(s: &str) -> Result<LatchAt, String> {
        match s {
            "stamp" => Ok(LatchAt::Stamp),
            "handling" => Ok(LatchAt::Handling),
            _ => Err(format!("{s:?}: stamp or handling")),
        }
    }
}

/// How late the drives handled the frames that shape the plant's timeline: receive stamp to the
/// handling thread's clock (µs). Kept beside the report, which clones.
struct StampLags {
    sync: hdrhistogram::Histogram<u64>,
    rpdo: hdrhistogram::Histogram<u64>,
}

impl StampLags {
    fn new() -> StampLags {
        let h = || hdrhistogram::Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("valid bounds");
        StampLags { sync: h(), rpdo: h() }
    }
}

/// The drives' stamp-to-handling figures (µs), and how often the plant had already been carried
/// past a frame's instant (a fault's catch-up), so that it acted later than its stamp.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct StampLagReport {
    pub sync: bridge::timing::Percentiles,
    pub rpdo: bridge::timing::Percentiles,
    pub behind_plant: u64,
    pub max_behind_plant_us: f64,
}

/// A drive's LSS slave (CiA 305): its node ids and state, kept across its resets.
#[derive(Debug, Clone)]
struct LssSlave {
    /// The node id it runs with (0xFF: none) and the one it takes at its next reset.
    active: u8,
    pending: u8,
    configuration: bool,
    /// Switch state selective: how many parts of its address the master named in a row.
    selective_matched: u8,
    fastscan: bridge::lss::FastscanSlave,
    /// A bit rate configured (its table index), and whether the configuration was stored.
    bit_timing: Option<u8>,
    stored: bool,
    /// Answers not yet sent, each with its instant (every drive answers after its own delay).
    replies: std::collections::VecDeque<(u64, [u8; 8])>,
}

/// What an emulator run did.
#[derive(Debug, Clone, Default)]
pub struct EmulatorReport {
    pub syncs: u64,
    pub commands: u64,
    /// Lockstep: periods the plant was carried over as soon as their sixth command came, not
    /// at the SYNC (`step_ahead_in_lockstep`).
    pub periods_stepped_ahead: u64,
    pub sdo_requests: u64,
    pub undecoded: DecodeCounters,
    pub faults: u64,
    pub simulated_s: f64,
    /// Longest time from a SYNC's arrival to the last TPDO1 sent (µs).
    pub max_sync_handling_us: f64,
    /// The plant's time carried during that longest SYNC handling (µs).
    pub max_sync_handling_plant_us: f64,
    /// The drives' thread's CPU time in that longest SYNC handling (µs): less than its wall
    /// time when the thread was held or blocked in it.
    pub max_sync_handling_cpu_us: f64,
    /// Where that longest SYNC handling went (µs): actuation and the plant's catch-up, the
    /// latch (limits, measure), the TPDO1 burst, the ground truth's publication, status frames.
    pub max_sync_handling_phases_us: [f64; 5],
    /// The plant's time carried during the longest command handling (µs).
    pub max_command_handling_plant_us: f64,
    /// Longest time spent handling one RPDO1 (µs).
    pub max_command_handling_us: f64,
    /// Every fault, in order.
    pub fault_log: Vec<FaultRecord>,
    /// The longest time the drive loop ran past the wake-up it asked for (it asks for one at
    /// least every quarter period while a drive is enabled): how long the OS held it at worst.
    pub max_held: Duration,
    /// SYNCs whose counter was not the one after the last (a SYNC lost or repeated), summed
    /// over the drives that expect a counter.
    pub sync_counter_gaps: u64,
    /// SYNCs without a counter to a drive that expects one, or with one it does not expect.
    pub sync_length_errors: u64,
    /// Each leg's holding brake when the report was made.
    pub brakes_engaged: [bool; 6],
    /// LSS requests answered (by any drive), and LSS frames that were no request.
    pub lss_answers: u64,
    pub lss_ignored: u64,
    /// Each drive's node id when the report was made (0xFF: none), in leg order.
    pub node_ids: Vec<u8>,
    /// Each drive's CiA 402 and NMT state when the report was made, in leg order.
    pub final_states: Vec<(State, NmtState)>,
    /// Drives that were ever in Operation enabled (a leg released), in leg order.
    pub ever_enabled: Vec<bool>,
    /// Receive stamp to handling, SYNC and RPDO1 (real time; zero in lockstep and on the modelled bus).
    pub stamp_lag: StampLagReport,
    /// Connection losses a drive reacted to by its abort connection option (0x6007).
    pub connection_aborts: u64,
    /// The longest a drive in Operation enabled went from one command to the next (their
    /// receive stamps, µs; real time): its last force acted on the plant that long, whoever was
    /// held — the controller, the bus or the emulator's thread.
    pub max_command_gap_us: f64,
}

/// One drive fault, with the evidence needed to judge its timing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultRecord {
    pub leg: usize,
    /// When the drive judged it, on the bus's clock (ns).
    pub at_ns: u64,
    pub code: u16,
    /// How long after the drive's last SYNC it came.
    pub since_last_sync: Duration,
    /// How late the drive loop was when it judged the fault — past its requested wake-up, or past
    /// the watchdog judgement's schedule when a frame woke it: a stall of the host shows here,
    /// measured apart from the fault's own timing.
    pub held_for: Duration,
}

struct Drive {
    node: NodeId,
    nmt: NmtState,
    state: State,
    od: ObjectDictionary,
    /// The drive's SDO server (a segmented transfer spans several requests).
    sdo: bridge::sdo::SdoServer,
    /// This drive's PDO layout, from its dictionary when it was started (None: the mapping
    /// there carries no controlword, target torque, position, velocity and statusword, so
    /// the drive cannot run cyclic synchronous torque and refuses to start).
    pdos: Option<BusConfig>,
    /// The last SYNC counter seen (0x1019 > 0), and whether the SYNCs have the wrong length now.
    last_sync_counter: Option<u8>,
    sync_length_wrong: bool,
    controlword: u16,
    command_n: f64,
    sent_statusword: Option<u16>,
    /// RPDO1 synchronous (transmission type 0..=240, read at NMT start): a command received
    /// is held and takes effect at the next SYNC (CiA 301); otherwise on arrival.
    commands_at_sync: bool,
    /// The last command received and not yet in effect (synchronous RPDO1 only).
    pending_command: Option<(u16, i16)>,
    /// Lockstep: the latest command since the last SYNC was a cyclic one (Enable operation, no
    /// halt), in effect or pending; what lets the plant step ahead (`step_ahead_in_lockstep`).
    cyclic_command_since_sync: bool,
    started: bool,
    /// Bus clock (ns) of the last SYNC, the last RPDO1 and the watched heartbeat.
    last_sync_ns: u64,
    last_command_ns: u64,
    over_force_periods: u32,
    last_consumer_heartbeat_ns: Option<u64>,
    /// What this drive does differently from the ideal one.
    quirks: Quirks,
    /// A fault reset under way (fault-reset-delay): the drive leaves Fault then.
    fault_reset_done_ns: Option<u64>,
    /// A quick stop that ends in Switch on disabled (0x605A 0–4): its ramp ends then.
    quick_stop_done_ns: Option<u64>,
    /// A fault reaction with a ramp (0x605E 1, 2): the drive shows Fault then.
    fault_reaction_done_ns: Option<u64>,
    /// What 0x6061 shows, and when a mode written is shown (slow-mode-switch).
    mode_display: i8,
    mode_shown_ns: Option<u64>,
    /// A mode of operation has been written since boot (mode-before-enable).
    mode_written: bool,
    /// SDO answers not yet sent, each with its instant (slow-sdo).
    sdo_replies: std::collections::VecDeque<(u64, [u8; 8])>,
    /// Node guarding: the toggle of the next answer, the last guard request (life guarding
    /// runs from the first one while 0x100C × 0x100D > 0), and whether its loss was reported.
    guard_toggle: bool,
    last_guard_ns: Option<u64>,
    life_guard_lost: bool,
}

/// The delay (ns) of drive `leg`'s answer to the `request`-th LSS request, uniform in `window`
/// (inclusive) and fixed by `seed`: the house's SplitMix64, keyed by the three, so each drive
/// draws its own.
fn lss_answer_delay_ns(seed: u64, leg: usize, request: u64, (min_ns, max_ns): (u64, u64)) -> u64 {
    let key = bridge::split_mix::SplitMix64((leg as u64) << 48 ^ request).next_u64();
    let draw = bridge::split_mix::SplitMix64(seed ^ key).next_u64();
    min_ns + draw % (max_ns - min_ns + 1)
}

/// How long a quick stop's ramp takes before a drive with 0x605A 0–4 falls to Switch on disabled.
pub const QUICK_STOP_RAMP: Duration = Duration::from_millis(20);

impl Drive {
    fn new(node: NodeId, leg: usize, cfg: &EmulatorConfig, now_ns: u64) -> Drive {
        let rig = &cfg.rig;
        let quirks = cfg.quirks.quirks_of(node.get());
        let max_per_mille = (rig.max_force_n / rig.rated_force_n * 1000.0).round() as u16;
        let od = crate::dictionary::drive_dictionary(node, cfg.power_up_mapping.as_ref().unwrap_or(&cfg.mapping), rig.rated_force_n.round() as u32, max_per_mille, cfg.heartbeat_ms, &quirks);
        let pdos = BusConfig::new(vec![node], &crate::dictionary::mapping_of(&od)).ok();
        let mut d = Drive {
            node,
            nmt: NmtState::PreOperational,
            state: State::NotReadyToSwitchOn.power_up(),
            od,
            sdo: bridge::sdo::SdoServer::new(),
            pdos,
            last_sync_counter: None,
            sync_length_wrong: false,
            controlword: 0,
            command_n: 0.0,
            sent_statusword: None,
            commands_at_sync: false,
            pending_command: None,
            cyclic_command_since_sync: false,
            started: false,
            last_sync_ns: now_ns,
            last_command_ns: now_ns,
            over_force_periods: 0,
            last_consumer_heartbeat_ns: None,
            quirks,
            fault_reset_done_ns: None,
            quick_stop_done_ns: None,
            fault_reaction_done_ns: None,
            mode_display: 0,
            mode_shown_ns: None,
            mode_written: false,
            sdo_replies: std::collections::VecDeque::new(),
            guard_toggle: false,
            last_guard_ns: None,
            life_guard_lost: false,
        };
        d.controlword = d.od.get(object::CONTROLWORD, 0).unwrap_or(0) as u16;
        if let Some(&serial) = cfg.serials.get(leg) {
            d.od.set(object::IDENTITY, 4, serial);
        }
        if quirks.fault_at_boot {
            d.state = State::Fault;
            d.od.set(object::ERROR_REGISTER, 0, 0x01);
        }
        d.sync_objects();
        d
    }

    /// The node life time (CiA 301: guard time 0x100C × life time factor 0x100D), once guarded.
    fn life_time_ns(&self) -> Option<u64> {
        let ms = self.od.get(object::GUARD_TIME, 0).unwrap_or(0) as u64 * self.od.get(object::LIFE_TIME_FACTOR, 0).unwrap_or(0) as u64;
        (ms > 0 && self.last_guard_ns.is_some()).then_some(ms * 1_000_000)
    }

    /// The earliest instant this drive's own timed behaviour is due (u64::MAX: none).
    fn next_due_ns(&self) -> u64 {
        [self.fault_reset_done_ns, self.quick_stop_done_ns, self.fault_reaction_done_ns, self.mode_shown_ns, self.sdo_replies.front().map(|r| r.0)].into_iter().flatten().min().unwrap_or(u64::MAX)
    }

    /// The drive's timed transitions that are due at `now_ns` (SDO answers apart: they are sent).
    fn advance_timers(&mut self, now_ns: u64) {
        if self.fault_reset_done_ns.is_some_and(|at| now_ns >= at) {
            self.fault_reset_done_ns = None;
            if self.state == State::Fault {
                self.state = State::SwitchOnDisabled;
                self.od.set(object::ERROR_REGISTER, 0, 0);
                self.od.set(object::ERROR_CODE, 0, 0);
            }
        }
        if self.fault_reaction_done_ns.is_some_and(|at| now_ns >= at) {
            self.fault_reaction_done_ns = None;
            if self.state == State::FaultReactionActive {
                self.state = State::Fault;
            }
        }
        if self.quick_stop_done_ns.is_some_and(|at| now_ns >= at) {
            self.quick_stop_done_ns = None;
            if self.state == State::QuickStopActive {
                self.state = State::SwitchOnDisabled;
            }
        }
        if self.mode_shown_ns.is_some_and(|at| now_ns >= at) {
            self.mode_shown_ns = None;
            self.mode_display = self.od.get(object::MODES_OF_OPERATION, 0).unwrap_or(0) as u8 as i8;
        }
        self.sync_objects();
    }

    /// CiA 402 0x6007: what the drive does when its connection is lost (0: nothing).
    fn abort_connection_option(&self) -> i16 {
        self.od.get(object::ABORT_CONNECTION_OPTION_CODE, 0).unwrap_or(1) as u16 as i16
    }

    /// Quick stop as the quick stop option code 0x605A says: 0 Switch on disabled at once,
    /// 1–4 after the ramp, 5–8 stay in Quick stop active.
    fn quick_stop(&mut self, now_ns: u64) {
        match self.od.get(object::QUICK_STOP_OPTION_CODE, 0).unwrap_or(crate::quirks::IDEAL_QUICK_STOP_OPTION as u32) {
            0 => self.state = State::SwitchOnDisabled,
            1..=4 => {
                self.state = State::QuickStopActive;
                self.quick_stop_done_ns = Some(now_ns + QUICK_STOP_RAMP.as_nanos() as u64);
            }
            _ => self.state = State::QuickStopActive,
        }
    }

    fn statusword(&self) -> u16 {
        self.state.statusword_bits() | cia402::status_bit::REMOTE | if self.state.applies_force() { cia402::status_bit::VOLTAGE_ENABLED } else { 0 }
    }

    /// Mirrors the drive's state into its dictionary.
    fn sync_objects(&mut self) {
        let sw = self.statusword();
        self.od.set(object::STATUSWORD, 0, sw as u32);
        self.od.set(object::MODES_OF_OPERATION_DISPLAY, 0, self.mode_display as u8 as u32);
    }

    /// A mode was written to 0x6060: shown at once, or −1 until the switch is done.
    fn on_mode_written(&mut self, now_ns: u64) {
        self.mode_written = true;
        let ms = self.quirks.slow_mode_switch_ms;
        if ms == 0 {
            self.mode_display = self.od.get(object::MODES_OF_OPERATION, 0).unwrap_or(0) as u8 as i8;
        } else {
            self.mode_display = -1;
            self.mode_shown_ns = Some(now_ns + ms as u64 * 1_000_000);
        }
        self.sync_objects();
    }

    /// The heartbeat consumer entry 0x1016:1: (producer node, time in ms), if configured.
    fn consumer(&self) -> Option<(u8, u64)> {
        let e = self.od.get(object::HEARTBEAT_CONSUMER_TIME, 1)?;
        let (node, ms) = ((e >> 16) as u8, (e & 0xFFFF) as u64);
        if node == 0 || ms == 0 {
            None
        } else {
            Some((node, ms))
        }
    }

    /// The drive runs cyclic synchronous torque (its display says so: a mode being switched is not yet run).
    fn cyclic_torque_mode(&self) -> bool {
        self.mode_display == bridge::canopen::MODE_CYCLIC_SYNC_TORQUE
    }

    fn apply_controlword(&mut self, cw: u16, now_ns: u64) {
        let reset_edge = cw & 0x80 != 0 && self.controlword & 0x80 == 0;
        let mut next = self.state.on_controlword(cw, self.controlword);
        // Operation needs the cyclic synchronous torque mode.
        if next == State::OperationEnabled && !self.cyclic_torque_mode() {
            next = self.state;
        }
        // mode-before-enable: Switch on disabled is left only once a mode was written.
        if self.quirks.mode_before_enable && !self.mode_written && self.state == State::SwitchOnDisabled {
            next = self.state;
        }
        // fault-reset-delay: the reset is under way; further edges do not restart it.
        if self.state == State::Fault && reset_edge && self.quirks.fault_reset_delay_ms > 0 {
            next = State::Fault;
            self.fault_reset_done_ns.get_or_insert(now_ns + self.quirks.fault_reset_delay_ms as u64 * 1_000_000);
        }
        if self.state == State::Fault && next != State::Fault {
            self.od.set(object::ERROR_REGISTER, 0, 0);
            self.od.set(object::ERROR_CODE, 0, 0);
        }
        if next == State::QuickStopActive && self.state != State::QuickStopActive {
            self.quick_stop(now_ns);
            next = self.state;
        }
        self.state = next;
        self.controlword = cw;
        self.od.set(object::CONTROLWORD, 0, cw as u32);
        self.sync_objects();
    }
}

pub struct Emulator {
    cfg: EmulatorConfig,
    drives: Vec<Drive>,
    pub plant: Plant,
    period_s: f64,
    /// Instants inside the latest SYNC handling (for the longest one's breakdown).
    sync_phase_ns: [u64; 4],
    /// Simulated time of the plant (s).
    plant_time: f64,
    /// The bus clock's reading (ns) at plant time zero.
    origin_ns: u64,
    syncs: u64,
    /// Lockstep: the six commands for the next SYNC acted and the plant was carried over their
    /// period as soon as the sixth came (`step_ahead_in_lockstep`); the SYNC only latches.
    stepped_ahead: bool,
    pub report: EmulatorReport,
    next_heartbeat_ns: u64,
    telemetry: Option<TelemetryPublisher<PlantSample>>,
    /// When the watchdogs were last judged (bus clock, ns).
    last_judged_ns: u64,
    /// How long past its requested wake-up the drive loop woke in its current turn.
    held: Duration,
    /// Drives not yet booted (late-boot): silent and deaf until then (bus clock, ns).
    boot_due_ns: Vec<Option<u64>>,
    /// Each drive's LSS slave.
    lss: Vec<LssSlave>,
    /// LSS requests heard so far: with the seed and the drive, what draws an answer's delay.
    lss_requests: u64,
    /// The node ids the drives had when the emulator was made: a modelled bus names its drives
    /// by them (a drive renumbered by LSS is still the same drive on the same bus).
    first_nodes: Vec<u8>,
    stamp_lags: StampLags,
    /// Real time: each SYNC's latch and the instants its commands acted, up to the capacity
    /// reserved (`record_timing`); the replay's input (`bridge::loop_timing`).
    timing: Vec<DriveSyncTiming>,
    /// The last SYNC has its row in `timing` (false once the room ran out).
    timing_current: bool,
    /// SYNCs that found no room in `timing`.
    pub timing_dropped: u64,
    /// The plant's ground truth at each SYNC on the bus's clock (ns), up to the capacity
    /// reserved (`record_ground_truth`): a recording's `/plant`.
    ground_truth: Vec<(u64, PlantSample)>,
}

impl Emulator {
    pub fn new(cfg: EmulatorConfig) -> Emulator {
        let mut plant = Plant::new(&cfg.rig, PlantState::at_rest(cfg.initial_pose), cfg.integrator_step_s, true);
        for leg in 0..cfg.bus.nodes.len().min(6) {
            // Brakes hold the legs until a drive enables operation.
            let _ = plant.set_brake(leg, true);
        }
        let drives: Vec<Drive> = cfg.bus.nodes.iter().enumerate().map(|(leg, n)| Drive::new(*n, leg, &cfg, 0)).collect();
        let boot_due_ns = vec![None; drives.len()];
        let id = |n: &NodeId| if cfg.unconfigured { bridge::lss::UNCONFIGURED } else { n.get() };
        let lss = cfg.bus.nodes.iter().map(|n| LssSlave { active: id(n), pending: id(n), configuration: false, selective_matched: 0, fastscan: Default::default(), bit_timing: None, stored: false, replies: Default::default() }).collect();
        let first_nodes = cfg.bus.nodes.iter().map(|n| n.get()).collect();
        Emulator { cfg, drives, plant, period_s: 1e-3, plant_time: 0.0, origin_ns: 0, syncs: 0, stepped_ahead: false, sync_phase_ns: [0; 4], report: EmulatorReport::default(), next_heartbeat_ns: 0, telemetry: None, last_judged_ns: 0, held: Duration::ZERO, boot_due_ns, lss, lss_requests: 0, first_nodes, stamp_lags: StampLags::new(), timing: Vec::new(), timing_current: false, timing_dropped: 0, ground_truth: Vec::new() }
    }

    /// Record the timing of up to `max_syncs` SYNCs in real time (room reserved now).
    pub fn record_timing(mut self, max_syncs: usize) -> Emulator {
        self.timing = Vec::with_capacity(max_syncs);
        self
    }

    /// The SYNCs recorded so far (`record_timing`).
    pub fn timing(&self) -> &[DriveSyncTiming] {
        &self.timing
    }

    /// Keep the plant's ground truth at up to `max_syncs` SYNCs (room reserved now).
    pub fn record_ground_truth(mut self, max_syncs: usize) -> Emulator {
        self.ground_truth = Vec::with_capacity(max_syncs);
        self
    }

    /// The ground truth kept so far, `(bus clock ns, sample)` (`record_ground_truth`).
    pub fn ground_truth(&self) -> &[(u64, PlantSample)] {
        &self.ground_truth
    }

    /// The instant something acts on the plant that reached the drives at `at_ns`: then, or
    /// where the plant already is if it was carried past (a catch-up).
    fn acting_instant_ns(&self, at_ns: u64) -> u64 {
        at_ns.max(self.plant_ns())
    }

    /// Publish the plant's ground truth at every SYNC.
    pub fn with_telemetry(mut self, publisher: TelemetryPublisher<PlantSample>) -> Emulator {
        self.telemetry = Some(publisher);
        self
    }

    fn publish_ground_truth(&mut self) {
        let keep = self.ground_truth.len() < self.ground_truth.capacity();
        if self.telemetry.is_none() && !keep {
            return;
        }
        let f = self.applied_forces();
        let mut sample = PlantSample {
            sync: self.syncs,
            t_s: self.plant_time,
            pose: self.plant.state.pose.into(),
            rates: self.plant.state.rates.into(),
            applied_forces: f.into(),
            faults_total: self.report.faults as u32,
            ..PlantSample::default()
        };
        for (i, d) in self.drives.iter().enumerate().take(6) {
            sample.statuswords[i] = d.statusword();
            if self.plant.brake_engaged(i) {
                sample.brakes |= 1 << i;
            }
        }
        if keep {
            self.ground_truth.push((self.plant_ns(), sample));
        }
        if let Some(p) = self.telemetry.as_mut() {
            p.publish(&sample);
        }
    }

    fn send(&self, t: &mut dyn Transport, m: Message) -> Result<(), EmulatorError> {
        Ok(t.send(&self.cfg.bus.encode(&m))?)
    }

    fn boot(&mut self, t: &mut dyn Transport, leg: usize) -> Result<(), EmulatorError> {
        self.drives[leg] = Drive::new(self.drives[leg].node, leg, &self.cfg, t.now_ns());
        let _ = self.plant.set_brake(leg, true);
        let d = &self.drives[leg];
        if !d.quirks.no_boot_up {
            self.send(t, Message::Heartbeat { node: d.node, state: NmtState::BootUp })?;
        }
        if d.quirks.fault_at_boot {
            self.send(t, Message::Emcy { node: d.node, code: emcy_code::DC_LINK_UNDER_VOLTAGE, register: 0x01, vendor: [0; 5] })?;
        }
        Ok(())
    }

    /// Whether drive `leg` is on the bus yet (a late-booting drive is not, until it boots; one
    /// without a node id answers only LSS).
    fn present(&self, leg: usize) -> bool {
        self.boot_due_ns.get(leg).is_none_or(|due| due.is_none()) && self.lss.get(leg).is_none_or(|l| l.active != bridge::lss::UNCONFIGURED)
    }

    /// A drive's LSS address (0x1018:1..=4).
    fn lss_address(&self, leg: usize) -> bridge::lss::Address {
        let od = &self.drives[leg].od;
        std::array::from_fn(|k| od.get(object::IDENTITY, k as u8 + 1).unwrap_or(0))
    }

    /// LSS (CiA 305), as CANopenNode's slave has it: the global switch in any state; selective
    /// switch and fastscan in the waiting state (fastscan only by a drive with neither an active
    /// nor a pending node id); configure, inquire and store in the configuration state.
    fn on_lss(&mut self, t: &mut dyn Transport, payload: [u8; 8], heard: u64) -> Result<(), EmulatorError> {
        use bridge::lss::{Request, Response, UNCONFIGURED};
        let Ok(request) = bridge::lss::Request::decode(&payload) else {
            self.report.lss_ignored += 1;
            return Ok(());
        };
        self.lss_requests += 1;
        for leg in 0..self.drives.len() {
            if heard >> leg.min(63) & 1 == 0 || self.boot_due_ns[leg].is_some() {
                continue;
            }
            let address = self.lss_address(leg);
            let l = &mut self.lss[leg];
            let answer = match request {
                Request::SwitchGlobal { configuration } => {
                    l.configuration = configuration;
                    l.selective_matched = 0;
                    if !configuration && l.active == UNCONFIGURED && l.pending != UNCONFIGURED {
                        // A drive given its first node id takes it at once (it resets its communication).
                        self.activate_node_id(t, leg)?;
                    }
                    None
                }
                Request::SwitchSelective { part, value } if !l.configuration => {
                    l.selective_matched = if address[part as usize] == value && l.selective_matched == part as u8 { part as u8 + 1 } else { 0 };
                    if l.selective_matched == 4 {
                        l.configuration = true;
                        l.selective_matched = 0;
                        Some(Response::SelectiveAnswer)
                    } else {
                        None
                    }
                }
                Request::Fastscan { id, bit_checked, sub, next } if !l.configuration && l.active == UNCONFIGURED && l.pending == UNCONFIGURED => {
                    let step = l.fastscan.step(&address, id, bit_checked, sub, next);
                    if step.selected {
                        l.configuration = true;
                    }
                    step.answer.then_some(Response::IdentifySlave)
                }
                _ if !l.configuration => None,
                Request::ConfigureNodeId { node } => {
                    let ok = (1..=127).contains(&node) || node == UNCONFIGURED;
                    if ok {
                        l.pending = node;
                    }
                    Some(Response::NodeIdConfigured { error: (!ok) as u8, spec: 0 })
                }
                Request::ConfigureBitTiming { table, index } => {
                    let ok = table == 0 && bridge::lss::BIT_TIMING_TABLE.get(index as usize).is_some_and(|r| r.is_some());
                    if ok {
                        l.bit_timing = Some(index);
                    }
                    Some(Response::BitTimingConfigured { error: (!ok) as u8, spec: 0 })
                }
                // The emulated bus has no bit rate to switch: the drive keeps what it was told.
                Request::ActivateBitTiming { .. } => None,
                Request::StoreConfiguration => {
                    l.stored = true;
                    Some(Response::Stored { error: 0, spec: 0 })
                }
                Request::Inquire { part } => Some(Response::Identity { part, value: address[part as usize] }),
                Request::InquireNodeId => Some(Response::NodeId { node: l.active }),
                Request::IdentifyNonConfigured => (l.active == UNCONFIGURED).then_some(Response::NonConfigured),
                Request::SwitchSelective { .. } | Request::Fastscan { .. } => None,
            };
            if let Some(r) = answer {
                self.answer_lss(t, leg, r.encode())?;
            }
        }
        Ok(())
    }

    /// Drive `leg` answers the LSS request just heard after its own delay (its state changed
    /// when it heard it): six drives answer one request with six frames, one by one, as real
    /// slaves do, not with one frame at one instant.
    fn answer_lss(&mut self, t: &mut dyn Transport, leg: usize, payload: [u8; 8]) -> Result<(), EmulatorError> {
        self.report.lss_answers += 1;
        let now = t.now_ns();
        let window = self.drives[leg].quirks.lss_answer_window_ns();
        let delay = lss_answer_delay_ns(self.cfg.lss_answer_seed, leg, self.lss_requests, window);
        let replies = &mut self.lss[leg].replies;
        // A drive answers in the order it was asked.
        let due = replies.back().map_or(now + delay, |r| r.0.max(now + delay));
        if due <= now {
            return self.send(t, Message::LssResponse { payload });
        }
        replies.push_back((due, payload));
        Ok(())
    }

    /// The LSS answers of drive `leg` that are due at `now_ns`.
    fn send_due_lss_answers(&mut self, t: &mut dyn Transport, leg: usize, now_ns: u64) -> Result<(), EmulatorError> {
        while let Some(&(due, payload)) = self.lss[leg].replies.front() {
            if due > now_ns {
                break;
            }
            self.lss[leg].replies.pop_front();
            self.send(t, Message::LssResponse { payload })?;
        }
        Ok(())
    }

    /// Drive `leg` takes its pending node id: it renumbers on the bus and boots with it.
    fn activate_node_id(&mut self, t: &mut dyn Transport, leg: usize) -> Result<(), EmulatorError> {
        let id = self.lss[leg].pending;
        let Ok(node) = NodeId::new(id) else {
            self.lss[leg].active = bridge::lss::UNCONFIGURED;
            return Ok(());
        };
        // Another drive not yet configured may hold that id as a placeholder: it gets a free one.
        let mut nodes = self.cfg.bus.nodes.clone();
        if let Some(other) = nodes.iter().position(|n| *n == node).filter(|&o| o != leg) {
            let free = (1..=127u8).rev().filter_map(|n| NodeId::new(n).ok()).find(|n| !nodes.contains(n)).expect("fewer than 127 drives");
            nodes[other] = free;
            self.drives[other].node = free;
        }
        nodes[leg] = node;
        let Ok(bus) = BusConfig::new(nodes, &self.cfg.mapping) else { return Ok(()) };
        self.cfg.bus = bus;
        self.drives[leg].node = node;
        self.lss[leg].active = id;
        self.lss[leg].configuration = false;
        self.boot(t, leg)
    }

    /// The drives on the bus now, a bit per drive index.
    fn present_mask(&self) -> u64 {
        (0..self.drives.len()).filter(|&i| self.present(i)).fold(0u64, |m, i| m | 1 << i.min(63))
    }

    /// Forces the legs carry now: commands of drives in Operation enabled; braked legs zero.
    fn applied_forces(&self) -> Vector6<f64> {
        let mut f = Vector6::zeros();
        for (i, d) in self.drives.iter().enumerate().take(6) {
            if d.state.applies_force() {
                f[i] = self.plant.applied_force(d.command_n);
            }
        }
        f
    }

    /// Advances the plant by `dt` with the forces the legs carry now.
    fn advance_plant_by(&mut self, dt: f64) -> Result<(), EmulatorError> {
        if dt > 0.0 {
            let f = self.applied_forces();
            self.plant.advance(&f, dt)?;
            self.plant_time += dt;
        }
        Ok(())
    }

    /// Real time: bring the plant to the bus clock's `to_ns`. A drive whose SYNC or command goes
    /// stale on the way reacts at that instant (its abort connection option, 0x6007), as a drive
    /// with its own clock would, however late this thread got here: a host stall that held the
    /// emulator cannot keep a stale force on the plant.
    fn catch_up_to(&mut self, t: &mut dyn Transport, to_ns: u64) -> Result<(), EmulatorError> {
        if self.cfg.lockstep {
            return Ok(());
        }
        // Latching at handling instants, a drive judges staleness only when nothing is queued
        // (`check_watchdogs`), as it did before: its own lateness would otherwise trip it.
        if self.cfg.latch_at == LatchAt::Stamp {
            self.react_to_connection_losses(t, to_ns)?;
        }
        self.advance_plant_to(to_ns)
    }

    /// Real time, nothing queued at `idle_at_ns`: the plant is carried towards it in whole
    /// integrator steps while the drives' thread has nothing else to do. The next frame then
    /// finds the plant less than a step behind: a SYNC's latch and TPDO1s follow the SYNC at
    /// once (not after a period's integration on its round trip), and the first frame after a
    /// quiet spell (the boot's seconds of SDO traffic) does not integrate the spell whole
    /// (seen: 15 ms holding the drives' thread, the first cycles' feedback missed).
    pub(crate) fn keep_plant_current(&mut self, t: &mut dyn Transport, idle_at_ns: u64) -> Result<(), EmulatorError> {
        if self.cfg.lockstep {
            return Ok(());
        }
        let step_ns = self.step_ns();
        let plant_ns = self.plant_ns();
        let steps = idle_at_ns.saturating_sub(plant_ns) / step_ns;
        if steps == 0 {
            return Ok(());
        }
        self.catch_up_to(t, plant_ns + steps * step_ns)
    }

    /// The integrator's step on the bus clock (ns, at least 1).
    fn step_ns(&self) -> u64 {
        (self.cfg.integrator_step_s * 1e9).max(1.0) as u64
    }

    /// The bus clock's instant the plant has been carried to.
    fn plant_ns(&self) -> u64 {
        self.origin_ns + (self.plant_time * 1e9).round() as u64
    }

    /// Real time with a drive enabled: when the drives' loop wakes to carry the plant up to
    /// `PLANT_LEAD` before the next SYNC is due (None: no such wake-up).
    pub(crate) fn plant_lead_due_ns(&self) -> Option<u64> {
        if self.cfg.lockstep || self.syncs == 0 || !self.drives.iter().any(|d| d.state.applies_force()) {
            return None;
        }
        let last_sync_ns = self.drives.iter().map(|d| d.last_sync_ns).max()?;
        let due = (last_sync_ns + (self.period_s * 1e9) as u64).checked_sub(PLANT_LEAD.as_nanos() as u64)?;
        (self.plant_ns() + self.step_ns() <= due).then_some(due)
    }

    /// Every connection loss before `before_ns`, each at its instant (the plant carried there).
    fn react_to_connection_losses(&mut self, t: &mut dyn Transport, before_ns: u64) -> Result<(), EmulatorError> {
        while let Some((at_ns, leg, code)) = self.first_connection_loss(before_ns) {
            self.advance_plant_to(at_ns)?;
            self.connection_lost(t, leg, code, at_ns)?;
        }
        Ok(())
    }

    fn advance_plant_to(&mut self, to_ns: u64) -> Result<(), EmulatorError> {
        let t = to_ns.saturating_sub(self.origin_ns) as f64 * 1e-9;
        if t < self.plant_time {
            // Carried past this instant already (a catch-up to a later one): it acts now.
            self.report.stamp_lag.behind_plant += 1;
            self.report.stamp_lag.max_behind_plant_us = self.report.stamp_lag.max_behind_plant_us.max((self.plant_time - t) * 1e6);
        }
        self.advance_plant_by(t - self.plant_time)
    }

    /// A drive's stale-command and stale-SYNC limits (ns): the RPDO1 event timer 0x1400:05 when
    /// set, otherwise `watchdog_periods` periods; the SYNC's `watchdog_periods` (or sync-alarm's).
    fn stale_limits_ns(&self, d: &Drive) -> (u64, u64) {
        let periods = (self.period_s * self.cfg.watchdog_periods as f64 * 1e9) as u64;
        let sync = match d.quirks.sync_alarm_periods {
            Some(p) => periods.min((self.period_s * p as f64 * 1e9) as u64),
            None => periods,
        };
        let command = match d.od.get(object::RPDO1_COMMUNICATION, object::PDO_EVENT_TIMER).unwrap_or(0) {
            0 => periods,
            ms => ms as u64 * 1_000_000,
        };
        (command, sync)
    }

    /// The earliest instant before `to_ns` at which an enabled drive's SYNC or command goes
    /// stale, if its abort connection option says to act on it.
    fn first_connection_loss(&self, to_ns: u64) -> Option<(u64, usize, u16)> {
        let mut first: Option<(u64, usize, u16)> = None;
        for (leg, d) in self.drives.iter().enumerate().take(6) {
            if d.nmt != NmtState::Operational || !d.state.applies_force() || d.abort_connection_option() == 0 {
                continue;
            }
            let (command_ns, sync_ns) = self.stale_limits_ns(d);
            for (at, code) in [(d.last_sync_ns + sync_ns, emcy_code::SYNC_TIMEOUT), (d.last_command_ns + command_ns, emcy_code::RPDO_TIMEOUT)] {
                if at < to_ns && first.is_none_or(|(f, _, _)| at < f) {
                    first = Some((at, leg, code));
                }
            }
        }
        first
    }

    /// A drive lost its SYNC or its commands at `at_ns` (the plant is there): it does what its
    /// abort connection option code 0x6007 says (1 fault, 2 disable voltage, 3 quick stop) and
    /// says why by EMCY. The leg comes to rest by its holding brake in each case.
    fn connection_lost(&mut self, t: &mut dyn Transport, leg: usize, code: u16, at_ns: u64) -> Result<(), EmulatorError> {
        self.report.connection_aborts += 1;
        match self.drives[leg].abort_connection_option() {
            1 => return self.fault(t, leg, code, at_ns),
            2 => self.drives[leg].state = State::SwitchOnDisabled,
            _ => self.drives[leg].quick_stop(at_ns),
        }
        self.drives[leg].sync_objects();
        self.plant.set_brake(leg, true)?;
        self.report.fault_log.push(FaultRecord { leg, at_ns, code, since_last_sync: Duration::from_nanos(at_ns.saturating_sub(self.drives[leg].last_sync_ns)), held_for: self.held });
        let node = self.drives[leg].node;
        self.send(t, Message::Emcy { node, code, register: 0x11, vendor: [0; 5] })?;
        self.send_status_changes(t)
    }

    /// TPDO2 on change (and, from `send_heartbeats`, on its 100 ms event timer, so a lost
    /// status frame is repeated).
    fn send_status_changes(&mut self, t: &mut dyn Transport) -> Result<(), EmulatorError> {
        for i in 0..self.drives.len() {
            let d = &self.drives[i];
            let sw = d.statusword();
            if d.nmt == NmtState::Operational && d.sent_statusword != Some(sw) {
                let node = d.node;
                if let Some(pdos) = &self.drives[i].pdos {
                    t.send(&pdos.encode(&Message::Status { node, statusword: sw }))?;
                }
                self.drives[i].sent_statusword = Some(sw);
            }
        }
        Ok(())
    }

    /// Stroke limits at `at_ns` (where the plant is): a leg outside them faults its drive (brake, EMCY).
    fn check_limits(&mut self, t: &mut dyn Transport, at_ns: u64) -> Result<(), EmulatorError> {
        let q = self.plant.legs()?.q;
        let (lo, hi) = (self.cfg.rig.stroke_min_m, self.cfg.rig.stroke_max_m);
        for i in 0..self.drives.len().min(6) {
            let out = q[i] < lo || q[i] > hi;
            if out && !matches!(self.drives[i].state, State::Fault | State::FaultReactionActive) {
                self.fault(t, i, emcy_code::STROKE_LIMIT, at_ns)?;
            }
        }
        Ok(())
    }

    /// `detected_ns`: when the fault was found (the plant has been brought to that instant).
    fn fault(&mut self, t: &mut dyn Transport, leg: usize, code: u16, detected_ns: u64) -> Result<(), EmulatorError> {
        // Fault reaction (0x605E): the brake engages now (the emulated leg has no deceleration
        // ramp of its own); with a ramp option the drive shows Fault reaction active for the ramp.
        let ramp = matches!(self.drives[leg].od.get(object::FAULT_REACTION_OPTION_CODE, 0), Some(1 | 2));
        let was_faulted = self.drives[leg].state == State::Fault;
        self.drives[leg].state = self.drives[leg].state.fault();
        self.drives[leg].fault_reset_done_ns = None;
        self.drives[leg].quick_stop_done_ns = None;
        let _ = self.plant.set_brake(leg, true);
        if ramp && !was_faulted {
            self.drives[leg].fault_reaction_done_ns = Some(detected_ns + QUICK_STOP_RAMP.as_nanos() as u64);
        } else {
            self.drives[leg].state = State::Fault;
        }
        self.drives[leg].od.set(object::ERROR_REGISTER, 0, 0x01);
        self.drives[leg].od.set(object::ERROR_CODE, 0, code as u32);
        self.drives[leg].sync_objects();
        self.report.faults += 1;
        self.report.fault_log.push(FaultRecord { leg, at_ns: detected_ns, code, since_last_sync: Duration::from_nanos(detected_ns.saturating_sub(self.drives[leg].last_sync_ns)), held_for: self.held });
        let node = self.drives[leg].node;
        self.send(t, Message::Emcy { node, code, register: 0x01, vendor: [0; 5] })
    }

    /// CiA 301 0x1019: a drive that expects a counter checks it follows the last one (1 after
    /// the overflow value); a SYNC of the wrong length is an EMCY 0x8240, once per drive until
    /// SYNCs are right again.
    fn check_sync_counter(&mut self, t: &mut dyn Transport, counter: Option<u8>, heard: u64) -> Result<(), EmulatorError> {
        for i in 0..self.drives.len() {
            if heard >> i.min(63) & 1 == 0 || self.drives[i].nmt != NmtState::Operational {
                continue;
            }
            let overflow = self.drives[i].od.get(object::SYNC_COUNTER_OVERFLOW, 0).unwrap_or(0) as u8;
            match (overflow, counter) {
                (0, None) => self.drives[i].sync_length_wrong = false,
                (0, Some(_)) | (_, None) => {
                    self.report.sync_length_errors += 1;
                    if !self.drives[i].sync_length_wrong {
                        self.drives[i].sync_length_wrong = true;
                        let node = self.drives[i].node;
                        self.send(t, Message::Emcy { node, code: emcy_code::SYNC_LENGTH, register: 0x11, vendor: [0; 5] })?;
                    }
                }
                (overflow, Some(c)) => {
                    self.drives[i].sync_length_wrong = false;
                    if let Some(last) = self.drives[i].last_sync_counter {
                        let expected = if last >= overflow { 1 } else { last + 1 };
                        if c != expected {
                            self.report.sync_counter_gaps += 1;
                        }
                    }
                    self.drives[i].last_sync_counter = Some(c);
                }
            }
        }
        Ok(())
    }

    /// `heard`: the drives (bit per drive index) on the bus the SYNC came on; `at_ns`: the
    /// instant it reached them, where the plant is latched.
    fn on_sync(&mut self, t: &mut dyn Transport, heard: u64, at_ns: u64) -> Result<(), EmulatorError> {
        // Synchronous RPDO1s take effect now. In real time the plant has been carried up to
        // this instant with the forces before (catch_up_to inside); lockstep has no time of its
        // own, so there the command acts over the period it was computed for, like on arrival.
        for leg in 0..self.drives.len().min(6) {
            if heard >> leg & 1 == 1 {
                if let Some((cw, torque)) = self.drives[leg].pending_command.take() {
                    self.actuate(t, leg, cw, torque, at_ns)?;
                }
            }
        }
        if self.cfg.lockstep {
            // Exactly one period (not a difference of times, which rounds differently), unless
            // the six commands carried the plant over it already.
            if self.syncs > 0 && !std::mem::take(&mut self.stepped_ahead) {
                self.advance_plant_by(self.period_s)?;
            }
        } else {
            self.catch_up_to(t, at_ns)?;
            self.timing_current = self.timing.len() < self.timing.capacity();
            if self.timing_current {
                self.timing.push(DriveSyncTiming { latch_ns: self.acting_instant_ns(at_ns), actuation_ns: [None; 6] });
            } else if self.timing.capacity() > 0 {
                self.timing_dropped += 1;
            }
        }
        self.sync_phase_ns[0] = bridge::timing::now_ns();
        self.syncs += 1;
        self.report.syncs += 1;
        for (i, d) in self.drives.iter_mut().enumerate() {
            if heard >> i.min(63) & 1 == 1 {
                d.last_sync_ns = at_ns;
                d.cyclic_command_since_sync = false;
            }
        }
        self.check_limits(t, at_ns)?;
        let m = self.plant.measure()?;
        let s = self.plant.scaling;
        // The TPDO1 of every operational drive as one burst (one sendmmsg on the UDP bus).
        let mut burst = [bridge::frame::Frame::standard(0, &[]); 6];
        let mut n = 0;
        for i in 0..self.drives.len().min(6) {
            if self.drives[i].nmt == NmtState::Operational && heard >> i & 1 == 1 {
                let node = self.drives[i].node;
                if let Some(pdos) = &self.drives[i].pdos {
                    burst[n] = pdos.encode(&Message::Feedback { node, position: s.encode_position(m.q[i]), velocity: s.encode_velocity(m.qd[i]) });
                    n += 1;
                }
            }
        }
        self.sync_phase_ns[1] = bridge::timing::now_ns();
        t.send_all(&burst[..n])?;
        self.sync_phase_ns[2] = bridge::timing::now_ns();
        self.publish_ground_truth();
        self.sync_phase_ns[3] = bridge::timing::now_ns();
        self.send_status_changes(t)
    }

    /// An RPDO1 that reached the drive at `at_ns`.
    fn on_command(&mut self, t: &mut dyn Transport, leg: usize, cw: u16, torque: i16, at_ns: u64) -> Result<(), EmulatorError> {
        if self.drives[leg].nmt != NmtState::Operational {
            return Ok(());
        }
        self.report.commands += 1;
        if !self.cfg.lockstep && self.drives[leg].state.applies_force() {
            let gap_us = at_ns.saturating_sub(self.drives[leg].last_command_ns) as f64 * 1e-3;
            self.report.max_command_gap_us = self.report.max_command_gap_us.max(gap_us);
        }
        self.drives[leg].cyclic_command_since_sync = cw & 0x8F == cia402::command::ENABLE_OPERATION && cw & crate::dictionary::HALT_BIT == 0;
        if self.drives[leg].commands_at_sync {
            // The latest one before the SYNC is the one that acts. Its staleness is judged to here.
            self.catch_up_to(t, at_ns)?;
            self.drives[leg].pending_command = Some((cw, torque));
            self.drives[leg].last_command_ns = at_ns;
        } else {
            self.actuate(t, leg, cw, torque, at_ns)?;
        }
        self.step_ahead_in_lockstep(t, at_ns)
    }

    /// Lockstep: once all six drives in Operation enabled have their command for the period to
    /// the next SYNC (in effect on arrival, or held for the SYNC when RPDO1 is synchronous), the
    /// forces over that period are known, so the plant is carried over it now, while the
    /// controller finishes its cycle, rather than after the SYNC: the same forces over the same
    /// period (the same trace, to the bit), with the plant's step off the SYNC's round trip.
    /// Only cyclic commands (Enable operation, no halt) step ahead; a further command before the
    /// same SYNC (the safe stop's) then acts from that SYNC on.
    fn step_ahead_in_lockstep(&mut self, t: &mut dyn Transport, at_ns: u64) -> Result<(), EmulatorError> {
        let ready = |d: &Drive| d.state == State::OperationEnabled && d.cyclic_command_since_sync && (!d.commands_at_sync || d.pending_command.is_some());
        if !self.cfg.lockstep || self.stepped_ahead || self.syncs == 0 || self.drives.len() < 6 || !self.drives[..6].iter().all(ready) {
            return Ok(());
        }
        for leg in 0..6 {
            if let Some((cw, torque)) = self.drives[leg].pending_command.take() {
                self.actuate(t, leg, cw, torque, at_ns)?;
            }
        }
        self.advance_plant_by(self.period_s)?;
        self.stepped_ahead = true;
        self.report.periods_stepped_ahead += 1;
        Ok(())
    }

    /// A command takes effect at `at_ns`: the controlword's transition, the force from then on.
    fn actuate(&mut self, t: &mut dyn Transport, leg: usize, cw: u16, torque: i16, at_ns: u64) -> Result<(), EmulatorError> {
        self.catch_up_to(t, at_ns)?;
        let acted_ns = self.acting_instant_ns(at_ns);
        let now = at_ns;
        let d = &mut self.drives[leg];
        d.apply_controlword(cw, now);
        d.last_command_ns = now;
        if d.state.applies_force() {
            self.report.ever_enabled.resize(self.cfg.bus.nodes.len(), false);
            self.report.ever_enabled[leg] = true;
        }
        d.command_n = self.plant.scaling.decode_force(torque);
        if !self.cfg.lockstep && self.timing_current && d.state.applies_force() {
            if let Some(row) = self.timing.last_mut() {
                row.actuation_ns[leg].get_or_insert(acted_ns);
            }
        }
        // The limit is the drive's own (0x6072, ‰ of the rated force 0x6076), as a controller set it.
        let rated_n = d.od.get(object::MOTOR_RATED_TORQUE, 0).map_or(self.cfg.rig.rated_force_n, |v| v as f64);
        let max_n = d.od.get(object::MAX_TORQUE, 0).map_or(self.cfg.rig.max_force_n, |pm| pm as f64 * rated_n / 1000.0);
        if d.state.applies_force() && d.command_n.abs() > max_n {
            d.over_force_periods += 1;
        } else {
            d.over_force_periods = 0;
        }
        if d.over_force_periods > self.cfg.watchdog_periods {
            return self.fault(t, leg, emcy_code::OVER_FORCE, now);
        }
        d.od.set(object::TARGET_TORQUE, 0, torque as u16 as u32);
        let enabled = d.state.applies_force();
        self.plant.set_brake(leg, !enabled)?;
        self.send_status_changes(t)
    }

    fn on_nmt(&mut self, t: &mut dyn Transport, command: NmtCommand, node: Option<NodeId>, heard: u64) -> Result<(), EmulatorError> {
        // A reset of all nodes: a drive with a new node id pending takes it (CiA 305).
        if node.is_none() && matches!(command, NmtCommand::ResetNode | NmtCommand::ResetCommunication) {
            for leg in 0..self.lss.len() {
                if self.lss[leg].pending != self.lss[leg].active && self.boot_due_ns[leg].is_none() {
                    self.activate_node_id(t, leg)?;
                }
            }
        }
        for i in 0..self.drives.len() {
            if node.is_some_and(|n| n != self.drives[i].node) || heard >> i.min(63) & 1 == 0 {
                continue;
            }
            match command {
                NmtCommand::Start => {
                    let node = self.drives[i].node;
                    self.drives[i].pdos = BusConfig::new(vec![node], &crate::dictionary::mapping_of(&self.drives[i].od)).ok();
                    if self.drives[i].pdos.is_none() {
                        // Parameter error: the mapping it was left with is not one it can run.
                        self.send(t, Message::Emcy { node, code: emcy_code::PARAMETER_ERROR, register: 0x01, vendor: [0; 5] })?;
                        continue;
                    }
                    let transmission = self.drives[i].od.get(object::RPDO1_COMMUNICATION, 2).unwrap_or(255);
                    // rpdo-on-receipt: synchronous or not, the command acts when it comes.
                    self.drives[i].commands_at_sync = transmission <= 240 && !self.drives[i].quirks.rpdo_on_receipt;
                    // A SYNC alarm and a stale command count from entering operational.
                    self.drives[i].last_sync_ns = t.now_ns();
                    self.drives[i].last_command_ns = t.now_ns();
                    self.drives[i].pending_command = None;
                    self.drives[i].cyclic_command_since_sync = false;
                    self.drives[i].nmt = NmtState::Operational;
                    self.drives[i].started = true;
                    self.drives[i].sent_statusword = None;
                }
                NmtCommand::Stop => {
                    self.drives[i].nmt = NmtState::Stopped;
                    // A stopped node takes no commands: its drive disables and brakes. A fault
                    // stays (only a fault reset leaves Fault; a fault reaction runs on to it).
                    if !matches!(self.drives[i].state, State::Fault | State::FaultReactionActive) {
                        self.drives[i].state = State::SwitchOnDisabled;
                    }
                    self.drives[i].sync_objects();
                    if i < 6 {
                        let _ = self.plant.set_brake(i, true);
                    }
                }
                NmtCommand::EnterPreOperational => self.drives[i].nmt = NmtState::PreOperational,
                NmtCommand::ResetNode | NmtCommand::ResetCommunication => self.boot(t, i)?,
            }
        }
        self.send_status_changes(t)
    }

    fn on_sdo(&mut self, t: &mut dyn Transport, leg: usize, payload: [u8; 8]) -> Result<(), EmulatorError> {
        if self.drives[leg].nmt == NmtState::Stopped {
            return Ok(());
        }
        self.report.sdo_requests += 1;
        let now = t.now_ns();
        let d = &mut self.drives[leg];
        let before = d.od.get(object::CONTROLWORD, 0);
        let operational = d.nmt == NmtState::Operational;
        let quirks = d.quirks;
        let mode_before = d.od.get(object::MODES_OF_OPERATION, 0);
        let download_of = |wanted: u16| bridge::sdo::parse_request(&payload).ok().is_some_and(|r| matches!(r, bridge::sdo::SdoRequest::Download { index, subindex: 0, .. } if index == wanted));
        let (written_mode, written_controlword) = (download_of(object::MODES_OF_OPERATION), download_of(object::CONTROLWORD));
        // CiA 301's rules for PDO parameters apply to every write, expedited or segmented; then
        // the drive's own (a mode change refused while halted).
        let rules = |od: &bridge::sdo::ObjectDictionary, index: u16, subindex: u8, data: &[u8]| {
            let mut b = [0u8; 4];
            b[..data.len().min(4)].copy_from_slice(&data[..data.len().min(4)]);
            if quirks.halt_blocks_mode_change && index == object::MODES_OF_OPERATION && od.get(object::CONTROLWORD, 0).unwrap_or(0) as u16 & crate::dictionary::HALT_BIT != 0 {
                return Err(bridge::sdo::AbortCode::DeviceState);
            }
            crate::dictionary::check_pdo_write_as(od, operational, index, subindex, u32::from_le_bytes(b), &quirks)
        };
        let response = d.sdo.serve_checked(&mut d.od, &payload, &rules);
        let mode_accepted = written_mode && response.is_some_and(|r| r[0] == 0x60);
        if mode_accepted || d.od.get(object::MODES_OF_OPERATION, 0) != mode_before {
            d.on_mode_written(now);
        }
        // Side effects of writes: a controlword written is a command, even the same one again.
        let accepted = response.is_some_and(|r| r[0] == 0x60);
        if let Some(cw) = d.od.get(object::CONTROLWORD, 0).filter(|cw| Some(*cw) != before || (written_controlword && accepted)) {
            d.apply_controlword(cw as u16, now);
        }
        d.sync_objects();
        if d.consumer().is_some() && d.last_consumer_heartbeat_ns.is_none() {
            d.last_consumer_heartbeat_ns = Some(now);
        }
        if let Some(us) = d.od.get(object::COMMUNICATION_CYCLE_PERIOD, 0) {
            self.period_s = us as f64 * 1e-6;
        }
        let node = d.node;
        match response {
            // slow-sdo: the answer waits its turn.
            Some(payload) if quirks.slow_sdo_ms > 0 => {
                let due = d.sdo_replies.back().map_or(now, |r| r.0.max(now)) + quirks.slow_sdo_ms as u64 * 1_000_000;
                d.sdo_replies.push_back((due, payload));
                Ok(())
            }
            Some(payload) => self.send(t, Message::SdoResponse { node, payload }),
            // A client's abort has no answer.
            None => Ok(()),
        }
    }

    /// Watchdogs of drives in Operation enabled: SYNC and RPDO1 within N periods, the consumer
    /// heartbeat within its time. A tripped watchdog faults the drive (brake, EMCY).
    fn check_watchdogs(&mut self, t: &mut dyn Transport) -> Result<(), EmulatorError> {
        if self.cfg.lockstep {
            return Ok(());
        }
        let now = t.now_ns();
        for leg in 0..self.drives.len().min(6) {
            // Life guarding (CiA 301): no guard request within the node life time. A drive that
            // applies force faults (brake); any drive says so by EMCY 0x8130, once.
            let d = &self.drives[leg];
            if let (Some(life), Some(last)) = (d.life_time_ns(), d.last_guard_ns) {
                if now.saturating_sub(last) > life && !d.life_guard_lost {
                    self.drives[leg].life_guard_lost = true;
                    if self.drives[leg].state.applies_force() {
                        self.catch_up_to(t, now)?;
                        self.fault(t, leg, emcy_code::HEARTBEAT_LOST, now)?;
                    } else {
                        let node = self.drives[leg].node;
                        self.send(t, Message::Emcy { node, code: emcy_code::HEARTBEAT_LOST, register: 0x11, vendor: [0; 5] })?;
                    }
                    continue;
                }
            }
            let d = &self.drives[leg];
            // sync-alarm: an operational drive watches the SYNC in every state but Fault.
            if let Some(periods) = d.quirks.sync_alarm_periods {
                let alarm_ns = (self.period_s * periods as f64 * 1e9) as u64;
                if d.nmt == NmtState::Operational && !matches!(d.state, State::Fault | State::FaultReactionActive) && !d.state.applies_force() && now.saturating_sub(d.last_sync_ns) > alarm_ns {
                    self.catch_up_to(t, now)?;
                    self.fault(t, leg, emcy_code::SYNC_TIMEOUT, now)?;
                    continue;
                }
            }
            if d.nmt != NmtState::Operational || !d.state.applies_force() {
                continue;
            }
            if let Some((_, ms)) = d.consumer() {
                let since = d.last_consumer_heartbeat_ns.map_or(0, |h| now.saturating_sub(h));
                if since > ms * 1_000_000 {
                    self.catch_up_to(t, now)?;
                    self.fault(t, leg, emcy_code::HEARTBEAT_LOST, now)?;
                }
            }
        }
        // A stale SYNC or command: each drive reacts at the instant it went stale. The plant is
        // not carried to now: a frame stamped since the last empty read still acts at its stamp.
        if !self.cfg.lockstep {
            self.react_to_connection_losses(t, now)?;
        }
        self.send_status_changes(t)
    }

    /// A heartbeat from another node: the consumer's, if a drive watches that node.
    fn on_foreign_heartbeat(&mut self, node: u8, now_ns: u64) {
        for d in &mut self.drives {
            if d.consumer().is_some_and(|(n, _)| n == node) {
                d.last_consumer_heartbeat_ns = Some(now_ns);
            }
        }
    }

    fn send_heartbeats(&mut self, t: &mut dyn Transport) -> Result<(), EmulatorError> {
        for (i, d) in self.drives.iter().enumerate() {
            if self.present(i) && d.od.get(object::HEARTBEAT_PRODUCER_TIME, 0).unwrap_or(0) > 0 {
                self.send(t, Message::Heartbeat { node: d.node, state: d.nmt })?;
            }
        }
        // TPDO2 event timer: repeat every statusword with the heartbeat.
        for d in &mut self.drives {
            d.sent_statusword = None;
        }
        self.send_status_changes(t)?;
        let ms = self.drives.first().and_then(|d| d.od.get(object::HEARTBEAT_PRODUCER_TIME, 0)).unwrap_or(100).max(10);
        self.next_heartbeat_ns = t.now_ns() + ms as u64 * 1_000_000;
        Ok(())
    }

    /// Handles one received frame; true when the run is over (every started drive NMT-stopped).
    pub fn on_frame(&mut self, t: &mut dyn Transport, f: &bridge::frame::Frame) -> Result<bool, EmulatorError> {
        let now = t.now_ns();
        self.on_frame_heard_by(t, f, ALL_DRIVES, now)
    }

    /// As `on_frame`, for a received frame: it acts at its receive stamp (`LatchAt::Stamp`).
    pub fn on_received(&mut self, t: &mut dyn Transport, rx: &bridge::transport::Received) -> Result<bool, EmulatorError> {
        self.on_frame_heard_by(t, &rx.frame, ALL_DRIVES, rx.stamp_ns)
    }

    /// As `on_frame`, for a frame only the drives in `heard` (bit per drive index) received (a
    /// rig of several buses, where a SYNC or a broadcast reaches the drives of its own bus),
    /// stamped `stamp_ns` on the bus's clock as it reached them.
    pub fn on_frame_heard_by(&mut self, t: &mut dyn Transport, f: &bridge::frame::Frame, heard: u64, stamp_ns: u64) -> Result<bool, EmulatorError> {
        let handled_ns = t.now_ns();
        let stamp_ns = stamp_ns.min(handled_ns);
        let at_ns = match self.cfg.latch_at {
            LatchAt::Stamp => stamp_ns,
            LatchAt::Handling => handled_ns,
        };
        let lag_ns = (handled_ns - stamp_ns).max(1);
        // A drive not yet booted hears nothing; one without a node id, only LSS.
        let heard_all = heard;
        let heard = heard & self.present_mask();
        // A heartbeat of a node that is not one of our drives: the controller's, perhaps.
        let sender = (f.id & 0x7F) as u8;
        let ours = NodeId::new(sender).ok().and_then(|n| self.cfg.bus.leg_of(n)).is_some();
        if !f.extended && !f.remote && !f.error && bridge::cob::Function::of(f.id) == Some(bridge::cob::Function::Heartbeat) && f.len() == 1 && sender != 0 && !ours {
            self.on_foreign_heartbeat(sender, t.now_ns());
            return Ok(false);
        }
        // A drive's own PDOs decode by its layout (what it was configured with).
        let leg_of_sender = NodeId::new(sender).ok().and_then(|n| self.cfg.bus.leg_of(n));
        let rpdo = bridge::cob::Function::of(f.id) == Some(bridge::cob::Function::Rpdo1);
        let decoded = match (rpdo, leg_of_sender.and_then(|leg| self.drives[leg].pdos.as_ref())) {
            (true, Some(pdos)) => pdos.decode(f),
            _ => self.cfg.bus.decode(f),
        };
        match decoded {
            Ok(Message::Sync { counter }) => {
                let (start, cpu_start, plant_before) = (bridge::timing::now_ns(), bridge::timing::thread_cpu_ns(), self.plant_time);
                if !self.cfg.lockstep {
                    let _ = self.stamp_lags.sync.record(lag_ns);
                }
                self.check_sync_counter(t, counter, heard)?;
                self.on_sync(t, heard, at_ns)?;
                let took_us = bridge::timing::now_ns().saturating_sub(start) as f64 * 1e-3;
                if took_us > self.report.max_sync_handling_us {
                    self.report.max_sync_handling_us = took_us;
                    self.report.max_sync_handling_plant_us = (self.plant_time - plant_before) * 1e6;
                    self.report.max_sync_handling_cpu_us = bridge::timing::thread_cpu_ns().saturating_sub(cpu_start) as f64 * 1e-3;
                    let end = bridge::timing::now_ns();
                    let p = self.sync_phase_ns;
                    self.report.max_sync_handling_phases_us = [p[0].saturating_sub(start), p[1].saturating_sub(p[0]), p[2].saturating_sub(p[1]), p[3].saturating_sub(p[2]), end.saturating_sub(p[3])].map(|ns| ns as f64 * 1e-3);
                }
            }
            Ok(Message::Command { node, controlword, target_torque }) => {
                if let Some(leg) = self.cfg.bus.leg_of(node).filter(|&leg| heard >> leg.min(63) & 1 == 1) {
                    if !self.cfg.lockstep {
                        let _ = self.stamp_lags.rpdo.record(lag_ns);
                    }
                    let (start, plant_before) = (bridge::timing::now_ns(), self.plant_time);
                    self.on_command(t, leg, controlword, target_torque, at_ns)?;
                    let took_us = bridge::timing::now_ns().saturating_sub(start) as f64 * 1e-3;
                    if took_us > self.report.max_command_handling_us {
                        self.report.max_command_handling_us = took_us;
                        self.report.max_command_handling_plant_us = (self.plant_time - plant_before) * 1e6;
                    }
                }
            }
            Ok(Message::GuardRequest { node }) => {
                if let Some(leg) = self.cfg.bus.leg_of(node).filter(|&leg| heard >> leg.min(63) & 1 == 1) {
                    let now = t.now_ns();
                    let d = &mut self.drives[leg];
                    let answer = Message::GuardResponse { node, state: d.nmt, toggle: d.guard_toggle };
                    d.guard_toggle = !d.guard_toggle;
                    d.last_guard_ns = Some(now);
                    d.life_guard_lost = false;
                    self.send(t, answer)?;
                }
            }
            Ok(Message::LssRequest { payload }) => self.on_lss(t, payload, heard_all)?,
            Ok(Message::SdoRequest { node, payload }) => {
                if let Some(leg) = self.cfg.bus.leg_of(node).filter(|&leg| heard >> leg.min(63) & 1 == 1) {
                    self.on_sdo(t, leg, payload)?;
                }
            }
            Ok(Message::Nmt { command, node }) => {
                self.on_nmt(t, command, node, heard)?;
                if self.cfg.exit_on_nmt_stop && self.drives.iter().all(|d| d.started && d.nmt == NmtState::Stopped) {
                    return Ok(true);
                }
            }
            // Our own kind of traffic from other drives, or the controller's heartbeat.
            Ok(_) => {}
            Err(e) => self.report.undecoded.count(&e),
        }
        Ok(false)
    }

    /// How often the watchdogs are judged: every quarter period while a drive is enabled.
    fn judge_every_ns(&self) -> u64 {
        if self.drives.iter().any(|d| d.state.applies_force() || (d.quirks.sync_alarm_periods.is_some() && d.nmt == NmtState::Operational) || d.life_time_ns().is_some()) {
            (self.period_s / 4.0 * 1e9) as u64
        } else {
            20_000_000
        }
    }

    /// Boots every drive and sends the first heartbeats; plant time zero is now.
    pub fn start(&mut self, t: &mut dyn Transport) -> Result<(), EmulatorError> {
        let now = t.now_ns();
        for leg in 0..self.drives.len() {
            match self.drives[leg].quirks.late_boot_ms {
                // Without a node id a drive says nothing: it waits for an LSS master.
                0 if self.cfg.unconfigured => {}
                0 => self.boot(t, leg)?,
                ms => self.boot_due_ns[leg] = Some(now + ms as u64 * 1_000_000),
            }
        }
        self.origin_ns = now;
        self.last_judged_ns = self.origin_ns;
        self.send_heartbeats(t)
    }

    /// When the drives next want to act without a frame (bus clock, ns): a watchdog judgement or
    /// a heartbeat.
    pub fn next_timer_ns(&self) -> u64 {
        let lss_answers = self.lss.iter().filter_map(|l| l.replies.front().map(|r| r.0));
        let drives = self.drives.iter().map(Drive::next_due_ns).chain(self.boot_due_ns.iter().flatten().copied()).chain(lss_answers).min().unwrap_or(u64::MAX);
        (self.last_judged_ns + self.judge_every_ns()).min(self.next_heartbeat_ns).min(drives)
    }

    /// The drives' own timed behaviour that is due: late boots, fault resets and quick stops
    /// that complete, modes shown, SDO and LSS answers sent.
    fn on_drive_timers(&mut self, t: &mut dyn Transport) -> Result<(), EmulatorError> {
        let now = t.now_ns();
        for leg in 0..self.drives.len() {
            self.send_due_lss_answers(t, leg, now)?;
            if self.boot_due_ns[leg].is_some_and(|due| now >= due) {
                self.boot_due_ns[leg] = None;
                if self.lss[leg].active != bridge::lss::UNCONFIGURED {
                    self.boot(t, leg)?;
                }
            }
            if self.drives[leg].next_due_ns() > now {
                continue;
            }
            self.drives[leg].advance_timers(now);
            while let Some(&(due, payload)) = self.drives[leg].sdo_replies.front() {
                if due > now {
                    break;
                }
                self.drives[leg].sdo_replies.pop_front();
                let node = self.drives[leg].node;
                self.send(t, Message::SdoResponse { node, payload })?;
            }
        }
        self.send_status_changes(t)
    }

    /// The drives' timed work that is due: watchdogs, heartbeats.
    pub fn on_timer(&mut self, t: &mut dyn Transport) -> Result<(), EmulatorError> {
        self.on_drive_timers(t)?;
        let now = t.now_ns();
        let due = self.last_judged_ns + self.judge_every_ns();
        if now >= due {
            // How late this judgement is against its schedule, whether the loop woke on its timer
            // or on a frame: a host stall shows here, apart from the fault's own timing.
            self.held = self.held.max(Duration::from_nanos(now - due));
            self.check_watchdogs(t)?;
            self.last_judged_ns = now;
        }
        if now >= self.next_heartbeat_ns {
            self.send_heartbeats(t)?;
        }
        Ok(())
    }

    /// The report so far (the plant's time brought up to date).
    pub fn finish(&mut self) -> EmulatorReport {
        self.report.simulated_s = self.plant_time;
        self.report.brakes_engaged = std::array::from_fn(|leg| self.plant.brake_engaged(leg));
        self.report.final_states = self.drives.iter().map(|d| (d.state, d.nmt)).collect();
        self.report.node_ids = self.lss.iter().map(|l| l.active).collect();
        self.report.stamp_lag.sync = bridge::timing::percentiles_us(&self.stamp_lags.sync);
        self.report.stamp_lag.rpdo = bridge::timing::percentiles_us(&self.stamp_lags.rpdo);
        self.report.clone()
    }

    /// Runs until `stop` is set or (with `exit_on_nmt_stop`) every started drive is stopped.
    ///
    /// The watchdogs are judged at least every quarter period, whatever the traffic, and only
    /// with nothing queued: a drive that was itself held up by the OS reads what arrived
    /// meanwhile (at most `MAX_CATCH_UP_FRAMES`) before it calls the peer silent.
    pub fn run(&mut self, t: &mut dyn Transport, stop: &AtomicBool) -> Result<EmulatorReport, EmulatorError> {
        self.start(t)?;
        'run: while !stop.load(Ordering::Relaxed) {
            let enabled = self.drives.iter().any(|d| d.state.applies_force());
            // The plant's lead before the next SYNC is a wake-up of this loop only, not a
            // drive's timer (the modelled bus has no thread to keep busy).
            let wake_by_ns = self.next_timer_ns().min(self.plant_lead_due_ns().unwrap_or(u64::MAX)).max(t.now_ns());
            let left = bridge::transport::time_left(t, wake_by_ns);
            // Lockstep: the controller's next frames come within its law's time; polling for
            // them keeps the vCPU from halting between frames.
            let received = if self.cfg.lockstep { bridge::transport::recv_spinning(t, bridge::transport::LOCKSTEP_SPIN, left)? } else { t.recv(left)? };
            // Lateness only counts on a timeout: a frame ends the wait early by design.
            self.held = if received.is_none() { Duration::from_nanos(t.now_ns().saturating_sub(wake_by_ns)) } else { Duration::ZERO };
            if enabled {
                self.report.max_held = self.report.max_held.max(self.held);
            }
            let quiet = match received {
                Some(rx) => {
                    if self.on_received(t, &rx)? {
                        break;
                    }
                    false
                }
                None => true,
            };
            if !quiet && t.now_ns() >= self.next_timer_ns() {
                // Due work while frames keep coming: read what is queued first.
                for _ in 0..MAX_CATCH_UP_FRAMES {
                    let Some(rx) = t.recv(Duration::ZERO)? else { break };
                    if self.on_received(t, &rx)? {
                        break 'run;
                    }
                }
            }
            if quiet || t.now_ns() >= self.next_timer_ns() {
                self.on_timer(t)?;
            }
            if quiet {
                // Not `now`: a frame stamped between the receive's timeout and now must find
                // the plant before its stamp.
                self.keep_plant_current(t, wake_by_ns)?;
            }
        }
        Ok(self.finish())
    }
}

/// The six drives as the other nodes of a modelled bus: the same frame handling and timers as
/// `run`, called by the bus at virtual times.
impl bridge::transport::BusAgent for Emulator {
    type Error = EmulatorError;
    fn start(&mut self, t: &mut dyn Transport) -> Result<(), EmulatorError> {
        Emulator::start(self, t)
    }
    fn on_frame(&mut self, t: &mut dyn Transport, frame: &bridge::frame::Frame, heard_by: &[u8]) -> Result<(), EmulatorError> {
        let heard = self.first_nodes.iter().enumerate().filter(|(_, n)| heard_by.contains(n)).fold(0u64, |m, (i, _)| m | 1 << i.min(63));
        // Every drive stopped by NMT: they stay on the bus, silent but for their heartbeats.
        // Virtual time: the frame's end of EOF is now, exactly.
        let now = t.now_ns();
        Emulator::on_frame_heard_by(self, t, frame, heard, now).map(|_| ())
    }
    fn next_timer_ns(&self) -> u64 {
        Emulator::next_timer_ns(self)
    }
    fn on_timer(&mut self, t: &mut dyn Transport) -> Result<(), EmulatorError> {
        Emulator::on_timer(self, t)
    }
    /// CiA 301: a node whose CAN controller went error passive says so by EMCY (error register:
    /// generic + communication); a bus-off node can say nothing.
    fn on_error_state(&mut self, t: &mut dyn Transport, node: u8, state: bridge::bus_model::ErrorState) -> Result<(), EmulatorError> {
        if state == bridge::bus_model::ErrorState::Passive {
            if let Ok(node) = NodeId::new(node) {
                self.send(t, Message::Emcy { node, code: emcy_code::CAN_ERROR_PASSIVE, register: 0x11, vendor: [0; 5] })?;
            }
        }
        Ok(())
    }
}
