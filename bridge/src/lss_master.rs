//! The LSS master (CiA 305) over a transport: each request sent on 0x7E5, its answers awaited on
//! 0x7E4 within the answer window (`timeout`). Fastscan finds one unconfigured slave's address
//! per scan by the presence or absence of answers; on a real bus every matching slave sends its
//! own answer at its own time, so a step waits out its window and an answer that comes after it
//! (a late slave's) is dropped and counted, never taken for a later step's.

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
    #[error("LSS fastscan: part {} ({}) found as {found:#x} by its bits, but no slave confirmed it within {timeout_ms} ms{}: an answer was lost or came after its window; raise the LSS timeout", *.part as u8, .part.name(), if *.late_answers > 0 { format!(" ({} answers came after their window)", .late_answers) } else { String::new() })]
    Unconfirmed { part: Part, found: u32, timeout_ms: u64, late_answers: u64 },
    #[error(transparent)]
    Transport(#[from] TransportError),
}

/// How long a request listens for its answers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Listen {
    /// Until the first answer of the kind asked for (only one slave is in the configuration
    /// state, so only one answers).
    FirstAnswer,
    /// To the end of the window (any number of slaves may answer, each in its own time), or,
    /// with `quiet` set, until the bus has been quiet that long after an answer.
    Window,
}

pub struct LssMaster {
    /// The answer window: how long a slave may take to answer (CiA 305's LSS timeout). A
    /// fastscan step lasts this long (a bit nobody answers always costs it).
    pub timeout: Duration,
    /// Ends a fastscan step that was answered once no further answer came for this long (None:
    /// every step waits out its whole window, which holds for any spread of the slaves' answers
    /// within the window). Set it above the slaves' answer spread, or late answers are dropped.
    pub quiet: Option<Duration>,
    /// Requests sent, fastscan steps nobody answered, and answers heard after their window (or
    /// of a kind the request did not ask for): dropped, never taken for a later request's.
    pub sent: u64,
    pub silent_steps: u64,
    pub late_answers: u64,
}

impl LssMaster {
    pub fn new(timeout: Duration) -> LssMaster {
        LssMaster { timeout, quiet: None, sent: 0, silent_steps: 0, late_answers: 0 }
    }

    /// An LSS answer in this frame (None: another frame, or not an answer we know).
    fn answer_in(frame: &Frame) -> Option<Response> {
        if frame.id != lss::SLAVE_TO_MASTER as u32 || frame.len() != 8 || frame.extended || frame.remote {
            return None;
        }
        let mut p = [0u8; 8];
        p.copy_from_slice(frame.data());
        Response::decode(&p).ok()
    }

    fn send(&mut self, t: &mut dyn Transport, r: Request) -> Result<(), LssMasterError> {
        // What is queued was answered to earlier requests, after their windows.
        while let Some(rx) = t.recv(Duration::ZERO)? {
            self.late_answers += Self::answer_in(&rx.frame).is_some() as u64;
        }
        self.sent += 1;
        Ok(t.send(&Frame::standard(lss::MASTER_TO_SLAVE, &r.encode()))?)
    }

    /// Sends `r` and listens for the answers `pick` accepts: the first of them, and how many came.
    fn ask<T>(&mut self, t: &mut dyn Transport, r: Request, pick: fn(Response) -> Option<T>, listen: Listen) -> Result<(Option<T>, u32), LssMasterError> {
        self.send(t, r)?;
        let window_end = deadline_after(t, self.timeout);
        let mut end = window_end;
        let (mut first, mut count) = (None, 0u32);
        loop {
            let left = time_left(t, end);
            if left.is_zero() {
                return Ok((first, count));
            }
            let Some(rx) = t.recv(left)? else { continue };
            let Some(answer) = Self::answer_in(&rx.frame) else { continue };
            let Some(picked) = pick(answer) else {
                self.late_answers += 1;
                continue;
            };
            count += 1;
            first.get_or_insert(picked);
            match (listen, self.quiet) {
                (Listen::FirstAnswer, _) => return Ok((first, count)),
                (Listen::Window, Some(quiet)) => end = deadline_after(t, quiet).min(window_end),
                (Listen::Window, None) => {}
            }
        }
    }

    /// The one answer a request in the configuration state gets: (error, spec) of a confirmation.
    fn confirmed(&mut self, t: &mut dyn Transport, r: Request, pick: fn(Response) -> Option<(u8, u8)>, what: &'static str) -> Result<(), LssMasterError> {
        match self.ask(t, r, pick, Listen::FirstAnswer)?.0 {
            None => Err(LssMasterError::NoAnswer { what, timeout_ms: self.timeout.as_millis() as u64 }),
            Some((0, _)) => Ok(()),
            Some((error, spec)) => Err(LssMasterError::Refused { what, error, spec }),
        }
    }

    pub fn switch_global(&mut self, t: &mut dyn Transport, configuration: bool) -> Result<(), LssMasterError> {
        self.send(t, Request::SwitchGlobal { configuration })
    }

    /// Switches the slave with this address to configuration; false when none answered.
    pub fn switch_selective(&mut self, t: &mut dyn Transport, address: &Address) -> Result<bool, LssMasterError> {
        for part in [Part::Vendor, Part::Product, Part::Revision] {
            self.send(t, Request::SwitchSelective { part, value: address[part as usize] })?;
        }
        let request = Request::SwitchSelective { part: Part::Serial, value: address[3] };
        let (answer, _) = self.ask(t, request, |r| matches!(r, Response::SelectiveAnswer).then_some(()), Listen::FirstAnswer)?;
        Ok(answer.is_some())
    }

    pub fn configure_node_id(&mut self, t: &mut dyn Transport, node: u8) -> Result<(), LssMasterError> {
        let pick = |r| match r {
            Response::NodeIdConfigured { error, spec } => Some((error, spec)),
            _ => None,
        };
        self.confirmed(t, Request::ConfigureNodeId { node }, pick, "configure node id")
    }

    pub fn configure_bit_timing(&mut self, t: &mut dyn Transport, index: u8) -> Result<(), LssMasterError> {
        let pick = |r| match r {
            Response::BitTimingConfigured { error, spec } => Some((error, spec)),
            _ => None,
        };
        self.confirmed(t, Request::ConfigureBitTiming { table: 0, index }, pick, "configure bit timing")
    }

    pub fn activate_bit_timing(&mut self, t: &mut dyn Transport, delay_ms: u16) -> Result<(), LssMasterError> {
        self.send(t, Request::ActivateBitTiming { delay_ms })
    }

    pub fn store(&mut self, t: &mut dyn Transport) -> Result<(), LssMasterError> {
        let pick = |r| match r {
            Response::Stored { error, spec } => Some((error, spec)),
            _ => None,
        };
        self.confirmed(t, Request::StoreConfiguration, pick, "store configuration")
    }

    pub fn inquire_node_id(&mut self, t: &mut dyn Transport) -> Result<u8, LssMasterError> {
        let pick = |r| match r {
            Response::NodeId { node } => Some(node),
            _ => None,
        };
        self.ask(t, Request::InquireNodeId, pick, Listen::FirstAnswer)?.0.ok_or(LssMasterError::NoAnswer { what: "inquire node id", timeout_ms: self.timeout.as_millis() as u64 })
    }

    /// One fastscan step: whether any slave answered within its window.
    fn step(&mut self, t: &mut dyn Transport, id: u32, bit_checked: u8, sub: u8, next: u8) -> Result<bool, LssMasterError> {
        let request = Request::Fastscan { id, bit_checked, sub, next };
        let (_, answers) = self.ask(t, request, |r| matches!(r, Response::IdentifySlave).then_some(()), Listen::Window)?;
        if answers == 0 {
            self.silent_steps += 1;
        }
        Ok(answers > 0)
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
                // A lost or late answer looks like a 1: the scan is not to be trusted.
                let part = Part::from_index(sub).expect("sub is 0..=3");
                return Err(LssMasterError::Unconfirmed { part, found: id, timeout_ms: self.timeout.as_millis() as u64, late_answers: self.late_answers });
            }
            address[sub as usize] = id;
        }
        Ok(Some(address))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport::{IdFilter, Received, StampSource};
    use std::collections::BTreeMap;

    /// Slaves as on a real bus: each hears every request at once and sends its own answer after
    /// its own delay (a seeded spread, drawn anew per request), on a virtual clock.
    struct SpreadBus {
        now_ns: u64,
        addresses: Vec<Address>,
        fastscan: Vec<lss::FastscanSlave>,
        configuring: Vec<bool>,
        node: Vec<u8>,
        /// Every answer's least delay, and the spread above it.
        base_ns: u64,
        spread_ns: u64,
        seed: u64,
        /// Answers in flight: (due, sequence) → frame.
        due: BTreeMap<(u64, u64), Frame>,
        answers_sent: u64,
    }

    impl SpreadBus {
        fn new(addresses: Vec<Address>, spread: Duration, seed: u64) -> SpreadBus {
            let n = addresses.len();
            SpreadBus { now_ns: 0, addresses, fastscan: vec![Default::default(); n], configuring: vec![false; n], node: vec![lss::UNCONFIGURED; n], base_ns: 100_000, spread_ns: spread.as_nanos() as u64, seed, due: BTreeMap::new(), answers_sent: 0 }
        }
        fn delay_ns(&mut self) -> u64 {
            // splitmix64: a spread that differs per slave and per request, the same per seed.
            self.seed = self.seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.seed;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            (z ^ (z >> 31)) % (self.spread_ns + 1)
        }
        fn answer(&mut self, r: Response) {
            let at = self.now_ns + self.base_ns + self.delay_ns();
            self.answers_sent += 1;
            self.due.insert((at, self.answers_sent), Frame::standard(lss::SLAVE_TO_MASTER, &r.encode()));
        }
    }

    impl Transport for SpreadBus {
        fn name(&self) -> String {
            "spread".into()
        }
        fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
            let mut p = [0u8; 8];
            p.copy_from_slice(frame.data());
            let request = Request::decode(&p).expect("the master sends LSS requests only");
            for k in 0..self.addresses.len() {
                let unconfigured = self.node[k] == lss::UNCONFIGURED;
                match request {
                    Request::SwitchGlobal { configuration } => self.configuring[k] = configuration,
                    Request::Fastscan { id, bit_checked, sub, next } if unconfigured && !self.configuring[k] => {
                        let step = self.fastscan[k].step(&self.addresses[k], id, bit_checked, sub, next);
                        self.configuring[k] |= step.selected;
                        if step.answer {
                            self.answer(Response::IdentifySlave);
                        }
                    }
                    Request::ConfigureNodeId { node } if self.configuring[k] => {
                        self.node[k] = node;
                        self.answer(Response::NodeIdConfigured { error: 0, spec: 0 });
                    }
                    _ => {}
                }
            }
            Ok(())
        }
        fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, TransportError> {
            let until = self.now_ns + timeout.as_nanos() as u64;
            match self.due.first_key_value().map(|(k, _)| *k) {
                Some(key @ (at, _)) if at <= until => {
                    self.now_ns = self.now_ns.max(at);
                    let frame = self.due.remove(&key).expect("just seen");
                    Ok(Some(Received { frame, timestamp: std::time::SystemTime::UNIX_EPOCH, stamp_ns: self.now_ns, stamp: StampSource::Model }))
                }
                _ => {
                    self.now_ns = until;
                    Ok(None)
                }
            }
        }
        fn set_filters(&mut self, _: &[IdFilter]) -> Result<(), TransportError> {
            Ok(())
        }
        fn now_ns(&self) -> u64 {
            self.now_ns
        }
    }

    fn six_drives() -> Vec<Address> {
        (0..6u32).map(|k| [0xE55, 0x6402, 0x1_0000, 0x1001 + k]).collect()
    }

    /// Finds every unconfigured slave and gives it a node id, as commissioning does.
    fn commission_all(master: &mut LssMaster, bus: &mut SpreadBus, known: impl Fn(usize) -> [Option<u32>; 4]) -> Result<Vec<Address>, LssMasterError> {
        let mut found = Vec::new();
        master.switch_global(bus, false)?;
        while let Some(address) = master.fastscan(bus, known(found.len()))? {
            master.configure_node_id(bus, 10 + found.len() as u8)?;
            master.switch_global(bus, false)?;
            found.push(address);
            assert!(found.len() <= 6, "found more slaves than there are: {found:x?}");
        }
        Ok(found)
    }

    #[test]
    fn fastscan_bit_by_bit_finds_six_slaves_whose_answers_spread_over_most_of_the_window() {
        for seed in 0..20 {
            let mut bus = SpreadBus::new(six_drives(), Duration::from_millis(40), seed);
            let mut master = LssMaster::new(Duration::from_millis(50));
            let mut found = commission_all(&mut master, &mut bus, |_| [Some(0xE55), Some(0x6402), Some(0x1_0000), None]).unwrap();
            found.sort();
            assert_eq!(found, six_drives(), "seed {seed}");
            // The spread was there: answers to a step came after the first one, and the ones
            // still in flight when a step ended were dropped, not taken for the next step's.
            assert!(bus.answers_sent > master.sent, "seed {seed}: {} answers to {} requests", bus.answers_sent, master.sent);
        }
    }

    #[test]
    fn taking_the_first_answer_as_the_step_s_answer_goes_wrong_when_answers_spread() {
        // The old master: a step ended at its first answer; a slow slave's answer to a step
        // where all matched then counted for the next step, where none did.
        let mut bus = SpreadBus::new(six_drives(), Duration::from_millis(4), 3);
        let mut master = LssMaster::new(Duration::from_millis(50));
        master.quiet = Some(Duration::ZERO);
        let r = commission_all(&mut master, &mut bus, |_| [None; 4]);
        assert!(r.as_ref().map_or(true, |found| found.iter().any(|a| !six_drives().contains(a)) || found.len() != 6), "{r:x?}");
        // A quiet time above the spread finds them all, faster than waiting out every window.
        let mut bus = SpreadBus::new(six_drives(), Duration::from_millis(4), 3);
        let mut quick = LssMaster::new(Duration::from_millis(50));
        quick.quiet = Some(Duration::from_millis(10));
        let mut found = commission_all(&mut quick, &mut bus, |_| [None; 4]).unwrap();
        found.sort();
        assert_eq!(found, six_drives());
        let quick_ns = bus.now_ns;
        let mut bus = SpreadBus::new(six_drives(), Duration::from_millis(4), 3);
        commission_all(&mut LssMaster::new(Duration::from_millis(50)), &mut bus, |_| [None; 4]).unwrap();
        assert!(quick_ns < bus.now_ns, "quiet {quick_ns} ns, whole windows {} ns", bus.now_ns);
    }

    #[test]
    fn a_known_address_is_confirmed_in_five_steps_and_a_wrong_one_falls_back_to_the_scan() {
        let mut bus = SpreadBus::new(six_drives(), Duration::from_millis(5), 7);
        let mut master = LssMaster::new(Duration::from_millis(50));
        let serials = [0x1003, 0x7777, 0x1001, 0x1002, 0x1004, 0x1005];
        let found = commission_all(&mut master, &mut bus, |k| [Some(0xE55), Some(0x6402), Some(0x1_0000), serials.get(k).copied()]).unwrap();
        assert_eq!(found[0][3], 0x1003);
        // 0x7777 is no slave's: the scan found the lowest serial left instead.
        assert_eq!(found[1][3], 0x1001);
        let mut serials_found: Vec<u32> = found.iter().map(|a| a[3]).collect();
        serials_found.sort();
        assert_eq!(serials_found, (0x1001..=0x1006).collect::<Vec<u32>>());
    }

    #[test]
    fn an_answer_after_its_window_counts_for_no_step_and_is_counted_late() {
        let mut bus = SpreadBus::new(six_drives()[..1].to_vec(), Duration::ZERO, 11);
        bus.base_ns = 30_000_000;
        let mut master = LssMaster::new(Duration::from_millis(20));
        assert_eq!(master.fastscan(&mut bus, [None; 4]).unwrap(), None);
        // The reset's answer arrives during the next request's window: not taken for its answer.
        assert!(matches!(master.inquire_node_id(&mut bus), Err(LssMasterError::NoAnswer { what: "inquire node id", .. })));
        assert_eq!((master.silent_steps, master.late_answers), (1, 1));
    }
}
