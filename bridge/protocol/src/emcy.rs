//! EMCY in words: the emergency error codes of CiA 301 (table 21) and CiA 402's drive codes,
//! and the error register (0x1001) bits, so a stop reason says what the drive said.

/// The most specific description of an EMCY error code: the exact code where CiA 301 or
/// CiA 402 names it, else its class (the high byte, or the high nibble).
pub fn describe_code(code: u16) -> &'static str {
    match code {
        0x0000 => "error reset or no error",
        0x1000 => "generic error",
        0x2310 => "continuous over-current (output side)",
        0x2320 => "short circuit or earth leakage (output side)",
        0x3110 => "mains over-voltage",
        0x3120 => "mains under-voltage",
        0x3210 => "DC link over-voltage",
        0x3220 => "DC link under-voltage",
        0x4210 => "excess device temperature",
        0x4310 => "excess drive temperature",
        0x5530 => "data storage (non-volatile memory) error",
        0x6010 => "software reset (watchdog)",
        0x6320 => "parameter error",
        0x7121 => "motor blocked",
        0x7305 => "incremental sensor 1 fault",
        0x8110 => "CAN overrun (objects lost)",
        0x8120 => "CAN in error passive mode",
        0x8130 => "life guard or heartbeat error",
        0x8140 => "recovered from bus off",
        0x8150 => "CAN-ID collision",
        0x8210 => "PDO not processed due to length error",
        0x8220 => "PDO length exceeded",
        0x8230 => "DAM MPDO not processed, destination object not available",
        0x8240 => "unexpected SYNC data length",
        0x8250 => "RPDO timeout",
        0x8311 => "excess torque",
        0x8611 => "following error",
        0x8612 => "reference limit",
        _ => describe_class(code),
    }
}

fn describe_class(code: u16) -> &'static str {
    match code >> 8 {
        0x00 => "error reset or no error",
        0x10 => "generic error",
        0x20 | 0x21 | 0x22 | 0x23 => "current",
        0x30 | 0x31 | 0x32 | 0x33 => "voltage",
        0x40 | 0x41 | 0x42 | 0x43 => "temperature",
        0x50 => "device hardware",
        0x60 | 0x61 | 0x62 | 0x63 => "device software",
        0x70 | 0x71 | 0x72 | 0x73 => "additional modules",
        0x80 => "monitoring",
        0x81 => "communication",
        0x82 => "protocol error",
        0x83 => "torque control",
        0x84 => "velocity speed controller",
        0x85 => "position controller",
        0x86 => "positioning controller",
        0x87 => "sync controller",
        0x88 => "winding controller",
        0x90 => "external error",
        0xF0 => "additional functions",
        0xFF => "device specific",
        _ => "reserved error code",
    }
}

/// The error register's set bits in words (CiA 301 0x1001), least significant first.
pub fn describe_register(register: u8) -> String {
    const BITS: [&str; 8] = ["generic", "current", "voltage", "temperature", "communication", "device profile specific", "reserved", "manufacturer specific"];
    let set: Vec<&str> = (0..8).filter(|b| register >> b & 1 == 1).map(|b| BITS[b]).collect();
    if set.is_empty() {
        "no error".to_string()
    } else {
        set.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_are_named_exactly_where_the_standards_name_them_and_by_class_otherwise() {
        assert_eq!(describe_code(0x8120), "CAN in error passive mode");
        assert_eq!(describe_code(0x8612), "reference limit");
        assert_eq!(describe_code(0x8100), "communication");
        assert_eq!(describe_code(0x2399), "current");
        assert_eq!(describe_code(0xFF42), "device specific");
        assert_eq!(describe_code(0xA000), "reserved error code");
        assert_eq!(describe_register(0x00), "no error");
        assert_eq!(describe_register(0x11), "generic, communication");
        assert_eq!(describe_register(0x81), "generic, manufacturer specific");
    }
}
