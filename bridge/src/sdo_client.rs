//! The SDO client the controller uses at start-up: expedited upload and download over a
//! transport, with a deadline; errors name the node, the object and the abort code's meaning.

use std::time::Duration;

use crate::canopen::{BusConfig, Message, NodeId};
use crate::cob::SDO_RESPONSE;
use crate::sdo::{download_request, mux, parse_response, upload_request, AbortCode, MalformedResponse, SdoResponse};
use crate::transport::{deadline_after, time_left, Transport, TransportError};

#[derive(Debug, thiserror::Error)]
pub enum SdoError {
    #[error("node {node}: SDO {what} of {index:#06x}:{subindex}: no answer within {timeout_ms} ms")]
    Timeout { node: u8, what: &'static str, index: u16, subindex: u8, timeout_ms: u64 },
    #[error("node {node}: SDO {what} of {index:#06x}:{subindex} aborted: {code:#010x} ({})", AbortCode::describe(*.code))]
    Aborted { node: u8, what: &'static str, index: u16, subindex: u8, code: u32 },
    #[error(transparent)]
    Malformed(#[from] MalformedResponse),
    #[error(transparent)]
    Transport(#[from] TransportError),
}

/// The client side: expedited upload and download over a transport, with a deadline.
/// Frames that are not the awaited answer are counted in `ignored` (start-up only: no cyclic
/// traffic runs while the controller configures the drives).
pub struct SdoClient<'a> {
    pub bus: &'a BusConfig,
    pub timeout: Duration,
    pub ignored: u64,
}

impl<'a> SdoClient<'a> {
    pub fn new(bus: &'a BusConfig, timeout: Duration) -> SdoClient<'a> {
        SdoClient { bus, timeout, ignored: 0 }
    }

    fn transfer(&mut self, t: &mut dyn Transport, node: NodeId, what: &'static str, request: [u8; 8]) -> Result<SdoResponse, SdoError> {
        let (index, subindex) = mux(&request);
        t.send(&self.bus.encode(&Message::SdoRequest { node, payload: request }))?;
        let deadline = deadline_after(t, self.timeout);
        loop {
            let left = time_left(t, deadline);
            if left.is_zero() {
                return Err(SdoError::Timeout { node: node.get(), what, index, subindex, timeout_ms: self.timeout.as_millis() as u64 });
            }
            let Some(rx) = t.recv(left)? else { continue };
            if rx.frame.id != SDO_RESPONSE.cob_id(node) as u32 {
                self.ignored += 1;
                continue;
            }
            let Ok(Message::SdoResponse { payload, .. }) = self.bus.decode(&rx.frame) else {
                self.ignored += 1;
                continue;
            };
            let response = parse_response(node.get(), &payload)?;
            let (ri, rs) = match response {
                SdoResponse::Uploaded { index, subindex, .. } | SdoResponse::Downloaded { index, subindex } | SdoResponse::Aborted { index, subindex, .. } => (index, subindex),
            };
            if (ri, rs) != (index, subindex) {
                self.ignored += 1;
                continue;
            }
            if let SdoResponse::Aborted { code, .. } = response {
                return Err(SdoError::Aborted { node: node.get(), what, index, subindex, code });
            }
            return Ok(response);
        }
    }

    /// Reads an object of up to 4 bytes, zero-extended.
    pub fn upload(&mut self, t: &mut dyn Transport, node: NodeId, index: u16, subindex: u8) -> Result<u32, SdoError> {
        match self.transfer(t, node, "upload", upload_request(index, subindex))? {
            SdoResponse::Uploaded { data, len, .. } => {
                let mut b = [0u8; 4];
                b[..len].copy_from_slice(&data[..len]);
                Ok(u32::from_le_bytes(b))
            }
            // A download acknowledgement to an upload request.
            _ => Err(SdoError::Malformed(MalformedResponse { node: node.get(), index, subindex, command: 0x60 })),
        }
    }

    pub fn download(&mut self, t: &mut dyn Transport, node: NodeId, index: u16, subindex: u8, data: &[u8]) -> Result<(), SdoError> {
        match self.transfer(t, node, "download", download_request(index, subindex, data))? {
            SdoResponse::Downloaded { .. } => Ok(()),
            _ => Err(SdoError::Malformed(MalformedResponse { node: node.get(), index, subindex, command: 0x43 })),
        }
    }
}


#[cfg(test)]
mod tests {
    use super::*;
    use crate::sdo::{Access, DataType, Entry, ObjectDictionary};

    fn od() -> ObjectDictionary {
        let e = |index, subindex, data_type, access, value| Entry { index, subindex, name: "test", data_type, access, value, allowed: None };
        ObjectDictionary::new(vec![e(0x6041, 0, DataType::U16, Access::ReadOnly, 0), e(0x6076, 0, DataType::U32, Access::ReadWrite, 10_000)])
    }

    #[test]
    fn client_talks_to_a_server_over_a_bus_and_times_out_on_a_silent_node() {
        use crate::transport::memory_bus;
        let bus = BusConfig::default_six();
        let mut ends = memory_bus(2);
        let mut server_end = ends.pop().unwrap();
        let mut client_end = ends.pop().unwrap();
        let server_bus = bus.clone();
        let server = std::thread::spawn(move || {
            let mut d = od();
            // Serve requests for node 2 until two have been answered.
            let mut served = 0;
            while served < 2 {
                if let Some(rx) = server_end.recv(Duration::from_secs(5)).unwrap() {
                    if let Ok(Message::SdoRequest { node, payload }) = server_bus.decode(&rx.frame) {
                        if node.get() == 2 {
                            server_end.send(&server_bus.encode(&Message::SdoResponse { node, payload: d.serve(&payload) })).unwrap();
                            served += 1;
                        }
                    }
                }
            }
        });
        let mut client = SdoClient::new(&bus, Duration::from_millis(500));
        let n2 = NodeId::new(2).unwrap();
        assert_eq!(client.upload(&mut client_end, n2, 0x6076, 0).unwrap(), 10_000);
        let e = client.download(&mut client_end, n2, 0x6041, 0, &[0, 0]).unwrap_err().to_string();
        assert!(e.contains("node 2") && e.contains("0x06010002") && e.contains("read-only"), "{e}");
        server.join().unwrap();
        let e = client.upload(&mut client_end, NodeId::new(5).unwrap(), 0x1000, 0).unwrap_err().to_string();
        assert!(e.contains("node 5") && e.contains("no answer within 500 ms"), "{e}");
    }
}
