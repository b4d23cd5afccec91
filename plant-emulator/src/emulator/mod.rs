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
//!
//! The rooms, one CiA service each, as CANopenNode lays out its stack: `nmt_heartbeat.rs` (NMT,
//! boot-up, heartbeat producer and consumer), `guarding.rs`, `sdo_server.rs`, `pdo.rs`, `sync.rs`,
//! `emcy.rs`, `lss_slave.rs` (CiA 305) and `cia402_drive.rs` (the drive, its state machine and what
//! each service keeps of it); beside them `watchdogs.rs`, `plant_clock.rs` (the plant on the bus
//! clock), `instrumentation.rs` (what the drives record of themselves), `config.rs`, `report.rs`.
//! This file: the emulator, and where each frame and timer goes.

mod cia402_drive;
mod config;
mod emcy;
mod guarding;
mod instrumentation;
mod lss_slave;
mod nmt_heartbeat;
mod pdo;
mod plant_clock;
mod report;
mod sdo_server;
mod sync;
mod watchdogs;

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use bridge::canopen::{Message, NmtState, NodeId};
use bridge::loop_timing::DriveSyncTiming;
use bridge::telemetry::{PlantSample, TelemetryPublisher};
use bridge::transport::Transport;
use hexapod_plant::Plant;

use crate::dynamics::PlantState;
use cia402_drive::Drive;
use report::StampLags;

pub use cia402_drive::QUICK_STOP_RAMP;
pub use config::{EmulatorConfig, LatchAt};
/// The EMCY codes, where they always were (their home is `crate::emcy_code`).
pub use crate::emcy_code;
pub use report::{EmulatorReport, FaultRecord, StampLagReport};

/// Every drive heard the frame (one bus).
pub const ALL_DRIVES: u64 = u64::MAX;

/// Most queued frames a drive reads before it judges its watchdogs.
pub const MAX_CATCH_UP_FRAMES: usize = 256;

/// Real time, drives enabled: how long before the next SYNC is due the drives' loop wakes to
/// carry the plant up to then, so the SYNC finds it at most this far behind (latch and TPDO1
/// follow the SYNC at once, like a drive latching in hardware, not after a period of plant).
pub(crate) const PLANT_LEAD: Duration = Duration::from_micros(150);

/// Why the emulator stopped: the bus failed it, or the plant did.
#[derive(Debug, thiserror::Error)]
pub enum EmulatorError {
    #[error("bus: {0}")]
    Bus(#[from] bridge::transport::TransportError),
    #[error("plant: {0}")]
    Plant(#[from] crate::dynamics::DynamicsError),
}

pub struct Emulator {
    cfg: EmulatorConfig,
    drives: Vec<Drive>,
    pub plant: Plant,
    pub report: EmulatorReport,
    /// The node ids the drives had when the emulator was made: a modelled bus names its drives
    /// by them (a drive renumbered by LSS is still the same drive on the same bus).
    first_nodes: Vec<u8>,
    clock: PlantClock,
    sync: SyncsHeard,
    nmt: NmtSlaves,
    watchdog: WatchdogClock,
    lss: LssSlaves,
    instruments: Instruments,
}

/// The plant's time against the bus clock.
struct PlantClock {
    /// Simulated time of the plant (s).
    plant_time: f64,
    /// The bus clock's reading (ns) at plant time zero.
    origin_ns: u64,
}

/// The SYNCs the drives heard, and the communication cycle period (0x1006) they run at.
struct SyncsHeard {
    period_s: f64,
    syncs: u64,
    /// Lockstep: the six commands for the next SYNC acted and the plant was carried over their
    /// period as soon as the sixth came (`step_ahead_in_lockstep`); the SYNC only latches.
    stepped_ahead: bool,
}

/// NMT on the drives' side: boots still to come, the next heartbeat.
struct NmtSlaves {
    /// Drives not yet booted (late-boot): silent and deaf until then (bus clock, ns).
    boot_due_ns: Vec<Option<u64>>,
    next_heartbeat_ns: u64,
}

/// When the watchdogs are judged.
struct WatchdogClock {
    /// When the watchdogs were last judged (bus clock, ns).
    last_judged_ns: u64,
    /// How long past its requested wake-up the drive loop woke in its current turn.
    held: Duration,
}

/// The drives' LSS slaves (CiA 305), in leg order.
struct LssSlaves {
    slaves: Vec<LssSlave>,
    /// LSS requests heard so far: with the seed and the drive, what draws an answer's delay.
    requests: u64,
}

/// A drive's LSS slave (CiA 305): its node ids and state, kept across its resets.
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

/// What the drives record of themselves (`instrumentation.rs`).
struct Instruments {
    /// Instants inside the latest SYNC handling (for the longest one's breakdown).
    sync_phase_ns: [u64; 4],
    stamp_lags: StampLags,
    /// Real time: each SYNC's latch and the instants its commands acted, up to the capacity
    /// reserved (`record_timing`); the replay's input (`bridge::loop_timing`).
    timing: Vec<DriveSyncTiming>,
    /// The last SYNC has its row in `timing` (false once the room ran out).
    timing_current: bool,
    /// SYNCs that found no room in `timing`.
    timing_dropped: u64,
    /// The plant's ground truth at each SYNC on the bus's clock (ns), up to the capacity
    /// reserved (`record_ground_truth`): a recording's `/plant`.
    ground_truth: Vec<(u64, PlantSample)>,
    telemetry: Option<TelemetryPublisher<PlantSample>>,
}

impl Emulator {
    pub fn new(cfg: EmulatorConfig) -> Emulator {
        let mut plant = Plant::new(&cfg.rig, PlantState::at_rest(cfg.initial_pose), cfg.integrator_step_s, true).with_actuators(cfg.actuator);
        for leg in 0..cfg.bus.nodes.len().min(6) {
            // Brakes hold the legs until a drive enables operation.
            let _ = plant.set_brake(leg, true);
        }
        let drives: Vec<Drive> = cfg.bus.nodes.iter().enumerate().map(|(leg, n)| Drive::new(*n, leg, &cfg, 0)).collect();
        let nmt = NmtSlaves { boot_due_ns: vec![None; drives.len()], next_heartbeat_ns: 0 };
        let id = |n: &NodeId| if cfg.unconfigured { bridge::lss::UNCONFIGURED } else { n.get() };
        let slaves = cfg.bus.nodes.iter().map(|n| LssSlave { active: id(n), pending: id(n), configuration: false, selective_matched: 0, fastscan: Default::default(), bit_timing: None, stored: false, replies: Default::default() }).collect();
        let first_nodes = cfg.bus.nodes.iter().map(|n| n.get()).collect();
        Emulator {
            cfg,
            drives,
            plant,
            report: EmulatorReport::default(),
            first_nodes,
            clock: PlantClock { plant_time: 0.0, origin_ns: 0 },
            sync: SyncsHeard { period_s: 1e-3, syncs: 0, stepped_ahead: false },
            nmt,
            watchdog: WatchdogClock { last_judged_ns: 0, held: Duration::ZERO },
            lss: LssSlaves { slaves, requests: 0 },
            instruments: Instruments { sync_phase_ns: [0; 4], stamp_lags: StampLags::new(), timing: Vec::new(), timing_current: false, timing_dropped: 0, ground_truth: Vec::new(), telemetry: None },
        }
    }

    fn send(&self, t: &mut dyn Transport, m: Message) -> Result<(), EmulatorError> {
        Ok(t.send(&self.cfg.bus.encode(&m))?)
    }

    /// Whether drive `leg` is on the bus yet (a late-booting drive is not, until it boots; one
    /// without a node id answers only LSS).
    fn present(&self, leg: usize) -> bool {
        self.nmt.boot_due_ns.get(leg).is_none_or(|due| due.is_none()) && self.lss.slaves.get(leg).is_none_or(|l| l.active != bridge::lss::UNCONFIGURED)
    }

    /// The drives on the bus now, a bit per drive index.
    fn present_mask(&self) -> u64 {
        (0..self.drives.len()).filter(|&i| self.present(i)).fold(0u64, |m, i| m | 1 << i.min(63))
    }

    /// The drive at `node`, if it heard the frame (`heard`: a bit per drive index).
    fn leg_heard(&self, node: NodeId, heard: u64) -> Option<usize> {
        self.cfg.bus.leg_of(node).filter(|&leg| heard >> leg.min(63) & 1 == 1)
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
        let decoded = match (rpdo, leg_of_sender.and_then(|leg| self.drives[leg].pdo.layout.as_ref())) {
            (true, Some(pdos)) => pdos.decode(f),
            _ => self.cfg.bus.decode(f),
        };
        match decoded {
            Ok(Message::Sync { counter }) => self.on_sync_measured(t, counter, heard, at_ns, lag_ns)?,
            Ok(Message::Command { node, controlword, target_torque }) => {
                if let Some(leg) = self.leg_heard(node, heard) {
                    self.on_command_measured(t, leg, controlword, target_torque, at_ns, lag_ns)?;
                }
            }
            Ok(Message::GuardRequest { node }) => {
                if let Some(leg) = self.leg_heard(node, heard) {
                    self.on_guard_request(t, leg, node)?;
                }
            }
            Ok(Message::LssRequest { payload }) => self.on_lss(t, payload, heard_all)?,
            Ok(Message::SdoRequest { node, payload }) => {
                if let Some(leg) = self.leg_heard(node, heard) {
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

    /// Boots every drive and sends the first heartbeats; plant time zero is now.
    pub fn start(&mut self, t: &mut dyn Transport) -> Result<(), EmulatorError> {
        let now = t.now_ns();
        for leg in 0..self.drives.len() {
            match self.drives[leg].quirks.late_boot_ms {
                // Without a node id a drive says nothing: it waits for an LSS master.
                0 if self.cfg.unconfigured => {}
                0 => self.boot(t, leg)?,
                ms => self.nmt.boot_due_ns[leg] = Some(now + ms as u64 * 1_000_000),
            }
        }
        self.clock.origin_ns = now;
        self.watchdog.last_judged_ns = self.clock.origin_ns;
        self.send_heartbeats(t)
    }

    /// When the drives next want to act without a frame (bus clock, ns): a watchdog judgement or
    /// a heartbeat.
    pub fn next_timer_ns(&self) -> u64 {
        let lss_answers = self.lss.slaves.iter().filter_map(|l| l.replies.front().map(|r| r.0));
        let drives = self.drives.iter().map(Drive::next_due_ns).chain(self.nmt.boot_due_ns.iter().flatten().copied()).chain(lss_answers).min().unwrap_or(u64::MAX);
        (self.watchdog.last_judged_ns + self.judge_every_ns()).min(self.nmt.next_heartbeat_ns).min(drives)
    }

    /// The drives' own timed behaviour that is due: late boots, fault resets and quick stops
    /// that complete, modes shown, SDO and LSS answers sent.
    fn on_drive_timers(&mut self, t: &mut dyn Transport) -> Result<(), EmulatorError> {
        let now = t.now_ns();
        for leg in 0..self.drives.len() {
            self.send_due_lss_answers(t, leg, now)?;
            self.boot_if_due(t, leg, now)?;
            if self.drives[leg].next_due_ns() > now {
                continue;
            }
            self.drives[leg].advance_timers(now);
            self.send_due_sdo_answers(t, leg, now)?;
        }
        self.send_status_changes(t)
    }

    /// The drives' timed work that is due: watchdogs, heartbeats.
    pub fn on_timer(&mut self, t: &mut dyn Transport) -> Result<(), EmulatorError> {
        self.on_drive_timers(t)?;
        let now = t.now_ns();
        let due = self.watchdog.last_judged_ns + self.judge_every_ns();
        if now >= due {
            // How late this judgement is against its schedule, whether the loop woke on its timer
            // or on a frame: a host stall shows here, apart from the fault's own timing.
            self.watchdog.held = self.watchdog.held.max(Duration::from_nanos(now - due));
            self.check_watchdogs(t)?;
            self.watchdog.last_judged_ns = now;
        }
        if now >= self.nmt.next_heartbeat_ns {
            self.send_heartbeats(t)?;
        }
        Ok(())
    }

    /// The report so far (the plant's time brought up to date).
    pub fn finish(&mut self) -> EmulatorReport {
        self.report.simulated_s = self.clock.plant_time;
        self.report.brakes_engaged = std::array::from_fn(|leg| self.plant.brake_engaged(leg));
        self.report.final_states = self.drives.iter().map(|d| (d.state, d.nmt)).collect();
        self.report.node_ids = self.lss.slaves.iter().map(|l| l.active).collect();
        self.report_stamp_lags();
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
            self.watchdog.held = if received.is_none() { Duration::from_nanos(t.now_ns().saturating_sub(wake_by_ns)) } else { Duration::ZERO };
            if enabled {
                self.report.max_held = self.report.max_held.max(self.watchdog.held);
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
    /// CiA 301: a node whose CAN controller went error passive says so by EMCY; a bus-off node
    /// can say nothing.
    fn on_error_state(&mut self, t: &mut dyn Transport, node: u8, state: bridge::bus_model::ErrorState) -> Result<(), EmulatorError> {
        if state == bridge::bus_model::ErrorState::Passive {
            self.on_error_passive(t, node)?;
        }
        Ok(())
    }
}
