//! SocketCAN through the socketcan crate (FD-capable socket, so both frame kinds pass): kernel
//! receive timestamps, kernel id filters, error frames delivered and decoded as errors.

use std::os::fd::AsRawFd;
use std::time::Duration;

use super::{IdFilter, Received, Transport, TransportError, SEND_WAIT, SKIP_GRACE};
use crate::frame::Frame;
use socketcan::{CanAnyFrame, CanFdFrame, CanFdSocket, CanFilter, EmbeddedFrame, ExtendedId, Id, Socket, SocketOptions, StandardId};

pub struct SocketCanTransport {
    interface: String,
    socket: CanFdSocket,
    queue_full_waits: u64,
}

impl SocketCanTransport {
    pub fn open(interface: &str) -> Result<SocketCanTransport, TransportError> {
        let bus = format!("socketcan:{interface}");
        let socket = CanFdSocket::open(interface).map_err(|source| TransportError::Io { bus: bus.clone(), context: "open (is the interface up? see vcan-setup.sh, or use --bus udp)", source })?;
        socket.set_nonblocking(true).map_err(|source| TransportError::Io { bus: bus.clone(), context: "nonblocking", source })?;
        // Error frames (bus-off, controller problems) are delivered and decoded as errors.
        socket.set_error_filter_accept_all().map_err(|source| TransportError::Io { bus: bus.clone(), context: "error filter", source })?;
        socket.set_recv_timestamp(true).map_err(|source| TransportError::Io { bus: bus.clone(), context: "receive timestamps (SO_TIMESTAMP)", source })?;
        Ok(SocketCanTransport { interface: interface.to_string(), socket, queue_full_waits: 0 })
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
        // A full transmit queue (the bus is busy) is waited out for at most SEND_WAIT.
        let start = std::time::Instant::now();
        loop {
            match self.socket.write_frame(&f) {
                Ok(()) => return Ok(()),
                Err(e) if matches!(e.raw_os_error(), Some(libc::ENOBUFS) | Some(libc::EAGAIN)) => {
                    self.queue_full_waits += 1;
                    let waited = start.elapsed();
                    if waited >= SEND_WAIT {
                        return Err(TransportError::QueueFull { bus: self.name(), waited_us: waited.as_micros() as u64 });
                    }
                    // ENOBUFS does not wake poll (the qdisc, not the socket, is full): sleep briefly.
                    std::thread::sleep(Duration::from_micros(50).min(SEND_WAIT - waited));
                }
                Err(source) => return Err(TransportError::Io { bus: self.name(), context: "send", source }),
            }
        }
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, TransportError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            match self.socket.read_frame_with_timestamp() {
                Ok((f, timestamp)) => {
                    if let Some(frame) = from_socketcan(&f) {
                        return Ok(Some(Received { frame, timestamp, stamp_ns: crate::timing::wall_to_monotonic_ns(timestamp), stamp: super::StampSource::Kernel }));
                    }
                    if std::time::Instant::now() > deadline + SKIP_GRACE {
                        return Ok(None);
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    if !super::wait_until_readable(self.socket.as_raw_fd(), deadline, &|| self.name())? {
                        return Ok(None);
                    }
                }
                Err(source) => return Err(TransportError::Io { bus: self.name(), context: "receive", source }),
            }
        }
    }

    fn queue_full_waits(&self) -> u64 {
        self.queue_full_waits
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
