//! The blocking SDO client (`hil-bridge sdo`, commissioning, the tests): one transfer at a time
//! over a transport, each answer awaited with a deadline on the bus clock; errors name the node,
//! the object and the abort code's meaning. Each transfer is an `SdoExchange`, the same machine
//! the boot runs with every drive at once.

use std::time::Duration;

use crate::canopen::{BusConfig, Message, NodeId};
use crate::cob::SDO_RESPONSE;
pub use crate::sdo_exchange::SdoError;
use crate::sdo_exchange::{number, text, SdoExchange};
use crate::transport::{time_left, Transport};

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

impl<'a> SdoClient<'a> {
    pub fn new(bus: &'a BusConfig, timeout: Duration) -> SdoClient<'a> {
        SdoClient { bus, timeout, retries: DEFAULT_RETRIES, ignored: 0, retried: 0, slowest_answer: Duration::ZERO }
    }

    /// Runs one exchange to its end: sends what it asks, feeds it this node's SDO answers,
    /// tells it the time when nothing comes.
    fn run(&mut self, t: &mut dyn Transport, mut x: SdoExchange) -> Result<Vec<u8>, SdoError> {
        let node = x.node();
        let outcome = loop {
            for request in x.take_requests() {
                let sent = t.send(&self.bus.encode(&Message::SdoRequest { node, payload: request }));
                // An abort told to the server after the end is best effort.
                if !x.is_done() {
                    sent?;
                }
            }
            if let Some(outcome) = x.take_outcome() {
                break outcome;
            }
            let left = time_left(t, x.deadline_ns());
            if left.is_zero() {
                x.on_clock(t.now_ns());
                continue;
            }
            let Some(rx) = t.recv(left)? else { continue };
            match self.bus.decode(&rx.frame) {
                Ok(Message::SdoResponse { payload, .. }) if rx.frame.id == SDO_RESPONSE.cob_id(node) as u32 => x.on_response(&payload, t.now_ns()),
                _ => self.ignored += 1,
            }
        };
        self.ignored += x.ignored;
        self.retried += x.retried;
        self.slowest_answer = self.slowest_answer.max(x.slowest_answer);
        outcome
    }

    /// Reads an object of any length (expedited or segmented, as the server chooses).
    pub fn upload_bytes(&mut self, t: &mut dyn Transport, node: NodeId, index: u16, subindex: u8) -> Result<Vec<u8>, SdoError> {
        let x = SdoExchange::upload(node, index, subindex, self.timeout, self.retries, t.now_ns());
        self.run(t, x)
    }

    /// Reads an object of up to 4 bytes, zero-extended.
    pub fn upload(&mut self, t: &mut dyn Transport, node: NodeId, index: u16, subindex: u8) -> Result<u32, SdoError> {
        let data = self.upload_bytes(t, node, index, subindex)?;
        number(node, index, subindex, &data)
    }

    /// Reads a VISIBLE_STRING (a device name, a version), lossily as UTF-8.
    pub fn upload_string(&mut self, t: &mut dyn Transport, node: NodeId, index: u16, subindex: u8) -> Result<String, SdoError> {
        Ok(text(&self.upload_bytes(t, node, index, subindex)?))
    }

    /// Writes an object: expedited up to 4 bytes, segmented beyond (size indicated).
    pub fn download(&mut self, t: &mut dyn Transport, node: NodeId, index: u16, subindex: u8, data: &[u8]) -> Result<(), SdoError> {
        let x = SdoExchange::download(node, index, subindex, data.to_vec(), self.timeout, self.retries, t.now_ns());
        self.run(t, x).map(|_| ())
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
