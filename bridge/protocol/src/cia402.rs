//! The CiA 402 drive state machine (power drive systems, IEC 61800-7-201): states, the
//! statusword that reports them, the controlword commands that move between them. Pure: the
//! emulated drives step it, the controller decodes statuswords and picks commands with it.

/// Drive states.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum State {
    NotReadyToSwitchOn,
    SwitchOnDisabled,
    ReadyToSwitchOn,
    SwitchedOn,
    OperationEnabled,
    QuickStopActive,
    FaultReactionActive,
    Fault,
}

/// Controlword commands (bits 0–3 and 7).
pub mod command {
    pub const SHUTDOWN: u16 = 0x0006;
    pub const SWITCH_ON: u16 = 0x0007;
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    pub const QUICK_STOP: u16 = 0x0002;
    pub const DISABLE_OPERATION: u16 = 0x0007;
    pub const ENABLE_OPERATION: u16 = 0x000F;
    pub const FAULT_RESET: u16 = 0x0080;
}

/// Statusword bits beyond the state pattern.
pub mod status_bit {
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    pub const WARNING: u16 = 1 << 7;
    pub const REMOTE: u16 = 1 << 9;
    pub const TARGET_REACHED: u16 = 1 << 10;
    /// Set while the commanded force is being limited (0x6072).
    pub const INTERNAL_LIMIT_ACTIVE: u16 = 1 << 11;
}

impl State {
    /// The state bits of the statusword (bits 0–3, 5, 6).
    pub fn statusword_bits(self) -> u16 {
        match self {
            State::NotReadyToSwitchOn => 0x0000,
            State::SwitchOnDisabled => 0x0040,
            State::ReadyToSwitchOn => 0x0021,
            State::SwitchedOn => 0x0023,
            State::OperationEnabled => 0x0027,
            State::QuickStopActive => 0x0007,
            State::FaultReactionActive => 0x000F,
            State::Fault => 0x0008,
        }
    }

    /// Decodes a statusword (None for a pattern no state has).
    pub fn from_statusword(sw: u16) -> Option<State> {
        let all = [
            State::NotReadyToSwitchOn,
            State::SwitchOnDisabled,
            State::ReadyToSwitchOn,
            State::SwitchedOn,
            State::OperationEnabled,
            State::QuickStopActive,
            State::FaultReactionActive,
            State::Fault,
        ];
        all.into_iter().find(|s| {
            // States with bit 5 (quick stop) in their pattern compare 0x6F, the others 0x4F.
            let mask = match s {
                State::ReadyToSwitchOn | State::SwitchedOn | State::OperationEnabled | State::QuickStopActive => 0x6F,
                _ => 0x4F,
            };
            sw & mask == s.statusword_bits()
        })
    }

    /// Whether the drive applies the commanded force in this state.
    pub fn applies_force(self) -> bool {
        self == State::OperationEnabled
    }

    /// The transition a controlword causes (`previous` for the fault-reset edge). Internal
    /// transitions (power-up 0→1, fault reaction 13→14) are the drive's: see `power_up` and `fault`.
    pub fn on_controlword(self, cw: u16, previous: u16) -> State {
        use State::*;
        let reset_edge = cw & 0x80 != 0 && previous & 0x80 == 0;
        if self == Fault {
            return if reset_edge { SwitchOnDisabled } else { Fault };
        }
        if matches!(self, NotReadyToSwitchOn | FaultReactionActive) {
            return self;
        }
        if cw & 0x80 != 0 {
            // Fault reset outside Fault does nothing; it also masks the other bits.
            return self;
        }
        let low = cw & 0x0F;
        let disable_voltage = low & 0x02 == 0;
        let quick_stop = low & 0x06 == 0x02;
        let shutdown = low & 0x07 == 0x06;
        let switch_on = low == 0x07;
        let enable = low == 0x0F;
        match self {
            SwitchOnDisabled if shutdown => ReadyToSwitchOn,
            ReadyToSwitchOn if switch_on => SwitchedOn,
            ReadyToSwitchOn if enable => OperationEnabled, // 3 then 4 in one step, as drives allow
            ReadyToSwitchOn if disable_voltage || quick_stop => SwitchOnDisabled,
            SwitchedOn if enable => OperationEnabled,
            SwitchedOn if shutdown => ReadyToSwitchOn,
            SwitchedOn if disable_voltage || quick_stop => SwitchOnDisabled,
            OperationEnabled if switch_on => SwitchedOn,
            OperationEnabled if shutdown => ReadyToSwitchOn,
            OperationEnabled if disable_voltage => SwitchOnDisabled,
            OperationEnabled if quick_stop => QuickStopActive,
            QuickStopActive if disable_voltage => SwitchOnDisabled,
            QuickStopActive if enable => OperationEnabled,
            s => s,
        }
    }

    /// Power-up: initialisation done.
    pub fn power_up(self) -> State {
        if self == State::NotReadyToSwitchOn {
            State::SwitchOnDisabled
        } else {
            self
        }
    }

    /// A fault was detected (any state): fault reaction, which the drive completes to Fault.
    pub fn fault(self) -> State {
        match self {
            State::Fault => State::Fault,
            _ => State::FaultReactionActive,
        }
    }

    /// The controlword that moves this state one step towards Operation enabled (None when
    /// there, or when only a fault reset or the drive itself can move it).
    pub fn command_towards_operation(self) -> Option<u16> {
        match self {
            State::SwitchOnDisabled => Some(command::SHUTDOWN),
            State::ReadyToSwitchOn => Some(command::SWITCH_ON),
            State::SwitchedOn | State::QuickStopActive => Some(command::ENABLE_OPERATION),
            State::Fault => Some(command::FAULT_RESET),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use State::*;

    #[test]
    fn statusword_patterns_decode_to_their_states() {
        for s in [NotReadyToSwitchOn, SwitchOnDisabled, ReadyToSwitchOn, SwitchedOn, OperationEnabled, QuickStopActive, FaultReactionActive, Fault] {
            // Extra bits (voltage, remote, target reached) must not change the state.
            let sw = s.statusword_bits() | status_bit::VOLTAGE_ENABLED | status_bit::REMOTE | status_bit::TARGET_REACHED;
            assert_eq!(State::from_statusword(sw), Some(s), "{sw:#06x}");
        }
        // A typical drive's "operation enabled" statusword.
        assert_eq!(State::from_statusword(0x1237), Some(OperationEnabled));
        assert_eq!(State::from_statusword(0x0250), Some(SwitchOnDisabled));
    }

    #[test]
    fn walks_to_operation_enabled_and_back_down() {
        let mut s = NotReadyToSwitchOn.power_up();
        let mut prev = 0;
        let mut steps = 0;
        while let Some(cw) = s.command_towards_operation() {
            s = s.on_controlword(cw, prev);
            prev = cw;
            steps += 1;
            assert!(steps < 5);
        }
        assert_eq!((s, steps), (OperationEnabled, 3));
        assert!(s.applies_force());
        assert_eq!(s.on_controlword(command::QUICK_STOP, prev), QuickStopActive);
        assert_eq!(QuickStopActive.on_controlword(command::DISABLE_VOLTAGE, 0), SwitchOnDisabled);
        assert_eq!(OperationEnabled.on_controlword(command::DISABLE_OPERATION, 0), SwitchedOn);
        assert_eq!(OperationEnabled.on_controlword(command::SHUTDOWN, 0), ReadyToSwitchOn);
    }

    #[test]
    fn fault_needs_a_reset_edge() {
        let s = OperationEnabled.fault();
        assert_eq!(s, FaultReactionActive);
        assert_eq!(s.on_controlword(command::ENABLE_OPERATION, 0), FaultReactionActive);
        assert_eq!(Fault.on_controlword(command::ENABLE_OPERATION, 0), Fault);
        assert_eq!(Fault.on_controlword(command::FAULT_RESET, command::FAULT_RESET), Fault, "held bit is not an edge");
        assert_eq!(Fault.on_controlword(command::FAULT_RESET, 0), SwitchOnDisabled);
        assert!(!QuickStopActive.applies_force() && !Fault.applies_force());
    }
}
