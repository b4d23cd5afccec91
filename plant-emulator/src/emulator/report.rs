//! What an emulator run did, and the evidence of its timing.

use std::time::Duration;

use bridge::canopen::{DecodeCounters, NmtState};
use bridge::cia402::State;

/// How late the drives handled the frames that shape the plant's timeline: receive stamp to the
/// handling thread's clock (µs). Kept beside the report, which clones.
pub(super) struct StampLags {
    pub(super) sync: hdrhistogram::Histogram<u64>,
    pub(super) rpdo: hdrhistogram::Histogram<u64>,
}

impl StampLags {
    pub(super) fn new() -> StampLags {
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
