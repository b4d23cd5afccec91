//! A drive's side of the bus during its boot: at most one SDO exchange outstanding (CiA 301
//! serialises SDO per server), the frames waiting to be sent, one timed wait. It hands back an
//! exchange's end tagged with why it was asked (`P`), and knows nothing of the boot's steps.

use std::time::Duration;

use bridge::canopen::{Message, NodeId};
use bridge::sdo_client::{SdoError, DEFAULT_RETRIES};
use bridge::sdo_exchange::SdoExchange;

use super::plan::Request;

/// What the clock brought.
pub enum Clocked<P> {
    Nothing,
    /// The exchange ended (a timeout after its retry, or an end that came with its start).
    Ended(P, Result<Vec<u8>, SdoError>),
    /// The wait is over.
    Woke,
}

pub struct Link<P> {
    node: NodeId,
    sdo_timeout: Duration,
    outstanding: Option<(SdoExchange, P)>,
    /// When the wait (a poll, a guard probe) ends (bus clock, ns).
    wake_ns: Option<u64>,
    outbox: Vec<Message>,
    /// The longest the drive took to answer one request (ms).
    pub slowest_answer_ms: f64,
}

impl<P: Copy> Link<P> {
    pub fn new(node: NodeId, sdo_timeout: Duration) -> Link<P> {
        Link { node, sdo_timeout, outstanding: None, wake_ns: None, outbox: Vec::new(), slowest_answer_ms: 0.0 }
    }

    /// Starts an exchange (its requests go to the outbox); an end that comes with the start
    /// (a download too long to send) is handed back by the next `on_clock`.
    pub fn ask(&mut self, request: Request, purpose: P, now_ns: u64) {
        let x = match request {
            Request::Upload { index, subindex } => SdoExchange::upload(self.node, index, subindex, self.sdo_timeout, DEFAULT_RETRIES, now_ns),
            Request::Download { index, subindex, value } => SdoExchange::download(self.node, index, subindex, value, self.sdo_timeout, DEFAULT_RETRIES, now_ns),
        };
        self.outstanding = Some((x, purpose));
        self.wake_ns = None;
        let _ = self.collect();
    }

    /// An exchange is outstanding (its answer may still come).
    pub fn is_exchanging(&self) -> bool {
        self.outstanding.is_some()
    }

    pub fn send(&mut self, m: Message) {
        self.outbox.push(m);
    }

    pub fn wait_until(&mut self, wake_ns: u64) {
        self.wake_ns = Some(wake_ns);
    }

    /// Nothing more is awaited (the drive failed, or was heard).
    pub fn cancel(&mut self) {
        self.outstanding = None;
        self.wake_ns = None;
    }

    pub fn take_frames(&mut self) -> Vec<Message> {
        std::mem::take(&mut self.outbox)
    }

    /// When the link next needs the clock: its exchange's deadline (now, for one that already
    /// ended), or the end of its wait.
    pub fn next_due_ns(&self) -> Option<u64> {
        match &self.outstanding {
            Some((x, _)) if x.is_done() => Some(0),
            Some((x, _)) => Some(x.deadline_ns()),
            None => self.wake_ns,
        }
    }

    /// An SDO response from the node: the exchange's end, once it came.
    pub fn on_sdo_response(&mut self, payload: &[u8; 8], now_ns: u64) -> Option<(P, Result<Vec<u8>, SdoError>)> {
        self.outstanding.as_mut()?.0.on_response(payload, now_ns);
        self.collect()
    }

    pub fn on_clock(&mut self, now_ns: u64) -> Clocked<P> {
        if let Some((x, _)) = self.outstanding.as_mut() {
            x.on_clock(now_ns);
            return match self.collect() {
                Some((purpose, r)) => Clocked::Ended(purpose, r),
                None => Clocked::Nothing,
            };
        }
        match self.wake_ns {
            Some(w) if now_ns >= w => {
                self.wake_ns = None;
                Clocked::Woke
            }
            _ => Clocked::Nothing,
        }
    }

    /// Moves the exchange's requests to the outbox and, once it ended, hands its outcome back.
    fn collect(&mut self) -> Option<(P, Result<Vec<u8>, SdoError>)> {
        let (x, purpose) = self.outstanding.as_mut()?;
        let node = x.node();
        self.outbox.extend(x.take_requests().into_iter().map(|payload| Message::SdoRequest { node, payload }));
        let outcome = x.take_outcome()?;
        self.slowest_answer_ms = self.slowest_answer_ms.max(x.slowest_answer.as_secs_f64() * 1e3);
        let purpose = *purpose;
        self.outstanding = None;
        Some((purpose, outcome))
    }
}
