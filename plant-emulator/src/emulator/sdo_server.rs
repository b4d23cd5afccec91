//! The SDO server (CiA 301) over the drive's dictionary, with CiA 301's rules for PDO
//! parameters and the drive's own, and the side effects of a write (controlword, mode, period).

use bridge::canopen::{object, Message, NmtState};
use bridge::transport::Transport;

use super::{Emulator, EmulatorError};

impl Emulator {
    pub(super) fn on_sdo(&mut self, t: &mut dyn Transport, leg: usize, payload: [u8; 8]) -> Result<(), EmulatorError> {
        if self.drives[leg].nmt == NmtState::Stopped {
            return Ok(());
        }
        self.report.sdo_requests += 1;
        let now = t.now_ns();
        let d = &mut self.drives[leg];
        let before = d.od.get(object::CONTROLWORD, 0);
        let operational = d.nmt == NmtState::Operational;
        let quirks = d.quirks;
        let mode_before = d.od.get(object::MODES_OF_OPERATION, 0);
        let download_of = |wanted: u16| bridge::sdo::parse_request(&payload).ok().is_some_and(|r| matches!(r, bridge::sdo::SdoRequest::Download { index, subindex: 0, .. } if index == wanted));
        let (written_mode, written_controlword) = (download_of(object::MODES_OF_OPERATION), download_of(object::CONTROLWORD));
        // CiA 301's rules for PDO parameters apply to every write, expedited or segmented; then
        // the drive's own (a mode change refused while halted).
        let rules = |od: &bridge::sdo::ObjectDictionary, index: u16, subindex: u8, data: &[u8]| {
            let mut b = [0u8; 4];
            b[..data.len().min(4)].copy_from_slice(&data[..data.len().min(4)]);
            if quirks.halt_blocks_mode_change && index == object::MODES_OF_OPERATION && od.get(object::CONTROLWORD, 0).unwrap_or(0) as u16 & crate::dictionary::HALT_BIT != 0 {
                return Err(bridge::sdo::AbortCode::DeviceState);
            }
            crate::dictionary::check_pdo_write_as(od, operational, index, subindex, u32::from_le_bytes(b), &quirks)
        };
        let response = d.sdo.server.serve_checked(&mut d.od, &payload, &rules);
        let mode_accepted = written_mode && response.is_some_and(|r| r[0] == 0x60);
        if mode_accepted || d.od.get(object::MODES_OF_OPERATION, 0) != mode_before {
            d.on_mode_written(now);
        }
        // Side effects of writes: a controlword written is a command, even the same one again.
        let accepted = response.is_some_and(|r| r[0] == 0x60);
        if let Some(cw) = d.od.get(object::CONTROLWORD, 0).filter(|cw| Some(*cw) != before || (written_controlword && accepted)) {
            d.apply_controlword(cw as u16, now);
        }
        d.sync_objects();
        if d.consumer().is_some() && d.heartbeat_consumer.last_heard_ns.is_none() {
            d.heartbeat_consumer.last_heard_ns = Some(now);
        }
        if let Some(us) = d.od.get(object::COMMUNICATION_CYCLE_PERIOD, 0) {
            self.sync.period_s = us as f64 * 1e-6;
        }
        let node = d.node;
        match response {
            // slow-sdo: the answer waits its turn.
            Some(payload) if quirks.slow_sdo_ms > 0 => {
                let due = d.sdo.replies.back().map_or(now, |r| r.0.max(now)) + quirks.slow_sdo_ms as u64 * 1_000_000;
                d.sdo.replies.push_back((due, payload));
                Ok(())
            }
            Some(payload) => self.send(t, Message::SdoResponse { node, payload }),
            // A client's abort has no answer.
            None => Ok(()),
        }
    }

    /// Drive `leg`'s SDO answers that are due at `now` (slow-sdo).
    pub(super) fn send_due_sdo_answers(&mut self, t: &mut dyn Transport, leg: usize, now: u64) -> Result<(), EmulatorError> {
        while let Some(&(due, payload)) = self.drives[leg].sdo.replies.front() {
            if due > now {
                break;
            }
            self.drives[leg].sdo.replies.pop_front();
            let node = self.drives[leg].node;
            self.send(t, Message::SdoResponse { node, payload })?;
        }
        Ok(())
    }
}
