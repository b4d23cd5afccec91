//! The LSS master (CiA 305) over a transport: each request sent on 0x7E5, each answer awaited on
//! 0x7E4 with a deadline; fastscan finds one unconfigured slave's address per scan by the
//! presence or absence of answers.

use std::time::Duration;

use crate::frame::Frame;
use crate::lss::{self, Address, Part, Request, Response};
use crate::transport::{deadline_after, time_left, Transport, TransportError};

#[derive(Debug, thiserror::Error)]
pub enum LssMasterError {
    #[error("LSS {what}: no answer within {timeout_ms} ms")]
    NoAnswer { what: &'static str, timeout_ms: u64 },
    #[error("LSS {what}: the slave answered error {error} (spec {spec}){}", if *.error == 1 { ": out of range or not supported" } else { "" })]
    Refused { what: &'static str, error: u8, spec: u8 },
    #[error("LSS {what}: unexpected answer {answer:?}")]
    Unexpected { what: &'static str, answer: Response },
    #[error(transparent)]
    Transport(#[from] TransportError),
}

pub struct LssMaster {
    /// How long an answer may take (a fastscan bit that nobody answers costs this much).
    pub timeout: Duration,
    /// Requests sent, and fastscan steps nobody answered.
    pub sent: u64,
    pub silent_steps: u64,
}

impl LssMaster {
    pub fn new(timeout: Duration) -> LssMaster {
        LssMaster { timeout, sent: 0, silent_steps: 0 }
    }

    fn send(&mut self, t: &mut dyn Transport, r: Request) -> Result<(), LssMasterError> {
        // What was queued belongs to earlier requests.
        while t.recv(Duration::ZERO)?.is_some() {}
        self.sent += 1;
        Ok(t.send(&Frame::standard(lss::MASTER_TO_SLAVE, &r.encode()))?)
    }

    /// The first LSS answer within the timeout (None: nobody answered).
    fn ask(&mut self, t: &mut dyn Transport, r: Request) -> Result<Option<Response>, LssMasterError> {
        self.send(t, r)?;
        let deadline = deadline_after(t, self.timeout);
        loop {
            let left = time_left(t, deadline);
            if left.is_zero() {
                return Ok(None);
            }
            let Some(rx) = t.recv(left)? else { continue };
            if rx.frame.id != lss::SLAVE_TO_MASTER as u32 || rx.frame.len() != 8 || rx.frame.extended || rx.frame.remote {
                continue;
            }
            let mut p = [0u8; 8];
            p.copy_from_slice(rx.frame.data());
            if let Ok(answer) = Response::decode(&p) {
                return Ok(Some(answer));
            }
        }
    }

    fn answered(&mut self, t: &mut dyn Transport, r: Request, what: &'static str) -> Result<Response, LssMasterError> {
        self.ask(t, r)?.ok_or(LssMasterError::NoAnswer { what, timeout_ms: self.timeout.as_millis() as u64 })
    }

    pub fn switch_global(&mut self, t: &mut dyn Transport, configuration: bool) -> Result<(), LssMasterError> {
        self.send(t, Request::SwitchGlobal { configuration })
    }

    /// Switches the slave with this address to configuration; false when none answered.
    pub fn switch_selective(&mut self, t: &mut dyn Transport, address: &Address) -> Result<bool, LssMasterError> {
        for part in [Part::Vendor, Part::Product, Part::Revision] {
            self.send(t, Request::SwitchSelective { part, value: address[part as usize] })?;
        }
        Ok(matches!(self.ask(t, Request::SwitchSelective { part: Part::Serial, value: address[3] })?, Some(Response::SelectiveAnswer)))
    }

    pub fn configure_node_id(&mut self, t: &mut dyn Transport, node: u8) -> Result<(), LssMasterError> {
        match self.answered(t, Request::ConfigureNodeId { node }, "configure node id")? {
            Response::NodeIdConfigured { error: 0, .. } => Ok(()),
            Response::NodeIdConfigured { error, spec } => Err(LssMasterError::Refused { what: "configure node id", error, spec }),
            answer => Err(LssMasterError::Unexpected { what: "configure node id", answer }),
        }
    }

    pub fn configure_bit_timing(&mut self, t: &mut dyn Transport, index: u8) -> Result<(), LssMasterError> {
        match self.answered(t, Request::ConfigureBitTiming { table: 0, index }, "configure bit timing")? {
            Response::BitTimingConfigured { error: 0, .. } => Ok(()),
            Response::BitTimingConfigured { error, spec } => Err(LssMasterError::Refused { what: "configure bit timing", error, spec }),
            answer => Err(LssMasterError::Unexpected { what: "configure bit timing", answer }),
        }
    }

    pub fn activate_bit_timing(&mut self, t: &mut dyn Transport, delay_ms: u16) -> Result<(), LssMasterError> {
        self.send(t, Request::ActivateBitTiming { delay_ms })
    }

    pub fn store(&mut self, t: &mut dyn Transport) -> Result<(), LssMasterError> {
        match self.answered(t, Request::StoreConfiguration, "store configuration")? {
            Response::Stored { error: 0, .. } => Ok(()),
            Response::Stored { error, spec } => Err(LssMasterError::Refused { what: "store configuration", error, spec }),
            answer => Err(LssMasterError::Unexpected { what: "store configuration", answer }),
        }
    }

    pub fn inquire_node_id(&mut self, t: &mut dyn Transport) -> Result<u8, LssMasterError> {
        match self.answered(t, Request::InquireNodeId, "inquire node id")? {
            Response::NodeId { node } => Ok(node),
            answer => Err(LssMasterError::Unexpected { what: "inquire node id", answer }),
        }
    }

    /// One fastscan step: whether any slave answered.
    fn step(&mut self, t: &mut dyn Transport, id: u32, bit_checked: u8, sub: u8, next: u8) -> Result<bool, LssMasterError> {
        let answered = matches!(self.ask(t, Request::Fastscan { id, bit_checked, sub, next })?, Some(Response::IdentifySlave));
        if !answered {
            self.silent_steps += 1;
        }
        Ok(answered)
    }

    /// Fastscan: finds one slave without a node id and leaves it in the configuration state,
    /// with its address; None when no such slave answers. A part given in `known` is confirmed
    /// in one step (scanned bit by bit if no slave has it).
    pub fn fastscan(&mut self, t: &mut dyn Transport, known: [Option<u32>; 4]) -> Result<Option<Address>, LssMasterError> {
        if !self.step(t, 0, lss::FASTSCAN_RESET, 0, 0)? {
            return Ok(None);
        }
        let mut address = [0u32; 4];
        for sub in 0..4u8 {
            let next = (sub + 1) % 4;
            if let Some(v) = known[sub as usize] {
                if self.step(t, v, 0, sub, next)? {
                    address[sub as usize] = v;
                    continue;
                }
            }
            // Bit by bit from the top: an answer means some slave has 0 there.
            let mut id = 0u32;
            for bit in (0..32u8).rev() {
                if !self.step(t, id, bit, sub, sub)? {
                    id |= 1 << bit;
                }
            }
            if !self.step(t, id, 0, sub, next)? {
                // A frame lost on the way looks like a 1: the scan is not to be trusted.
                return Err(LssMasterError::NoAnswer { what: "fastscan: confirming a part found", timeout_ms: self.timeout.as_millis() as u64 });
            }
            address[sub as usize] = id;
        }
        Ok(Some(address))
    }
}
