//! The SDO client the controller uses at start-up: expedited and segmented upload and download
//! over a transport, each answer awaited with a deadline; errors name the node, the object and
//! the abort code's meaning. A protocol violation by the server (a toggle bit not alternated, a
//! size that does not add up) aborts the transfer towards the server too.

use std::time::Duration;

use crate::canopen::{BusConfig, Message, NodeId};
use crate::cob::SDO_RESPONSE;
use crate::sdo::{
    abort, download_request, download_segment_request, download_segmented_request, mux, parse_response, upload_request, upload_segment_request, AbortCode, MalformedResponse, SdoResponse,
    MAX_SEGMENTED_BYTES,
};
use crate::transport::{deadline_after, time_left, Transport, TransportError};

#[derive(Debug, thiserror::Error)]
pub enum SdoError {
    #[error("node {node}: SDO {what} of {index:#06x}:{subindex}: no answer within {timeout_ms} ms")]
    Timeout { node: u8, what: &'static str, index: u16, subindex: u8, timeout_ms: u64 },
    #[error("node {node}: SDO {what} of {index:#06x}:{subindex} aborted: {code:#010x} ({})", AbortCode::describe(*.code))]
    Aborted { node: u8, what: &'static str, index: u16, subindex: u8, code: u32 },
    #[error("node {node}: SDO {what} of {index:#06x}:{subindex}: {reason} (aborted: {code:#010x}, {})", AbortCode::describe(*.code))]
    Protocol { node: u8, what: &'static str, index: u16, subindex: u8, reason: String, code: u32 },
    #[error(transparent)]
    Malformed(#[from] MalformedResponse),
    #[error(transparent)]
    Transport(#[from] TransportError),
}

/// The client side over a transport, one answer awaited at a time with a deadline. Frames that
/// are not the awaited answer are counted in `ignored` (start-up only: no cyclic traffic runs
/// while the controller configures the drives). A transfer whose answer does not come is
/// started again from its initiate, `retries` times (a lost frame on a busy bus is not a dead
/// drive; every retry is counted in `retried`).
pub struct SdoClient<'a> {
    pub bus: &'a BusConfig,
    pub timeout: Duration,
    pub retries: u32,
    pub ignored: u64,
    pub retried: u64,
    /// The longest a server took to answer one request so far (request sent → answer read).
    pub slowest_answer: Duration,
}

/// Transfers tried again after a timeout, by default (python-canopen's client also retries once).
pub const DEFAULT_RETRIES: u32 = 1;

/// Which object a transfer is about (for errors and aborts).
#[derive(Clone, Copy)]
struct Target {
    node: NodeId,
    what: &'static str,
    index: u16,
    subindex: u8,
}

impl<'a> SdoClient<'a> {
    pub fn new(bus: &'a BusConfig, timeout: Duration) -> SdoClient<'a> {
        SdoClient { bus, timeout, retries: DEFAULT_RETRIES, ignored: 0, retried: 0, slowest_answer: Duration::ZERO }
    }

    /// Sends one request and waits for the node's answer to it: an initiate answer names the
    /// object (others are stale and ignored), a segment answer names none.
    fn exchange(&mut self, t: &mut dyn Transport, to: Target, request: [u8; 8]) -> Result<SdoResponse, SdoError> {
        // Initiate requests (download 1, upload 2) are answered naming the object.
        let initiate = matches!(request[0] >> 5, 1 | 2);
        t.send(&self.bus.encode(&Message::SdoRequest { node: to.node, payload: request }))?;
        let sent_ns = t.now_ns();
        let deadline = deadline_after(t, self.timeout);
        loop {
            let left = time_left(t, deadline);
            if left.is_zero() {
                return Err(SdoError::Timeout { node: to.node.get(), what: to.what, index: to.index, subindex: to.subindex, timeout_ms: self.timeout.as_millis() as u64 });
            }
            let Some(rx) = t.recv(left)? else { continue };
            if rx.frame.id != SDO_RESPONSE.cob_id(to.node) as u32 {
                self.ignored += 1;
                continue;
            }
            let Ok(Message::SdoResponse { payload, .. }) = self.bus.decode(&rx.frame) else {
                self.ignored += 1;
                continue;
            };
            let response = parse_response(to.node.get(), &payload)?;
            let names_object = matches!(response, SdoResponse::Uploaded { .. } | SdoResponse::UploadSegmented { .. } | SdoResponse::Downloaded { .. } | SdoResponse::Aborted { .. });
            if names_object && mux(&payload) != (to.index, to.subindex) {
                self.ignored += 1;
                continue;
            }
            if initiate && !names_object {
                self.ignored += 1;
                continue;
            }
            self.slowest_answer = self.slowest_answer.max(Duration::from_nanos(t.now_ns().saturating_sub(sent_ns)));
            if let SdoResponse::Aborted { code, .. } = response {
                return Err(SdoError::Aborted { node: to.node.get(), what: to.what, index: to.index, subindex: to.subindex, code });
            }
            return Ok(response);
        }
    }

    /// Tells the server the transfer is off, and says why.
    fn violation(&mut self, t: &mut dyn Transport, to: Target, reason: String, code: AbortCode) -> SdoError {
        let _ = t.send(&self.bus.encode(&Message::SdoRequest { node: to.node, payload: abort(to.index, to.subindex, code as u32) }));
        SdoError::Protocol { node: to.node.get(), what: to.what, index: to.index, subindex: to.subindex, reason, code: code as u32 }
    }

    /// Runs a whole transfer, again from its initiate after a timeout (the server is told the
    /// abandoned one is off first), up to `retries` times.
    fn with_retries<T>(&mut self, t: &mut dyn Transport, to: Target, mut once: impl FnMut(&mut Self, &mut dyn Transport) -> Result<T, SdoError>) -> Result<T, SdoError> {
        let mut attempt = 0;
        loop {
            match once(self, t) {
                Err(SdoError::Timeout { .. }) if attempt < self.retries => {
                    attempt += 1;
                    self.retried += 1;
                    let _ = t.send(&self.bus.encode(&Message::SdoRequest { node: to.node, payload: abort(to.index, to.subindex, AbortCode::Timeout as u32) }));
                }
                other => return other,
            }
        }
    }

    /// Reads an object of any length (expedited or segmented, as the server chooses).
    pub fn upload_bytes(&mut self, t: &mut dyn Transport, node: NodeId, index: u16, subindex: u8) -> Result<Vec<u8>, SdoError> {
        let to = Target { node, what: "upload", index, subindex };
        self.with_retries(t, to, |c, t| c.upload_once(t, to))
    }

    fn upload_once(&mut self, t: &mut dyn Transport, to: Target) -> Result<Vec<u8>, SdoError> {
        let Target { node, index, subindex, .. } = to;
        let size = match self.exchange(t, to, upload_request(index, subindex))? {
            SdoResponse::Uploaded { data, len, .. } => return Ok(data[..len].to_vec()),
            SdoResponse::UploadSegmented { size, .. } => size,
            _ => return Err(SdoError::Malformed(MalformedResponse { node: node.get(), index, subindex, command: 0x60 })),
        };
        if size.is_some_and(|s| s as usize > MAX_SEGMENTED_BYTES) {
            return Err(self.violation(t, to, format!("{} bytes indicated, at most {MAX_SEGMENTED_BYTES} accepted", size.unwrap_or(0)), AbortCode::OutOfMemory));
        }
        let mut data = Vec::with_capacity(size.unwrap_or(0) as usize);
        let mut toggle = false;
        loop {
            match self.exchange(t, to, upload_segment_request(toggle))? {
                SdoResponse::UploadSegment { toggle: got, data: bytes, len, last } => {
                    if got != toggle {
                        return Err(self.violation(t, to, format!("segment {} came with toggle bit {}", data.len() / 7, got as u8), AbortCode::ToggleNotAlternated));
                    }
                    data.extend_from_slice(&bytes[..len]);
                    if data.len() > size.map_or(MAX_SEGMENTED_BYTES, |s| s as usize) {
                        return Err(self.violation(t, to, format!("more than the {} bytes indicated", size.unwrap_or(MAX_SEGMENTED_BYTES as u32)), AbortCode::TooLong));
                    }
                    if last {
                        break;
                    }
                    toggle = !toggle;
                }
                _ => return Err(self.violation(t, to, "not an upload segment".into(), AbortCode::InvalidCommand)),
            }
        }
        if let Some(s) = size.filter(|s| *s as usize != data.len()) {
            return Err(SdoError::Protocol { node: node.get(), what: "upload", index, subindex, reason: format!("{} bytes came, {s} were indicated", data.len()), code: AbortCode::TooShort as u32 });
        }
        Ok(data)
    }

    /// Reads an object of up to 4 bytes, zero-extended.
    pub fn upload(&mut self, t: &mut dyn Transport, node: NodeId, index: u16, subindex: u8) -> Result<u32, SdoError> {
        let data = self.upload_bytes(t, node, index, subindex)?;
        if data.len() > 4 {
            return Err(SdoError::Protocol { node: node.get(), what: "upload", index, subindex, reason: format!("{} bytes where a number of at most 4 was expected", data.len()), code: AbortCode::LengthMismatch as u32 });
        }
        let mut b = [0u8; 4];
        b[..data.len()].copy_from_slice(&data);
        Ok(u32::from_le_bytes(b))
    }

    /// Reads a VISIBLE_STRING (a device name, a version), lossily as UTF-8.
    pub fn upload_string(&mut self, t: &mut dyn Transport, node: NodeId, index: u16, subindex: u8) -> Result<String, SdoError> {
        let data = self.upload_bytes(t, node, index, subindex)?;
        Ok(String::from_utf8_lossy(&data).trim_end_matches('\0').to_string())
    }

    /// Writes an object: expedited up to 4 bytes, segmented beyond (size indicated).
    pub fn download(&mut self, t: &mut dyn Transport, node: NodeId, index: u16, subindex: u8, data: &[u8]) -> Result<(), SdoError> {
        let to = Target { node, what: "download", index, subindex };
        self.with_retries(t, to, |c, t| c.download_once(t, to, data))
    }

    fn download_once(&mut self, t: &mut dyn Transport, to: Target, data: &[u8]) -> Result<(), SdoError> {
        let Target { node, index, subindex, .. } = to;
        if (1..=4).contains(&data.len()) {
            return match self.exchange(t, to, download_request(index, subindex, data))? {
                SdoResponse::Downloaded { .. } => Ok(()),
                _ => Err(SdoError::Malformed(MalformedResponse { node: node.get(), index, subindex, command: 0x43 })),
            };
        }
        if data.len() > MAX_SEGMENTED_BYTES {
            return Err(SdoError::Protocol { node: node.get(), what: "download", index, subindex, reason: format!("{} bytes, at most {MAX_SEGMENTED_BYTES}", data.len()), code: AbortCode::TooLong as u32 });
        }
        match self.exchange(t, to, download_segmented_request(index, subindex, data.len() as u32))? {
            SdoResponse::Downloaded { .. } => {}
            _ => return Err(SdoError::Malformed(MalformedResponse { node: node.get(), index, subindex, command: 0x43 })),
        }
        let chunks: Vec<&[u8]> = if data.is_empty() { vec![&[]] } else { data.chunks(7).collect() };
        for (k, chunk) in chunks.iter().enumerate() {
            let toggle = k % 2 == 1;
            match self.exchange(t, to, download_segment_request(toggle, chunk, k + 1 == chunks.len()))? {
                SdoResponse::DownloadSegmentDone { toggle: got } if got == toggle => {}
                SdoResponse::DownloadSegmentDone { toggle: got } => {
                    return Err(self.violation(t, to, format!("segment {k} acknowledged with toggle bit {}", got as u8), AbortCode::ToggleNotAlternated));
                }
                _ => return Err(self.violation(t, to, "not a download segment acknowledgement".into(), AbortCode::InvalidCommand)),
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sdo::{Access, DataType, Entry, ObjectDictionary, SdoServer};

    fn od() -> ObjectDictionary {
        let e = |index, subindex, data_type, access, value| Entry::number(index, subindex, "test", data_type, access, value, None);
        ObjectDictionary::new(vec![
            e(0x6041, 0, DataType::U16, Access::ReadOnly, 0),
            e(0x6076, 0, DataType::U32, Access::ReadWrite, 10_000),
            Entry::string(0x1008, 0, "Manufacturer device name", Access::Const, "hexapod leg drive, emulated"),
            Entry::string(0x2000, 0, "Notes", Access::ReadWrite, ""),
        ])
    }

    /// A server thread on one end of a memory bus: each SDO request goes to `answer` with the
    /// thread's state, its reply (if any) back as that node's response; the thread ends, returning
    /// its state, once the bus has been quiet for `quiet`. Returns the client's end.
    fn spawn_server<S: Send + 'static>(quiet: Duration, mut state: S, mut answer: impl FnMut(&mut S, NodeId, [u8; 8]) -> Option<[u8; 8]> + Send + 'static) -> (crate::transport::MemoryTransport, std::thread::JoinHandle<S>) {
        let bus = BusConfig::default_six();
        let mut ends = crate::transport::memory_bus(2);
        let mut server_end = ends.pop().unwrap();
        let client_end = ends.pop().unwrap();
        let server = std::thread::spawn(move || {
            while let Some(rx) = server_end.recv(quiet).unwrap() {
                let Ok(Message::SdoRequest { node, payload }) = bus.decode(&rx.frame) else { continue };
                if let Some(reply) = answer(&mut state, node, payload) {
                    server_end.send(&bus.encode(&Message::SdoResponse { node, payload: reply })).unwrap();
                }
            }
            state
        });
        (client_end, server)
    }

    #[test]
    fn client_talks_to_a_server_over_a_bus_expedited_and_segmented_and_times_out_on_a_silent_node() {
        let bus = BusConfig::default_six();
        // Node 2 is served; the others are silent.
        let (mut client_end, server) = spawn_server(Duration::from_secs(1), (od(), SdoServer::new()), |(d, sdo), node, payload| if node.get() == 2 { sdo.serve(d, &payload) } else { None });
        let mut client = SdoClient::new(&bus, Duration::from_millis(500));
        let n2 = NodeId::new(2).unwrap();
        assert_eq!(client.upload(&mut client_end, n2, 0x6076, 0).unwrap(), 10_000);
        let e = client.download(&mut client_end, n2, 0x6041, 0, &[0, 0]).unwrap_err().to_string();
        assert!(e.contains("node 2") && e.contains("0x06010002") && e.contains("read-only"), "{e}");
        // Segmented both ways: a 27-byte name up, a 40-byte note down and back up.
        assert_eq!(client.upload_string(&mut client_end, n2, 0x1008, 0).unwrap(), "hexapod leg drive, emulated");
        let note = "configured by the hexapod HIL controller";
        client.download(&mut client_end, n2, 0x2000, 0, note.as_bytes()).unwrap();
        assert_eq!(client.upload_string(&mut client_end, n2, 0x2000, 0).unwrap(), note);
        let e = client.upload(&mut client_end, n2, 0x1008, 0).unwrap_err().to_string();
        assert!(e.contains("27 bytes where a number"), "{e}");
        let e = client.download(&mut client_end, n2, 0x1008, 0, note.as_bytes()).unwrap_err().to_string();
        assert!(e.contains("0x1008") && e.contains("read-only"), "{e}");
        let e = client.upload(&mut client_end, NodeId::new(5).unwrap(), 0x1000, 0).unwrap_err().to_string();
        assert!(e.contains("node 5") && e.contains("no answer within 500 ms"), "{e}");
        server.join().unwrap();
    }

    /// A server that answers a segmented upload with the toggle bit stuck: the client names the
    /// violation and aborts the transfer towards the server (0x05030000).
    #[test]
    fn a_toggle_bit_not_alternated_is_named_and_aborted() {
        use crate::sdo::{upload_segment_response, upload_segmented_response};
        let bus = BusConfig::default_six();
        let (mut client_end, server) = spawn_server(Duration::from_millis(500), Vec::new(), |seen: &mut Vec<[u8; 8]>, _, payload| {
            seen.push(payload);
            match payload[0] >> 5 {
                2 => Some(upload_segmented_response(0x1008, 0, 20)),
                3 => Some(upload_segment_response(false, b"abcdefg", false)),
                _ => None,
            }
        });
        let mut client = SdoClient::new(&bus, Duration::from_millis(300));
        let e = client.upload_bytes(&mut client_end, NodeId::new(3).unwrap(), 0x1008, 0).unwrap_err().to_string();
        assert!(e.contains("node 3") && e.contains("toggle bit 0") && e.contains("0x05030000"), "{e}");
        let seen = server.join().unwrap();
        let last = seen.last().unwrap();
        assert_eq!((last[0], u32::from_le_bytes([last[4], last[5], last[6], last[7]])), (0x80, 0x0503_0000), "the client aborted towards the server");
    }

    /// A lost answer costs a retry from the initiate, not the start-up: the server sees the
    /// client's abort of the abandoned transfer, then the transfer again.
    #[test]
    fn a_lost_answer_is_retried_from_the_initiate() {
        let bus = BusConfig::default_six();
        // The third answer (a segment of the name) is lost on the bus.
        let (mut client_end, server) = spawn_server(Duration::from_millis(800), (od(), SdoServer::new(), 0), |(d, sdo, answered), _, payload| {
            let reply = sdo.serve(d, &payload)?;
            *answered += 1;
            (*answered != 3).then_some(reply)
        });
        let mut client = SdoClient::new(&bus, Duration::from_millis(200));
        let n2 = NodeId::new(2).unwrap();
        assert_eq!(client.upload_string(&mut client_end, n2, 0x1008, 0).unwrap(), "hexapod leg drive, emulated");
        assert_eq!(client.retried, 1);
        client.retries = 0;
        server.join().unwrap();
        let e = client.upload(&mut client_end, n2, 0x6076, 0).unwrap_err().to_string();
        assert!(e.contains("no answer within 200 ms"), "{e}");
    }
}
