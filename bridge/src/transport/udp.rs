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

/// The ports the kernel lends to sockets that bind port 0 (`net.ipv4.ip_local_port_range`).
/// Any program's socket may hold one of them without sharing it, so a bus port among them can
/// be refused (EADDRINUSE) at one moment and free the next.
pub fn ephemeral_ports() -> Option<(u16, u16)> {
    let text = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range").ok()?;
    let mut it = text.split_whitespace().map(|v| v.parse::<u16>().ok());
    Some((it.next()??, it.next()??))
}

pub(super) fn ephemeral_hint(port: u16, ephemeral: Option<(u16, u16)>) -> String {
    match ephemeral {
        Some((low, high)) if (low..=high).contains(&port) => format!(
            ": {port} is among the ports {low}–{high} the kernel lends to any socket that binds port 0, so pick a bus port outside them"
        ),
        _ => String::new(),
    }
}

/// A port for a private bus (a test's, a script's), chosen by `seed`, outside the kernel's
/// ephemeral ports so that no socket bound to port 0 can hold it: from 20000 up to them
/// (Linux lends from 32768 by default), else above them; `None` when neither leaves 1000 ports.
pub fn private_port_outside(ephemeral: Option<(u16, u16)>, seed: u32) -> Option<u16> {
    let (first, end) = match ephemeral {
        None => (20000, 32768),
        Some((low, _)) if low >= 21000 => (20000, low),
        Some((_, high)) if high <= 64535 => (high + 1, 65535),
        Some(_) => return None,
    };
    Some(first + (seed % u32::from(end - first)) as u16)
}

/// `private_port_outside` this host's ephemeral ports; where they leave no room, a port from
/// 20000–32767 anyway (a clash is then named by `TransportError::PortHeld`).
pub fn private_port(seed: u32) -> u16 {
    private_port_outside(ephemeral_ports(), seed).unwrap_or(20000 + (seed % 12768) as u16)
}

/// Longest a send waits for room in a full send buffer.
pub const SEND_WAIT: Duration = Duration::from_micros(500);

/// How far past its deadline a receive may go on skipping datagrams that are not for the caller.
pub const SKIP_GRACE: Duration = Duration::from_micros(50);

/// The UDP multicast virtual bus. One socket receives from the group, another sends, so that
/// a node's own frames can be told apart by their source port and dropped.
pub struct UdpTransport {
    group: SocketAddr,
    group_addr: socket2::SockAddr,
    reach: UdpReach,
    rx: std::net::UdpSocket,
    tx: std::net::UdpSocket,
    own_port: u16,
    filters: Vec<IdFilter>,
    /// One recvmmsg fills these (`RECEIVE_SLOT` bytes per datagram); `recv` hands them out one
    /// by one before it asks again.
    batch: Box<[u8]>,
    batch_len: [usize; BATCH],
    /// A datagram the kernel kept whole as it came (UDP_GRO: a sender's GSO burst, or datagrams a
    /// NIC coalesced) holds datagrams of this many bytes, the last one shorter (0: one datagram).
    batch_segment: [usize; BATCH],
    /// Where the next datagram begins in the current slot.
    batch_offset: usize,
    batch_port: [u16; BATCH],
    batch_truncated: [bool; BATCH],
    /// Each datagram's kernel receive stamp (SO_TIMESTAMPNS, wall clock ns; 0: none came).
    batch_stamp_wall_ns: [u64; BATCH],
    batch_count: usize,
    batch_next: usize,
    queue_full_waits: u64,
    send_buffers: Box<[[u8; super::python_can::MAX_DATAGRAM]; BATCH]>,
    /// Datagrams that were not python-can messages (counted, dropped).
    pub malformed: u64,
    /// The node's own datagrams that reached its receive socket (the kernel filter drops them;
    /// a kernel without socket filters leaves them to this count).
    pub own_seen: u64,
    /// Receive and send system calls made (the frugality a cycle costs).
    pub syscalls: u64,
    /// Bursts of equal-length datagrams go as UDP GSO messages (`send_batch`); off once the
    /// kernel refused one, with its reason.
    segmentation: bool,
    pub segmentation_refused: Option<String>,
    /// The receive socket takes a burst as one datagram (UDP_GRO) and `recv` cuts it.
    pub receives_bursts_whole: bool,
    /// The receive socket hears only this bus's group (IP_MULTICAST_ALL off; an IPv6 bus on a
    /// kernel older than 4.20 hears every group joined on its port).
    pub hears_only_own_group: bool,
}

/// Datagrams one recvmmsg or sendmmsg moves at most.
pub const BATCH: usize = 16;
/// Room for one received datagram as large as UDP allows: with UDP_GRO a burst (or datagrams a
/// NIC coalesced) arrives as one, and nothing is truncated.
const RECEIVE_SLOT: usize = 65_536;

/// linux/udp.h: deliver a GSO burst (or datagrams a NIC coalesced) whole, with its segment
/// size in a cmsg at SOL_UDP, instead of cutting it into datagrams for every receiving socket.
const UDP_GRO: libc::c_int = 104;
/// `IPV6_MULTICAST_ALL` (Linux 4.20; the libc crate names it only for some targets).
const IPV6_MULTICAST_ALL: libc::c_int = 29;

/// Room for one datagram's control messages (its SO_TIMESTAMPNS stamp), aligned for cmsghdr.
const CONTROL_BUFFER: usize = 64;
#[repr(C, align(8))]
struct ControlBuffer([u8; CONTROL_BUFFER]);

/// A classic BPF program for the receive socket: drop datagrams whose UDP source port is
/// `own_port` (the node's own frames, which multicast loopback delivers back to it), accept the
/// rest. A UDP socket's filter sees the datagram from its UDP header on.
fn drop_own_datagrams(own_port: u16) -> [libc::sock_filter; 4] {
    [
        libc::sock_filter { code: 0x28, jt: 0, jf: 0, k: 0 },                  // ldh [0]: source port
        libc::sock_filter { code: 0x15, jt: 0, jf: 1, k: own_port as u32 },    // jeq own_port
        libc::sock_filter { code: 0x06, jt: 0, jf: 0, k: 0 },                  // ret 0: drop
        libc::sock_filter { code: 0x06, jt: 0, jf: 0, k: u32::MAX },           // ret all: accept
    ]
}

/// Receive buffer asked for: ~4000 datagrams, a third of a second of a 1 kHz six-drive bus, so
/// a reader the scheduler holds back (a dump beside real-time threads) loses nothing. Measured
/// here: with the default (net.core.rmem_default, 208 KiB) `hil-bridge dump` lost 20-200 of a
/// real-time run's start-up frames (the kernel's UDP RcvbufErrors rose by as many).
const RECEIVE_BUFFER_BYTES: usize = 4 << 20;

/// SO_RCVBUFFORCE (root: past net.core.rmem_max), else SO_RCVBUF (capped at rmem_max); a
/// smaller buffer than asked is not an error.
fn set_receive_buffer(socket: &socket2::Socket, bytes: usize) {
    let size = bytes as libc::c_int;
    // SAFETY: a valid socket and a c_int option value that outlives the call.
    let forced = unsafe { libc::setsockopt(socket.as_raw_fd(), libc::SOL_SOCKET, libc::SO_RCVBUFFORCE, &size as *const _ as *const libc::c_void, std::mem::size_of::<libc::c_int>() as u32) };
    if forced != 0 {
        let _ = socket.set_recv_buffer_size(bytes);
    }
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
        rx.bind(&any.into()).map_err(|source| match source.kind() {
            std::io::ErrorKind::AddrInUse => TransportError::PortHeld { bus: name.clone(), port, ephemeral: ephemeral_ports() },
            _ => io("bind")(source),
        })?;
        // Only this bus's group: by default Linux hands a socket bound to the port the datagrams
        // of every group any socket of the host joined (two buses on one port would hear each other).
        let only_own_group: libc::c_int = 0;
        let (level, option) = match group {
            IpAddr::V6(_) => (libc::IPPROTO_IPV6, IPV6_MULTICAST_ALL),
            IpAddr::V4(_) => (libc::IPPROTO_IP, libc::IP_MULTICAST_ALL),
        };
        // SAFETY: a valid socket and a valid int option.
        let refused = unsafe { libc::setsockopt(rx.as_raw_fd(), level, option, &only_own_group as *const _ as *const libc::c_void, std::mem::size_of::<libc::c_int>() as u32) } != 0;
        // A kernel older than 4.20 has no IPV6_MULTICAST_ALL: the IPv6 bus works, unfiltered.
        if refused && group.is_ipv4() {
            return Err(io("IP_MULTICAST_ALL")(std::io::Error::last_os_error()));
        }
        match group {
            IpAddr::V6(g) => rx.join_multicast_v6(&g, 0).map_err(io("join the IPv6 multicast group"))?,
            IpAddr::V4(g) => rx.join_multicast_v4(&g, &Ipv4Addr::UNSPECIFIED).map_err(io("join the IPv4 multicast group"))?,
        }
        rx.set_nonblocking(true).map_err(io("nonblocking"))?;
        set_receive_buffer(&rx, RECEIVE_BUFFER_BYTES);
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
        let rx: std::net::UdpSocket = rx.into();
        let program = drop_own_datagrams(own_port);
        let fprog = libc::sock_fprog { len: program.len() as u16, filter: program.as_ptr() as *mut libc::sock_filter };
        // SAFETY: a valid socket and a valid program that outlives the call (the kernel copies it).
        let attached = unsafe { libc::setsockopt(rx.as_raw_fd(), libc::SOL_SOCKET, libc::SO_ATTACH_FILTER, &fprog as *const _ as *const libc::c_void, std::mem::size_of::<libc::sock_fprog>() as u32) };
        if attached != 0 {
            return Err(io("SO_ATTACH_FILTER")(std::io::Error::last_os_error()));
        }
        // The kernel stamps each datagram as it reaches the socket: a drive latches at that instant,
        // whenever its thread reads the frame.
        let on: libc::c_int = 1;
        // SAFETY: a valid socket and a valid int option.
        let stamped = unsafe { libc::setsockopt(rx.as_raw_fd(), libc::SOL_SOCKET, libc::SO_TIMESTAMPNS, &on as *const _ as *const libc::c_void, std::mem::size_of::<libc::c_int>() as u32) };
        if stamped != 0 {
            return Err(io("SO_TIMESTAMPNS")(std::io::Error::last_os_error()));
        }
        // Bursts whole (a kernel without UDP_GRO cuts them into datagrams, which works as well).
        // SAFETY: a valid socket and a valid int option.
        let receives_bursts_whole = unsafe { libc::setsockopt(rx.as_raw_fd(), libc::SOL_UDP, UDP_GRO, &on as *const _ as *const libc::c_void, std::mem::size_of::<libc::c_int>() as u32) } == 0;
        let group_addr = SocketAddr::new(group, port);
        Ok(UdpTransport {
            group: group_addr,
            group_addr: group_addr.into(),
            reach,
            rx,
            tx,
            own_port,
            filters: Vec::new(),
            batch: vec![0; BATCH * RECEIVE_SLOT].into_boxed_slice(),
            batch_len: [0; BATCH],
            batch_segment: [0; BATCH],
            batch_offset: 0,
            batch_port: [0; BATCH],
            batch_truncated: [false; BATCH],
            batch_stamp_wall_ns: [0; BATCH],
            batch_count: 0,
            batch_next: 0,
            queue_full_waits: 0,
            send_buffers: Box::new([[0; super::python_can::MAX_DATAGRAM]; BATCH]),
            malformed: 0,
            own_seen: 0,
            syscalls: 0,
            segmentation: true,
            segmentation_refused: None,
            receives_bursts_whole,
            hears_only_own_group: !refused,
        })
    }

    /// One recvmmsg into the batch (without waiting): how many datagrams came.
    fn receive_batch(&mut self) -> std::io::Result<usize> {
        // SAFETY: zeroed msghdr/mmsghdr/sockaddr_storage are valid; every pointer below points
        // into buffers that live until the call returns, with their true lengths.
        unsafe {
            let mut addrs: [libc::sockaddr_storage; BATCH] = std::mem::zeroed();
            let mut iov: [libc::iovec; BATCH] = std::mem::zeroed();
            let mut msgs: [libc::mmsghdr; BATCH] = std::mem::zeroed();
            let mut control: [ControlBuffer; BATCH] = std::mem::zeroed();
            for i in 0..BATCH {
                msgs[i].msg_hdr.msg_control = control[i].0.as_mut_ptr() as *mut libc::c_void;
                msgs[i].msg_hdr.msg_controllen = CONTROL_BUFFER;
                iov[i] = libc::iovec { iov_base: self.batch[i * RECEIVE_SLOT..].as_mut_ptr() as *mut libc::c_void, iov_len: RECEIVE_SLOT };
                msgs[i].msg_hdr.msg_name = &mut addrs[i] as *mut _ as *mut libc::c_void;
                msgs[i].msg_hdr.msg_namelen = std::mem::size_of::<libc::sockaddr_storage>() as u32;
                msgs[i].msg_hdr.msg_iov = &mut iov[i];
                msgs[i].msg_hdr.msg_iovlen = 1;
            }
            self.syscalls += 1;
            let n = libc::recvmmsg(self.rx.as_raw_fd(), msgs.as_mut_ptr(), BATCH as u32, libc::MSG_DONTWAIT, std::ptr::null_mut());
            if n < 0 {
                return Err(std::io::Error::last_os_error());
            }
            let n = n as usize;
            for i in 0..n {
                self.batch_len[i] = (msgs[i].msg_len as usize).min(RECEIVE_SLOT);
                self.batch_segment[i] = 0;
                self.batch_truncated[i] = msgs[i].msg_hdr.msg_flags & libc::MSG_TRUNC != 0;
                // Both sockaddr_in and sockaddr_in6 keep the port right after the family.
                let sa = &addrs[i] as *const libc::sockaddr_storage as *const libc::sockaddr_in;
                self.batch_port[i] = u16::from_be((*sa).sin_port);
                self.batch_stamp_wall_ns[i] = 0;
                let hdr = &msgs[i].msg_hdr;
                let mut c = libc::CMSG_FIRSTHDR(hdr);
                while !c.is_null() {
                    if (*c).cmsg_level == libc::SOL_SOCKET && (*c).cmsg_type == libc::SO_TIMESTAMPNS {
                        let ts: libc::timespec = std::ptr::read_unaligned(libc::CMSG_DATA(c) as *const libc::timespec);
                        self.batch_stamp_wall_ns[i] = ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64;
                    } else if (*c).cmsg_level == libc::SOL_UDP && (*c).cmsg_type == UDP_GRO {
                        self.batch_segment[i] = std::ptr::read_unaligned(libc::CMSG_DATA(c) as *const libc::c_int).max(0) as usize;
                    }
                    c = libc::CMSG_NXTHDR(hdr, c);
                }
            }
            self.batch_count = n;
            self.batch_next = 0;
            self.batch_offset = 0;
            Ok(n)
        }
    }

    /// One sendmmsg of the encoded send buffers `from..to`: how many datagrams went. With
    /// segmentation on, each run of equal-length datagrams (the last of a run may be shorter)
    /// goes as one UDP GSO message that the kernel cuts into the same datagrams: the route,
    /// the multicast loopback and the receive path are then paid once per run, not per frame
    /// (a burst of six TPDO1s or RPDO1s is one run). Receivers, python-can's among them, see the
    /// datagrams one by one as before.
    fn send_batch(&mut self, from: usize, to: usize, lens: &[usize; BATCH]) -> std::io::Result<usize> {
        // SAFETY: as in receive_batch; every message's iovecs and control buffer live until the
        // call returns.
        unsafe {
            let mut iov: [libc::iovec; BATCH] = std::mem::zeroed();
            let mut msgs: [libc::mmsghdr; BATCH] = std::mem::zeroed();
            let mut control: [ControlBuffer; BATCH] = std::mem::zeroed();
            // Datagrams in each message, to count what a partial sendmmsg sent.
            let mut per_message = [0usize; BATCH];
            let mut messages = 0;
            let mut i = from;
            while i < to {
                iov[i - from] = libc::iovec { iov_base: self.send_buffers[i].as_mut_ptr() as *mut libc::c_void, iov_len: lens[i] };
                let run = if self.segmentation { gso_run(&lens[i..to]) } else { 1 };
                for j in 1..run {
                    iov[i - from + j] = libc::iovec { iov_base: self.send_buffers[i + j].as_mut_ptr() as *mut libc::c_void, iov_len: lens[i + j] };
                }
                let hdr = &mut msgs[messages].msg_hdr;
                hdr.msg_name = self.group_addr.as_ptr() as *mut libc::c_void;
                hdr.msg_namelen = self.group_addr.len();
                hdr.msg_iov = &mut iov[i - from];
                hdr.msg_iovlen = run;
                if run > 1 {
                    hdr.msg_control = control[messages].0.as_mut_ptr() as *mut libc::c_void;
                    hdr.msg_controllen = libc::CMSG_SPACE(std::mem::size_of::<u16>() as u32) as usize;
                    let c = libc::CMSG_FIRSTHDR(hdr);
                    (*c).cmsg_level = libc::SOL_UDP;
                    (*c).cmsg_type = UDP_SEGMENT;
                    (*c).cmsg_len = libc::CMSG_LEN(std::mem::size_of::<u16>() as u32) as usize;
                    std::ptr::write_unaligned(libc::CMSG_DATA(c) as *mut u16, lens[i] as u16);
                }
                per_message[messages] = run;
                messages += 1;
                i += run;
            }
            self.syscalls += 1;
            let sent = libc::sendmmsg(self.tx.as_raw_fd(), msgs.as_mut_ptr(), messages as u32, 0);
            if sent < 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(per_message[..sent as usize].iter().sum())
        }
    }
}

/// linux/udp.h: the segment size of a UDP GSO send (a cmsg at SOL_UDP).
const UDP_SEGMENT: libc::c_int = 103;

/// How many of `lens` (from the first) one UDP GSO message carries: the datagrams of the first's
/// length that follow it, and one shorter one after them (the kernel cuts every segment at the
/// first's length; only the last may be shorter).
fn gso_run(lens: &[usize]) -> usize {
    let Some(&size) = lens.first() else { return 0 };
    let mut run = 1;
    while run < lens.len() && lens[run] == size {
        run += 1;
    }
    if run < lens.len() && lens[run] < size && lens[run] > 0 {
        run += 1;
    }
    run
}

impl Transport for UdpTransport {
    fn name(&self) -> String {
        BusSpec::Udp { group: self.group.ip(), port: self.group.port(), reach: self.reach }.to_string()
    }

    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        self.send_all(std::slice::from_ref(frame))
    }

    /// Up to `BATCH` frames per sendmmsg. Never blocks longer than `SEND_WAIT`: a full send
    /// buffer (the group's receivers are behind) is waited out that long, then it is an error.
    fn send_all(&mut self, frames: &[Frame]) -> Result<(), TransportError> {
        let now = epoch_seconds(SystemTime::now());
        for chunk in frames.chunks(BATCH) {
            let mut lens = [0usize; BATCH];
            for (i, f) in chunk.iter().enumerate() {
                lens[i] = super::python_can::encode(f, now, &mut self.send_buffers[i]);
            }
            let start = std::time::Instant::now();
            let mut done = 0;
            while done < chunk.len() {
                match self.send_batch(done, chunk.len(), &lens) {
                    Ok(n) => done += n,
                    // A kernel or route that cannot segment (no UDP GSO, no checksum offload on
                    // the route's device: EIO, EINVAL, ENOPROTOOPT) refuses before anything goes:
                    // from then on this transport sends one datagram per frame.
                    Err(e) if self.segmentation && matches!(e.raw_os_error(), Some(libc::EIO) | Some(libc::EINVAL) | Some(libc::ENOPROTOOPT) | Some(libc::EOPNOTSUPP)) => {
                        self.segmentation = false;
                        self.segmentation_refused = Some(e.to_string());
                    }
                    Err(e) if matches!(e.raw_os_error(), Some(libc::ENOBUFS) | Some(libc::EAGAIN)) => {
                        self.queue_full_waits += 1;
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
        Ok(())
    }

    fn queue_full_waits(&self) -> u64 {
        self.queue_full_waits
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, TransportError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if self.batch_next == self.batch_count {
                if let Err(e) = self.receive_batch() {
                    if e.kind() == std::io::ErrorKind::WouldBlock {
                        if !super::wait_until_readable(self.rx.as_raw_fd(), deadline, &|| self.name())? {
                            return Ok(None);
                        }
                        continue;
                    }
                    return Err(TransportError::Io { bus: self.name(), context: "receive", source: e });
                }
                continue;
            }
            {
                let i = self.batch_next;
                // The next datagram of slot i: all of it, or its next segment.
                let (from, len) = (self.batch_offset, self.batch_len[i]);
                let to = if self.batch_segment[i] > 0 { (from + self.batch_segment[i]).min(len) } else { len };
                if to < len {
                    self.batch_offset = to;
                } else {
                    self.batch_next += 1;
                    self.batch_offset = 0;
                }
                if self.batch_port[i] == self.own_port {
                    self.own_seen += 1;
                } else if self.batch_truncated[i] {
                    self.malformed += 1;
                } else {
                    match super::python_can::decode(&self.batch[i * RECEIVE_SLOT + from..i * RECEIVE_SLOT + to]) {
                        Ok((frame, _sent)) if self.filters.is_empty() || self.filters.iter().any(|f| f.accepts(&frame)) => {
                            // The receive time is this host's kernel's (the sender's clock is another
                            // host's, in general).
                            let wall = self.batch_stamp_wall_ns[i];
                            return Ok(Some(if wall > 0 {
                                Received { frame, timestamp: UNIX_EPOCH + Duration::from_nanos(wall), stamp_ns: crate::timing::wall_ns_to_monotonic_ns(wall), stamp: super::StampSource::Kernel }
                            } else {
                                Received::now(frame)
                            }));
                        }
                        Ok(_) => {}
                        Err(_) => self.malformed += 1,
                    }
                }
            }
            // Own, filtered or malformed: skipped, and the deadline still holds (a flood of such
            // datagrams cannot keep the caller here; a zero timeout skips for at most SKIP_GRACE
            // past it).
            if std::time::Instant::now() > deadline + SKIP_GRACE {
                return Ok(None);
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
        let port = private_port(std::process::id());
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

    /// Two nodes on `group` at a port private to this test process (`salt` tells the tests apart).
    fn two_nodes(group: IpAddr, salt: u32) -> (UdpTransport, UdpTransport) {
        let port = private_port(std::process::id() + salt);
        (UdpTransport::open(group, port, UdpReach::Host).unwrap(), UdpTransport::open(group, port, UdpReach::Host).unwrap())
    }

    /// Two buses on one port but different groups do not hear each other (Linux would hand each
    /// socket bound to the port every joined group's datagrams, were it not told otherwise).
    #[test]
    fn two_buses_on_one_port_in_different_groups_hear_only_their_own_group() {
        for (g1, g2) in [
            (IpAddr::V4(Ipv4Addr::new(239, 74, 163, 82)), IpAddr::V4(Ipv4Addr::new(239, 74, 163, 83))),
            (IpAddr::V6("ff15::7482".parse().unwrap()), IpAddr::V6("ff15::7483".parse().unwrap())),
        ] {
            let port = private_port(std::process::id() + 31);
            let (mut a1, mut b1) = (UdpTransport::open(g1, port, UdpReach::Host).unwrap(), UdpTransport::open(g1, port, UdpReach::Host).unwrap());
            let mut other = UdpTransport::open(g2, port, UdpReach::Host).unwrap();
            if !other.hears_only_own_group {
                println!("NOT CHECKED: this kernel has no IPV6_MULTICAST_ALL (before 4.20): {g2} hears every group on {port}");
                continue;
            }
            let f = Frame::new(0x181, &[1, 2, 3]).unwrap();
            a1.send(&f).unwrap();
            assert_eq!(b1.recv(Duration::from_secs(2)).unwrap().map(|r| r.frame), Some(f), "{g1}");
            assert!(other.recv(Duration::from_millis(50)).unwrap().is_none(), "a bus on {g2}:{port} heard {g1}:{port}'s frame");
        }
    }

    /// A port another socket holds unshared is refused with an error that names the port (and the
    /// kernel's lending range when the port lies in it), never a bare "address in use".
    #[test]
    fn a_port_held_unshared_is_refused_naming_the_port() {
        let holder = std::net::UdpSocket::bind((Ipv4Addr::UNSPECIFIED, 0)).unwrap();
        let port = holder.local_addr().unwrap().port();
        let err = UdpTransport::open(IpAddr::V4(Ipv4Addr::new(239, 74, 163, 84)), port, UdpReach::Host).err().expect("the port is held");
        let text = err.to_string();
        assert!(matches!(err, TransportError::PortHeld { port: p, .. } if p == port), "{text}");
        assert!(text.contains(&format!("port {port} is held")), "{text}");
        if let Some((low, high)) = ephemeral_ports() {
            assert!(text.contains(&format!("{low}–{high}")), "a port the kernel lent names the range: {text}");
        }
        println!("{text}");
    }

    /// Private ports lie outside the lent range, below it or above it, for every seed.
    #[test]
    fn private_ports_lie_outside_the_lent_range() {
        for (range, expect) in [(None, 20000..32768), (Some((32768, 60999)), 20000..32768), (Some((40000, 65535)), 20000..40000), (Some((1024, 40000)), 40001..65535)] {
            for seed in [0, 1, 11_999, 12_767, 12_768, u32::MAX] {
                let port = private_port_outside(range, seed).unwrap();
                assert!(expect.contains(&port), "{range:?} seed {seed}: {port}");
            }
        }
        assert_eq!(private_port_outside(Some((1024, 65535)), 7), None, "no room outside 1024–65535");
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
        let (mut a, mut b) = two_nodes(IpAddr::V6(Ipv6Addr::new(0xff15, 0, 0, 0, 0, 0, 0x7e57, 0x0001)), 7);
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

    /// A burst goes in one sendmmsg and arrives whole and in order; the sender's own datagrams
    /// are dropped by its kernel filter before they reach it; the receiver takes the burst in
    /// one recvmmsg per 16.
    #[test]
    fn a_burst_is_one_system_call_each_way_and_own_frames_never_come_back() {
        let (mut a, mut b) = two_nodes(IpAddr::V4(Ipv4Addr::new(239, 74, 163, 78)), 13);
        let burst: Vec<Frame> = (0..6u8).map(|n| Frame::new(0x201 + n as u32, &[n, 0x0F, 0, 0]).unwrap()).collect();
        let before = a.syscalls;
        a.send_all(&burst).unwrap();
        assert_eq!(a.syscalls - before, 1, "six RPDO1 in one sendmmsg");
        std::thread::sleep(Duration::from_millis(5));
        let before = b.syscalls;
        let first = b.recv(Duration::ZERO).unwrap().map(|r| r.frame);
        if a.segmentation && b.receives_bursts_whole {
            // Sent as one GSO message, taken as one datagram of six segments, cut by recv.
            assert_eq!((b.batch_count, b.batch_segment[0]), (1, b.batch_len[0] / 6), "the burst arrived whole");
        } else {
            println!("NOT CHECKED: whole bursts (segmentation {:?}, UDP_GRO {})", a.segmentation_refused, b.receives_bursts_whole);
        }
        let got: Vec<Frame> = first.into_iter().chain(std::iter::from_fn(|| b.recv(Duration::ZERO).unwrap().map(|r| r.frame))).collect();
        assert_eq!(got, burst);
        assert!(b.syscalls - before <= 2, "{} receive calls for one burst", b.syscalls - before);
        let long: Vec<Frame> = (0..40u32).map(|n| Frame::new(0x181, &n.to_le_bytes()).unwrap()).collect();
        a.send_all(&long).unwrap();
        std::thread::sleep(Duration::from_millis(5));
        let got: Vec<Frame> = std::iter::from_fn(|| b.recv(Duration::from_millis(5)).unwrap().map(|r| r.frame)).collect();
        assert_eq!(got, long, "more than a batch, in order");
        assert!(a.recv(Duration::from_millis(5)).unwrap().is_none());
        assert_eq!(a.own_seen, 0, "the sender's own 46 datagrams were dropped in its kernel");
    }

    #[test]
    fn a_gso_run_is_equal_lengths_and_at_most_one_shorter_last() {
        assert_eq!(gso_run(&[]), 0);
        assert_eq!(gso_run(&[30]), 1);
        assert_eq!(gso_run(&[30, 30, 30, 30, 30, 30]), 6);
        assert_eq!(gso_run(&[30, 30, 25, 30]), 3, "a shorter one ends the run");
        assert_eq!(gso_run(&[25, 30, 30]), 1, "a longer one cannot follow");
        assert_eq!(gso_run(&[30, 25, 25]), 2);
        assert_eq!(gso_run(&[30, 0, 30]), 1, "an empty datagram is never a segment");
    }

    /// A burst of mixed lengths (heartbeat, SYNC, six RPDO1, an extended and a remote frame)
    /// goes in one system call as UDP GSO runs and arrives as the same datagrams, in order; a
    /// sender whose socket cannot segment (SO_NO_CHECK: the kernel refuses GSO with EINVAL)
    /// falls back to a datagram per frame and loses nothing.
    #[test]
    fn a_segmented_burst_arrives_as_the_same_datagrams_in_order_and_a_refusal_falls_back() {
        let (mut a, mut b) = two_nodes(IpAddr::V4(Ipv4Addr::new(239, 74, 163, 80)), 23);
        let mut burst = vec![Frame::parse_candump("701#05").unwrap(), Frame::parse_candump("080#").unwrap()];
        burst.extend((0..6u8).map(|n| Frame::new(0x201 + n as u32, &[n, 0x0F, 0, 0]).unwrap()));
        burst.push(Frame::parse_candump("12345678#DEAD").unwrap());
        burst.push(Frame::parse_candump("123#R").unwrap());
        let received = |b: &mut UdpTransport| -> Vec<Frame> { std::iter::from_fn(|| b.recv(Duration::from_millis(20)).unwrap().map(|r| r.frame)).collect() };
        // IPv6 too (python-can's default group is one).
        let v6 = IpAddr::V6(Ipv6Addr::new(0xff15, 0, 0, 0, 0, 0, 0x7e57, 0x0002));
        let (mut c, mut d) = two_nodes(v6, 23);
        for (a, b) in [(&mut a, &mut b), (&mut c, &mut d)] {
            let before = a.syscalls;
            a.send_all(&burst).unwrap();
            assert_eq!(a.syscalls - before, 1);
            assert_eq!(received(b), burst);
            println!("segmentation on this kernel ({}): {}; bursts received whole: {}", a.name(), a.segmentation_refused.as_deref().unwrap_or("on"), b.receives_bursts_whole);
        }
        let on: libc::c_int = 1;
        // SAFETY: a valid socket and a valid int option.
        assert_eq!(unsafe { libc::setsockopt(a.tx.as_raw_fd(), libc::SOL_SOCKET, libc::SO_NO_CHECK, &on as *const _ as *const libc::c_void, std::mem::size_of::<libc::c_int>() as u32) }, 0);
        a.send_all(&burst).unwrap();
        assert_eq!(received(&mut b), burst, "after the refusal, a datagram per frame");
        assert!(a.segmentation_refused.is_some(), "the kernel refused to segment with SO_NO_CHECK");
        a.send_all(&burst).unwrap();
        assert_eq!(received(&mut b), burst);
        assert!(a.recv(Duration::from_millis(5)).unwrap().is_none());
    }

    /// A receiver that does not take bursts whole (python-can's socket: no UDP_GRO) gets a
    /// segmented burst as the same datagrams, one by one, each a python-can message.
    #[test]
    fn a_plain_socket_receives_a_segmented_burst_as_separate_python_can_datagrams() {
        let port = private_port(std::process::id() + 29);
        let group = Ipv4Addr::new(239, 74, 163, 81);
        // As python-can opens it: address and port shared, joined to the group, nothing more.
        let plain = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::DGRAM, Some(socket2::Protocol::UDP)).unwrap();
        plain.set_reuse_address(true).unwrap();
        plain.set_reuse_port(true).unwrap();
        plain.bind(&SocketAddr::from((Ipv4Addr::UNSPECIFIED, port)).into()).unwrap();
        let plain: std::net::UdpSocket = plain.into();
        plain.join_multicast_v4(&group, &Ipv4Addr::UNSPECIFIED).unwrap();
        plain.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
        let mut a = UdpTransport::open(IpAddr::V4(group), port, UdpReach::Host).unwrap();
        let burst: Vec<Frame> = (0..6u8).map(|n| Frame::new(0x181 + n as u32, &[n; 8]).unwrap()).collect();
        a.send_all(&burst).unwrap();
        let mut buf = [0u8; 2048];
        let got: Vec<Frame> = (0..6).map(|_| {
            let n = plain.recv(&mut buf).unwrap();
            decode_python_can(&buf[..n]).unwrap().0
        }).collect();
        assert_eq!(got, burst);
        if !a.segmentation {
            println!("NOT CHECKED: this kernel refused to segment ({:?}); the burst went a datagram per frame", a.segmentation_refused);
        }
    }

    /// A datagram carries the kernel's receive stamp on the bus's clock: the instant it reached
    /// the socket, not the later instant a thread read it.
    #[test]
    fn a_frame_is_stamped_by_the_kernel_when_it_arrives_not_when_it_is_read() {
        let (mut a, mut b) = two_nodes(IpAddr::V4(Ipv4Addr::new(239, 74, 163, 79)), 19);
        // Linux turns receive stamping on for the whole stack a moment after the first socket asks
        // (a deferred static key; until then the stamp is taken when the datagram is read), and
        // off when the last one closes: other tests' sockets come and go beside this one. Wait
        // until it is on, judged by frames apart from the one asserted on.
        let warm = (0..100).find(|_| {
            a.send(&Frame::new(0x80, &[]).unwrap()).unwrap();
            std::thread::sleep(Duration::from_millis(5));
            let got = b.recv(Duration::from_secs(1)).unwrap().expect("the SYNC arrives");
            crate::timing::now_ns() - got.stamp_ns >= 5_000_000
        });
        assert!(warm.is_some(), "the kernel never stamped a datagram on arrival in 100 tries");
        println!("kernel stamping on after {} warm-up frames", warm.unwrap() + 1);
        let before = crate::timing::now_ns();
        a.send(&Frame::new(0x80, &[]).unwrap()).unwrap();
        let sent = crate::timing::now_ns();
        std::thread::sleep(Duration::from_millis(30));
        let got = b.recv(Duration::from_secs(1)).unwrap().expect("the SYNC arrives");
        let read = crate::timing::now_ns();
        assert_eq!(got.stamp, super::super::StampSource::Kernel);
        // Loopback delivers within the send call; the clocks' offset is read at a microsecond apart.
        assert!(got.stamp_ns + 100_000 >= before && got.stamp_ns <= sent + 100_000, "stamp {} ns, sent {}..{} ns", got.stamp_ns, before, sent);
        assert!(read - got.stamp_ns >= 30_000_000, "stamped {} µs before it was read", (read - got.stamp_ns) / 1000);
    }
}
