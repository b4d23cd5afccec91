//! NMT (CiA 301): boot-up, the NMT commands, the heartbeat producer and consumer.

use bridge::canopen::{object, BusConfig, Message, NmtCommand, NmtState, NodeId};
use bridge::cia402::State;
use bridge::transport::Transport;

use super::cia402_drive::Drive;
use super::{Emulator, EmulatorError};
use crate::emcy_code;

impl Emulator {
    /// Drive `leg` boots (power-up or an NMT reset): a new drive at its node id, its leg braked,
    /// saying so by its boot-up message (and EMCY when it powers up in Fault).
    pub(super) fn boot(&mut self, t: &mut dyn Transport, leg: usize) -> Result<(), EmulatorError> {
        self.drives[leg] = Drive::new(self.drives[leg].node, leg, &self.cfg, t.now_ns());
        let _ = self.plant.set_brake(leg, true);
        let d = &self.drives[leg];
        if !d.quirks.no_boot_up {
            self.send(t, Message::Heartbeat { node: d.node, state: NmtState::BootUp })?;
        }
        if d.quirks.fault_at_boot {
            self.send(t, Message::Emcy { node: d.node, code: emcy_code::DC_LINK_UNDER_VOLTAGE, register: 0x01, vendor: [0; 5] })?;
        }
        Ok(())
    }

    pub(super) fn on_nmt(&mut self, t: &mut dyn Transport, command: NmtCommand, node: Option<NodeId>, heard: u64) -> Result<(), EmulatorError> {
        // A reset of all nodes: a drive with a new node id pending takes it (CiA 305).
        if node.is_none() && matches!(command, NmtCommand::ResetNode | NmtCommand::ResetCommunication) {
            for leg in 0..self.lss.slaves.len() {
                if self.lss.slaves[leg].pending != self.lss.slaves[leg].active && self.nmt.boot_due_ns[leg].is_none() {
                    self.activate_node_id(t, leg)?;
                }
            }
        }
        for i in 0..self.drives.len() {
            if node.is_some_and(|n| n != self.drives[i].node) || heard >> i.min(63) & 1 == 0 {
                continue;
            }
            match command {
                NmtCommand::Start => {
                    let node = self.drives[i].node;
                    self.drives[i].pdo.layout = BusConfig::new(vec![node], &crate::dictionary::mapping_of(&self.drives[i].od)).ok();
                    if self.drives[i].pdo.layout.is_none() {
                        // Parameter error: the mapping it was left with is not one it can run.
                        self.send(t, Message::Emcy { node, code: emcy_code::PARAMETER_ERROR, register: 0x01, vendor: [0; 5] })?;
                        continue;
                    }
                    let transmission = self.drives[i].od.get(object::RPDO1_COMMUNICATION, 2).unwrap_or(255);
                    // rpdo-on-receipt: synchronous or not, the command acts when it comes.
                    self.drives[i].pdo.commands_at_sync = transmission <= 240 && !self.drives[i].quirks.rpdo_on_receipt;
                    // A SYNC alarm and a stale command count from entering operational.
                    self.drives[i].sync.last_sync_ns = t.now_ns();
                    self.drives[i].pdo.last_command_ns = t.now_ns();
                    self.drives[i].pdo.pending_command = None;
                    self.drives[i].pdo.cyclic_command_since_sync = false;
                    self.drives[i].nmt = NmtState::Operational;
                    self.drives[i].started = true;
                    self.drives[i].pdo.sent_statusword = None;
                }
                NmtCommand::Stop => {
                    self.drives[i].nmt = NmtState::Stopped;
                    // A stopped node takes no commands: its drive disables and brakes. A fault
                    // stays (only a fault reset leaves Fault; a fault reaction runs on to it).
                    if !matches!(self.drives[i].state, State::Fault | State::FaultReactionActive) {
                        self.drives[i].state = State::SwitchOnDisabled;
                    }
                    self.drives[i].sync_objects();
                    if i < 6 {
                        let _ = self.plant.set_brake(i, true);
                    }
                }
                NmtCommand::EnterPreOperational => self.drives[i].nmt = NmtState::PreOperational,
                // A reset that takes time: the drive is off the bus until its boot-up.
                NmtCommand::ResetNode | NmtCommand::ResetCommunication => match self.drives[i].quirks.slow_reset_ms {
                    0 => self.boot(t, i)?,
                    ms => self.nmt.boot_due_ns[i] = Some(t.now_ns() + ms as u64 * 1_000_000),
                },
            }
        }
        self.send_status_changes(t)
    }

    pub(super) fn send_heartbeats(&mut self, t: &mut dyn Transport) -> Result<(), EmulatorError> {
        for (i, d) in self.drives.iter().enumerate() {
            if self.present(i) && d.od.get(object::HEARTBEAT_PRODUCER_TIME, 0).unwrap_or(0) > 0 {
                self.send(t, Message::Heartbeat { node: d.node, state: d.nmt })?;
            }
        }
        // TPDO2 event timer: repeat every statusword with the heartbeat.
        for d in &mut self.drives {
            d.pdo.sent_statusword = None;
        }
        self.send_status_changes(t)?;
        let ms = self.drives.first().and_then(|d| d.od.get(object::HEARTBEAT_PRODUCER_TIME, 0)).unwrap_or(100).max(10);
        self.nmt.next_heartbeat_ns = t.now_ns() + ms as u64 * 1_000_000;
        Ok(())
    }

    /// A heartbeat from another node: the consumer's, if a drive watches that node.
    pub(super) fn on_foreign_heartbeat(&mut self, node: u8, now_ns: u64) {
        for d in &mut self.drives {
            if d.consumer().is_some_and(|(n, _)| n == node) {
                d.heartbeat_consumer.last_heard_ns = Some(now_ns);
            }
        }
    }

    /// A late drive (late-boot) boots when its time comes, unless it has no node id yet.
    pub(super) fn boot_if_due(&mut self, t: &mut dyn Transport, leg: usize, now: u64) -> Result<(), EmulatorError> {
        if self.nmt.boot_due_ns[leg].is_some_and(|due| now >= due) {
            self.nmt.boot_due_ns[leg] = None;
            if self.lss.slaves[leg].active != bridge::lss::UNCONFIGURED {
                self.boot(t, leg)?;
            }
        }
        Ok(())
    }
}
