//! A classic CAN bus in virtual time, pure: frames go in with the time they were queued, timed
//! deliveries come out. Each frame takes its exact length (`frame_bits`) at the bit rate; when
//! the bus goes idle the pending frame with the winning arbitration field (the lowest identifier;
//! a standard frame beats an extended one with the same base id, a data frame a remote one)
//! is sent; a node's own frames leave in its queue order (only the head of each node's queue
//! competes); frames queued while the bus is busy wait.
//!
//! (Second step of the timed bus model: CAN FD, two buses, node timing and the virtual-time HIL
//! run build on it.)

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
    /// End of the interframe space: the bus is free for the next frame from here; the frame is
    /// received at `start_s + (bits − 3) / bitrate`, the end of its EOF (`received_s`).
    pub end_s: f64,
    pub bits: u32,
}

impl Delivery {
    /// End of EOF, when receivers take the frame (the 3 interframe bits follow).
    pub fn received_s(&self, bitrate: f64) -> f64 {
        self.end_s - 3.0 / bitrate
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BusModelError {
    #[error("bitrate: {0} bit/s is not a classic CAN rate (above 0, at most 1 Mbit/s)")]
    Bitrate(f64),
    #[error("frame {0:?}: only classic data and remote frames are modelled on this bus")]
    NotClassic(Frame),
    #[error("node {node}: not one of the bus's {nodes} nodes")]
    UnknownNode { node: usize, nodes: usize },
    #[error("node {node}: frame queued at {at_s} s, before the bus's present {now_s} s")]
    InThePast { node: usize, at_s: f64, now_s: f64 },
}

#[derive(Debug)]
struct Pending {
    frame: Frame,
    queued_s: f64,
    bits: u32,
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
pub struct ClassicBus {
    bitrate: f64,
    queues: Vec<VecDeque<Pending>>,
    /// The bus is busy until here (end of the last frame's interframe space).
    free_at_s: f64,
    /// Frames sent, and the time the bus was busy.
    pub frames: u64,
    pub busy_s: f64,
}

impl ClassicBus {
    pub fn new(bitrate: f64, nodes: usize) -> Result<ClassicBus, BusModelError> {
        if !(bitrate > 0.0 && bitrate <= 1e6) {
            return Err(BusModelError::Bitrate(bitrate));
        }
        Ok(ClassicBus { bitrate, queues: (0..nodes).map(|_| VecDeque::with_capacity(64)).collect(), free_at_s: 0.0, frames: 0, busy_s: 0.0 })
    }

    pub fn bitrate(&self) -> f64 {
        self.bitrate
    }

    /// Queues `frame` at node `node`'s controller at virtual time `at_s`.
    pub fn queue(&mut self, node: usize, frame: Frame, at_s: f64) -> Result<(), BusModelError> {
        let nodes = self.queues.len();
        let q = self.queues.get_mut(node).ok_or(BusModelError::UnknownNode { node, nodes })?;
        if q.back().is_some_and(|p| at_s < p.queued_s) {
            return Err(BusModelError::InThePast { node, at_s, now_s: q.back().map_or(0.0, |p| p.queued_s) });
        }
        let bits = classic_exact_bits(&frame).ok_or(BusModelError::NotClassic(frame))?.total;
        q.push_back(Pending { frame, queued_s: at_s, bits });
        Ok(())
    }

    /// When the next frame would start: the bus's free time or the earliest queued head, or None
    /// with nothing pending.
    pub fn next_start_s(&self) -> Option<f64> {
        self.queues.iter().filter_map(|q| q.front()).map(|p| p.queued_s.max(self.free_at_s)).reduce(f64::min)
    }

    /// Sends, in bus order, every frame that starts before `until_s`; each goes to `deliver`.
    /// A frame that starts before `until_s` is delivered whole, even if it ends after it (the bus
    /// is then busy past `until_s`).
    pub fn advance(&mut self, until_s: f64, deliver: &mut dyn FnMut(Delivery)) {
        while let Some(start_s) = self.next_start_s() {
            if start_s >= until_s {
                break;
            }
            // Everyone whose head is queued by the start competes; the lowest field wins.
            let winner = (0..self.queues.len())
                .filter(|&n| self.queues[n].front().is_some_and(|p| p.queued_s <= start_s))
                .min_by_key(|&n| arbitration_key(&self.queues[n][0].frame))
                .expect("a head is queued by the start");
            let p = self.queues[winner].pop_front().expect("the winner has a frame");
            let end_s = start_s + p.bits as f64 / self.bitrate;
            self.free_at_s = end_s;
            self.frames += 1;
            self.busy_s += end_s - start_s;
            deliver(Delivery { node: winner, frame: p.frame, queued_s: p.queued_s, start_s, end_s, bits: p.bits });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::busload::classic_frame_bits;

    fn run(bus: &mut ClassicBus, until: f64) -> Vec<Delivery> {
        let mut out = Vec::new();
        bus.advance(until, &mut |d| out.push(d));
        out
    }

    #[test]
    fn one_frame_takes_its_exact_length_at_the_bit_rate() {
        let mut bus = ClassicBus::new(500_000.0, 2).unwrap();
        let f = Frame::standard(0x000, &[]);
        bus.queue(0, f, 1e-3).unwrap();
        let d = run(&mut bus, 1.0);
        // 53 bits (see frame_bits) at 500 kbit/s: 106 µs.
        assert_eq!(d.len(), 1);
        assert_eq!((d[0].start_s, d[0].bits), (1e-3, 53));
        assert!((d[0].end_s - (1e-3 + 106e-6)).abs() < 1e-12);
        assert!((d[0].received_s(500_000.0) - (1e-3 + 100e-6)).abs() < 1e-12);
    }

    #[test]
    fn the_lowest_identifier_wins_and_the_loser_follows_at_once() {
        let mut bus = ClassicBus::new(1e6, 3).unwrap();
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
        let mut bus = ClassicBus::new(1e6, 3).unwrap();
        bus.queue(0, Frame::build(0x123 << 18, true, false, &[]).unwrap(), 0.0).unwrap();
        bus.queue(1, Frame::remote_request(0x123, false, 0).unwrap(), 0.0).unwrap();
        bus.queue(2, Frame::standard(0x123, &[]), 0.0).unwrap();
        let d = run(&mut bus, 1.0);
        assert_eq!(d.iter().map(|x| x.node).collect::<Vec<_>>(), [2, 1, 0]);
    }

    #[test]
    fn a_node_sends_in_its_own_order_and_frames_queued_while_busy_wait() {
        let mut bus = ClassicBus::new(1e6, 2).unwrap();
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
    fn advance_stops_at_its_horizon_and_resumes() {
        let mut bus = ClassicBus::new(1e6, 1).unwrap();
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
        let mut bus = ClassicBus::new(1e6, 7).unwrap();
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

    #[test]
    fn bad_rates_nodes_and_frames_are_errors_that_say_which() {
        assert!(ClassicBus::new(0.0, 1).unwrap_err().to_string().contains("bitrate"));
        assert!(ClassicBus::new(8e6, 1).is_err());
        let mut bus = ClassicBus::new(1e6, 1).unwrap();
        assert_eq!(bus.queue(3, Frame::standard(1, &[]), 0.0).unwrap_err(), BusModelError::UnknownNode { node: 3, nodes: 1 });
        let fd = Frame::build(0x100, false, true, &[0; 12]).unwrap();
        assert!(matches!(bus.queue(0, fd, 0.0), Err(BusModelError::NotClassic(_))));
        bus.queue(0, Frame::standard(1, &[]), 1.0).unwrap();
        assert!(matches!(bus.queue(0, Frame::standard(2, &[]), 0.5), Err(BusModelError::InThePast { .. })));
    }
}
