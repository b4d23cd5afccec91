//! The LSS slave (CiA 305), as CANopenNode's works: switch state global and selective, fastscan,
//! configure node id and bit timing, store, inquire; every drive answers after its own delay.

use bridge::canopen::{object, BusConfig, Message, NodeId};
use bridge::transport::Transport;

use super::{Emulator, EmulatorError};

impl Emulator {
    /// A drive's LSS address (0x1018:1..=4).
    pub(super) fn lss_address(&self, leg: usize) -> bridge::lss::Address {
        let od = &self.drives[leg].od;
        std::array::from_fn(|k| od.get(object::IDENTITY, k as u8 + 1).unwrap_or(0))
    }

    /// LSS (CiA 305), as CANopenNode's slave has it: the global switch in any state; selective
    /// switch and fastscan in the waiting state (fastscan only by a drive with neither an active
    /// nor a pending node id); configure, inquire and store in the configuration state.
    pub(super) fn on_lss(&mut self, t: &mut dyn Transport, payload: [u8; 8], heard: u64) -> Result<(), EmulatorError> {
        use bridge::lss::{Request, Response, UNCONFIGURED};
        let Ok(request) = bridge::lss::Request::decode(&payload) else {
            self.report.lss_ignored += 1;
            return Ok(());
        };
        self.lss.requests += 1;
        for leg in 0..self.drives.len() {
            if heard >> leg.min(63) & 1 == 0 || self.nmt.boot_due_ns[leg].is_some() {
                continue;
            }
            let address = self.lss_address(leg);
            let l = &mut self.lss.slaves[leg];
            let answer = match request {
                Request::SwitchGlobal { configuration } => {
                    l.configuration = configuration;
                    l.selective_matched = 0;
                    if !configuration && l.active == UNCONFIGURED && l.pending != UNCONFIGURED {
                        // A drive given its first node id takes it at once (it resets its communication).
                        self.activate_node_id(t, leg)?;
                    }
                    None
                }
                Request::SwitchSelective { part, value } if !l.configuration => {
                    l.selective_matched = if address[part as usize] == value && l.selective_matched == part as u8 { part as u8 + 1 } else { 0 };
                    if l.selective_matched == 4 {
                        l.configuration = true;
                        l.selective_matched = 0;
                        Some(Response::SelectiveAnswer)
                    } else {
                        None
                    }
                }
                Request::Fastscan { id, bit_checked, sub, next } if !l.configuration && l.active == UNCONFIGURED && l.pending == UNCONFIGURED => {
                    let step = l.fastscan.step(&address, id, bit_checked, sub, next);
                    if step.selected {
                        l.configuration = true;
                    }
                    step.answer.then_some(Response::IdentifySlave)
                }
                _ if !l.configuration => None,
                Request::ConfigureNodeId { node } => {
                    let ok = (1..=127).contains(&node) || node == UNCONFIGURED;
                    if ok {
                        l.pending = node;
                    }
                    Some(Response::NodeIdConfigured { error: (!ok) as u8, spec: 0 })
                }
                Request::ConfigureBitTiming { table, index } => {
                    let ok = table == 0 && bridge::lss::BIT_TIMING_TABLE.get(index as usize).is_some_and(|r| r.is_some());
                    if ok {
                        l.bit_timing = Some(index);
                    }
                    Some(Response::BitTimingConfigured { error: (!ok) as u8, spec: 0 })
                }
                // The emulated bus has no bit rate to switch: the drive keeps what it was told.
                Request::ActivateBitTiming { .. } => None,
                Request::StoreConfiguration => {
                    l.stored = true;
                    Some(Response::Stored { error: 0, spec: 0 })
                }
                Request::Inquire { part } => Some(Response::Identity { part, value: address[part as usize] }),
                Request::InquireNodeId => Some(Response::NodeId { node: l.active }),
                Request::IdentifyNonConfigured => (l.active == UNCONFIGURED).then_some(Response::NonConfigured),
                Request::SwitchSelective { .. } | Request::Fastscan { .. } => None,
            };
            if let Some(r) = answer {
                self.answer_lss(t, leg, r.encode())?;
            }
        }
        Ok(())
    }

    /// Drive `leg` answers the LSS request just heard after its own delay (its state changed
    /// when it heard it): six drives answer one request with six frames, one by one, as real
    /// slaves do, not with one frame at one instant.
    pub(super) fn answer_lss(&mut self, t: &mut dyn Transport, leg: usize, payload: [u8; 8]) -> Result<(), EmulatorError> {
        self.report.lss_answers += 1;
        let now = t.now_ns();
        let window = self.drives[leg].quirks.lss_answer_window_ns();
        let delay = lss_answer_delay_ns(self.cfg.lss_answer_seed, leg, self.lss.requests, window);
        let replies = &mut self.lss.slaves[leg].replies;
        // A drive answers in the order it was asked.
        let due = replies.back().map_or(now + delay, |r| r.0.max(now + delay));
        if due <= now {
            return self.send(t, Message::LssResponse { payload });
        }
        replies.push_back((due, payload));
        Ok(())
    }

    /// The LSS answers of drive `leg` that are due at `now_ns`.
    pub(super) fn send_due_lss_answers(&mut self, t: &mut dyn Transport, leg: usize, now_ns: u64) -> Result<(), EmulatorError> {
        while let Some(&(due, payload)) = self.lss.slaves[leg].replies.front() {
            if due > now_ns {
                break;
            }
            self.lss.slaves[leg].replies.pop_front();
            self.send(t, Message::LssResponse { payload })?;
        }
        Ok(())
    }

    /// Drive `leg` takes its pending node id: it renumbers on the bus and boots with it.
    pub(super) fn activate_node_id(&mut self, t: &mut dyn Transport, leg: usize) -> Result<(), EmulatorError> {
        let id = self.lss.slaves[leg].pending;
        let Ok(node) = NodeId::new(id) else {
            self.lss.slaves[leg].active = bridge::lss::UNCONFIGURED;
            return Ok(());
        };
        // Another drive not yet configured may hold that id as a placeholder: it gets a free one.
        let mut nodes = self.cfg.bus.nodes.clone();
        if let Some(other) = nodes.iter().position(|n| *n == node).filter(|&o| o != leg) {
            let free = (1..=127u8).rev().filter_map(|n| NodeId::new(n).ok()).find(|n| !nodes.contains(n)).expect("fewer than 127 drives");
            nodes[other] = free;
            self.drives[other].node = free;
        }
        nodes[leg] = node;
        let Ok(bus) = BusConfig::new(nodes, &self.cfg.mapping) else { return Ok(()) };
        self.cfg.bus = bus;
        self.drives[leg].node = node;
        self.lss.slaves[leg].active = id;
        self.lss.slaves[leg].configuration = false;
        self.boot(t, leg)
    }
}

/// The delay (ns) of drive `leg`'s answer to the `request`-th LSS request, uniform in `window`
/// (inclusive) and fixed by `seed`: the house's SplitMix64, keyed by the three, so each drive
/// draws its own.
fn lss_answer_delay_ns(seed: u64, leg: usize, request: u64, (min_ns, max_ns): (u64, u64)) -> u64 {
    let key = bridge::split_mix::SplitMix64((leg as u64) << 48 ^ request).next_u64();
    let draw = bridge::split_mix::SplitMix64(seed ^ key).next_u64();
    min_ns + draw % (max_ns - min_ns + 1)
}
