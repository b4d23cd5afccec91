//! Transports: one trait, so the controller and the emulator never know which bus they are on.
//!
//! - `socketcan:<iface>`: Linux SocketCAN (classic and FD frames, kernel receive timestamps,
//!   id filters in the kernel).
//! - `udp` / `udp:<group>:<port>`: a virtual bus on UDP multicast, wire-compatible with
//!   python-can's `udp_multicast` interface (one msgpack map per datagram). Needs no root and no
//!   kernel CAN support.
//! - `auto`: `socketcan:vcan0` when that interface exists, else `udp`.

use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use std::os::fd::{AsRawFd, RawFd};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use crate::frame::Frame;

pub const PYTHON_CAN_GROUP_V6: Ipv6Addr = Ipv6Addr::new(0xff15, 0x7079, 0x7468, 0x6f6e, 0x6465, 0x6d6f, 0x6d63, 0x6173);
pub const PYTHON_CAN_GROUP_V4: Ipv4Addr = Ipv4Addr::new(239, 74, 163, 2);
pub const PYTHON_CAN_PORT: u16 = 43113;

#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("{bus}: {context}: {source}")]
    Io { bus: String, context: &'static str, source: std::io::Error },
    #[error("bus spec {spec:?}: {reason}")]
    Spec { spec: String, reason: String },
    #[error("{bus}: send failed, the kernel's transmit queue is full (ENOBUFS)")]
    QueueFull { bus: String },
}

/// A received frame with its receive time (wall clock; SocketCAN's kernel stamp where available).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Received {
    pub frame: Frame,
    pub timestamp: SystemTime,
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

pub trait Transport: Send {
    /// Human-readable name, e.g. `socketcan:vcan0` or `udp:[ff15:...]:43113`.
    fn name(&self) -> String;
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError>;
    /// Waits at most `timeout` for a frame that passes the filters; `Ok(None)` on timeout.
    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, TransportError>;
    /// Only frames matching one of these filters are received (empty: all frames).
    fn set_filters(&mut self, filters: &[IdFilter]) -> Result<(), TransportError>;
    /// What a fault-injecting wrapper injected (None for a plain transport).
    fn fault_counters(&self) -> Option<crate::faults::FaultCounters> {
        None
    }
}

/// Waits until `fd` is readable or `timeout` passes (ppoll, nanosecond resolution). True if readable.
pub fn wait_readable(fd: RawFd, timeout: Duration) -> std::io::Result<bool> {
    let mut pfd = libc::pollfd { fd, events: libc::POLLIN, revents: 0 };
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
    Udp { group: IpAddr, port: u16 },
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
        if spec == "udp" {
            return Ok(BusSpec::Udp { group: IpAddr::V6(PYTHON_CAN_GROUP_V6), port: PYTHON_CAN_PORT });
        }
        if let Some(rest) = spec.strip_prefix("udp:") {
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
            return Ok(BusSpec::Udp { group, port });
        }
        Err(bad("expected socketcan:<iface>, udp, udp:<group>:<port> or auto"))
    }

    /// `socketcan:vcan0` if the interface exists, else `udp`; with the reason for the choice.
    pub fn auto() -> (BusSpec, String) {
        if std::path::Path::new("/sys/class/net/vcan0").exists() {
            (BusSpec::SocketCan { interface: "vcan0".into() }, "auto: vcan0 exists, using socketcan:vcan0".into())
        } else {
            (
                BusSpec::Udp { group: IpAddr::V6(PYTHON_CAN_GROUP_V6), port: PYTHON_CAN_PORT },
                "auto: no vcan0 interface, using the UDP multicast bus (udp)".into(),
            )
        }
    }

    pub fn open(&self) -> Result<Box<dyn Transport>, TransportError> {
        match self {
            BusSpec::SocketCan { interface } => Ok(Box::new(socketcan_transport::SocketCanTransport::open(interface)?)),
            BusSpec::Udp { group, port } => Ok(Box::new(UdpTransport::open(*group, *port)?)),
        }
    }
}

impl std::fmt::Display for BusSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BusSpec::SocketCan { interface } => write!(f, "socketcan:{interface}"),
            BusSpec::Udp { group: IpAddr::V6(g), port } => write!(f, "udp:[{g}]:{port}"),
            BusSpec::Udp { group, port } => write!(f, "udp:{group}:{port}"),
        }
    }
}

/// Encodes a frame as python-can does (allocates: for tools, not for the cyclic loop).
pub fn encode_python_can(frame: &Frame, timestamp: SystemTime) -> Vec<u8> {
    let mut buf = [0u8; crate::python_can::MAX_DATAGRAM];
    let n = crate::python_can::encode(frame, epoch_seconds(timestamp), &mut buf);
    buf[..n].to_vec()
}

/// Decodes one python-can datagram; an error says what was wrong.
pub fn decode_python_can(datagram: &[u8]) -> Result<(Frame, SystemTime), String> {
    let (f, t) = crate::python_can::decode(datagram).map_err(|e| format!("not a python-can message: {e}"))?;
    let ts = if t.is_finite() && t >= 0.0 && t < 1e11 { UNIX_EPOCH + Duration::from_secs_f64(t) } else { SystemTime::now() };
    Ok((f, ts))
}

fn epoch_seconds(t: SystemTime) -> f64 {
    t.duration_since(UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

/// How far past its deadline a receive may go on skipping datagrams that are not for the caller.
pub const SKIP_GRACE: Duration = Duration::from_micros(50);

/// The UDP multicast virtual bus. One socket receives from the group, another sends, so that
/// a node's own frames can be told apart by their source port and dropped.
pub struct UdpTransport {
    group: SocketAddr,
    rx: std::net::UdpSocket,
    tx: std::net::UdpSocket,
    own_port: u16,
    filters: Vec<IdFilter>,
    buffer: [u8; 4096],
    send_buffer: [u8; crate::python_can::MAX_DATAGRAM],
    /// Datagrams that were not python-can messages (counted, dropped).
    pub malformed: u64,
}

impl UdpTransport {
    pub fn open(group: IpAddr, port: u16) -> Result<UdpTransport, TransportError> {
        use socket2::{Domain, Protocol, Socket, Type};
        let name = BusSpec::Udp { group, port }.to_string();
        let io = |context: &'static str| { let name = name.clone(); move |source| TransportError::Io { bus: name.clone(), context, source } };
        let domain = if group.is_ipv6() { Domain::IPV6 } else { Domain::IPV4 };
        let rx = Socket::new(domain, Type::DGRAM, Some(Protocol::UDP)).map_err(io("socket"))?;
        rx.set_reuse_address(true).map_err(io("SO_REUSEADDR"))?;
        rx.set_reuse_port(true).map_err(io("SO_REUSEPORT"))?;
        let any: SocketAddr = match group {
            IpAddr::V6(_) => (Ipv6Addr::UNSPECIFIED, port).into(),
            IpAddr::V4(_) => (Ipv4Addr::UNSPECIFIED, port).into(),
        };
        rx.bind(&any.into()).map_err(io("bind"))?;
        match group {
            IpAddr::V6(g) => rx.join_multicast_v6(&g, 0).map_err(io("join the IPv6 multicast group"))?,
            IpAddr::V4(g) => rx.join_multicast_v4(&g, &Ipv4Addr::UNSPECIFIED).map_err(io("join the IPv4 multicast group"))?,
        }
        rx.set_nonblocking(true).map_err(io("nonblocking"))?;
        let tx = Socket::new(domain, Type::DGRAM, Some(Protocol::UDP)).map_err(io("socket"))?;
        match group {
            IpAddr::V6(_) => {
                tx.set_multicast_hops_v6(1).map_err(io("hop limit"))?;
                tx.set_multicast_loop_v6(true).map_err(io("multicast loop"))?;
            }
            IpAddr::V4(_) => {
                tx.set_multicast_ttl_v4(1).map_err(io("TTL"))?;
                tx.set_multicast_loop_v4(true).map_err(io("multicast loop"))?;
            }
        }
        tx.bind(&match group {
            IpAddr::V6(_) => SocketAddr::from((Ipv6Addr::UNSPECIFIED, 0)),
            IpAddr::V4(_) => SocketAddr::from((Ipv4Addr::UNSPECIFIED, 0)),
        }.into()).map_err(io("bind the sender"))?;
        // Never block the loop on a full send buffer: that is an error (QueueFull), reported.
        tx.set_nonblocking(true).map_err(io("nonblocking sender"))?;
        let tx: std::net::UdpSocket = tx.into();
        let own_port = tx.local_addr().map_err(io("local address"))?.port();
        Ok(UdpTransport { group: SocketAddr::new(group, port), rx: rx.into(), tx, own_port, filters: Vec::new(), buffer: [0; 4096], send_buffer: [0; crate::python_can::MAX_DATAGRAM], malformed: 0 })
    }
}

impl Transport for UdpTransport {
    fn name(&self) -> String {
        BusSpec::Udp { group: self.group.ip(), port: self.group.port() }.to_string()
    }

    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        let n = crate::python_can::encode(frame, epoch_seconds(SystemTime::now()), &mut self.send_buffer);
        self.tx.send_to(&self.send_buffer[..n], self.group).map_err(|source| match source.raw_os_error() {
            Some(libc::ENOBUFS) | Some(libc::EAGAIN) => TransportError::QueueFull { bus: self.name() },
            _ => TransportError::Io { bus: self.name(), context: "send", source },
        })?;
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, TransportError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            match self.rx.recv_from(&mut self.buffer) {
                Ok((n, from)) => {
                    if from.port() != self.own_port {
                        match crate::python_can::decode(&self.buffer[..n]) {
                            Ok((frame, _sent)) if self.filters.is_empty() || self.filters.iter().any(|f| f.accepts(&frame)) => {
                                // The receive time is ours (the sender's clock is another host's, in general).
                                return Ok(Some(Received { frame, timestamp: SystemTime::now() }));
                            }
                            Ok(_) => {}
                            Err(_) => self.malformed += 1,
                        }
                    }
                    // Own, filtered or malformed: skipped, and the deadline still holds (a flood
                    // of such datagrams cannot keep the caller here; a zero timeout skips for at
                    // most SKIP_GRACE past it, so a drain passes over the node's own frames).
                    if std::time::Instant::now() > deadline + SKIP_GRACE {
                        return Ok(None);
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    let now = std::time::Instant::now();
                    if now >= deadline {
                        return Ok(None);
                    }
                    let readable = wait_readable(self.rx.as_raw_fd(), deadline - now)
                        .map_err(|source| TransportError::Io { bus: self.name(), context: "poll", source })?;
                    if !readable {
                        return Ok(None);
                    }
                }
                Err(source) => return Err(TransportError::Io { bus: self.name(), context: "receive", source }),
            }
        }
    }

    fn set_filters(&mut self, filters: &[IdFilter]) -> Result<(), TransportError> {
        self.filters = filters.to_vec();
        Ok(())
    }
}

/// An in-process bus (tests and lockstep simulations): every frame one endpoint sends reaches all
/// the others, in order, with nothing dropped.
pub struct MemoryTransport {
    id: usize,
    peers: std::sync::Arc<std::sync::Mutex<Vec<(usize, crossbeam_channel::Sender<Frame>)>>>,
    rx: crossbeam_channel::Receiver<Frame>,
    filters: Vec<IdFilter>,
}

/// A memory bus with `n` endpoints.
pub fn memory_bus(n: usize) -> Vec<MemoryTransport> {
    let peers = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    (0..n)
        .map(|id| {
            let (tx, rx) = crossbeam_channel::unbounded();
            peers.lock().unwrap_or_else(|e| e.into_inner()).push((id, tx));
            MemoryTransport { id, peers: peers.clone(), rx, filters: Vec::new() }
        })
        .collect()
}

impl Transport for MemoryTransport {
    fn name(&self) -> String {
        format!("memory:{}", self.id)
    }
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        let peers = self.peers.lock().unwrap_or_else(|e| e.into_inner());
        for (id, tx) in peers.iter() {
            if *id != self.id {
                let _ = tx.send(*frame);
            }
        }
        Ok(())
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, TransportError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            match self.rx.recv_deadline(deadline) {
                Ok(frame) if self.filters.is_empty() || self.filters.iter().any(|f| f.accepts(&frame)) => {
                    return Ok(Some(Received { frame, timestamp: SystemTime::now() }))
                }
                Ok(_) => continue,
                Err(_) => return Ok(None),
            }
        }
    }
    fn set_filters(&mut self, filters: &[IdFilter]) -> Result<(), TransportError> {
        self.filters = filters.to_vec();
        Ok(())
    }
}

pub mod socketcan_transport {
    //! SocketCAN through the socketcan crate (FD-capable socket, so both frame kinds pass).
    use super::*;
    use socketcan::{CanAnyFrame, CanFdFrame, CanFdSocket, CanFilter, EmbeddedFrame, ExtendedId, Id, Socket, SocketOptions, StandardId};

    pub struct SocketCanTransport {
        interface: String,
        socket: CanFdSocket,
    }

    impl SocketCanTransport {
        pub fn open(interface: &str) -> Result<SocketCanTransport, TransportError> {
            let bus = format!("socketcan:{interface}");
            let socket = CanFdSocket::open(interface).map_err(|source| TransportError::Io { bus: bus.clone(), context: "open (is the interface up? see vcan-setup.sh, or use --bus udp)", source })?;
            socket.set_nonblocking(true).map_err(|source| TransportError::Io { bus: bus.clone(), context: "nonblocking", source })?;
            // Error frames (bus-off, controller problems) are delivered and decoded as errors.
            socket.set_error_filter_accept_all().map_err(|source| TransportError::Io { bus: bus.clone(), context: "error filter", source })?;
            socket.set_recv_timestamp(true).map_err(|source| TransportError::Io { bus: bus.clone(), context: "receive timestamps (SO_TIMESTAMP)", source })?;
            Ok(SocketCanTransport { interface: interface.to_string(), socket })
        }
    }

    fn to_socketcan(f: &Frame) -> Option<CanAnyFrame> {
        let id: Id = if f.extended { Id::Extended(ExtendedId::new(f.id)?) } else { Id::Standard(StandardId::new(f.id as u16)?) };
        if f.fd {
            let mut fd = CanFdFrame::new(id, f.data())?;
            fd.set_brs(f.bitrate_switch);
            Some(CanAnyFrame::Fd(fd))
        } else if f.remote {
            socketcan::CanFrame::new_remote(id, f.len()).map(CanAnyFrame::from)
        } else {
            socketcan::CanFrame::new(id, f.data()).map(CanAnyFrame::from)
        }
    }

    fn raw_id(id: Id) -> (u32, bool) {
        match id {
            Id::Standard(s) => (s.as_raw() as u32, false),
            Id::Extended(e) => (e.as_raw(), true),
        }
    }

    fn from_socketcan(f: &CanAnyFrame) -> Option<Frame> {
        match f {
            CanAnyFrame::Normal(n) => {
                let (id, ext) = raw_id(n.id());
                Frame::build(id, ext, false, n.data()).ok()
            }
            CanAnyFrame::Remote(r) => {
                let (id, ext) = raw_id(r.id());
                Frame::remote_request(id, ext, r.dlc() as u8).ok()
            }
            CanAnyFrame::Error(e) => Some(Frame::error_frame(e.error_bits(), e.data())),
            CanAnyFrame::Fd(fd) => {
                let (id, ext) = raw_id(fd.id());
                let mut f = Frame::build(id, ext, true, fd.data()).ok()?;
                f.bitrate_switch = fd.is_brs();
                Some(f)
            }
        }
    }

    impl Transport for SocketCanTransport {
        fn name(&self) -> String {
            format!("socketcan:{}", self.interface)
        }

        fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
            let f = to_socketcan(frame).ok_or_else(|| TransportError::Spec { spec: self.name(), reason: format!("frame {frame:?} cannot be sent") })?;
            self.socket.write_frame(&f).map_err(|source| match source.raw_os_error() {
                Some(libc::ENOBUFS) | Some(libc::EAGAIN) => TransportError::QueueFull { bus: self.name() },
                _ => TransportError::Io { bus: self.name(), context: "send", source },
            })
        }

        fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, TransportError> {
            let deadline = std::time::Instant::now() + timeout;
            loop {
                match self.socket.read_frame_with_timestamp() {
                    Ok((f, timestamp)) => {
                        if let Some(frame) = from_socketcan(&f) {
                            return Ok(Some(Received { frame, timestamp }));
                        }
                        if std::time::Instant::now() > deadline + SKIP_GRACE {
                            return Ok(None);
                        }
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                        let now = std::time::Instant::now();
                        if now >= deadline {
                            return Ok(None);
                        }
                        if !wait_readable(self.socket.as_raw_fd(), deadline - now).map_err(|source| TransportError::Io { bus: self.name(), context: "poll", source })? {
                            return Ok(None);
                        }
                    }
                    Err(source) => return Err(TransportError::Io { bus: self.name(), context: "receive", source }),
                }
            }
        }

        fn set_filters(&mut self, filters: &[IdFilter]) -> Result<(), TransportError> {
            let f: Vec<CanFilter> = filters.iter().map(|f| CanFilter::new(f.id, f.mask)).collect();
            if f.is_empty() {
                self.socket.set_filter_accept_all()
            } else {
                self.socket.set_filters(&f)
            }
            .map_err(|source| TransportError::Io { bus: self.name(), context: "filters", source })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bus_specs_parse_and_reject_with_reasons() {
        assert_eq!(BusSpec::parse("socketcan:can0").unwrap(), BusSpec::SocketCan { interface: "can0".into() });
        assert_eq!(BusSpec::parse("udp").unwrap().to_string(), "udp:[ff15:7079:7468:6f6e:6465:6d6f:6d63:6173]:43113");
        assert_eq!(BusSpec::parse("udp:239.74.163.2:43113").unwrap(), BusSpec::Udp { group: IpAddr::V4(PYTHON_CAN_GROUP_V4), port: 43113 });
        assert!(BusSpec::parse("udp:10.0.0.1:5").unwrap_err().to_string().contains("multicast"));
        assert!(BusSpec::parse("udp:239.1.1.1:x").unwrap_err().to_string().contains("port"));
        assert!(BusSpec::parse("serial:/dev/tty").is_err());
    }

    #[test]
    fn python_can_encoding_round_trips() {
        for text in ["181#0011223344556677", "12345678#DEAD", "123##1" , "080#"] {
            let f = Frame::parse_candump(text).unwrap();
            let (g, _) = decode_python_can(&encode_python_can(&f, SystemTime::now())).unwrap();
            assert_eq!(f, g, "{text}");
        }
        assert!(decode_python_can(&[0xc1, 0x00]).is_err());
    }

    /// Two endpoints on loopback exchange frames; each drops its own.
    #[test]
    fn udp_bus_exchanges_frames_between_two_nodes_on_loopback() {
        // A private group and port so parallel tests and demos do not interfere.
        let port = 40000 + (std::process::id() % 20000) as u16;
        let group = IpAddr::V4(Ipv4Addr::new(239, 74, 163, 77));
        let mut a = UdpTransport::open(group, port).unwrap();
        let mut b = UdpTransport::open(group, port).unwrap();
        let f = Frame::parse_candump("181#0102030405060708").unwrap();
        a.send(&f).unwrap();
        let got = b.recv(Duration::from_secs(2)).unwrap().expect("b receives a's frame");
        assert_eq!(got.frame, f);
        assert!(a.recv(Duration::from_millis(50)).unwrap().is_none(), "a must not receive its own frame");
        // A flood of a's own frames: a's receive skips them all and still returns by its deadline.
        for _ in 0..100 {
            a.send(&f).unwrap();
        }
        assert!(a.recv(Duration::ZERO).unwrap().is_none(), "own frames are never delivered");
        assert!(a.recv(Duration::from_millis(20)).unwrap().is_none());
        while b.recv(Duration::from_millis(20)).unwrap().is_some() {}
        b.set_filters(&[IdFilter::exact(0x200)]).unwrap();
        a.send(&f).unwrap();
        assert!(b.recv(Duration::from_millis(100)).unwrap().is_none(), "filtered out");
    }
}
