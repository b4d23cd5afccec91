//! Node guarding and life guarding (CiA 301), for drives without a heartbeat producer.

use bridge::canopen::{Message, NodeId};
use bridge::transport::Transport;

use super::{Emulator, EmulatorError};
use crate::emcy_code;

impl Emulator {
    /// A guard request (CiA 301 node guarding): the answer with the NMT state and the toggle;
    /// life guarding runs from the first request.
    pub(super) fn on_guard_request(&mut self, t: &mut dyn Transport, leg: usize, node: NodeId) -> Result<(), EmulatorError> {
        let now = t.now_ns();
        let d = &mut self.drives[leg];
        let answer = Message::GuardResponse { node, state: d.nmt, toggle: d.guarding.toggle };
        d.guarding.toggle = !d.guarding.toggle;
        d.guarding.last_request_ns = Some(now);
        d.guarding.life_lost = false;
        self.send(t, answer)
    }

    /// Life guarding (CiA 301): no guard request within the node life time. A drive that
    /// applies force faults (brake); any drive says so by EMCY 0x8130, once. True when the loss
    /// was judged now (the drive's other watchdogs wait for the next judgement).
    pub(super) fn judge_life_guarding(&mut self, t: &mut dyn Transport, leg: usize, now: u64) -> Result<bool, EmulatorError> {
        let d = &self.drives[leg];
        let (Some(life), Some(last)) = (d.life_time_ns(), d.guarding.last_request_ns) else { return Ok(false) };
        if now.saturating_sub(last) <= life || d.guarding.life_lost {
            return Ok(false);
        }
        self.drives[leg].guarding.life_lost = true;
        if self.drives[leg].state.applies_force() {
            self.catch_up_to(t, now)?;
            self.fault(t, leg, emcy_code::HEARTBEAT_LOST, now)?;
        } else {
            let node = self.drives[leg].node;
            self.send(t, Message::Emcy { node, code: emcy_code::HEARTBEAT_LOST, register: 0x11, vendor: [0; 5] })?;
        }
        Ok(true)
    }
}
