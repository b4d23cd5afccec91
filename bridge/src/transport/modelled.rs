//! A modelled CAN bus as the controller's transport: the whole protocol stack on one virtual
//! clock, in one thread, deterministic.
//!
//! The controller talks to it like to any bus (`send`, `recv` with a timeout, `sleep_until_ns`,
//! `now_ns`), and its blocking calls are where the world runs: frames start when their bus
//! grants them (`bus_model::TimedBus`: exact lengths, arbitration), are received by everyone at
//! their end of EOF, and the other nodes — a [`BusAgent`], the six emulated drives — answer each
//! frame after their modelled response latency and act on their own timers. Nothing waits on a
//! wall clock: a 6 s scenario runs as fast as the frames can be computed.
//!
//! Routing on a profile with two buses: a frame whose low 7 identifier bits (or an NMT command's
//! node byte) name a drive goes on that drive's bus; everything else (SYNC, broadcast NMT, the
//! controller's heartbeat) goes on every bus. On a CAN FD bus every frame but SYNC is sent as an
//! FD frame with bit rate switching (its timing and its log entry); receivers get the frame the
//! stack encoded.

use std::collections::VecDeque;
use std::time::{Duration, SystemTime};

use super::{IdFilter, Received, Transport, TransportError};
use crate::bus_model::{BitErrors, BusModelError, Delivery, ErrorState, TimedBus, TxOrder};
use crate::bus_timeline::BusProfile;
use crate::can_error;
use crate::frame::Frame;
use crate::latency_model::LatencyModel;

/// The nodes other than the controller, driven by the modelled bus's clock: each call may send
/// through `t` (whose `now_ns` is the virtual present) and must not block.
pub trait BusAgent {
    type Error: std::error::Error + 'static;
    /// Once, at virtual time zero (boot-up).
    fn start(&mut self, t: &mut dyn Transport) -> Result<(), Self::Error>;
    /// A frame another node sent, at its end of EOF, heard by the agent's nodes `heard_by` (those
    /// on the frame's bus).
    fn on_frame(&mut self, t: &mut dyn Transport, frame: &Frame, heard_by: &[u8]) -> Result<(), Self::Error>;
    /// When the agent next wants to act without a frame (virtual ns).
    fn next_timer_ns(&self) -> u64;
    /// Its timed work that is due.
    fn on_timer(&mut self, t: &mut dyn Transport) -> Result<(), Self::Error>;
    /// Node `node`'s CAN controller changed its fault confinement state (bit errors).
    fn on_error_state(&mut self, _t: &mut dyn Transport, _node: u8, _state: ErrorState) -> Result<(), Self::Error> {
        Ok(())
    }
}

#[derive(Debug, Clone)]
pub struct ModelledBusOptions {
    pub profile: BusProfile,
    /// The agent's node ids; with two buses the first half is on the first bus.
    pub drive_nodes: Vec<u8>,
    /// From a frame's end of EOF to the agent's answer queued (CiA 402 drives: SYNC to TPDO1).
    pub drive_response: LatencyModel,
    /// How the drives' transmit queues order their own frames (the controller's is FIFO, as
    /// SocketCAN's queue is).
    pub drive_tx_order: TxOrder,
    /// A node's transmit queue holds this many frames (SocketCAN's default txqueuelen is 10;
    /// drive controllers have a few mailboxes); a send to a full queue fails.
    pub tx_queue_frames: usize,
    /// Keep every frame for `frames()` (the bus log and CSV).
    pub keep_frames: bool,
    /// Seeded random bit errors on every bus (each bus its own stream: seed + bus index).
    pub bit_errors: Option<BitErrors>,
}

/// What the modelled bus counted.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ModelledBusCounters {
    /// Frames on each bus.
    pub frames: Vec<u64>,
    /// Time each bus was busy (s).
    pub busy_s: Vec<f64>,
    /// Agent frames dropped because the drive's transmit queue was full.
    pub agent_queue_full: u64,
    /// Agent frames whose identifier names no drive on the bus (dropped).
    pub agent_unroutable: u64,
    /// Transmissions destroyed by a bit error (and retransmitted), per bus.
    pub bit_errors: Vec<u64>,
    /// Every node whose fault confinement state changed: (bus, node id or 0 for the controller,
    /// the state, when in s).
    pub error_states: Vec<(usize, u8, ErrorState, f64)>,
}

/// Index of the controller on every bus; drive k of a bus is 1 + k.
const CONTROLLER: usize = 0;

pub struct ModelledBus<A: BusAgent> {
    buses: Vec<TimedBus>,
    /// The frame on each bus between its start and its end of EOF.
    in_flight: Vec<Option<Delivery>>,
    fd: bool,
    now_ns: u64,
    agent: A,
    started: bool,
    timer_called_ns: Option<u64>,
    agent_error: Option<A::Error>,
    /// Per node id: (bus, index on that bus).
    route: [Option<(usize, usize)>; 128],
    /// The agent's node ids on each bus.
    nodes_on_bus: Vec<Vec<u8>>,
    /// Last known fault confinement state of each node on each bus.
    error_state: Vec<Vec<ErrorState>>,
    drive_response: LatencyModel,
    tx_queue_frames: usize,
    rx: VecDeque<Received>,
    filters: Vec<IdFilter>,
    /// The agent's sends during one call, queued when it returns.
    outbox: Vec<Frame>,
    frames: Option<Vec<(usize, Delivery)>>,
    counters: ModelledBusCounters,
}

#[derive(Debug, thiserror::Error)]
pub enum ModelledBusError {
    #[error(transparent)]
    Model(#[from] BusModelError),
    #[error("drive node {0}: not a CANopen node id (1..=127), or listed twice")]
    Node(u8),
}

impl<A: BusAgent> ModelledBus<A> {
    pub fn new(options: ModelledBusOptions, agent: A) -> Result<ModelledBus<A>, ModelledBusError> {
        // Every bus has room for all drives (a two-bus rig uses half of each).
        let drives = options.drive_nodes.len();
        let mut buses = options.profile.buses(drives + 1)?;
        for (b, bus) in buses.iter_mut().enumerate() {
            for node in 1..=drives {
                bus.set_order(node, options.drive_tx_order);
            }
            if let Some(e) = options.bit_errors {
                bus.set_bit_errors(BitErrors { seed: e.seed.wrapping_add(b as u64), ..e });
            }
        }
        let mut route = [None; 128];
        let n_buses = buses.len();
        let per = options.drive_nodes.len().div_ceil(n_buses).max(1);
        for (k, &node) in options.drive_nodes.iter().enumerate() {
            let slot = route.get_mut(node as usize).filter(|r| node != 0 && r.is_none()).ok_or(ModelledBusError::Node(node))?;
            *slot = Some((k / per, 1 + k % per));
        }
        let nodes_on_bus = (0..n_buses).map(|b| options.drive_nodes.iter().copied().filter(|&n| route[n as usize].is_some_and(|r| r.0 == b)).collect()).collect();
        Ok(ModelledBus {
            error_state: vec![vec![ErrorState::Active; drives + 1]; n_buses],
            nodes_on_bus,
            in_flight: vec![None; n_buses],
            buses,
            fd: options.profile.fd(),
            now_ns: 0,
            agent,
            started: false,
            timer_called_ns: None,
            agent_error: None,
            route,
            drive_response: options.drive_response,
            tx_queue_frames: options.tx_queue_frames.max(1),
            rx: VecDeque::with_capacity(256),
            filters: Vec::new(),
            outbox: Vec::with_capacity(64),
            frames: options.keep_frames.then(Vec::new),
            counters: ModelledBusCounters::default(),
        })
    }

    pub fn agent(&self) -> &A {
        &self.agent
    }

    pub fn agent_mut(&mut self) -> &mut A {
        &mut self.agent
    }

    /// The agent's first error (it is no longer called after one): the drives went silent.
    pub fn agent_error(&self) -> Option<&A::Error> {
        self.agent_error.as_ref()
    }

    /// Every frame so far, `(bus, delivery)` in bus order (with `keep_frames`).
    pub fn frames(&self) -> &[(usize, Delivery)] {
        self.frames.as_deref().unwrap_or(&[])
    }

    pub fn counters(&self) -> ModelledBusCounters {
        let mut c = self.counters.clone();
        c.frames = self.buses.iter().map(|b| b.frames).collect();
        c.busy_s = self.buses.iter().map(|b| b.busy_s).collect();
        c.bit_errors = self.buses.iter().map(|b| b.errors).collect();
        c
    }

    /// The frame as it goes on the wire: FD with bit rate switching on an FD bus, but SYNC and
    /// remote frames (a node guarding request: CAN FD has no remote frames, an FD controller
    /// sends them in the classic format).
    fn on_wire(&self, f: &Frame) -> Frame {
        if self.fd && !f.fd && !f.extended && !f.remote && f.id != crate::cob::SYNC.base as u32 {
            if let Ok(mut g) = Frame::build(f.id, false, true, f.data()) {
                g.bitrate_switch = true;
                return g;
            }
        }
        *f
    }

    /// The buses a controller frame goes on: the addressed drive's, or all.
    fn buses_for(&self, f: &Frame) -> std::ops::Range<usize> {
        let addressed = if f.extended {
            None
        } else if f.id == 0 {
            f.data().get(1).copied().filter(|&n| n != 0)
        } else {
            Some((f.id & 0x7F) as u8)
        };
        match addressed.and_then(|n| self.route[n as usize]) {
            Some((bus, _)) => bus..bus + 1,
            None => 0..self.buses.len(),
        }
    }

    fn queue(&mut self, bus: usize, node: usize, f: &Frame, at_ns: u64) -> Result<(), BusModelError> {
        let wire = self.on_wire(f);
        self.buses[bus].queue(node, wire, at_ns as f64 * 1e-9)
    }

    /// Queues what the agent sent in its last call, `latency_ns` after now.
    fn flush_outbox(&mut self, latency_ns: u64) {
        let at = self.now_ns + latency_ns;
        for i in 0..self.outbox.len() {
            let f = self.outbox[i];
            // A frame that names no drive of the rig (an LSS answer on 0x7E4, a drive LSS gave a
            // new node id) is sent by the first drive's controller on the first bus.
            let sender = if f.extended { None } else { self.route[(f.id & 0x7F) as usize].or_else(|| self.route.iter().flatten().find(|(bus, _)| *bus == 0).copied()) };
            let Some((bus, node)) = sender else {
                self.counters.agent_unroutable += 1;
                continue;
            };
            if self.buses[bus].queued(node) >= self.tx_queue_frames {
                self.counters.agent_queue_full += 1;
                continue;
            }
            if self.queue(bus, node, &f, at).is_err() {
                self.counters.agent_unroutable += 1;
            }
        }
        self.outbox.clear();
    }

    /// Calls the agent with a transport that queues its sends.
    fn call_agent(&mut self, call: impl FnOnce(&mut A, &mut dyn Transport) -> Result<(), A::Error>, latency_ns: u64) {
        if self.agent_error.is_some() {
            return;
        }
        let mut sink = AgentSink { now_ns: self.now_ns, outbox: std::mem::take(&mut self.outbox) };
        let result = call(&mut self.agent, &mut sink);
        self.outbox = sink.outbox;
        if let Err(e) = result {
            self.agent_error = Some(e);
            self.outbox.clear();
            return;
        }
        self.flush_outbox(latency_ns);
    }

    /// Runs the world until `until_ns` (events strictly before it), or until a frame for the
    /// controller has arrived when `stop_at_frame`. Receptions come before timers, and timers
    /// before a frame's start, at the same instant: an answer queued at a frame's end of EOF
    /// still competes when the bus goes idle.
    fn run_until(&mut self, until_ns: u64, stop_at_frame: bool) {
        if !self.started {
            self.started = true;
            self.call_agent(|a, t| a.start(t), 0);
        }
        loop {
            if stop_at_frame && !self.rx.is_empty() {
                return;
            }
            let to_ns = |s: f64| (s * 1e9).round() as u64;
            let reception = self.in_flight.iter().enumerate().filter_map(|(b, d)| d.map(|d| (to_ns(d.received_s), b))).min();
            // An agent whose timer stays due after it ran is called again a nanosecond later, not
            // in a loop at the same instant.
            let floor = self.timer_called_ns.map_or(0, |t| t + 1);
            let timer = if self.agent_error.is_none() { Some(self.agent.next_timer_ns().max(floor)) } else { None };
            let start = self.buses.iter().enumerate().filter(|(b, _)| self.in_flight[*b].is_none()).filter_map(|(b, bus)| bus.next_start_s().map(|s| (to_ns(s), b))).min();
            let next = [reception.map(|r| r.0), timer, start.map(|s| s.0)].into_iter().flatten().min();
            match next {
                Some(t) if t < until_ns => self.now_ns = self.now_ns.max(t),
                _ => {
                    self.now_ns = self.now_ns.max(until_ns);
                    return;
                }
            }
            if let Some((_, bus)) = reception.filter(|r| r.0 <= self.now_ns) {
                self.receive(bus);
            } else if timer.is_some_and(|t| t <= self.now_ns) {
                self.call_agent(|a, t| a.on_timer(t), 0);
                self.timer_called_ns = Some(self.now_ns);
            } else if let Some((_, bus)) = start {
                self.in_flight[bus] = self.buses[bus].start_next();
            }
        }
    }

    /// The frame in flight on `bus` reaches its end of EOF: everyone but its sender takes it.
    fn receive(&mut self, bus: usize) {
        let Some(d) = self.in_flight[bus].take() else { return };
        if let Some(log) = self.frames.as_mut() {
            log.push((bus, d));
        }
        self.note_error_state(bus, d.node, &d.frame);
        if d.bit_error_at.is_some() {
            // Nobody received it; the frame waits in its queue for the retransmission.
            return;
        }
        // The CANopen stack speaks classic CAN: receivers get the classic frame the FD one carried.
        let frame = if self.fd && d.frame.fd && d.frame.bitrate_switch && d.frame.len() <= 8 { Frame::build(d.frame.id, d.frame.extended, false, d.frame.data()).unwrap_or(d.frame) } else { d.frame };
        if d.node == CONTROLLER {
            let latency = self.drive_response.draw();
            let heard_by = std::mem::take(&mut self.nodes_on_bus[bus]);
            self.call_agent(|a, t| a.on_frame(t, &frame, &heard_by), latency);
            self.nodes_on_bus[bus] = heard_by;
        } else if self.filters.is_empty() || self.filters.iter().any(|f| f.accepts(&frame)) {
            self.rx.push_back(Received { frame, timestamp: SystemTime::UNIX_EPOCH + Duration::from_nanos(self.now_ns), stamp_ns: self.now_ns, stamp: super::StampSource::Model });
        }
    }
}

impl<A: BusAgent> ModelledBus<A> {
    /// A node whose fault confinement state changed is told as a real one would be: the
    /// controller by a SocketCAN error frame, a drive through its agent.
    fn note_error_state(&mut self, bus: usize, node: usize, frame: &Frame) {
        let state = self.buses[bus].error_state(node);
        if state == self.error_state[bus][node] {
            return;
        }
        self.error_state[bus][node] = state;
        let id = if node == CONTROLLER { 0 } else { (frame.id & 0x7F) as u8 };
        self.counters.error_states.push((bus, id, state, self.now_ns as f64 * 1e-9));
        if node == CONTROLLER {
            let error = match state {
                ErrorState::Passive => Frame::error_frame(can_error::CRTL, &[0, can_error::crtl::TX_PASSIVE, 0, 0, 0, 0, 0, 0]),
                ErrorState::BusOff => Frame::error_frame(can_error::BUSOFF, &[0; 8]),
                ErrorState::Active => return,
            };
            self.rx.push_back(Received { frame: error, timestamp: SystemTime::UNIX_EPOCH + Duration::from_nanos(self.now_ns), stamp_ns: self.now_ns, stamp: super::StampSource::Model });
        } else {
            self.call_agent(|a, t| a.on_error_state(t, id, state), 0);
        }
    }
}

/// The transport an agent sends through during one call.
struct AgentSink {
    now_ns: u64,
    outbox: Vec<Frame>,
}

impl Transport for AgentSink {
    fn name(&self) -> String {
        "modelled bus (agent)".into()
    }
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        self.outbox.push(*frame);
        Ok(())
    }
    /// An agent is called with its frames; it never waits for one.
    fn recv(&mut self, _timeout: Duration) -> Result<Option<Received>, TransportError> {
        Ok(None)
    }
    fn set_filters(&mut self, _filters: &[IdFilter]) -> Result<(), TransportError> {
        Ok(())
    }
    fn now_ns(&self) -> u64 {
        self.now_ns
    }
    fn sleep_until_ns(&mut self, _t_ns: u64) {}
}

impl<A: BusAgent> Transport for ModelledBus<A> {
    fn name(&self) -> String {
        "modelled bus".into()
    }

    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        let model = |e: BusModelError| TransportError::Spec { spec: "modelled bus".into(), reason: e.to_string() };
        for bus in self.buses_for(frame) {
            if self.buses[bus].queued(CONTROLLER) >= self.tx_queue_frames {
                return Err(TransportError::TxQueueFull { bus: format!("modelled bus {bus}"), frames: self.tx_queue_frames });
            }
            let now = self.now_ns;
            self.queue(bus, CONTROLLER, frame, now).map_err(model)?;
        }
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, TransportError> {
        let deadline = self.now_ns.saturating_add(timeout.as_nanos().min(u64::MAX as u128) as u64);
        self.run_until(deadline, true);
        Ok(self.rx.pop_front())
    }

    fn set_filters(&mut self, filters: &[IdFilter]) -> Result<(), TransportError> {
        self.filters = filters.to_vec();
        Ok(())
    }

    fn now_ns(&self) -> u64 {
        self.now_ns
    }

    fn sleep_until_ns(&mut self, t_ns: u64) {
        self.run_until(t_ns, false);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Drives that answer every frame they hear with a frame from each of them, 0x180 + node.
    #[derive(Default)]
    struct Echo {
        heard: Vec<(u64, u32, Vec<u8>)>,
        states: Vec<(u8, ErrorState)>,
    }

    #[derive(Debug, thiserror::Error)]
    #[error("never")]
    struct Never;

    impl BusAgent for Echo {
        type Error = Never;
        fn start(&mut self, _t: &mut dyn Transport) -> Result<(), Never> {
            Ok(())
        }
        fn on_frame(&mut self, t: &mut dyn Transport, frame: &Frame, heard_by: &[u8]) -> Result<(), Never> {
            self.heard.push((t.now_ns(), frame.id, heard_by.to_vec()));
            for &n in heard_by {
                let _ = t.send(&Frame::standard(0x180 + n as u16, &[n]));
            }
            Ok(())
        }
        fn next_timer_ns(&self) -> u64 {
            u64::MAX
        }
        fn on_timer(&mut self, _t: &mut dyn Transport) -> Result<(), Never> {
            Ok(())
        }
        fn on_error_state(&mut self, _t: &mut dyn Transport, node: u8, state: ErrorState) -> Result<(), Never> {
            self.states.push((node, state));
            Ok(())
        }
    }

    fn bus(spec: &str, bit_errors: Option<BitErrors>) -> ModelledBus<Echo> {
        let options = ModelledBusOptions {
            profile: BusProfile::parse(spec).unwrap(),
            drive_nodes: (1..=6).collect(),
            drive_response: LatencyModel::fixed_s(50e-6),
            drive_tx_order: TxOrder::ByIdentifier,
            tx_queue_frames: 64,
            keep_frames: true,
            bit_errors,
        };
        ModelledBus::new(options, Echo::default()).unwrap()
    }

    #[test]
    fn on_two_buses_a_sync_reaches_both_and_each_drive_hears_only_its_own_bus() {
        let mut b = bus("two-bus:classic:1000000", None);
        b.send(&Frame::standard(0x080, &[])).unwrap();
        b.send(&Frame::standard(0x205, &[1, 2])).unwrap();
        let mut got = Vec::new();
        while let Some(r) = b.recv(Duration::from_millis(2)).unwrap() {
            got.push((r.frame.id, r.timestamp.duration_since(SystemTime::UNIX_EPOCH).unwrap().as_nanos() as u64));
        }
        let heard: Vec<(u32, Vec<u8>)> = b.agent().heard.iter().map(|(_, id, by)| (*id, by.clone())).collect();
        assert!(heard.contains(&(0x080, vec![1, 2, 3])) && heard.contains(&(0x080, vec![4, 5, 6])), "{heard:?}");
        assert!(heard.contains(&(0x205, vec![4, 5, 6])) && heard.len() == 3, "the RPDO to node 5 went on bus 1 only: {heard:?}");
        // SYNC (51 bits at 1 Mbit/s: received at its end of EOF, 48 µs) + 50 µs: the answers
        // are queued at 98 µs on both buses at once.
        let sync_heard = b.agent().heard[0].0;
        assert_eq!(sync_heard, 48_000);
        let ids: Vec<u32> = got.iter().map(|g| g.0).collect();
        for n in 1..=6 {
            assert_eq!(ids.iter().filter(|&&i| i == 0x180 + n).count(), if n >= 4 { 2 } else { 1 }, "{ids:?}");
        }
        assert!(got.iter().all(|g| g.1 > sync_heard + 50_000), "every answer after the drive's latency");
        assert_eq!(b.frames().iter().filter(|(_, d)| d.frame.id == 0x080).count(), 2, "one SYNC per bus");
    }

    /// The controller learns of its own error passive and bus-off states as from SocketCAN: an
    /// error frame of class CRTL (TX passive) and then of class BUSOFF; a drive through its agent.
    #[test]
    fn bit_errors_are_reported_to_the_controller_as_socketcan_error_frames() {
        let mut b = bus("classic:1000000", Some(BitErrors { per_bit: 1.0, seed: 3 }));
        b.send(&Frame::standard(0x080, &[])).unwrap();
        let mut errors = Vec::new();
        while let Some(r) = b.recv(Duration::from_millis(20)).unwrap() {
            assert!(r.frame.error, "no frame gets through: {:?}", r.frame);
            errors.push((r.frame.id, r.frame.data()[1]));
        }
        assert_eq!(errors, [(can_error::CRTL, can_error::crtl::TX_PASSIVE), (can_error::BUSOFF, 0)]);
        assert_eq!(b.counters().bit_errors, [32]);
        assert!(b.agent().heard.is_empty(), "nobody received a destroyed frame");
        assert!(b.frames().iter().all(|(_, d)| d.bit_error_at.is_some()));
    }
}
