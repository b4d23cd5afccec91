//! EMCY error codes (CiA 301 / CiA 402) the emulated drives send and their dictionary holds
//! (0x603F): a module of its own, so the dictionary and the emulator both use it.

/// Reference limit: a leg left its stroke limits.
pub const STROKE_LIMIT: u16 = 0x8612;
/// Continuous over-current: the drive's i²t tripped (its actuator held too much force too long).
pub const CONTINUOUS_OVER_CURRENT: u16 = hexapod_plant::actuator::TRIP_EMCY_CODE;
/// Communication: no SYNC for N periods.
pub const SYNC_TIMEOUT: u16 = 0x8100;
/// RPDO timeout: no RPDO1 for N periods.
pub const RPDO_TIMEOUT: u16 = 0x8250;
/// Heartbeat consumer: the controller's heartbeat was lost.
pub const HEARTBEAT_LOST: u16 = 0x8130;
/// Excess force: the command exceeded the maximum force (0x6072) for N periods.
pub const OVER_FORCE: u16 = 0x8311;
/// CAN in error passive mode (CiA 301).
pub const CAN_ERROR_PASSIVE: u16 = 0x8120;
/// Device software, parameter error: told to start with a mapping it cannot run.
pub const PARAMETER_ERROR: u16 = 0x6320;
/// DC link under-voltage: a drive whose power stage came up after its logic (fault-at-boot).
pub const DC_LINK_UNDER_VOLTAGE: u16 = 0x3220;
/// Protocol: a SYNC's length does not match 0x1019 (a counter expected or not).
pub const SYNC_LENGTH: u16 = 0x8240;
