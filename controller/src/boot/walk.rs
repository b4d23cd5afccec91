//! The walk to Switched on, decided from the state a drive's statusword shows: the transitions
//! of `WalkToSwitchedOn` and `FaultReset` (CiA 402's state machine by SDO: 0x6040 written,
//! 0x6041 read back, which acts at once whatever RPDO1's transmission type).

use bridge::cia402::{command, State};

/// What to do with a drive found in a state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WalkAction {
    /// There: the step is done.
    SwitchedOn,
    /// Past the walk's deadline.
    TimedOut,
    /// Write this controlword, then read the state again.
    Command(u16),
    /// The drive moves by itself (power-up, fault reaction, a reset acting): ask again later.
    Poll,
    /// Reset the fault: a rising edge of bit 7, low first whatever the drive last had.
    ResetFault,
    /// Every reset tried: read 0x603F and refuse the drive naming it.
    GiveUp,
}

/// Where the walk is: resets sent, whether the last one is still being awaited.
#[derive(Debug, Clone, Copy)]
pub struct Walk {
    pub resets: u32,
    pub attempts: u32,
    /// The last reset's time to act ends here (bus clock, ns).
    pub reset_until_ns: Option<u64>,
    pub deadline_ns: u64,
}

impl Walk {
    pub fn next(&self, state: State, now_ns: u64) -> WalkAction {
        if state == State::SwitchedOn {
            return WalkAction::SwitchedOn;
        }
        if now_ns >= self.deadline_ns {
            return WalkAction::TimedOut;
        }
        match state {
            State::OperationEnabled => WalkAction::Command(command::DISABLE_OPERATION),
            State::Fault if self.reset_until_ns.is_some_and(|until| now_ns < until) => WalkAction::Poll,
            State::Fault if self.resets >= self.attempts => WalkAction::GiveUp,
            State::Fault => WalkAction::ResetFault,
            State::NotReadyToSwitchOn | State::FaultReactionActive => WalkAction::Poll,
            s => WalkAction::Command(s.command_towards_operation().unwrap_or(command::DISABLE_VOLTAGE)),
        }
    }
}
