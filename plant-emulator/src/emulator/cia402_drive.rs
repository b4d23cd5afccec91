//! One emulated drive: its object dictionary, the CiA 402 state machine in cyclic synchronous
//! torque mode, and what each CANopen service keeps of it (one sub-struct per service).

use std::collections::VecDeque;
use std::time::Duration;

use bridge::canopen::{object, BusConfig, NmtState, NodeId};
use bridge::cia402::{self, State};
use bridge::sdo::ObjectDictionary;

use super::config::EmulatorConfig;
use crate::quirks::Quirks;

/// How long a quick stop's ramp takes before a drive with 0x605A 0–4 falls to Switch on disabled.
pub const QUICK_STOP_RAMP: Duration = Duration::from_millis(20);

pub(super) struct Drive {
    pub(super) node: NodeId,
    pub(super) nmt: NmtState,
    /// Started by NMT at least once (a run ends when every started drive is stopped).
    pub(super) started: bool,
    pub(super) state: State,
    pub(super) od: ObjectDictionary,
    /// What this drive does differently from the ideal one.
    pub(super) quirks: Quirks,
    pub(super) cia402: Cia402,
    pub(super) sdo: SdoService,
    pub(super) pdo: PdoService,
    pub(super) sync: SyncConsumer,
    pub(super) heartbeat_consumer: HeartbeatConsumer,
    pub(super) guarding: NodeGuarding,
}

/// CiA 402 beyond the state: the controlword, the mode display and the timed transitions.
#[derive(Default)]
pub(super) struct Cia402 {
    pub(super) controlword: u16,
    /// A fault reset under way (fault-reset-delay): the drive leaves Fault then.
    pub(super) fault_reset_done_ns: Option<u64>,
    /// A quick stop that ends in Switch on disabled (0x605A 0–4): its ramp ends then.
    pub(super) quick_stop_done_ns: Option<u64>,
    /// A fault reaction with a ramp (0x605E 1, 2): the drive shows Fault then.
    pub(super) fault_reaction_done_ns: Option<u64>,
    /// What 0x6061 shows, and when a mode written is shown (slow-mode-switch).
    pub(super) mode_display: i8,
    pub(super) mode_shown_ns: Option<u64>,
    /// A mode of operation has been written since boot (mode-before-enable).
    pub(super) mode_written: bool,
}

/// The drive's SDO server (a segmented transfer spans several requests).
#[derive(Default)]
pub(super) struct SdoService {
    pub(super) server: bridge::sdo::SdoServer,
    /// Answers not yet sent, each with its instant (slow-sdo).
    pub(super) replies: VecDeque<(u64, [u8; 8])>,
}

/// The cyclic PDOs: RPDO1 (the command) in, TPDO2 (the statusword) out.
pub(super) struct PdoService {
    /// This drive's PDO layout, from its dictionary when it was started (None: the mapping
    /// there carries no controlword, target torque, position, velocity and statusword, so
    /// the drive cannot run cyclic synchronous torque and refuses to start).
    pub(super) layout: Option<BusConfig>,
    pub(super) command_n: f64,
    pub(super) sent_statusword: Option<u16>,
    /// RPDO1 synchronous (transmission type 0..=240, read at NMT start): a command received
    /// is held and takes effect at the next SYNC (CiA 301); otherwise on arrival.
    pub(super) commands_at_sync: bool,
    /// The last command received and not yet in effect (synchronous RPDO1 only).
    pub(super) pending_command: Option<(u16, i16)>,
    /// Lockstep: the latest command since the last SYNC was a cyclic one (Enable operation, no
    /// halt), in effect or pending; what lets the plant step ahead (`step_ahead_in_lockstep`).
    pub(super) cyclic_command_since_sync: bool,
    /// Bus clock (ns) of the last RPDO1.
    pub(super) last_command_ns: u64,
    pub(super) over_force_periods: u32,
}

/// The SYNC consumer: the last SYNC and its counter (0x1019 > 0).
pub(super) struct SyncConsumer {
    pub(super) last_counter: Option<u8>,
    /// The SYNCs have the wrong length now (reported once until they are right again).
    pub(super) length_wrong: bool,
    /// Bus clock (ns) of the last SYNC.
    pub(super) last_sync_ns: u64,
}

/// The heartbeat consumer (0x1016:1): when the watched node was last heard.
#[derive(Default)]
pub(super) struct HeartbeatConsumer {
    pub(super) last_heard_ns: Option<u64>,
}

/// Node guarding: the toggle of the next answer, the last guard request (life guarding runs
/// from the first one while 0x100C × 0x100D > 0), and whether its loss was reported.
#[derive(Default)]
pub(super) struct NodeGuarding {
    pub(super) toggle: bool,
    pub(super) last_request_ns: Option<u64>,
    pub(super) life_lost: bool,
}

impl Drive {
    pub(super) fn new(node: NodeId, leg: usize, cfg: &EmulatorConfig, now_ns: u64) -> Drive {
        let rig = &cfg.rig;
        let quirks = cfg.quirks.quirks_of(node.get());
        let max_per_mille = (rig.max_force_n / rig.rated_force_n * 1000.0).round() as u16;
        let od = crate::dictionary::drive_dictionary(node, cfg.power_up_mapping.as_ref().unwrap_or(&cfg.mapping), rig.rated_force_n.round() as u32, max_per_mille, cfg.heartbeat_ms, &quirks);
        let layout = BusConfig::new(vec![node], &crate::dictionary::mapping_of(&od)).ok();
        let mut d = Drive {
            node,
            nmt: NmtState::PreOperational,
            started: false,
            state: State::NotReadyToSwitchOn.power_up(),
            od,
            quirks,
            cia402: Cia402::default(),
            sdo: SdoService::default(),
            pdo: PdoService { layout, command_n: 0.0, sent_statusword: None, commands_at_sync: false, pending_command: None, cyclic_command_since_sync: false, last_command_ns: now_ns, over_force_periods: 0 },
            sync: SyncConsumer { last_counter: None, length_wrong: false, last_sync_ns: now_ns },
            heartbeat_consumer: HeartbeatConsumer::default(),
            guarding: NodeGuarding::default(),
        };
        d.cia402.controlword = d.od.get(object::CONTROLWORD, 0).unwrap_or(0) as u16;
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
    pub(super) fn life_time_ns(&self) -> Option<u64> {
        let ms = self.od.get(object::GUARD_TIME, 0).unwrap_or(0) as u64 * self.od.get(object::LIFE_TIME_FACTOR, 0).unwrap_or(0) as u64;
        (ms > 0 && self.guarding.last_request_ns.is_some()).then_some(ms * 1_000_000)
    }

    /// The earliest instant this drive's own timed behaviour is due (u64::MAX: none).
    pub(super) fn next_due_ns(&self) -> u64 {
        [self.cia402.fault_reset_done_ns, self.cia402.quick_stop_done_ns, self.cia402.fault_reaction_done_ns, self.cia402.mode_shown_ns, self.sdo.replies.front().map(|r| r.0)].into_iter().flatten().min().unwrap_or(u64::MAX)
    }

    /// The drive's timed transitions that are due at `now_ns` (SDO answers apart: they are sent).
    pub(super) fn advance_timers(&mut self, now_ns: u64) {
        if self.cia402.fault_reset_done_ns.is_some_and(|at| now_ns >= at) {
            self.cia402.fault_reset_done_ns = None;
            if self.state == State::Fault {
                self.state = State::SwitchOnDisabled;
                self.od.set(object::ERROR_REGISTER, 0, 0);
                self.od.set(object::ERROR_CODE, 0, 0);
            }
        }
        if self.cia402.fault_reaction_done_ns.is_some_and(|at| now_ns >= at) {
            self.cia402.fault_reaction_done_ns = None;
            if self.state == State::FaultReactionActive {
                self.state = State::Fault;
            }
        }
        if self.cia402.quick_stop_done_ns.is_some_and(|at| now_ns >= at) {
            self.cia402.quick_stop_done_ns = None;
            if self.state == State::QuickStopActive {
                self.state = State::SwitchOnDisabled;
            }
        }
        if self.cia402.mode_shown_ns.is_some_and(|at| now_ns >= at) {
            self.cia402.mode_shown_ns = None;
            self.cia402.mode_display = self.od.get(object::MODES_OF_OPERATION, 0).unwrap_or(0) as u8 as i8;
        }
        self.sync_objects();
    }

    /// CiA 402 0x6007: what the drive does when its connection is lost (0: nothing).
    pub(super) fn abort_connection_option(&self) -> i16 {
        self.od.get(object::ABORT_CONNECTION_OPTION_CODE, 0).unwrap_or(1) as u16 as i16
    }

    /// Quick stop as the quick stop option code 0x605A says: 0 Switch on disabled at once,
    /// 1–4 after the ramp, 5–8 stay in Quick stop active.
    pub(super) fn quick_stop(&mut self, now_ns: u64) {
        match self.od.get(object::QUICK_STOP_OPTION_CODE, 0).unwrap_or(crate::quirks::IDEAL_QUICK_STOP_OPTION as u32) {
            0 => self.state = State::SwitchOnDisabled,
            1..=4 => {
                self.state = State::QuickStopActive;
                self.cia402.quick_stop_done_ns = Some(now_ns + QUICK_STOP_RAMP.as_nanos() as u64);
            }
            _ => self.state = State::QuickStopActive,
        }
    }

    pub(super) fn statusword(&self) -> u16 {
        self.state.statusword_bits() | cia402::status_bit::REMOTE | if self.state.applies_force() { cia402::status_bit::VOLTAGE_ENABLED } else { 0 }
    }

    /// Mirrors the drive's state into its dictionary.
    pub(super) fn sync_objects(&mut self) {
        let sw = self.statusword();
        self.od.set(object::STATUSWORD, 0, sw as u32);
        self.od.set(object::MODES_OF_OPERATION_DISPLAY, 0, self.cia402.mode_display as u8 as u32);
    }

    /// A mode was written to 0x6060: shown at once, or −1 until the switch is done.
    pub(super) fn on_mode_written(&mut self, now_ns: u64) {
        self.cia402.mode_written = true;
        let ms = self.quirks.slow_mode_switch_ms;
        if ms == 0 {
            self.cia402.mode_display = self.od.get(object::MODES_OF_OPERATION, 0).unwrap_or(0) as u8 as i8;
        } else {
            self.cia402.mode_display = -1;
            self.cia402.mode_shown_ns = Some(now_ns + ms as u64 * 1_000_000);
        }
        self.sync_objects();
    }

    /// The heartbeat consumer entry 0x1016:1: (producer node, time in ms), if configured.
    pub(super) fn consumer(&self) -> Option<(u8, u64)> {
        let e = self.od.get(object::HEARTBEAT_CONSUMER_TIME, 1)?;
        let (node, ms) = ((e >> 16) as u8, (e & 0xFFFF) as u64);
        if node == 0 || ms == 0 {
            None
        } else {
            Some((node, ms))
        }
    }

    /// The drive runs cyclic synchronous torque (its display says so: a mode being switched is not yet run).
    pub(super) fn cyclic_torque_mode(&self) -> bool {
        self.cia402.mode_display == bridge::canopen::MODE_CYCLIC_SYNC_TORQUE
    }

    pub(super) fn apply_controlword(&mut self, cw: u16, now_ns: u64) {
        let reset_edge = cw & 0x80 != 0 && self.cia402.controlword & 0x80 == 0;
        let mut next = self.state.on_controlword(cw, self.cia402.controlword);
        // Operation needs the cyclic synchronous torque mode.
        if next == State::OperationEnabled && !self.cyclic_torque_mode() {
            next = self.state;
        }
        // mode-before-enable: Switch on disabled is left only once a mode was written.
        if self.quirks.mode_before_enable && !self.cia402.mode_written && self.state == State::SwitchOnDisabled {
            next = self.state;
        }
        // fault-reset-delay: the reset is under way; further edges do not restart it.
        if self.state == State::Fault && reset_edge && self.quirks.fault_reset_delay_ms > 0 {
            next = State::Fault;
            self.cia402.fault_reset_done_ns.get_or_insert(now_ns + self.quirks.fault_reset_delay_ms as u64 * 1_000_000);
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
        self.cia402.controlword = cw;
        self.od.set(object::CONTROLWORD, 0, cw as u32);
        self.sync_objects();
    }
}
