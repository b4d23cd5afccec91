//! One SDO transfer with one server as a state machine that never blocks: expedited and
//! segmented upload and download (CiA 301), fed the server's answers as they arrive and told the
//! bus clock's time, so that one caller can run a transfer with every node at once (CiA 301
//! serialises SDO per server, not per bus). The blocking `SdoClient` runs the same machine one
//! transfer at a time.
//!
//! A transfer whose answer does not come by its deadline is started again from its initiate,
//! `retries` times, after telling the server the abandoned one is off; a protocol violation by
//! the server (a toggle bit not alternated, a size that does not add up) is aborted towards the
//! server too. Requests to send wait in `take_requests`.

use std::time::Duration;

use crate::canopen::NodeId;
use crate::sdo::{
    abort, download_request, download_segment_request, download_segmented_request, mux, parse_response, upload_request, upload_segment_request, AbortCode, MalformedResponse, SdoResponse,
    MAX_SEGMENTED_BYTES,
};
use crate::transport::TransportError;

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

impl SdoError {
    /// The server answered that it has no such object or sub-index.
    pub fn is_absent(&self) -> bool {
        matches!(self, SdoError::Aborted { code, .. } if *code == AbortCode::NoObject as u32 || *code == AbortCode::NoSubindex as u32)
    }

    /// The server aborted with this code.
    pub fn is_abort(&self, wanted: AbortCode) -> bool {
        matches!(self, SdoError::Aborted { code, .. } if *code == wanted as u32)
    }
}

/// Which way the data goes.
#[derive(Debug, Clone)]
enum Direction {
    Upload,
    Download(Vec<u8>),
}

/// Where the transfer is.
#[derive(Debug)]
enum Stage {
    /// The initiate request is out.
    Initiate,
    /// Segmented upload: what came so far, the toggle bit of the request out.
    UploadSegments { size: Option<u32>, data: Vec<u8>, toggle: bool },
    /// Segmented download: the segment `k` is out.
    DownloadSegments { k: usize },
    Done,
}

/// One transfer with one node.
#[derive(Debug)]
pub struct SdoExchange {
    node: NodeId,
    index: u16,
    subindex: u8,
    direction: Direction,
    stage: Stage,
    timeout: Duration,
    retries_left: u32,
    sent_ns: u64,
    deadline_ns: u64,
    requests: Vec<[u8; 8]>,
    outcome: Option<Result<Vec<u8>, SdoError>>,
    /// Answers that were not this transfer's (another object's, a stale one).
    pub ignored: u64,
    /// Times the transfer was started again after a lost answer.
    pub retried: u64,
    /// The longest the server took to answer one request (request queued → answer fed).
    pub slowest_answer: Duration,
}

impl SdoExchange {
    /// Reads an object of any length (expedited or segmented, as the server chooses). The
    /// initiate request waits in `take_requests`; its deadline runs from `now_ns`.
    pub fn upload(node: NodeId, index: u16, subindex: u8, timeout: Duration, retries: u32, now_ns: u64) -> SdoExchange {
        SdoExchange::new(node, index, subindex, Direction::Upload, timeout, retries, now_ns)
    }

    /// Writes an object: expedited up to 4 bytes, segmented beyond (size indicated).
    pub fn download(node: NodeId, index: u16, subindex: u8, data: Vec<u8>, timeout: Duration, retries: u32, now_ns: u64) -> SdoExchange {
        let too_long = data.len() > MAX_SEGMENTED_BYTES;
        let len = data.len();
        let mut x = SdoExchange::new(node, index, subindex, Direction::Download(data), timeout, retries, now_ns);
        if too_long {
            x.requests.clear();
            x.finish(Err(x.protocol(format!("{len} bytes, at most {MAX_SEGMENTED_BYTES}"), AbortCode::TooLong)));
        }
        x
    }

    fn new(node: NodeId, index: u16, subindex: u8, direction: Direction, timeout: Duration, retries: u32, now_ns: u64) -> SdoExchange {
        let mut x = SdoExchange {
            node,
            index,
            subindex,
            direction,
            stage: Stage::Initiate,
            timeout,
            retries_left: retries,
            sent_ns: now_ns,
            deadline_ns: now_ns,
            requests: Vec::new(),
            outcome: None,
            ignored: 0,
            retried: 0,
            slowest_answer: Duration::ZERO,
        };
        x.initiate(now_ns);
        x
    }

    pub fn node(&self) -> NodeId {
        self.node
    }

    /// The object, as (index, sub-index).
    pub fn object(&self) -> (u16, u8) {
        (self.index, self.subindex)
    }

    fn what(&self) -> &'static str {
        match self.direction {
            Direction::Upload => "upload",
            Direction::Download(_) => "download",
        }
    }

    /// When the request out must have its answer (bus clock, ns).
    pub fn deadline_ns(&self) -> u64 {
        self.deadline_ns
    }

    pub fn is_done(&self) -> bool {
        matches!(self.stage, Stage::Done)
    }

    /// The requests to send to the server now, in order.
    pub fn take_requests(&mut self) -> Vec<[u8; 8]> {
        std::mem::take(&mut self.requests)
    }

    /// The transfer's end once it came: the object's bytes (empty for a download), or why not.
    pub fn take_outcome(&mut self) -> Option<Result<Vec<u8>, SdoError>> {
        self.outcome.take()
    }

    fn request(&mut self, request: [u8; 8], now_ns: u64) {
        self.requests.push(request);
        self.sent_ns = now_ns;
        self.deadline_ns = now_ns.saturating_add(self.timeout.as_nanos().min(u64::MAX as u128) as u64);
    }

    fn initiate(&mut self, now_ns: u64) {
        self.stage = Stage::Initiate;
        let request = match &self.direction {
            Direction::Upload => upload_request(self.index, self.subindex),
            Direction::Download(data) if (1..=4).contains(&data.len()) => download_request(self.index, self.subindex, data),
            Direction::Download(data) => download_segmented_request(self.index, self.subindex, data.len() as u32),
        };
        self.request(request, now_ns);
    }

    fn finish(&mut self, outcome: Result<Vec<u8>, SdoError>) {
        self.stage = Stage::Done;
        self.outcome = Some(outcome);
    }

    fn protocol(&self, reason: String, code: AbortCode) -> SdoError {
        SdoError::Protocol { node: self.node.get(), what: self.what(), index: self.index, subindex: self.subindex, reason, code: code as u32 }
    }

    /// Tells the server the transfer is off, and ends it saying why.
    fn violation(&mut self, reason: String, code: AbortCode) {
        self.requests.push(abort(self.index, self.subindex, code as u32));
        let e = self.protocol(reason, code);
        self.finish(Err(e));
    }

    fn malformed(&mut self, command: u8) {
        self.finish(Err(SdoError::Malformed(MalformedResponse { node: self.node.get(), index: self.index, subindex: self.subindex, command })));
    }

    /// The bus clock reads `now_ns`: past the deadline the transfer starts again from its
    /// initiate (the server told first), or ends with a timeout when no retry is left.
    pub fn on_clock(&mut self, now_ns: u64) {
        if self.is_done() || now_ns < self.deadline_ns {
            return;
        }
        if self.retries_left > 0 {
            self.retries_left -= 1;
            self.retried += 1;
            self.requests.push(abort(self.index, self.subindex, AbortCode::Timeout as u32));
            self.initiate(now_ns);
            return;
        }
        let e = SdoError::Timeout { node: self.node.get(), what: self.what(), index: self.index, subindex: self.subindex, timeout_ms: self.timeout.as_millis() as u64 };
        self.finish(Err(e));
    }

    /// An SDO response from this exchange's node. An initiate answer names the object (others
    /// are stale and ignored), a segment answer names none. Once segments flow, an answer that
    /// names this object is stale too unless it aborts: the second answer to a retried initiate
    /// request (a server that answered after the timeout answers both).
    pub fn on_response(&mut self, payload: &[u8; 8], now_ns: u64) {
        if self.is_done() {
            self.ignored += 1;
            return;
        }
        let response = match parse_response(self.node.get(), payload) {
            Ok(r) => r,
            Err(e) => return self.finish(Err(e.into())),
        };
        let names_object = matches!(response, SdoResponse::Uploaded { .. } | SdoResponse::UploadSegmented { .. } | SdoResponse::Downloaded { .. } | SdoResponse::Aborted { .. });
        let initiating = matches!(self.stage, Stage::Initiate);
        let stale_initiate_answer = !initiating && names_object && !matches!(response, SdoResponse::Aborted { .. });
        if (names_object && mux(payload) != (self.index, self.subindex)) || (initiating && !names_object) || stale_initiate_answer {
            self.ignored += 1;
            return;
        }
        self.slowest_answer = self.slowest_answer.max(Duration::from_nanos(now_ns.saturating_sub(self.sent_ns)));
        if let SdoResponse::Aborted { code, .. } = response {
            let e = SdoError::Aborted { node: self.node.get(), what: self.what(), index: self.index, subindex: self.subindex, code };
            return self.finish(Err(e));
        }
        match std::mem::replace(&mut self.stage, Stage::Done) {
            Stage::Initiate => self.on_initiate_answer(response, now_ns),
            Stage::UploadSegments { size, data, toggle } => self.on_upload_segment(response, size, data, toggle, now_ns),
            Stage::DownloadSegments { k } => self.on_download_segment_done(response, k, now_ns),
            Stage::Done => {}
        }
    }

    fn on_initiate_answer(&mut self, response: SdoResponse, now_ns: u64) {
        match (&self.direction, response) {
            (Direction::Upload, SdoResponse::Uploaded { data, len, .. }) => self.finish(Ok(data[..len.min(4)].to_vec())),
            (Direction::Upload, SdoResponse::UploadSegmented { size, .. }) => {
                if let Some(s) = size.filter(|s| *s as usize > MAX_SEGMENTED_BYTES) {
                    return self.violation(format!("{s} bytes indicated, at most {MAX_SEGMENTED_BYTES} accepted"), AbortCode::OutOfMemory);
                }
                self.stage = Stage::UploadSegments { size, data: Vec::with_capacity(size.unwrap_or(0) as usize), toggle: false };
                self.request(upload_segment_request(false), now_ns);
            }
            (Direction::Upload, _) => self.malformed(0x60),
            (Direction::Download(data), SdoResponse::Downloaded { .. }) if (1..=4).contains(&data.len()) => self.finish(Ok(Vec::new())),
            (Direction::Download(_), SdoResponse::Downloaded { .. }) => self.send_segment(0, now_ns),
            (Direction::Download(_), _) => self.malformed(0x43),
        }
    }

    fn on_upload_segment(&mut self, response: SdoResponse, size: Option<u32>, mut data: Vec<u8>, toggle: bool, now_ns: u64) {
        let SdoResponse::UploadSegment { toggle: got, data: bytes, len, last } = response else {
            return self.violation("not an upload segment".into(), AbortCode::InvalidCommand);
        };
        if got != toggle {
            return self.violation(format!("segment {} came with toggle bit {}", data.len() / 7, got as u8), AbortCode::ToggleNotAlternated);
        }
        data.extend_from_slice(&bytes[..len.min(7)]);
        let limit = size.map_or(MAX_SEGMENTED_BYTES, |s| s as usize);
        if data.len() > limit {
            return self.violation(format!("more than the {limit} bytes indicated"), AbortCode::TooLong);
        }
        if !last {
            self.stage = Stage::UploadSegments { size, data, toggle: !toggle };
            return self.request(upload_segment_request(!toggle), now_ns);
        }
        match size.filter(|s| *s as usize != data.len()) {
            Some(s) => {
                let e = self.protocol(format!("{} bytes came, {s} were indicated", data.len()), AbortCode::TooShort);
                self.finish(Err(e));
            }
            None => self.finish(Ok(data)),
        }
    }

    /// Segment `k` of the download (an empty download is one empty segment).
    fn send_segment(&mut self, k: usize, now_ns: u64) {
        let Direction::Download(data) = &self.direction else { return };
        let segments = data.len().div_ceil(7).max(1);
        let chunk = data.get(k * 7..((k + 1) * 7).min(data.len())).unwrap_or(&[]);
        let request = download_segment_request(k % 2 == 1, chunk, k + 1 == segments);
        self.stage = Stage::DownloadSegments { k };
        self.request(request, now_ns);
    }

    fn on_download_segment_done(&mut self, response: SdoResponse, k: usize, now_ns: u64) {
        let SdoResponse::DownloadSegmentDone { toggle: got } = response else {
            return self.violation("not a download segment acknowledgement".into(), AbortCode::InvalidCommand);
        };
        if got != (k % 2 == 1) {
            return self.violation(format!("segment {k} acknowledged with toggle bit {}", got as u8), AbortCode::ToggleNotAlternated);
        }
        let segments = match &self.direction {
            Direction::Download(data) => data.len().div_ceil(7).max(1),
            Direction::Upload => 0,
        };
        if k + 1 >= segments {
            self.finish(Ok(Vec::new()));
        } else {
            self.send_segment(k + 1, now_ns);
        }
    }
}

/// An uploaded object of up to 4 bytes as a number, zero-extended.
pub fn number(node: NodeId, index: u16, subindex: u8, data: &[u8]) -> Result<u32, SdoError> {
    if data.len() > 4 {
        return Err(SdoError::Protocol { node: node.get(), what: "upload", index, subindex, reason: format!("{} bytes where a number of at most 4 was expected", data.len()), code: AbortCode::LengthMismatch as u32 });
    }
    let mut b = [0u8; 4];
    b[..data.len()].copy_from_slice(data);
    Ok(u32::from_le_bytes(b))
}

/// An uploaded VISIBLE_STRING (a device name, a version), lossily as UTF-8.
pub fn text(data: &[u8]) -> String {
    String::from_utf8_lossy(data).trim_end_matches('\0').to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    const NODE: u8 = 2;

    /// A drive that answered a segmented upload's initiate after the timeout answers the retried
    /// request as well: that second initiate answer, coming while segments flow, is ignored, and
    /// the transfer ends with the object's bytes.
    #[test]
    fn a_retried_initiates_second_answer_during_the_segments_is_ignored() {
        let node = NodeId::new(NODE).unwrap();
        let timeout = Duration::from_millis(10);
        let mut x = SdoExchange::upload(node, 0x1008, 0, timeout, 1, 0);
        assert_eq!(x.take_requests().len(), 1);
        // No answer within the timeout: the request goes again.
        x.on_clock(11_000_000);
        assert_eq!(x.take_requests().last().map(|r| r[0]), Some(0x40), "the retry: an initiate upload request");
        // The answers to both initiate requests: segmented, 5 bytes.
        let initiate_answer = [0x41, 0x08, 0x10, 0x00, 5, 0, 0, 0];
        x.on_response(&initiate_answer, 12_000_000);
        assert_eq!(x.take_requests().len(), 1, "the first segment request");
        x.on_response(&initiate_answer, 12_100_000);
        assert_eq!(x.ignored, 1, "the second initiate answer is stale");
        assert!(x.take_outcome().is_none(), "the transfer goes on");
        // The segment: toggle 0, 2 bytes unused, the last one.
        x.on_response(&[0x05, b'h', b'e', b'l', b'l', b'o', 0, 0], 12_200_000);
        assert_eq!(x.take_outcome().expect("the transfer ended").expect("with the bytes"), b"hello".to_vec());
    }

    /// An abort during the segments is the server's answer, not a stale one.
    #[test]
    fn an_abort_during_the_segments_ends_the_transfer() {
        let node = NodeId::new(NODE).unwrap();
        let mut x = SdoExchange::upload(node, 0x1008, 0, Duration::from_millis(10), 1, 0);
        x.take_requests();
        x.on_response(&[0x41, 0x08, 0x10, 0x00, 20, 0, 0, 0], 1_000_000);
        x.on_response(&[0x80, 0x08, 0x10, 0x00, 0x00, 0x00, 0x04, 0x08], 2_000_000);
        assert!(matches!(x.take_outcome(), Some(Err(SdoError::Aborted { index: 0x1008, .. }))));
    }
}
