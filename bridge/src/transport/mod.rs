//! Transports: one trait, so the controller and the emulator never know which bus they are on.
//! One backend per file: `udp` (python-can's UDP multicast bus, codec in `python_can`),
//! `socketcan`, `memory` (in-process), `faults` (a wrapper that injects faults) and `capture` (one that keeps every frame).
//!
//! - `socketcan:<iface>`: Linux SocketCAN (classic and FD frames, kernel receive timestamps,
//!   id filters in the kernel).
//! - `udp` / `udp:<group>:<port>`: a virtual bus on UDP multicast, wire-compatible with
//!   python-can's `udp_multicast` interface (one msgpack map per datagram). Needs no root and no
//!   kernel CAN support. Its datagrams stay on this host (hop limit 0); `udp-lan` /
//!   `udp-lan:<group>:<port>` sends them to the LAN too (hop limit 1, python-can's default).
//! - `auto`: `socketcan:vcan0` when that interface exists, else `udp`.

use std::net::IpAddr;
use std::os::fd::RawFd;
use std::time::{Duration, SystemTime};

use crate::frame::Frame;

pub mod capture;
pub mod faults;
pub mod memory;
pub mod modelled;
pub mod python_can;
pub mod socketcan;
pub mod udp;

pub use capture::{CapturedFrame, CapturingTransport, TimeOrdered};
pub use memory::{memory_bus, MemoryTransport};
pub use modelled::{BusAgent, ModelledBus, ModelledBusOptions};
pub use udp::{decode_python_can, ephemeral_ports, private_port, encode_python_can, UdpTransport, PYTHON_CAN_GROUP_V4, PYTHON_CAN_GROUP_V6, PYTHON_CAN_PORT, SEND_WAIT, SKIP_GRACE};

/// What a fault-injecting wrapper injected, by kind (see `faults`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct FaultCounters {
    pub sent: u64,
    pub dropped: u64,
    pub delayed: u64,
    pub duplicated: u64,
    pub reordered: u64,
    pub corrupted: u64,
}


#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("{bus}: {context}: {source}")]
    Io { bus: String, context: &'static str, source: std::io::Error },
    #[error("bus spec {spec:?}: {reason}")]
    Spec { spec: String, reason: String },
    #[error("{bus}: send failed, the transmit queue stayed full (ENOBUFS/EAGAIN) for {waited_us} µs")]
    QueueFull { bus: String, waited_us: u64 },
    #[error("{bus}: send failed, the node's transmit queue already holds {frames} frames (the bus does not carry the traffic)")]
    TxQueueFull { bus: String, frames: usize },
    #[error("{bus}: port {port} is held by another socket that does not share it (no SO_REUSEADDR){}; `ss -uanp sport = :{port}` names it", udp::ephemeral_hint(*.port, *.ephemeral))]
    PortHeld { bus: String, port: u16, ephemeral: Option<(u16, u16)> },
}

/// A received frame with its receive time, twice: on the wall clock (for logs) and on the bus's
/// clock (`Transport::now_ns`: CLOCK_MONOTONIC, or virtual time), for a node that acts at the
/// instant the frame reached it rather than when its thread got to it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Received {
    pub frame: Frame,
    pub timestamp: SystemTime,
    pub stamp_ns: u64,
    pub stamp: StampSource,
}

/// Who took a frame's receive time stamp.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StampSource {
    /// The kernel, as the frame reached the socket (SO_TIMESTAMPNS, SocketCAN's stamp): what the
    /// receiving thread's scheduling does not move.
    Kernel,
    /// The modelled bus: the end of the frame's EOF in virtual time, exact.
    Model,
    /// The receiving thread, when it read the frame (no kernel stamp came).
    Receiver,
}

impl Received {
    /// A frame stamped by its receiver now (no kernel stamp).
    pub fn now(frame: Frame) -> Received {
        Received { frame, timestamp: SystemTime::now(), stamp_ns: crate::timing::now_ns(), stamp: StampSource::Receiver }
    }
}

/// An acceptance filter: a frame passes if `frame.id & mask == id & mask` (and extended matches).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IdFilter {
    pub id: u32,
    pub mask: u32,
}

impl IdFilter {
    pub fn exact(id: u32) -> IdFilter {
        IdFilter { id, mask: 0x7FF }
    }
    pub fn accepts(&self, f: &Frame) -> bool {
        f.id & self.mask == self.id & self.mask
    }
}

/// Not `Send` by itself: a modelled bus carries its nodes, which may be single-threaded;
/// `BusSpec::open` gives a transport that can move to another thread.
pub trait Transport {
    /// Human-readable name, e.g. `socketcan:vcan0` or `udp:[ff15:...]:43113`.
    fn name(&self) -> String;
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError>;
    /// Sends a burst (one system call where the transport can: the UDP bus's sendmmsg), in order.
    fn send_all(&mut self, frames: &[Frame]) -> Result<(), TransportError> {
        frames.iter().try_for_each(|f| self.send(f))
    }
    /// Waits at most `timeout` for a frame that passes the filters; `Ok(None)` on timeout.
    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, TransportError>;
    /// Only frames matching one of these filters are received (empty: all frames).
    fn set_filters(&mut self, filters: &[IdFilter]) -> Result<(), TransportError>;
    /// What a fault-injecting wrapper injected (None for a plain transport).
    fn fault_counters(&self) -> Option<FaultCounters> {
        None
    }
    /// How often a send found the transmit queue full (ENOBUFS/EAGAIN) and waited (at most
    /// `SEND_WAIT`) for room: a real CAN controller's queue fills when the bus is slower than
    /// the traffic, vcan's never does.
    fn queue_full_waits(&self) -> u64 {
        0
    }
    /// The bus's clock (ns): CLOCK_MONOTONIC for a real bus, virtual time for a modelled one.
    /// Every deadline of a node on this bus is taken on it.
    fn now_ns(&self) -> u64 {
        crate::timing::now_ns()
    }
    /// Sleeps until the bus's clock reads `t_ns`. A modelled bus runs its world meanwhile.
    fn sleep_until_ns(&mut self, t_ns: u64) {
        crate::timing::sleep_until_ns(t_ns)
    }
}

/// A boxed or borrowed transport is one (so wrappers such as `faults` take either).
macro_rules! forward_transport {
    ($($target:ty),*) => {$(
        impl<T: Transport + ?Sized> Transport for $target {
            fn name(&self) -> String {
                (**self).name()
            }
            fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
                (**self).send(frame)
            }
            fn send_all(&mut self, frames: &[Frame]) -> Result<(), TransportError> {
                (**self).send_all(frames)
            }
            fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, TransportError> {
                (**self).recv(timeout)
            }
            fn set_filters(&mut self, filters: &[IdFilter]) -> Result<(), TransportError> {
                (**self).set_filters(filters)
            }
            fn fault_counters(&self) -> Option<FaultCounters> {
                (**self).fault_counters()
            }
            fn queue_full_waits(&self) -> u64 {
                (**self).queue_full_waits()
            }
            fn now_ns(&self) -> u64 {
                (**self).now_ns()
            }
            fn sleep_until_ns(&mut self, t_ns: u64) {
                (**self).sleep_until_ns(t_ns)
            }
        }
    )*};
}
forward_transport!(Box<T>, &mut T);

/// `timeout` from now on the bus's clock, as an absolute time (ns).
pub fn deadline_after(t: &dyn Transport, timeout: Duration) -> u64 {
    t.now_ns().saturating_add(timeout.as_nanos().min(u64::MAX as u128) as u64)
}

/// How long a lockstep wait for the other program's frames polls before it blocks: about a
/// plant step, the longest either side waits for the other in a cycle.
pub const LOCKSTEP_SPIN: Duration = Duration::from_micros(300);

/// A receive that first polls for up to `spin` (the CPU kept, not slept on) and then blocks for
/// what is left of `timeout`. For lockstep, where the peer answers within a plant step: a vCPU
/// that halts in a blocking wait costs a wake-up through the hypervisor on every frame. Between
/// polls it yields: alone on its CPU that returns at once, but when the peer shares the CPU
/// (the other one taken, by the host or a busier task) the peer runs instead of waiting out the
/// spin. Measured: with a CPU taken 20 ms in every 0.65 s, lockstep/sim median 1.84 against 2.04
/// spinning (12 pairs each); without, no difference beyond the hour's noise (38 pairs each).
pub fn recv_spinning(t: &mut dyn Transport, spin: Duration, timeout: Duration) -> Result<Option<Received>, TransportError> {
    let start = std::time::Instant::now();
    let spin = spin.min(timeout);
    loop {
        if let Some(rx) = t.recv(Duration::ZERO)? {
            return Ok(Some(rx));
        }
        let spent = start.elapsed();
        if spent >= spin {
            return t.recv(timeout.saturating_sub(spent));
        }
        std::thread::yield_now();
    }
}

/// What is left of the time until `deadline_ns` on the bus's clock (zero once it has passed).
pub fn time_left(t: &dyn Transport, deadline_ns: u64) -> Duration {
    Duration::from_nanos(deadline_ns.saturating_sub(t.now_ns()))
}

/// For a receive that found nothing: waits for `fd` until `deadline`; false once it has passed
/// (the receive then returns `Ok(None)`). `bus` names the transport in an error.
pub(crate) fn wait_until_readable(fd: RawFd, deadline: std::time::Instant, bus: &dyn Fn() -> String) -> Result<bool, TransportError> {
    let now = std::time::Instant::now();
    if now >= deadline {
        return Ok(false);
    }
    wait_readable(fd, deadline - now).map_err(|source| TransportError::Io { bus: bus(), context: "poll", source })
}

/// Waits until `fd` is writable or `timeout` passes (ppoll). True if writable.
pub fn wait_writable(fd: RawFd, timeout: Duration) -> std::io::Result<bool> {
    wait_for(fd, libc::POLLOUT, timeout)
}

/// Waits until `fd` is readable or `timeout` passes (ppoll, nanosecond resolution). True if readable.
pub fn wait_readable(fd: RawFd, timeout: Duration) -> std::io::Result<bool> {
    wait_for(fd, libc::POLLIN, timeout)
}

fn wait_for(fd: RawFd, events: libc::c_short, timeout: Duration) -> std::io::Result<bool> {
    let mut pfd = libc::pollfd { fd, events, revents: 0 };
    let ts = libc::timespec { tv_sec: timeout.as_secs() as libc::time_t, tv_nsec: timeout.subsec_nanos() as libc::c_long };
    loop {
        // SAFETY: one valid pollfd, a valid timespec, no signal mask.
        let r = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
        if r >= 0 {
            return Ok(r > 0);
        }
        let e = std::io::Error::last_os_error();
        if e.kind() != std::io::ErrorKind::Interrupted {
            return Err(e);
        }
    }
}

/// Parsed `--bus` argument.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusSpec {
    SocketCan { interface: String },
    Udp { group: IpAddr, port: u16, reach: UdpReach },
}

/// How far a UDP bus's datagrams go.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UdpReach {
    /// This host's sockets only (hop limit 0): the default.
    Host,
    /// The local network too (hop limit 1), for peers on other machines.
    Lan,
}

impl BusSpec {
    pub fn parse(spec: &str) -> Result<BusSpec, TransportError> {
        let bad = |reason: &str| TransportError::Spec { spec: spec.to_string(), reason: reason.to_string() };
        if spec == "auto" {
            return Ok(BusSpec::auto().0);
        }
        if let Some(iface) = spec.strip_prefix("socketcan:") {
            if iface.is_empty() || iface.len() > 15 {
                return Err(bad("interface name must have 1 to 15 characters"));
            }
            return Ok(BusSpec::SocketCan { interface: iface.to_string() });
        }
        let (reach, udp) = match spec.strip_prefix("udp-lan") {
            Some(rest) => (UdpReach::Lan, format!("udp{rest}")),
            None => (UdpReach::Host, spec.to_string()),
        };
        if udp == "udp" {
            return Ok(BusSpec::Udp { group: IpAddr::V6(PYTHON_CAN_GROUP_V6), port: PYTHON_CAN_PORT, reach });
        }
        if let Some(rest) = udp.strip_prefix("udp:") {
            // udp:<group>:<port>; an IPv6 group may be bracketed.
            let (group, port) = rest.rsplit_once(':').ok_or_else(|| bad("expected udp:<group>:<port>"))?;
            let group = group.trim_start_matches('[').trim_end_matches(']');
            let group: IpAddr = group.parse().map_err(|_| bad("the group is not an IP address"))?;
            if !group.is_multicast() {
                return Err(bad("the group must be a multicast address"));
            }
            let port: u16 = port.parse().map_err(|_| bad("the port is not a number in 1..65535"))?;
            if port == 0 {
                return Err(bad("the port must not be 0"));
            }
            return Ok(BusSpec::Udp { group, port, reach });
        }
        Err(bad("expected socketcan:<iface>, udp, udp:<group>:<port>, udp-lan, udp-lan:<group>:<port> or auto"))
    }

    /// `socketcan:vcan0` if the interface exists, else `udp`; with the reason for the choice.
    pub fn auto() -> (BusSpec, String) {
        if std::path::Path::new("/sys/class/net/vcan0").exists() {
            (BusSpec::SocketCan { interface: "vcan0".into() }, "auto: vcan0 exists, using socketcan:vcan0".into())
        } else {
            (
                BusSpec::Udp { group: IpAddr::V6(PYTHON_CAN_GROUP_V6), port: PYTHON_CAN_PORT, reach: UdpReach::Host },
                "auto: no vcan0 interface, using the UDP multicast bus (udp)".into(),
            )
        }
    }

    pub fn open(&self) -> Result<Box<dyn Transport + Send>, TransportError> {
        match self {
            BusSpec::SocketCan { interface } => Ok(Box::new(socketcan::SocketCanTransport::open(interface)?)),
            BusSpec::Udp { group, port, reach } => Ok(Box::new(UdpTransport::open(*group, *port, *reach)?)),
        }
    }
}

impl std::fmt::Display for BusSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BusSpec::SocketCan { interface } => write!(f, "socketcan:{interface}"),
            BusSpec::Udp { group, port, reach } => {
                let scheme = if *reach == UdpReach::Lan { "udp-lan" } else { "udp" };
                match group {
                    IpAddr::V6(g) => write!(f, "{scheme}:[{g}]:{port}"),
                    IpAddr::V4(g) => write!(f, "{scheme}:{g}:{port}"),
                }
            }
        }
    }
}

