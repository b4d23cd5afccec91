//! A transport wrapper that keeps every frame its node sends and receives, stamped on the bus's
//! clock (`--bus-pcap`, the recording's `/can`). Room for the frames is reserved up front, so a
//! real-time loop records without allocating; frames beyond it are counted, not kept.
//!
//! What it holds is the node's view of the bus: its own frames as it handed them to the transport
//! (before a `--faults` wrapper inside it acts) and the frames its filters let through.

use std::time::Duration;

use crate::frame::Frame;
use super::{FaultCounters, IdFilter, Received, Transport, TransportError};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CapturedFrame {
    /// On the bus's clock (`Transport::now_ns`): when the send began, or the receive stamp.
    pub t_ns: u64,
    pub frame: Frame,
}

pub struct CapturingTransport<T: Transport> {
    inner: T,
    frames: Vec<CapturedFrame>,
    /// Frames not kept because the reserved room was full.
    pub overflowed: u64,
    /// CLOCK_REALTIME − the bus's clock at the start (ns), to stamp a capture file in wall time.
    pub wall_offset_ns: i128,
}

impl<T: Transport> CapturingTransport<T> {
    /// Keeps at most `capacity` frames (reserved now); 0: keeps nothing, counts nothing (a
    /// capture that is off reads no clock either).
    pub fn new(inner: T, capacity: usize) -> CapturingTransport<T> {
        let wall_offset_ns = crate::timing::wall_now_ns() as i128 - inner.now_ns() as i128;
        CapturingTransport { inner, frames: Vec::with_capacity(capacity), overflowed: 0, wall_offset_ns }
    }

    fn on(&self) -> bool {
        self.frames.capacity() > 0
    }

    fn keep(&mut self, t_ns: u64, frame: &Frame) {
        if self.frames.len() < self.frames.capacity() {
            self.frames.push(CapturedFrame { t_ns, frame: *frame });
        } else {
            self.overflowed += 1;
        }
    }

    /// The frames in the order the node saw them.
    pub fn frames(&self) -> &[CapturedFrame] {
        &self.frames
    }

    /// A captured frame's instant in wall time (ns since the epoch), for a capture file.
    pub fn wall_ns(&self, t_ns: u64) -> u64 {
        (t_ns as i128 + self.wall_offset_ns).max(0) as u64
    }

    pub fn into_parts(self) -> (T, Vec<CapturedFrame>) {
        (self.inner, self.frames)
    }
}

impl<T: Transport> Transport for CapturingTransport<T> {
    fn name(&self) -> String {
        self.inner.name()
    }
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        if self.on() {
            let t_ns = self.inner.now_ns();
            self.keep(t_ns, frame);
        }
        self.inner.send(frame)
    }
    fn send_all(&mut self, frames: &[Frame]) -> Result<(), TransportError> {
        if self.on() {
            let t_ns = self.inner.now_ns();
            for f in frames {
                self.keep(t_ns, f);
            }
        }
        self.inner.send_all(frames)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, TransportError> {
        let received = self.inner.recv(timeout)?;
        if let (true, Some(r)) = (self.on(), &received) {
            self.keep(r.stamp_ns, &r.frame);
        }
        Ok(received)
    }
    fn set_filters(&mut self, filters: &[IdFilter]) -> Result<(), TransportError> {
        self.inner.set_filters(filters)
    }
    fn fault_counters(&self) -> Option<FaultCounters> {
        self.inner.fault_counters()
    }
    fn queue_full_waits(&self) -> u64 {
        self.inner.queue_full_waits()
    }
    fn now_ns(&self) -> u64 {
        self.inner.now_ns()
    }
    fn sleep_until_ns(&mut self, t_ns: u64) {
        self.inner.sleep_until_ns(t_ns)
    }
}

/// Puts received frames in the order of their time stamps for a reader that writes them as they
/// come (`hil-bridge dump`): the kernel stamps frames as they arrive on each CPU, and two CPUs'
/// frames can reach a socket out of stamp order (seen here: 911 ns, once in a 1 s run). Each
/// frame is held until one stamped `window_ns` later has come (or `flush_older_than` lets it
/// go); one that comes after a later-stamped frame was let go is passed on at once and counted.
pub struct TimeOrdered {
    window_ns: u64,
    held: std::collections::BinaryHeap<Held>,
    sequence: u64,
    released_up_to_ns: u64,
    /// Frames passed on out of stamp order (they came later than the window).
    pub late: u64,
}

/// A held frame, ordered earliest stamp first (then arrival) in the max-heap.
struct Held {
    stamp_ns: u64,
    sequence: u64,
    frame: Received,
}

impl Held {
    fn key(&self) -> (u64, u64) {
        (self.stamp_ns, self.sequence)
    }
}

impl PartialEq for Held {
    fn eq(&self, other: &Held) -> bool {
        self.key() == other.key()
    }
}

impl Eq for Held {}

impl PartialOrd for Held {
    fn partial_cmp(&self, other: &Held) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Held {
    fn cmp(&self, other: &Held) -> std::cmp::Ordering {
        other.key().cmp(&self.key())
    }
}

impl TimeOrdered {
    pub fn new(window_ns: u64) -> TimeOrdered {
        TimeOrdered { window_ns, held: Default::default(), sequence: 0, released_up_to_ns: 0, late: 0 }
    }

    /// Takes a frame stamped `stamp_ns` (any clock the caller keeps) and passes on, in stamp
    /// order, every held frame stamped more than the window before it.
    pub fn push(&mut self, stamp_ns: u64, frame: Received, out: impl FnMut(Received)) {
        if stamp_ns < self.released_up_to_ns {
            self.late += 1;
            let mut out = out;
            out(frame);
            return;
        }
        self.held.push(Held { stamp_ns, sequence: self.sequence, frame });
        self.sequence += 1;
        self.flush_older_than(stamp_ns.saturating_sub(self.window_ns), out);
    }

    /// Passes on, in stamp order, every held frame stamped before `t_ns` (all: `u64::MAX`).
    pub fn flush_older_than(&mut self, t_ns: u64, mut out: impl FnMut(Received)) {
        while self.held.peek().is_some_and(|h| h.stamp_ns < t_ns) {
            let h = self.held.pop().expect("peeked");
            self.released_up_to_ns = self.released_up_to_ns.max(h.stamp_ns);
            out(h.frame);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport::memory_bus;

    /// Both directions are kept in order with their stamps, and frames past the room are
    /// counted, not kept.
    #[test]
    fn sends_and_receives_are_kept_until_the_room_is_full() {
        let mut ends = memory_bus(2).into_iter();
        let (a, mut b) = (ends.next().unwrap(), ends.next().unwrap());
        let mut a = CapturingTransport::new(a, 3);
        a.send(&Frame::standard(0x080, &[])).unwrap();
        b.send(&Frame::standard(0x181, &[1])).unwrap();
        let got = a.recv(Duration::from_millis(100)).unwrap().unwrap();
        a.send_all(&[Frame::standard(0x201, &[2]), Frame::standard(0x202, &[3])]).unwrap();
        // Sent, received, sent: in the order the node saw them.
        let kept: Vec<u32> = a.frames().iter().map(|c| c.frame.id).collect();
        assert_eq!(kept, [0x080, 0x181, 0x201]);
        assert_eq!(a.frames()[1].t_ns, got.stamp_ns);
        assert_eq!(a.overflowed, 1);
        assert!(a.frames()[0].t_ns <= a.frames()[2].t_ns);
        assert_eq!(b.recv(Duration::from_millis(100)).unwrap().unwrap().frame.id, 0x080);
        let mut off = CapturingTransport::new(b, 0);
        off.send(&Frame::standard(0x080, &[])).unwrap();
        assert_eq!((off.frames().len(), off.overflowed), (0, 0));
    }

    /// Frames come out in stamp order whatever their arrival order within the window; one later
    /// than the window comes out at once, counted; the end flushes what is held.
    #[test]
    fn frames_are_put_in_stamp_order_within_the_window() {
        let frame = |id: u16| Received::now(Frame::standard(id, &[]));
        let mut order = TimeOrdered::new(1000);
        let mut out = Vec::new();
        for (stamp, id) in [(100, 1), (50, 2), (900, 3), (1200, 4), (2500, 5), (1000, 6), (40, 7)] {
            order.push(stamp, frame(id), |r| out.push(r.frame.id));
        }
        // 1200 let 50 and 100 go (held 1000 ns), 2500 let 900 and 1200 go; 1000 and 40 came after
        // 1200 had gone: passed on at once, late.
        assert_eq!(out, [2, 1, 3, 4, 6, 7]);
        assert_eq!(order.late, 2);
        order.flush_older_than(u64::MAX, |r| out.push(r.frame.id));
        assert_eq!(out, [2, 1, 3, 4, 6, 7, 5]);
    }
}
