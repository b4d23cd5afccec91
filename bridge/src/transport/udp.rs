//! The UDP multicast virtual bus, wire-compatible with python-can's `udp_multicast` interface
//! (one msgpack map per datagram, `python_can`). Needs no root and no kernel CAN support.

use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use std::os::fd::AsRawFd;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use super::{BusSpec, IdFilter, Received, Transport, TransportError, UdpReach};
use crate::frame::Frame;

pub const PYTHON_CAN_GROUP_V6: Ipv6Addr = Ipv6Addr::new(0xff15, 0x7079, 0x7468, 0x6f6e, 0x6465, 0x6d6f, 0x6d63, 0x6173);
pub const PYTHON_CAN_GROUP_V4: Ipv4Addr = Ipv4Addr::new(239, 74, 163, 2);
pub const PYTHON_CAN_PORT: u16 = 43113;

/// Encodes a frame as python-can does (allocates: for tools, not for the cyclic loop).
pub fn encode_python_can(frame: &Frame, timestamp: SystemTime) -> Vec<u8> {
    let mut buf = [0u8; super::python_can::MAX_DATAGRAM];
    let n = super::python_can::encode(frame, epoch_seconds(timestamp), &mut buf);
    buf[..n].to_vec()
}

/// Decodes one python-can datagram; an error says what was wrong.
pub fn decode_python_can(datagram: &[u8]) -> Result<(Frame, SystemTime), super::python_can::NotPythonCan> {
    let (f, t) = super::python_can::decode(datagram)?;
    let ts = if t.is_finite() && t >= 0.0 && t < 1e11 { UNIX_EPOCH + Duration::from_secs_f64(t) } else { SystemTime::now() };
    Ok((f, ts))
}

fn epoch_seconds(t: SystemTime) -> f64 {
    t.duration_since(UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

/// Longest a send waits for room in a full send buffer.
pub const SEND_WAIT: Duration = Duration::from_micros(500);

/// How far past its deadline a receive may go on skipping datagrams that are not for the caller.
pub const SKIP_GRACE: Duration = Duration::from_micros(50);

/// The UDP multicast virtual bus. One socket receives from the group, another sends, so that
/// a node's own frames can be told apart by their source port and dropped.
pub struct UdpTransport {
    group: SocketAddr,
    reach: UdpReach,
    rx: std::net::UdpSocket,
    tx: std::net::UdpSocket,
    own_port: u16,
    filters: Vec<IdFilter>,
    buffer: [u8; 4096],
    send_buffer: [u8; super::python_can::MAX_DATAGRAM],
    /// Datagrams that were not python-can messages (counted, dropped).
    pub malformed: u64,
}

impl UdpTransport {
    pub fn open(group: IpAddr, port: u16, reach: UdpReach) -> Result<UdpTransport, TransportError> {
        use socket2::{Domain, Protocol, Socket, Type};
        let name = BusSpec::Udp { group, port, reach }.to_string();
        // Hop limit 0: the kernel delivers to this host's sockets and never puts the datagram on a
        // wire (measured on this machine kind: with 1, every frame went out the VM's NIC, 13 000
        // packets a second, and the host took the VM away ~10 ms in every 100 ms).
        let hops = match reach {
            UdpReach::Host => 0,
            UdpReach::Lan => 1,
        };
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
                tx.set_multicast_hops_v6(hops).map_err(io("hop limit"))?;
                tx.set_multicast_loop_v6(true).map_err(io("multicast loop"))?;
            }
            IpAddr::V4(_) => {
                tx.set_multicast_ttl_v4(hops).map_err(io("TTL"))?;
                tx.set_multicast_loop_v4(true).map_err(io("multicast loop"))?;
            }
        }
        tx.bind(&match group {
            IpAddr::V6(_) => SocketAddr::from((Ipv6Addr::UNSPECIFIED, 0)),
            IpAddr::V4(_) => SocketAddr::from((Ipv4Addr::UNSPECIFIED, 0)),
        }.into()).map_err(io("bind the sender"))?;
        // Never block the loop on a full send buffer: that is an error (QueueFull), reported.
        tx.set_nonblocking(true).map_err(io("nonblocking sender"))?;
        // Room for bursts (the kernel caps it at net.core.wmem_max).
        tx.set_send_buffer_size(1 << 20).map_err(io("SO_SNDBUF"))?;
        let tx: std::net::UdpSocket = tx.into();
        let own_port = tx.local_addr().map_err(io("local address"))?.port();
        Ok(UdpTransport { group: SocketAddr::new(group, port), reach, rx: rx.into(), tx, own_port, filters: Vec::new(), buffer: [0; 4096], send_buffer: [0; super::python_can::MAX_DATAGRAM], malformed: 0 })
    }
}

impl Transport for UdpTransport {
    fn name(&self) -> String {
        BusSpec::Udp { group: self.group.ip(), port: self.group.port(), reach: self.reach }.to_string()
    }

    /// Never blocks longer than `SEND_WAIT`: a full send buffer (the group's receivers are behind)
    /// is waited out that long, then it is an error.
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        let n = super::python_can::encode(frame, epoch_seconds(SystemTime::now()), &mut self.send_buffer);
        let start = std::time::Instant::now();
        loop {
            match self.tx.send_to(&self.send_buffer[..n], self.group) {
                Ok(_) => return Ok(()),
                Err(e) if matches!(e.raw_os_error(), Some(libc::ENOBUFS) | Some(libc::EAGAIN)) => {
                    let waited = start.elapsed();
                    if waited >= SEND_WAIT {
                        return Err(TransportError::QueueFull { bus: self.name(), waited_us: waited.as_micros() as u64 });
                    }
                    super::wait_writable(self.tx.as_raw_fd(), SEND_WAIT - waited).map_err(|source| TransportError::Io { bus: self.name(), context: "poll (send)", source })?;
                }
                Err(source) => return Err(TransportError::Io { bus: self.name(), context: "send", source }),
            }
        }
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, TransportError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            match self.rx.recv_from(&mut self.buffer) {
                Ok((n, from)) => {
                    if from.port() != self.own_port {
                        match super::python_can::decode(&self.buffer[..n]) {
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
                    if !super::wait_until_readable(self.rx.as_raw_fd(), deadline, &|| self.name())? {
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


#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bus_specs_parse_and_reject_with_reasons() {
        assert_eq!(BusSpec::parse("socketcan:can0").unwrap(), BusSpec::SocketCan { interface: "can0".into() });
        assert_eq!(BusSpec::parse("udp").unwrap().to_string(), "udp:[ff15:7079:7468:6f6e:6465:6d6f:6d63:6173]:43113");
        assert_eq!(BusSpec::parse("udp:239.74.163.2:43113").unwrap(), BusSpec::Udp { group: IpAddr::V4(PYTHON_CAN_GROUP_V4), port: 43113, reach: UdpReach::Host });
        assert_eq!(BusSpec::parse("udp-lan:239.74.163.2:43113").unwrap(), BusSpec::Udp { group: IpAddr::V4(PYTHON_CAN_GROUP_V4), port: 43113, reach: UdpReach::Lan });
        assert_eq!(BusSpec::parse("udp-lan").unwrap().to_string(), "udp-lan:[ff15:7079:7468:6f6e:6465:6d6f:6d63:6173]:43113");
        assert!(BusSpec::parse("udp-lan:x").is_err());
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
        let mut a = UdpTransport::open(group, port, UdpReach::Host).unwrap();
        let mut b = UdpTransport::open(group, port, UdpReach::Host).unwrap();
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

    /// Packets this machine's network interfaces (all but loopback) have sent.
    fn wire_packets() -> u64 {
        std::fs::read_dir("/sys/class/net")
            .into_iter()
            .flatten()
            .flatten()
            .filter(|e| e.file_name() != "lo")
            .filter_map(|e| std::fs::read_to_string(e.path().join("statistics/tx_packets")).ok()?.trim().parse::<u64>().ok())
            .sum()
    }

    /// The default UDP bus keeps its datagrams on this host: 3000 frames reach the other node and
    /// put (almost) nothing on a wire. (With hop limit 1 every one of them left through the NIC.)
    #[test]
    fn the_host_bus_delivers_locally_and_sends_nothing_on_the_wire() {
        let port = 40000 + ((std::process::id() + 7) % 20000) as u16;
        let group = IpAddr::V6(Ipv6Addr::new(0xff15, 0, 0, 0, 0, 0, 0x7e57, 0x0001));
        let mut a = UdpTransport::open(group, port, UdpReach::Host).unwrap();
        let mut b = UdpTransport::open(group, port, UdpReach::Host).unwrap();
        let before = wire_packets();
        let f = Frame::parse_candump("181#0011223344556677").unwrap();
        let mut got = 0;
        for _ in 0..3000 {
            a.send(&f).unwrap();
            while b.recv(Duration::ZERO).unwrap().is_some() {
                got += 1;
            }
        }
        while b.recv(Duration::from_millis(20)).unwrap().is_some() {
            got += 1;
        }
        let sent_on_wire = wire_packets() - before;
        assert_eq!(got, 3000);
        assert!(sent_on_wire < 300, "{sent_on_wire} packets left through a network interface");
    }
}
