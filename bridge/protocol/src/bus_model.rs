//! A CAN bus in virtual time, pure: frames go in with the time they were queued, timed
//! deliveries come out. Each frame takes its exact length (`frame_bits`) at the bit rates (a
//! classic bus, or CAN FD with a nominal and a data rate); when
//! the bus goes idle the pending frame with the winning arbitration field (the lowest identifier;
//! a standard frame beats an extended one with the same base id, a data frame a remote one)
//! is sent; a node's own frames leave in its queue order (only the head of each node's queue
//! competes), or, for a node whose controller has priority-ordered mailboxes, its most urgent
//! frame competes; frames queued while the bus is busy wait.
//!
//! (A step of the timed bus model: two buses, node timing and the virtual-time HIL run build on
//! it.)

use std::collections::VecDeque;

use crate::frame::Frame;
use crate::frame_bits::classic_exact_bits;

/// One frame on the bus, from queueing to the end of its interframe space.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Delivery {
    /// The sending node (an index the caller chose).
    pub node: usize,
    pub frame: Frame,
    pub queued_s: f64,
    /// Start of frame.
    pub start_s: f64,
    /// End of the interframe space: the bus is free for the next frame from here.
    pub end_s: f64,
    /// End of EOF, when receivers take the frame (3 interframe bits before `end_s`).
    pub received_s: f64,
    /// All the frame's bits, both phases.
    pub bits: u32,
    /// A bit error was detected at this bit of the frame: nobody received it, an error frame
    /// followed (`end_s` is then the end of the error frame's interframe space) and the frame
    /// stays queued for retransmission.
    pub bit_error_at: Option<u32>,
}

/// A node's fault confinement state (ISO 11898-1): error active below a transmit error count of
/// 128, error passive from 128, bus-off above 255 (the node then sends nothing more: SocketCAN's
/// default, no automatic restart).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum ErrorState {
    Active,
    Passive,
    BusOff,
}

/// Seeded random bit errors: each bit of a frame on the wire is hit with probability `per_bit`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BitErrors {
    pub per_bit: f64,
    pub seed: u64,
}

/// Error flag (6) + error delimiter (8) + interframe space (3): the bus time an error frame adds.
pub const ERROR_FRAME_BITS: u32 = 17;
/// An error-passive transmitter waits this many more bits before it may send again.
pub const SUSPEND_TRANSMISSION_BITS: u32 = 8;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BusModelError {
    #[error("bitrate: {0} bit/s is not a nominal CAN rate (above 0, at most 1 Mbit/s)")]
    Bitrate(f64),
    #[error("data bitrate: {data} bit/s must lie between the nominal rate {nominal} bit/s and 8 Mbit/s")]
    DataBitrate { nominal: f64, data: f64 },
    #[error("frame {0:?}: a CAN FD frame on a classic bus")]
    FdOnClassic(Frame),
    #[error("frame {0:?}: error frames and FD remote frames are not modelled")]
    NotModelled(Frame),
    #[error("node {node}: not one of the bus's {nodes} nodes")]
    UnknownNode { node: usize, nodes: usize },
}

/// How a node's transmit queue orders its own frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum TxOrder {
    /// In the order they were queued (SocketCAN's queue): a low-priority frame at the head holds
    /// back the node's urgent ones (priority inversion).
    Fifo,
    /// The most urgent queued frame first, as CAN controllers with several transmit mailboxes
    /// arbitrate internally by identifier.
    ByIdentifier,
}

#[derive(Debug)]
struct Pending {
    frame: Frame,
    queued_s: f64,
    bits: u32,
    /// On the wire, and until EOF ends (3 interframe bits earlier).
    duration_s: f64,
    eof_to_end_s: f64,
}

/// The arbitration field as the bus compares it, most significant first: base id, then the bit
/// after it (RTR of a standard frame, SRR — recessive — of an extended one), IDE, the id
/// extension, RTR of an extended frame. Lower wins (dominant = 0).
fn arbitration_key(f: &Frame) -> (u32, u8, u8, u32, u8) {
    if f.extended {
        (f.id >> 18, 1, 1, f.id & 0x3FFFF, u8::from(f.remote))
    } else {
        (f.id & 0x7FF, u8::from(f.remote), 0, 0, 0)
    }
}

#[derive(Debug)]
pub struct TimedBus {
    bitrate: f64,
    /// The data phase's rate (CAN FD); None for a classic bus.
    data_bitrate: Option<f64>,
    queues: Vec<VecDeque<Pending>>,
    /// Per node: how its transmit queue orders its own frames.
    order: Vec<TxOrder>,
    /// Per node: transmit error counter, and the earliest it may start a frame (an error-passive
    /// node's suspend transmission).
    tec: Vec<u16>,
    ready_at_s: Vec<f64>,
    bit_errors: Option<(BitErrors, crate::split_mix::SplitMix64)>,
    /// Transmissions that a bit error destroyed.
    pub errors: u64,
    /// The bus is busy until here (end of the last frame's interframe space).
    free_at_s: f64,
    /// Frames sent, and the time the bus was busy.
    pub frames: u64,
    pub busy_s: f64,
}

impl TimedBus {
    /// A classic bus at `bitrate`.
    pub fn classic(bitrate: f64, nodes: usize) -> Result<TimedBus, BusModelError> {
        TimedBus::new(bitrate, None, nodes)
    }

    /// A CAN FD bus: arbitration at `nominal`, the data phase of frames with BRS at `data`.
    pub fn fd(nominal: f64, data: f64, nodes: usize) -> Result<TimedBus, BusModelError> {
        TimedBus::new(nominal, Some(data), nodes)
    }

    fn new(bitrate: f64, data_bitrate: Option<f64>, nodes: usize) -> Result<TimedBus, BusModelError> {
        if !(bitrate > 0.0 && bitrate <= 1e6) {
            return Err(BusModelError::Bitrate(bitrate));
        }
        if let Some(data) = data_bitrate {
            if !(data >= bitrate && data <= 8e6) {
                return Err(BusModelError::DataBitrate { nominal: bitrate, data });
            }
        }
        Ok(TimedBus { bitrate, data_bitrate, queues: (0..nodes).map(|_| VecDeque::with_capacity(64)).collect(), order: vec![TxOrder::Fifo; nodes], tec: vec![0; nodes], ready_at_s: vec![0.0; nodes], bit_errors: None, errors: 0, free_at_s: 0.0, frames: 0, busy_s: 0.0 })
    }

    /// Seeded random bit errors on every frame from now on.
    pub fn set_bit_errors(&mut self, e: BitErrors) {
        self.bit_errors = (e.per_bit > 0.0).then_some((e, crate::split_mix::SplitMix64(e.seed)));
    }

    /// Node `node`'s transmit error counter.
    pub fn tec(&self, node: usize) -> u16 {
        self.tec.get(node).copied().unwrap_or(0)
    }

    pub fn error_state(&self, node: usize) -> ErrorState {
        match self.tec(node) {
            0..=127 => ErrorState::Active,
            128..=255 => ErrorState::Passive,
            _ => ErrorState::BusOff,
        }
    }

    /// Whether the next frame's attempt meets a bit error, and at which bit (seeded).
    fn draw_bit_error(&mut self, bits: u32) -> Option<u32> {
        let (e, rng) = self.bit_errors.as_mut()?;
        let p_frame = 1.0 - (1.0 - e.per_bit).powi(bits as i32);
        if rng.next_unit() >= p_frame {
            return None;
        }
        // Detected at a bit before the end of EOF (the interframe space carries no frame).
        Some((rng.next_unit() * bits.saturating_sub(3).max(1) as f64) as u32)
    }

    /// How node `node`'s transmit queue orders its frames (every node is FIFO unless told).
    pub fn set_order(&mut self, node: usize, order: TxOrder) {
        if let Some(o) = self.order.get_mut(node) {
            *o = order;
        }
    }

    /// The frame node `n` offers to an arbitration at `start_s` (an index into its queue).
    fn offered(&self, n: usize, start_s: f64) -> Option<usize> {
        let q = &self.queues[n];
        if self.ready_at_s[n] > start_s || self.tec[n] > 255 {
            return None;
        }
        match self.order[n] {
            TxOrder::Fifo => q.front().filter(|p| p.queued_s <= start_s).map(|_| 0),
            TxOrder::ByIdentifier => (0..q.len()).take_while(|&i| q[i].queued_s <= start_s).min_by_key(|&i| arbitration_key(&q[i].frame)),
        }
    }

    pub fn bitrate(&self) -> f64 {
        self.bitrate
    }

    /// A frame's bits and time on this bus: (bits, duration, EOF end to frame end).
    fn timing(&self, frame: &Frame) -> Result<(u32, f64, f64), BusModelError> {
        let ifs = 3.0 / self.bitrate;
        if frame.fd {
            let data_rate = self.data_bitrate.ok_or(BusModelError::FdOnClassic(*frame))?;
            let e = crate::frame_bits::fd_exact_bits(frame).ok_or(BusModelError::NotModelled(*frame))?;
            Ok((e.nominal + e.data, e.nominal as f64 / self.bitrate + e.data as f64 / data_rate, ifs))
        } else {
            let e = classic_exact_bits(frame).ok_or(BusModelError::NotModelled(*frame))?;
            Ok((e.total, e.total as f64 / self.bitrate, ifs))
        }
    }

    /// Queues `frame` at node `node`'s controller at virtual time `at_s`. The queue is kept in
    /// the order of the instants: a node may be handed a frame for an instant before one it
    /// already holds (a drive's answer is handed over ahead, at its response latency, and its
    /// heartbeat falls due meanwhile).
    pub fn queue(&mut self, node: usize, frame: Frame, at_s: f64) -> Result<(), BusModelError> {
        let nodes = self.queues.len();
        if node >= nodes {
            return Err(BusModelError::UnknownNode { node, nodes });
        }
        let (bits, duration_s, eof_to_end_s) = self.timing(&frame)?;
        let q = &mut self.queues[node];
        let at = q.iter().rposition(|p| p.queued_s <= at_s).map_or(0, |i| i + 1);
        q.insert(at, Pending { frame, queued_s: at_s, bits, duration_s, eof_to_end_s });
        Ok(())
    }

    /// When the next frame would start: the bus's free time or the earliest queued head, or None
    /// with nothing pending.
    pub fn next_start_s(&self) -> Option<f64> {
        (0..self.queues.len())
            .filter(|&n| self.tec[n] <= 255)
            .filter_map(|n| Some(self.queues[n].front()?.queued_s.max(self.ready_at_s[n])))
            .map(|t| t.max(self.free_at_s))
            .reduce(f64::min)
    }

    /// Frames waiting in node `node`'s transmit queue.
    pub fn queued(&self, node: usize) -> usize {
        self.queues.get(node).map_or(0, VecDeque::len)
    }

    /// Starts the next frame (at `next_start_s`): everyone whose head is queued by then competes
    /// and the lowest arbitration field wins. None with nothing pending.
    pub fn start_next(&mut self) -> Option<Delivery> {
        let start_s = self.next_start_s()?;
        let (winner, index) = (0..self.queues.len()).filter_map(|n| Some((n, self.offered(n, start_s)?))).min_by_key(|&(n, i)| arbitration_key(&self.queues[n][i].frame))?;
        let (bits, duration_s) = (self.queues[winner][index].bits, self.queues[winner][index].duration_s);
        if let Some(at) = self.draw_bit_error(bits) {
            // The error frame starts after the erroneous bit; the frame stays queued and competes
            // again. The transmitter's count rises by 8 (ISO 11898-1 fault confinement).
            let p = &self.queues[winner][index];
            let (frame, queued_s) = (p.frame, p.queued_s);
            let until_error = duration_s * (at + 1) as f64 / bits as f64;
            let end_s = start_s + until_error + ERROR_FRAME_BITS as f64 / self.bitrate;
            let passive = self.error_state(winner) != ErrorState::Active;
            self.tec[winner] = self.tec[winner].saturating_add(8);
            if passive {
                self.ready_at_s[winner] = end_s + SUSPEND_TRANSMISSION_BITS as f64 / self.bitrate;
            }
            if self.tec[winner] > 255 {
                self.queues[winner].clear();
            }
            self.free_at_s = end_s;
            self.errors += 1;
            self.busy_s += end_s - start_s;
            return Some(Delivery { node: winner, frame, queued_s, start_s, end_s, received_s: end_s, bits, bit_error_at: Some(at) });
        }
        let p = self.queues[winner].remove(index)?;
        let end_s = start_s + p.duration_s;
        // An error-passive node suspends transmission after every frame it sent.
        if self.error_state(winner) == ErrorState::Passive {
            self.ready_at_s[winner] = end_s + SUSPEND_TRANSMISSION_BITS as f64 / self.bitrate;
        }
        self.tec[winner] = self.tec[winner].saturating_sub(1);
        self.free_at_s = end_s;
        self.frames += 1;
        self.busy_s += p.duration_s;
        Some(Delivery { node: winner, frame: p.frame, queued_s: p.queued_s, start_s, end_s, received_s: end_s - p.eof_to_end_s, bits: p.bits, bit_error_at: None })
    }

    /// Sends, in bus order, every frame that starts before `until_s`; each goes to `deliver`.
    /// A frame that starts before `until_s` is delivered whole, even if it ends after it (the bus
    /// is then busy past `until_s`).
    pub fn advance(&mut self, until_s: f64, deliver: &mut dyn FnMut(Delivery)) {
        while self.next_start_s().is_some_and(|s| s < until_s) {
            match self.start_next() {
                Some(d) => deliver(d),
                None => break,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::busload::classic_frame_bits;

    fn run(bus: &mut TimedBus, until: f64) -> Vec<Delivery> {
        let mut out = Vec::new();
        bus.advance(until, &mut |d| out.push(d));
        out
    }

    #[test]
    fn one_frame_takes_its_exact_length_at_the_bit_rate() {
        let mut bus = TimedBus::classic(500_000.0, 2).unwrap();
        let f = Frame::standard(0x000, &[]);
        bus.queue(0, f, 1e-3).unwrap();
        let d = run(&mut bus, 1.0);
        // 53 bits (see frame_bits) at 500 kbit/s: 106 µs.
        assert_eq!(d.len(), 1);
        assert_eq!((d[0].start_s, d[0].bits), (1e-3, 53));
        assert!((d[0].end_s - (1e-3 + 106e-6)).abs() < 1e-12);
        assert!((d[0].received_s - (1e-3 + 100e-6)).abs() < 1e-12);
    }

    #[test]
    fn the_lowest_identifier_wins_and_the_loser_follows_at_once() {
        let mut bus = TimedBus::classic(1e6, 3).unwrap();
        bus.queue(0, Frame::standard(0x205, &[1, 2, 3, 4]), 0.0).unwrap();
        bus.queue(1, Frame::standard(0x080, &[]), 0.0).unwrap();
        bus.queue(2, Frame::standard(0x181, &[0; 8]), 0.0).unwrap();
        let d = run(&mut bus, 1.0);
        let ids: Vec<u32> = d.iter().map(|x| x.frame.id).collect();
        assert_eq!(ids, [0x080, 0x181, 0x205]);
        assert_eq!(d[1].start_s, d[0].end_s, "back to back: the interframe space is in the length");
        assert_eq!(d[2].start_s, d[1].end_s);
    }

    #[test]
    fn a_standard_frame_beats_an_extended_one_with_the_same_base_id_and_data_beats_remote() {
        let mut bus = TimedBus::classic(1e6, 3).unwrap();
        bus.queue(0, Frame::build(0x123 << 18, true, false, &[]).unwrap(), 0.0).unwrap();
        bus.queue(1, Frame::remote_request(0x123, false, 0).unwrap(), 0.0).unwrap();
        bus.queue(2, Frame::standard(0x123, &[]), 0.0).unwrap();
        let d = run(&mut bus, 1.0);
        assert_eq!(d.iter().map(|x| x.node).collect::<Vec<_>>(), [2, 1, 0]);
    }

    #[test]
    fn a_node_sends_in_its_own_order_and_frames_queued_while_busy_wait() {
        let mut bus = TimedBus::classic(1e6, 2).unwrap();
        // Node 0: a high id first, then a low one; only its head competes.
        bus.queue(0, Frame::standard(0x700, &[5]), 0.0).unwrap();
        bus.queue(0, Frame::standard(0x001, &[]), 0.0).unwrap();
        // Node 1 queues while node 0's first frame is on the bus.
        bus.queue(1, Frame::standard(0x100, &[]), 10e-6).unwrap();
        let d = run(&mut bus, 1.0);
        assert_eq!(d.iter().map(|x| x.frame.id).collect::<Vec<_>>(), [0x700, 0x001, 0x100]);
        assert_eq!(d[1].start_s, d[0].end_s, "0x001 won the arbitration at the end of 0x700 against 0x100");
        assert!(d[2].queued_s < d[2].start_s);
    }

    #[test]
    fn a_node_ordering_by_identifier_offers_its_most_urgent_frame() {
        let mut bus = TimedBus::classic(1e6, 2).unwrap();
        bus.set_order(0, TxOrder::ByIdentifier);
        bus.queue(0, Frame::standard(0x700, &[5]), 0.0).unwrap();
        bus.queue(0, Frame::standard(0x181, &[0; 8]), 0.0).unwrap();
        bus.queue(1, Frame::standard(0x200, &[0; 4]), 0.0).unwrap();
        let d = run(&mut bus, 1.0);
        assert_eq!(d.iter().map(|x| x.frame.id).collect::<Vec<_>>(), [0x181, 0x200, 0x700], "its heartbeat no longer holds back its TPDO1");
    }

    /// With every frame hit, a transmitter's count rises by 8 per attempt: error passive after
    /// 16 attempts (128), bus-off after 32 (256), and then it sends nothing; the other node's
    /// frames still get through in between and after.
    #[test]
    fn bit_errors_raise_the_transmit_error_count_to_error_passive_and_bus_off() {
        let mut bus = TimedBus::classic(1e6, 2).unwrap();
        bus.set_bit_errors(BitErrors { per_bit: 1.0, seed: 1 });
        bus.queue(0, Frame::standard(0x181, &[0; 8]), 0.0).unwrap();
        let mut attempts = Vec::new();
        for _ in 0..16 {
            attempts.push(bus.start_next().unwrap());
        }
        assert!(attempts.iter().all(|d| d.bit_error_at.is_some() && d.frame.id == 0x181), "the frame is retransmitted after each error");
        assert_eq!((bus.tec(0), bus.error_state(0)), (128, ErrorState::Passive));
        // The 16th error came while it was still active; from now on, as an error-passive node, it
        // suspends transmission 8 bits after each attempt.
        let d17 = bus.start_next().unwrap();
        assert!((d17.start_s - attempts[15].end_s).abs() < 1e-12);
        let d18 = bus.start_next().unwrap();
        assert!((d18.start_s - (d17.end_s + 8e-6)).abs() < 1e-12, "{} vs {}", d18.start_s, d17.end_s);
        for _ in 0..14 {
            bus.start_next().unwrap();
        }
        assert_eq!(bus.error_state(0), ErrorState::BusOff);
        assert_eq!(bus.next_start_s(), None, "a bus-off node sends nothing");
        bus.queue(0, Frame::standard(0x181, &[0; 8]), 1.0).unwrap();
        assert_eq!(bus.next_start_s(), None);
        assert_eq!(bus.errors, 32);
    }

    /// A rare error costs one retransmission: every frame arrives once, in order, and the count
    /// goes back down by one per good frame.
    #[test]
    fn a_rare_bit_error_costs_a_retransmission_and_the_count_recovers() {
        let mut bus = TimedBus::classic(1e6, 1).unwrap();
        bus.set_bit_errors(BitErrors { per_bit: 2e-4, seed: 9 });
        for k in 0..2000u32 {
            bus.queue(0, Frame::standard(0x181, &k.to_le_bytes()), 0.0).unwrap();
        }
        let d = run(&mut bus, 10.0);
        let good: Vec<u32> = d.iter().filter(|x| x.bit_error_at.is_none()).map(|x| u32::from_le_bytes(x.frame.data()[..4].try_into().unwrap())).collect();
        assert_eq!(good, (0..2000).collect::<Vec<_>>());
        let errors = d.iter().filter(|x| x.bit_error_at.is_some()).count() as f64;
        // About 1 - (1 - 2e-4)^~90 ≈ 1.8 % of attempts.
        assert!(errors > 15.0 && errors < 60.0, "{errors} errors in {} attempts", d.len());
        assert_eq!(bus.error_state(0), ErrorState::Active);
        assert!(bus.tec(0) < 16, "{}", bus.tec(0));
    }

    #[test]
    fn advance_stops_at_its_horizon_and_resumes() {
        let mut bus = TimedBus::classic(1e6, 1).unwrap();
        bus.queue(0, Frame::standard(0x080, &[]), 0.0).unwrap();
        bus.queue(0, Frame::standard(0x081, &[]), 0.0).unwrap();
        assert_eq!(run(&mut bus, 1e-6).len(), 1, "only the first starts before 1 µs");
        assert_eq!(bus.next_start_s(), Some(bus.free_at_s));
        assert_eq!(run(&mut bus, 1.0).len(), 1);
        assert_eq!(bus.next_start_s(), None);
    }

    /// The default control cycle (SYNC, six RPDO1 of 4 bytes, six TPDO1 of 8 bytes) at 1 Mbit/s
    /// with the frames' real contents: between the unstuffed and the worst-case length of
    /// `busload` — more than the 1 ms period either way.
    #[test]
    fn the_default_cycle_lies_between_the_unstuffed_and_the_worst_case_count() {
        let mut bus = TimedBus::classic(1e6, 7).unwrap();
        bus.queue(0, Frame::standard(0x080, &[]), 0.0).unwrap();
        for n in 1..=6u16 {
            bus.queue(0, Frame::standard(0x200 + n, &[0x0F, 0x00, 0x9C, 0x01]), 0.0).unwrap();
            let q: i32 = 3_000_000 + 1234 * n as i32;
            let v: i32 = -41_000 * n as i32;
            let mut data = [0u8; 8];
            data[..4].copy_from_slice(&q.to_le_bytes());
            data[4..].copy_from_slice(&v.to_le_bytes());
            bus.queue(n as usize, Frame::standard(0x180 + n, &data), 0.0).unwrap();
        }
        let d = run(&mut bus, 1.0);
        assert_eq!(d.len(), 13);
        let busy_us = d.last().unwrap().end_s * 1e6;
        let (sync, rpdo, tpdo) = (classic_frame_bits(0, false), classic_frame_bits(4, false), classic_frame_bits(8, false));
        let worst = (sync.nominal_worst + 6 * (rpdo.nominal_worst + tpdo.nominal_worst)) as f64;
        let unstuffed = (sync.nominal_unstuffed + 6 * (rpdo.nominal_unstuffed + tpdo.nominal_unstuffed)) as f64;
        assert!(busy_us >= unstuffed && busy_us <= worst, "{busy_us} µs not in [{unstuffed}, {worst}]");
        assert!(busy_us > 1000.0, "the cycle does not fit 1 ms at 1 Mbit/s: {busy_us} µs");
        assert!((bus.busy_s * 1e6 - busy_us).abs() < 1e-6, "back to back from t = 0");
    }

    /// An FD frame with BRS: its nominal bits at the nominal rate, its data phase at the data
    /// rate (the empty frame of `frame_bits`: 31 + 33 bits at 1 and 5 Mbit/s = 37.6 µs).
    #[test]
    fn an_fd_frame_takes_each_phase_at_its_rate() {
        let mut bus = TimedBus::fd(1e6, 5e6, 1).unwrap();
        let mut f = Frame::build(0x000, false, true, &[]).unwrap();
        f.bitrate_switch = true;
        bus.queue(0, f, 0.0).unwrap();
        let d = run(&mut bus, 1.0);
        assert_eq!(d[0].bits, 64);
        assert!((d[0].end_s - (31e-6 + 33.0 / 5e6)).abs() < 1e-12, "{}", d[0].end_s);
        assert!((d[0].end_s - d[0].received_s - 3e-6).abs() < 1e-12);
    }

    /// The default cycle as CAN FD frames with BRS at 1/5 Mbit/s fits the 1 ms period, within
    /// `busload`'s FD bounds.
    #[test]
    fn the_default_cycle_fits_1_ms_on_can_fd() {
        let mut bus = TimedBus::fd(1e6, 5e6, 7).unwrap();
        bus.queue(0, Frame::standard(0x080, &[]), 0.0).unwrap();
        let fd = |id: u32, data: &[u8]| {
            let mut f = Frame::build(id, false, true, data).unwrap();
            f.bitrate_switch = true;
            f
        };
        for n in 1..=6u32 {
            bus.queue(0, fd(0x200 + n, &[0x0F, 0x00, 0x9C, 0x01]), 0.0).unwrap();
            bus.queue(n as usize, fd(0x180 + n, &(3_000_000u64 * n as u64).to_le_bytes()), 0.0).unwrap();
        }
        let d = run(&mut bus, 1.0);
        let busy_us = d.last().unwrap().end_s * 1e6;
        assert!(busy_us < 1000.0, "{busy_us} µs");
        let load = crate::busload::cycle_load(&crate::canopen::PdoMapping::default().layout().unwrap(), 6, 1e6, Some(5e6), 1000.0);
        assert!(busy_us <= load.cycle_worst_us + 1e-9 && busy_us >= load.cycle_unstuffed_us - 1e-9, "{busy_us} vs [{}, {}]", load.cycle_unstuffed_us, load.cycle_worst_us);
    }

    #[test]
    fn bad_rates_nodes_and_frames_are_errors_that_say_which() {
        assert!(TimedBus::classic(0.0, 1).unwrap_err().to_string().contains("bitrate"));
        assert!(TimedBus::classic(8e6, 1).is_err());
        let mut bus = TimedBus::classic(1e6, 1).unwrap();
        assert_eq!(bus.queue(3, Frame::standard(1, &[]), 0.0).unwrap_err(), BusModelError::UnknownNode { node: 3, nodes: 1 });
        let fd = Frame::build(0x100, false, true, &[0; 12]).unwrap();
        assert!(matches!(bus.queue(0, fd, 0.0), Err(BusModelError::FdOnClassic(_))));
        assert!(matches!(TimedBus::fd(1e6, 5e5, 1), Err(BusModelError::DataBitrate { .. })), "a data rate below the nominal one");
        assert!(TimedBus::fd(1e6, 10e6, 1).unwrap_err().to_string().contains("8 Mbit/s"));
    }

    /// A frame handed to a node for an instant before one it already holds goes first: the
    /// queue is in the order of the instants, whatever order they were handed over in.
    #[test]
    fn a_frame_for_an_earlier_instant_goes_before_one_queued_ahead() {
        let mut bus = TimedBus::classic(1e6, 1).unwrap();
        bus.set_order(0, TxOrder::Fifo);
        bus.queue(0, Frame::standard(0x181, &[1]), 1.0).unwrap();
        bus.queue(0, Frame::standard(0x701, &[5]), 0.5).unwrap();
        bus.queue(0, Frame::standard(0x281, &[2]), 1.0).unwrap();
        let sent: Vec<(u32, f64)> = std::iter::from_fn(|| bus.start_next()).map(|d| (d.frame.id, d.queued_s)).collect();
        assert_eq!(sent, vec![(0x701, 0.5), (0x181, 1.0), (0x281, 1.0)]);
    }
}
