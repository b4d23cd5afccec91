//! The control cycle's frames on a modelled bus, cycle after cycle, in virtual time: the
//! controller queues SYNC at each t_k (+ its wake-up latency); each drive, on receiving SYNC,
//! queues its TPDO1 after its SYNC-to-TPDO latency; the controller takes the feedback until the
//! deadline (a fraction of the period after t_k), computes, and queues six RPDO1. Frames of
//! different cycles compete on the bus like any others (a SYNC beats a late RPDO1). Pure: the
//! answer a rig engineer wants from `busload`, with arbitration and exact lengths.
//!
//! (A step of the timed bus model; the full protocol stack in virtual time builds on it.)

use serde::Serialize;

use crate::bus_model::{BusModelError, Delivery, TimedBus};
use crate::canopen::{BusConfig, Message, NodeId};
use crate::frame::Frame;

/// Which bus: `classic:<bitrate>`, `fd:<nominal>:<data>`, or `two-bus:classic:<bitrate>` (three
/// drives on each of two classic buses, one SYNC per bus).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum BusProfile {
    Classic { bitrate: f64 },
    Fd { nominal: f64, data: f64 },
    TwoBusClassic { bitrate: f64 },
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProfileError {
    #[error("--bus-model {spec:?}: {reason} (expected classic:<bitrate>, fd:<nominal>:<data> or two-bus:classic:<bitrate>)")]
    Spec { spec: String, reason: String },
    #[error("--bus-model: {0}")]
    Rates(#[from] BusModelError),
}

impl BusProfile {
    pub fn parse(spec: &str) -> Result<BusProfile, ProfileError> {
        let bad = |reason: &str| ProfileError::Spec { spec: spec.to_string(), reason: reason.to_string() };
        let rate = |t: &str| t.parse::<f64>().ok().filter(|r| r.is_finite()).ok_or_else(|| bad("a bit rate is not a number"));
        let parts: Vec<&str> = spec.split(':').collect();
        let profile = match parts.as_slice() {
            ["classic", r] => BusProfile::Classic { bitrate: rate(r)? },
            ["fd", n, d] => BusProfile::Fd { nominal: rate(n)?, data: rate(d)? },
            ["two-bus", "classic", r] => BusProfile::TwoBusClassic { bitrate: rate(r)? },
            _ => return Err(bad("unknown profile")),
        };
        profile.buses(1)?;
        Ok(profile)
    }

    /// The buses of this profile, each with `nodes` nodes.
    pub fn buses(&self, nodes: usize) -> Result<Vec<TimedBus>, BusModelError> {
        Ok(match *self {
            BusProfile::Classic { bitrate } => vec![TimedBus::classic(bitrate, nodes)?],
            BusProfile::Fd { nominal, data } => vec![TimedBus::fd(nominal, data, nodes)?],
            BusProfile::TwoBusClassic { bitrate } => vec![TimedBus::classic(bitrate, nodes)?, TimedBus::classic(bitrate, nodes)?],
        })
    }

    pub fn fd(&self) -> bool {
        matches!(self, BusProfile::Fd { .. })
    }

    /// A standard-identifier data frame of `len` bytes on this profile's wire, without stuff
    /// bits beyond the fixed ones (s): CAN FD frames switch their bit rate.
    pub fn frame_s(&self, len: usize) -> f64 {
        match *self {
            BusProfile::Classic { bitrate } | BusProfile::TwoBusClassic { bitrate } => crate::busload::classic_frame_bits(len, false).seconds(bitrate, bitrate, false),
            BusProfile::Fd { nominal, data } => crate::busload::fd_frame_bits(len, false, true).seconds(nominal, data, false),
        }
    }

    /// How long after the controller queues its `drives` command frames (of `len` bytes, one per
    /// drive) they reach their drives, on average, less the SYNC's own time on the wire: the
    /// part of the latch-to-actuation lag the controller cannot measure itself (it sees when it
    /// sent the SYNC and the commands, not when the drives latched and received them). The
    /// commands go one after another on each bus.
    pub fn command_transit_s(&self, len: usize, drives: usize) -> f64 {
        let per_bus = match self {
            BusProfile::TwoBusClassic { .. } => drives.div_ceil(2),
            _ => drives,
        };
        self.frame_s(len) * (per_bus as f64 + 1.0) / 2.0 - self.frame_s(0)
    }
}

/// The nodes' own timing (s), each a parameter; defaults documented in docs/bus.md.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct NodeTiming {
    /// The controller's wake-up latency: SYNC is queued this long after t_k.
    pub controller_wakeup_s: f64,
    /// The law's compute time, from the last feedback in (or the deadline) to the RPDO1s queued.
    pub controller_compute_s: f64,
    /// A drive's SYNC-to-TPDO latency: from the end of SYNC to its TPDO1 queued.
    pub drive_sync_to_tpdo_s: f64,
}

impl Default for NodeTiming {
    fn default() -> NodeTiming {
        NodeTiming { controller_wakeup_s: 50e-6, controller_compute_s: 10e-6, drive_sync_to_tpdo_s: 50e-6 }
    }
}

/// What happened in one cycle.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CycleTimeline {
    pub cycle: u64,
    /// When each leg's TPDO1 was received, from t_k (s); None if not by the end of the run.
    pub feedback_in_s: Vec<Option<f64>>,
    /// Legs whose feedback missed the deadline (1-based leg numbers).
    pub missed_legs: Vec<usize>,
    /// When each leg's RPDO1 was received (its force takes effect), from t_k (s).
    pub force_in_s: Vec<Option<f64>>,
    /// SYNC start to the sixth TPDO1's end (s), when all six came.
    pub bus_rtt_s: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Timeline {
    pub profile: BusProfile,
    pub timing: NodeTiming,
    pub period_s: f64,
    pub deadline_s: f64,
    pub cycles: Vec<CycleTimeline>,
    /// Over all cycles: how often each leg's feedback missed the deadline.
    pub missed_per_leg: Vec<u64>,
    /// Fraction of time each bus was busy.
    pub bus_load: Vec<f64>,
    /// Every frame on every bus, in bus order: (bus, delivery).
    #[serde(skip)]
    pub frames: Vec<(usize, Delivery)>,
}

/// Node index on a bus: 0 is the controller, 1 + k the k-th drive of that bus.
const CONTROLLER: usize = 0;

/// Runs `cycles` control cycles of six drives (`bus`: node ids and PDO layout) on `profile`.
pub fn run_cycles(profile: BusProfile, bus: &BusConfig, timing: NodeTiming, period_s: f64, deadline_fraction: f64, cycles: u64) -> Result<Timeline, ProfileError> {
    let legs = bus.nodes.len();
    let mut buses = profile.buses(legs + 1)?;
    let bus_of = |leg: usize| if buses_len(&profile) == 2 { leg * 2 / legs } else { 0 };
    let fd = profile.fd();
    let as_frame = |m: &Message| -> Frame {
        let f = bus.encode(m);
        // PDOs go as FD frames with bit rate switching on an FD bus; SYNC stays classic.
        if fd && !matches!(m, Message::Sync { .. }) {
            let mut g = Frame::build(f.id, f.extended, true, f.data()).unwrap_or(f);
            g.bitrate_switch = true;
            g
        } else {
            f
        }
    };
    let deadline_s = deadline_fraction * period_s;
    let mut out: Vec<CycleTimeline> = (0..cycles)
        .map(|k| CycleTimeline { cycle: k, feedback_in_s: vec![None; legs], missed_legs: Vec::new(), force_in_s: vec![None; legs], bus_rtt_s: None })
        .collect();
    let mut frames = Vec::new();
    // The controller's pending work, earliest first: (time, cycle, what).
    #[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
    enum Work {
        Wake,
        Deadline,
        Compute,
    }
    #[derive(PartialEq)]
    struct Due(f64, u64, Work);
    impl Eq for Due {}
    impl PartialOrd for Due {
        fn partial_cmp(&self, o: &Due) -> Option<std::cmp::Ordering> {
            Some(self.cmp(o))
        }
    }
    impl Ord for Due {
        // Reversed: BinaryHeap pops its greatest, this pops the earliest.
        fn cmp(&self, o: &Due) -> std::cmp::Ordering {
            o.0.total_cmp(&self.0).then(o.1.cmp(&self.1)).then(o.2.cmp(&self.2))
        }
    }
    let mut work: std::collections::BinaryHeap<Due> =
        (0..cycles).flat_map(|k| [Due(k as f64 * period_s + timing.controller_wakeup_s, k, Work::Wake), Due(k as f64 * period_s + deadline_s, k, Work::Deadline)]).collect();
    // Which cycle each leg's next TPDO1 answers, and when that cycle's SYNC started.
    let mut sync_start: Vec<Vec<f64>> = vec![Vec::new(); buses.len()];
    let mut answered = vec![0usize; legs];
    let mut computed = vec![false; cycles as usize];
    let mut rpdos_of: Vec<usize> = vec![0; legs];
    loop {
        let next_work = work.peek().map(|w| w.0);
        let next_frame = buses.iter().enumerate().filter_map(|(i, b)| b.next_start_s().map(|t| (t, i))).min_by(|a, b| a.0.total_cmp(&b.0));
        match (next_work, next_frame) {
            (None, None) => break,
            (Some(tw), nf) if nf.is_none_or(|(tf, _)| tw <= tf) => {
                let Due(t, k, what) = work.pop().expect("a work item");
                let ku = k as usize;
                match what {
                    Work::Wake => {
                        for b in buses.iter_mut() {
                            b.queue(CONTROLLER, as_frame(&Message::Sync { counter: None }), t)?;
                        }
                    }
                    Work::Deadline | Work::Compute if computed[ku] => {}
                    Work::Deadline | Work::Compute => {
                        computed[ku] = true;
                        for leg in 0..legs {
                            if out[ku].feedback_in_s[leg].is_none_or(|f| f > deadline_s) {
                                out[ku].missed_legs.push(leg + 1);
                            }
                        }
                        let at = t + timing.controller_compute_s;
                        for (leg, node) in bus.nodes.iter().enumerate() {
                            buses[bus_of(leg)].queue(CONTROLLER, as_frame(&Message::Command { node: *node, controlword: 0x000F, target_torque: 0 }), at)?;
                        }
                    }
                }
            }
            (_, Some((tf, i))) => {
                let mut delivered = None;
                buses[i].advance(tf + 1e-12, &mut |d| delivered = Some(d));
                let d = delivered.expect("a frame starts at its start time");
                frames.push((i, d));
                // The decoder speaks classic CAN: an FD PDO is read as the classic frame it carries.
                let classic = Frame::build(d.frame.id, d.frame.extended, false, d.frame.data()).unwrap_or(d.frame);
                match bus.decode(&classic) {
                    Ok(Message::Sync { .. }) => {
                        sync_start[i].push(d.start_s);
                        for leg in (0..legs).filter(|&l| bus_of(l) == i) {
                            let (position, velocity) = (3_000_000 + 1234 * leg as i32, -41_000);
                            let m = Message::Feedback { node: bus.nodes[leg], position, velocity };
                            buses[i].queue(1 + leg, as_frame(&m), d.received_s + timing.drive_sync_to_tpdo_s)?;
                        }
                    }
                    Ok(Message::Feedback { node, .. }) => {
                        let leg = leg_of(bus, node);
                        let k = answered[leg];
                        answered[leg] += 1;
                        if let Some(c) = out.get_mut(k) {
                            let t_k = k as f64 * period_s;
                            c.feedback_in_s[leg] = Some(d.received_s - t_k);
                            if c.feedback_in_s.iter().all(|f| f.is_some()) {
                                let first_sync = sync_start.iter().filter_map(|s| s.get(k)).copied().reduce(f64::min).unwrap_or(t_k);
                                c.bus_rtt_s = Some(d.end_s - first_sync);
                                let all_in = c.feedback_in_s.iter().all(|f| f.is_some_and(|f| f <= deadline_s));
                                if all_in {
                                    work.push(Due(d.received_s, k as u64, Work::Compute));
                                }
                            }
                        }
                    }
                    Ok(Message::Command { node, .. }) => {
                        let leg = leg_of(bus, node);
                        let k = rpdos_of[leg];
                        rpdos_of[leg] += 1;
                        if let Some(c) = out.get_mut(k) {
                            c.force_in_s[leg] = Some(d.received_s - k as f64 * period_s);
                        }
                    }
                    _ => {}
                }
            }
            _ => break,
        }
    }
    let mut missed_per_leg = vec![0u64; legs];
    for c in &out {
        for &l in &c.missed_legs {
            missed_per_leg[l - 1] += 1;
        }
    }
    let span = cycles as f64 * period_s;
    let bus_load = buses.iter().map(|b| b.busy_s / span).collect();
    Ok(Timeline { profile, timing, period_s, deadline_s, cycles: out, missed_per_leg, bus_load, frames })
}

impl Timeline {
    /// Every frame in candump's log format, stamped with its end of EOF (when receivers take it),
    /// as `hil-bridge dump` writes and `canplayer` reads: `(seconds) canN ID#DATA`.
    pub fn candump_log(&self) -> String {
        candump_log(&self.frames)
    }

    /// One row per frame (see [`frames_csv`]).
    pub fn frames_csv(&self) -> String {
        frames_csv(&self.frames)
    }
}

/// Frames of one or more buses, `(bus, delivery)` in bus order, in candump's log format, stamped
/// with their end of EOF (when receivers take them): `(seconds) canN ID#DATA`.
pub fn candump_log(frames: &[(usize, Delivery)]) -> String {
        let mut out = String::new();
        // A transmission a bit error destroyed reached nobody: it is in the CSV, not the log.
        for (bus, d) in frames.iter().filter(|(_, d)| d.bit_error_at.is_none()) {
            out.push_str(&format!("({:.6}) can{bus} {}\n", d.received_s, d.frame.to_candump()));
        }
        out
}

/// The same frames as a pcap capture (`pcap`), in the order receivers took them, stamped with
/// their end of EOF in virtual ns from the run's start. pcap has no interface per frame: a
/// two-bus run's frames are merged into one capture (`--bus-log` names the bus).
pub fn pcap(frames: &[(usize, Delivery)]) -> Vec<u8> {
    let delivered = delivered(frames);
    crate::pcap::capture(delivered.iter().map(|(t_ns, f)| (*t_ns, f)))
}

/// The frames receivers took (a transmission a bit error destroyed is left out), each at its end
/// of EOF in virtual ns, in time order (ties: in bus order).
pub fn delivered(frames: &[(usize, Delivery)]) -> Vec<(u64, Frame)> {
    let mut out: Vec<(u64, Frame)> = frames.iter().filter(|(_, d)| d.bit_error_at.is_none()).map(|(_, d)| ((d.received_s * 1e9).round() as u64, d.frame)).collect();
    out.sort_by_key(|(t_ns, _)| *t_ns);
    out
}

/// One row per frame: `bus,queued_s,start_s,end_s,id,dlc,data,bits,node,fd,brs,bit_error_at` (id
/// and data in hex; `end_s` is the end of the interframe space; `node` 0 is the controller, k the
/// k-th drive of that bus; `bit_error_at` the bit where an error destroyed this attempt, empty for
/// a good frame).
pub fn frames_csv(frames: &[(usize, Delivery)]) -> String {
        let mut out = String::from("bus,queued_s,start_s,end_s,id,dlc,data,bits,node,fd,brs,bit_error_at\n");
        for (bus, d) in frames {
            let data: String = d.frame.data().iter().map(|b| format!("{b:02X}")).collect();
            out.push_str(&format!(
                "{bus},{:.9},{:.9},{:.9},{:X},{},{data},{},{},{},{},{}\n",
                d.queued_s,
                d.start_s,
                d.end_s,
                d.frame.id,
                d.frame.len(),
                d.bits,
                d.node,
                u8::from(d.frame.fd),
                u8::from(d.frame.bitrate_switch),
                d.bit_error_at.map_or(String::new(), |b| b.to_string())
            ));
        }
        out
}

fn buses_len(p: &BusProfile) -> usize {
    if matches!(p, BusProfile::TwoBusClassic { .. }) {
        2
    } else {
        1
    }
}

fn leg_of(bus: &BusConfig, node: NodeId) -> usize {
    bus.leg_of(node).unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn timeline(spec: &str) -> Timeline {
        run_cycles(BusProfile::parse(spec).unwrap(), &BusConfig::default_six(), NodeTiming::default(), 1e-3, 0.8, 20).unwrap()
    }

    /// 1 Mbit/s classic: 1187–1435 µs of frames per 1 ms cycle. Feedback misses the 0.8 ms
    /// deadline, the bus is never idle, and the same drives miss cycle after cycle.
    #[test]
    fn classic_1_mbit_does_not_fit_and_says_which_drives_miss() {
        let t = timeline("classic:1000000");
        let total: u64 = t.missed_per_leg.iter().sum();
        assert!(total > 0, "{:?}", t.missed_per_leg);
        assert!(t.bus_load[0] > 0.95, "{:?}", t.bus_load);
        // The lowest ids win arbitration: leg 1's TPDO1 (0x181) comes before leg 6's (0x186).
        let c = &t.cycles[5];
        assert!(c.feedback_in_s[0].unwrap() < c.feedback_in_s[5].unwrap_or(f64::INFINITY), "{c:?}");
    }

    #[test]
    fn can_fd_and_two_classic_buses_fit_with_no_missed_feedback() {
        for spec in ["fd:1000000:5000000", "two-bus:classic:1000000"] {
            let t = timeline(spec);
            assert_eq!(t.missed_per_leg, vec![0; 6], "{spec}");
            for c in &t.cycles {
                assert!(c.bus_rtt_s.is_some_and(|r| r < 0.8e-3), "{spec}: {c:?}");
                assert!(c.force_in_s.iter().all(|f| f.is_some_and(|f| f < 1e-3)), "{spec}: every force acts within its period: {c:?}");
            }
            assert!(t.bus_load.iter().all(|l| *l < 1.0), "{spec}: {:?}", t.bus_load);
        }
    }

    /// Each cycle's frames in order on an idle bus: SYNC first, then the six TPDO1 by id, then
    /// the six RPDO1; the first feedback arrives one SYNC, one drive latency and one TPDO1 after
    /// the controller woke.
    #[test]
    fn an_fd_cycle_runs_in_protocol_order() {
        let t = timeline("fd:1000000:5000000");
        let first: Vec<u32> = t.frames.iter().take(13).map(|(_, d)| d.frame.id).collect();
        assert_eq!(first, [0x080, 0x181, 0x182, 0x183, 0x184, 0x185, 0x186, 0x201, 0x202, 0x203, 0x204, 0x205, 0x206]);
        let (sync, tpdo) = (t.frames[0].1, t.frames[1].1);
        let expected = t.timing.controller_wakeup_s + (sync.received_s - sync.start_s) + t.timing.drive_sync_to_tpdo_s + (tpdo.received_s - tpdo.start_s);
        assert!((t.cycles[0].feedback_in_s[0].unwrap() - expected).abs() < 1e-12);
    }

    /// The capture holds the log's frames, each at its end of EOF in ns, in time order.
    #[test]
    fn the_bus_capture_holds_the_logs_frames_in_time_order() {
        let t = timeline("two-bus:classic:1000000");
        let captured = crate::pcap::parse(&pcap(&t.frames)).unwrap();
        assert_eq!(captured.len(), t.candump_log().lines().count());
        assert!(captured.windows(2).all(|w| w[0].0 <= w[1].0));
        let mut expected: Vec<(u64, Frame)> = t.frames.iter().map(|(_, d)| ((d.received_s * 1e9).round() as u64, d.frame)).collect();
        expected.sort_by_key(|(t_ns, _)| *t_ns);
        assert_eq!(captured, expected);
    }

    /// The log reads back as frames, in bus order, and the same run gives the same bytes.
    #[test]
    fn the_bus_log_and_csv_are_deterministic_and_read_back() {
        let a = timeline("fd:1000000:5000000");
        let b = timeline("fd:1000000:5000000");
        assert_eq!(a.candump_log(), b.candump_log());
        assert_eq!(a.frames_csv(), b.frames_csv());
        let log = a.candump_log();
        let first = log.lines().next().unwrap();
        let frame_text = first.split(' ').nth(2).unwrap();
        assert_eq!(Frame::parse_candump(frame_text).unwrap(), a.frames[0].1.frame);
        assert_eq!(log.lines().count(), a.frames.len());
        assert_eq!(a.frames_csv().lines().count(), a.frames.len() + 1);
    }

    #[test]
    fn profiles_parse_and_bad_ones_name_the_argument() {
        assert_eq!(BusProfile::parse("classic:500000").unwrap(), BusProfile::Classic { bitrate: 500_000.0 });
        for bad in ["classic:0", "fd:1000000:500000", "fd:1000000:9000000", "ethernet:100", "classic:x", "two-bus:fd:1:2"] {
            let e = BusProfile::parse(bad).unwrap_err().to_string();
            assert!(e.starts_with("--bus-model"), "{bad}: {e}");
        }
    }
}
