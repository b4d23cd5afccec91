//! The emulated drive's object dictionary: what a CiA 402 drive of this rig holds. It belongs
//! to the drive, not to the shared protocol: a real drive brings its own.

use bridge::canopen::{object, NodeId, PdoMapping};
use bridge::sdo::{AbortCode, Access, DataType, Entry, ObjectDictionary};

use crate::quirks::Quirks;

/// Identity object 0x1018 of the emulated drive.
pub const VENDOR_ID: u32 = 0x0000_0E55;
pub const PRODUCT_CODE: u32 = 0x0000_6402;
pub const REVISION: u32 = 0x0001_0000;
/// Device name 0x1008 of the emulated drive (longer than 4 bytes: a segmented upload).
pub const DEVICE_NAME_TEXT: &str = "hexapod HIL emulated CiA 402 leg drive";
/// Device type 0x1000: CiA 402 drive (profile 402 = 0x0192), servo drive (bit 17).
pub const DEVICE_TYPE_CIA402_SERVO: u32 = 0x0002_0192;

/// The dictionary of one emulated drive: identity, heartbeat, PDO parameters and mappings from
/// `mapping`, the CiA 402 objects. `rated_force_n` goes into 0x6076 (N: linear actuator),
/// `max_force_per_mille` into 0x6072. `quirks` are the vendor behaviours the dictionary shows
/// (no heartbeat producer, another revision, fixed TPDO mappings, a halt bit left set).
pub fn drive_dictionary(node: NodeId, mapping: &PdoMapping, rated_force_n: u32, max_force_per_mille: u16, heartbeat_ms: u16, quirks: &Quirks) -> ObjectDictionary {
    use object::*;
    let n = node.get() as u32;
    let mut e = Vec::new();
    let mut add = |index, subindex, name, data_type, access, value, allowed| {
        e.push(Entry::number(index, subindex, name, data_type, access, value, allowed));
    };
    add(DEVICE_TYPE, 0, "Device type", DataType::U32, Access::Const, DEVICE_TYPE_CIA402_SERVO, None);
    add(ERROR_REGISTER, 0, "Error register", DataType::U8, Access::ReadOnly, 0, None);
    add(HEARTBEAT_CONSUMER_TIME, 0, "Consumer heartbeat time: number of entries", DataType::U8, Access::Const, 1, None);
    add(HEARTBEAT_CONSUMER_TIME, 1, "Consumer heartbeat time 1", DataType::U32, Access::ReadWrite, 0, None);
    add(COMMUNICATION_CYCLE_PERIOD, 0, "Communication cycle period", DataType::U32, Access::ReadWrite, 1000, Some((100, 1_000_000)));
    if !quirks.guarding_only {
        add(HEARTBEAT_PRODUCER_TIME, 0, "Producer heartbeat time", DataType::U16, Access::ReadWrite, heartbeat_ms as u32, None);
    }
    // Node guarding (CiA 301): the master's guard time and the life time factor; 0 = not guarded.
    add(GUARD_TIME, 0, "Guard time", DataType::U16, Access::ReadWrite, 0, None);
    add(LIFE_TIME_FACTOR, 0, "Life time factor", DataType::U8, Access::ReadWrite, 0, None);
    add(SYNC_WINDOW, 0, "Synchronous window length", DataType::U32, Access::ReadWrite, 0, None);
    // 0: no counter; 1 is not allowed (CiA 301), 2..=240 the counter's overflow value.
    add(SYNC_COUNTER_OVERFLOW, 0, "Synchronous counter overflow value", DataType::U8, Access::ReadWrite, 0, Some((0, 240)));
    add(IDENTITY, 0, "Identity object: number of entries", DataType::U8, Access::Const, 4, None);
    add(IDENTITY, 1, "Vendor-ID", DataType::U32, Access::ReadOnly, VENDOR_ID, None);
    add(IDENTITY, 2, "Product code", DataType::U32, Access::ReadOnly, PRODUCT_CODE, None);
    add(IDENTITY, 3, "Revision number", DataType::U32, Access::ReadOnly, quirks.identity_revision.unwrap_or(REVISION), None);
    add(IDENTITY, 4, "Serial number", DataType::U32, Access::ReadOnly, n, None);
    // The PDO parameters are writable (in pre-operational, by CiA 301's sequence: see
    // `check_pdo_write`), so a controller configures the drive at boot.
    for pdo in bridge::cob::PDOS {
        let (comm, map, cob, transmission, objects) = (pdo.communication, pdo.mapping, pdo.frame.cob_id(node) as u32, pdo.transmission_type as u32, mapping.objects_of(&pdo));
        let rpdo = comm == RPDO1_COMMUNICATION;
        add(comm, 0, "Communication parameter: highest sub-index", DataType::U8, Access::Const, if rpdo { PDO_EVENT_TIMER as u32 } else { 2 }, None);
        add(comm, 1, "COB-ID", DataType::U32, Access::ReadWrite, cob, None);
        // 1: synchronous, every SYNC (TPDO1) / applied at once (RPDO1); 255: on change.
        add(comm, 2, "Transmission type", DataType::U8, Access::ReadWrite, transmission, None);
        if rpdo {
            // The command's deadline: older than this, it is stale (0: the drive's own watchdog).
            add(comm, PDO_EVENT_TIMER, "Event timer", DataType::U16, Access::ReadWrite, 0, None);
        }
        // A drive with fixed TPDO mappings has them read only.
        let map_access = if quirks.fixed_tpdo_mapping && pdo.mapping != RPDO1_MAPPING { Access::ReadOnly } else { Access::ReadWrite };
        add(map, 0, "Number of mapped objects", DataType::U8, map_access, objects.len() as u32, Some((0, MAX_MAPPED as u32)));
        for k in 0..MAX_MAPPED {
            add(map, k as u8 + 1, "Mapped object", DataType::U32, map_access, objects.get(k).map_or(0, |o| o.entry()), None);
        }
    }
    // The halt bit a previous master left, on a drive that keeps it.
    let controlword = if quirks.halt_blocks_mode_change { HALT_BIT as u32 } else { 0 };
    add(CONTROLWORD, 0, "Controlword", DataType::U16, Access::ReadWrite, controlword, None);
    add(STATUSWORD, 0, "Statusword", DataType::U16, Access::ReadOnly, 0, None);
    add(ERROR_CODE, 0, "Error code", DataType::U16, Access::ReadOnly, if quirks.fault_at_boot { crate::emcy_code::DC_LINK_UNDER_VOLTAGE as u32 } else { 0 }, None);
    add(MODES_OF_OPERATION, 0, "Modes of operation", DataType::I8, Access::ReadWrite, 0, Some((10, 10)));
    add(MODES_OF_OPERATION_DISPLAY, 0, "Modes of operation display", DataType::I8, Access::ReadOnly, 0, None);
    add(QUICK_STOP_OPTION_CODE, 0, "Quick stop option code", DataType::I16, Access::ReadWrite, quirks.quick_stop_option_code() as u32, Some((0, 8)));
    // A lost connection faults the drive; a fault engages the brake at once.
    add(ABORT_CONNECTION_OPTION_CODE, 0, "Abort connection option code", DataType::I16, Access::ReadWrite, 1, Some((0, 3)));
    add(FAULT_REACTION_OPTION_CODE, 0, "Fault reaction option code", DataType::I16, Access::ReadWrite, 0, Some((0, 2)));
    // Bit 9: cyclic synchronous torque, the one mode this drive runs.
    add(SUPPORTED_DRIVE_MODES, 0, "Supported drive modes", DataType::U32, Access::ReadOnly, 1 << 9, None);
    add(POSITION_ACTUAL_VALUE, 0, "Position actual value", DataType::I32, Access::ReadOnly, 0, None);
    add(VELOCITY_ACTUAL_VALUE, 0, "Velocity actual value", DataType::I32, Access::ReadOnly, 0, None);
    add(TARGET_TORQUE, 0, "Target torque", DataType::I16, Access::ReadWrite, 0, None);
    // Both rw, as CiA 402 has them: a controller may set the drive's limits.
    add(MAX_TORQUE, 0, "Max torque", DataType::U16, Access::ReadWrite, max_force_per_mille as u32, None);
    add(MOTOR_RATED_TORQUE, 0, "Motor rated torque", DataType::U32, Access::ReadWrite, rated_force_n, None);
    e.push(Entry::string(DEVICE_NAME, 0, "Manufacturer device name", Access::Const, DEVICE_NAME_TEXT));
    e.push(Entry::string(HARDWARE_VERSION, 0, "Manufacturer hardware version", Access::Const, "none (emulated)"));
    e.push(Entry::string(SOFTWARE_VERSION, 0, "Manufacturer software version", Access::Const, env!("CARGO_PKG_VERSION")));
    ObjectDictionary::new(e)
}

/// Controlword bit 8: halt.
pub const HALT_BIT: u16 = 1 << 8;

/// Objects a PDO of the emulated drive can map (CiA 301 allows up to 64).
pub const MAX_MAPPED: usize = 8;

/// CiA 402's predefined mappings, as a drive comes out of the box: RPDO1 the controlword,
/// TPDO1 the statusword, TPDO2 statusword and modes of operation display.
pub fn cia402_predefined_mapping() -> PdoMapping {
    use bridge::canopen::MappedObject;
    let m = |index, bits| MappedObject { index, subindex: 0, bits };
    PdoMapping { rpdo1: vec![m(object::CONTROLWORD, 16)], tpdo1: vec![m(object::STATUSWORD, 16)], tpdo2: vec![m(object::STATUSWORD, 16), m(object::MODES_OF_OPERATION_DISPLAY, 8)] }
}

/// The mapping the dictionary holds now (what the drive uses once started).
pub fn mapping_of(od: &ObjectDictionary) -> PdoMapping {
    use bridge::canopen::MappedObject;
    let list = |map: u16| -> Vec<MappedObject> {
        let n = od.get(map, 0).unwrap_or(0) as usize;
        (1..=n.min(MAX_MAPPED)).map(|k| MappedObject::from_entry(od.get(map, k as u8).unwrap_or(0))).collect()
    };
    PdoMapping { rpdo1: list(object::RPDO1_MAPPING), tpdo1: list(object::TPDO1_MAPPING), tpdo2: list(object::TPDO2_MAPPING) }
}

/// CiA 301's rules for writing PDO parameters, checked before a download is served: only in
/// pre-operational; the COB-ID keeps its identifier (bit 31 disables the PDO, bit 30 is kept
/// as the drive has it); the number of mapped objects and the entries change only while the PDO
/// is disabled, the entries only while that number is 0; every mapped object must exist and
/// fit the PDO's 8 bytes.
pub fn check_pdo_write(od: &ObjectDictionary, operational: bool, index: u16, subindex: u8, value: u32) -> Result<(), AbortCode> {
    check_pdo_write_as(od, operational, index, subindex, value, &Quirks::default())
}

/// As `check_pdo_write`, by a drive with `quirks` (count-zero-first aborts an entry written
/// while the count is not 0 with 0x06010000, as such drives do, where CiA 301 has 0x08000022).
pub fn check_pdo_write_as(od: &ObjectDictionary, operational: bool, index: u16, subindex: u8, value: u32, quirks: &Quirks) -> Result<(), AbortCode> {
    let Some(pdo) = bridge::cob::PDOS.iter().find(|p| p.communication == index || p.mapping == index) else { return Ok(()) };
    if operational {
        return Err(AbortCode::DeviceState);
    }
    let cob = od.get(pdo.communication, 1).unwrap_or(0);
    let disabled = cob & 0x8000_0000 != 0;
    if index == pdo.communication {
        return match subindex {
            1 if value & 0x7FF != cob & 0x7FF => Err(AbortCode::ValueRange),
            2 if !(value <= 240 || value >= 254) => Err(AbortCode::ValueRange),
            _ => Ok(()),
        };
    }
    if !disabled {
        return Err(AbortCode::DeviceState);
    }
    if subindex == 0 {
        let mut bits = 0u32;
        for k in 1..=value.min(MAX_MAPPED as u32) as u8 {
            let o = bridge::canopen::MappedObject::from_entry(od.get(index, k).unwrap_or(0));
            if od.get(o.index, o.subindex).is_none() || o.bits == 0 || o.bits % 8 != 0 {
                return Err(AbortCode::NotMappable);
            }
            bits += o.bits as u32;
        }
        if bits > 64 {
            return Err(AbortCode::MappingTooLong);
        }
        return Ok(());
    }
    if od.get(index, 0).unwrap_or(0) != 0 {
        return Err(if quirks.count_zero_first { AbortCode::UnsupportedAccess } else { AbortCode::DeviceState });
    }
    Ok(())
}

/// The shipped EDS of the emulated drive (regenerate with `plant-emulator eds --out protocol/hexapod-drive.eds`).
pub const SHIPPED_EDS: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/../protocol/hexapod-drive.eds"));

/// The EDS of the emulated drive: node 1, the default mapping, 10 kN rated, 100 kN maximum.
pub fn default_eds() -> String {
    let node = NodeId::new(1).expect("1 is a node id");
    let mapping = PdoMapping::default();
    bridge::files::render_eds(&drive_dictionary(node, &mapping, 10_000, 10_000, 100, &Quirks::default()), 1, &mapping)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// CiA 301's order for re-mapping a PDO, and what breaks it: each step aborted with its
    /// code, by expedited and segmented downloads alike.
    #[test]
    fn pdo_parameters_change_only_in_cia_301s_order_and_only_in_pre_operational() {
        use bridge::sdo::{download_request, download_segment_request, download_segmented_request, parse_response, SdoResponse, SdoServer};
        let node = NodeId::new(3).unwrap();
        let mut od = drive_dictionary(node, &cia402_predefined_mapping(), 10_000, 10_000, 100, &Quirks::default());
        let mut server = SdoServer::new();
        let mut send = |od: &mut ObjectDictionary, operational: bool, request: [u8; 8]| {
            let rules = |od: &ObjectDictionary, index: u16, subindex: u8, data: &[u8]| {
                let mut b = [0u8; 4];
                b[..data.len().min(4)].copy_from_slice(&data[..data.len().min(4)]);
                check_pdo_write(od, operational, index, subindex, u32::from_le_bytes(b))
            };
            match parse_response(3, &server.serve_checked(od, &request, &rules).unwrap()).unwrap() {
                SdoResponse::Aborted { code, .. } => Err(code),
                _ => Ok(()),
            }
        };
        let (comm, map) = (object::TPDO1_COMMUNICATION, object::TPDO1_MAPPING);
        let position = 0x6064_0020u32.to_le_bytes();
        // Operational: nothing changes.
        assert_eq!(send(&mut od, true, download_request(comm, 1, &(0x183u32 | 0x8000_0000).to_le_bytes())), Err(0x0800_0022));
        // Enabled PDO: its count and entries are locked; another identifier is refused.
        assert_eq!(send(&mut od, false, download_request(map, 0, &[0])), Err(0x0800_0022));
        assert_eq!(send(&mut od, false, download_request(comm, 1, &0x190u32.to_le_bytes())), Err(0x0609_0030));
        // The sequence: disable, count 0, entries, count.
        assert_eq!(send(&mut od, false, download_request(comm, 1, &(0x183u32 | 0x8000_0000).to_le_bytes())), Ok(()));
        assert_eq!(send(&mut od, false, download_request(map, 1, &position)), Err(0x0800_0022), "entries only while the count is 0");
        assert_eq!(send(&mut od, false, download_request(map, 0, &[0])), Ok(()));
        // An entry written segmented goes through the same rules (and is accepted here).
        assert_eq!(send(&mut od, false, download_segmented_request(map, 1, 4)), Ok(()));
        assert_eq!(send(&mut od, false, download_segment_request(false, &position, true)), Ok(()));
        assert_eq!(send(&mut od, false, download_request(map, 2, &0x606C_0020u32.to_le_bytes())), Ok(()));
        assert_eq!(send(&mut od, false, download_request(map, 3, &0x7777_0020u32.to_le_bytes())), Ok(()));
        assert_eq!(send(&mut od, false, download_request(map, 0, &[3])), Err(0x0604_0041), "0x7777 does not exist");
        assert_eq!(send(&mut od, false, download_request(map, 3, &0x6041_0010u32.to_le_bytes())), Ok(()));
        assert_eq!(send(&mut od, false, download_request(map, 0, &[3])), Err(0x0604_0042), "80 bits do not fit 8 bytes");
        assert_eq!(send(&mut od, false, download_request(map, 0, &[2])), Ok(()));
        assert_eq!(send(&mut od, false, download_request(comm, 1, &0x183u32.to_le_bytes())), Ok(()));
        assert_eq!(mapping_of(&od).tpdo1, PdoMapping::default().tpdo1);
    }

    #[test]
    fn the_shipped_eds_is_what_the_dictionary_says() {
        assert_eq!(SHIPPED_EDS, default_eds(), "protocol/hexapod-drive.eds drifted: regenerate with `plant-emulator eds --out protocol/hexapod-drive.eds`");
    }

    /// Reads the shipped EDS back as INI and checks it against CiA 301 / CiA 402 as the
    /// standards state them (data types, access, PDO mappability, COB-IDs, the device type of a
    /// CiA 402 servo drive), not against the table it was rendered from.
    #[test]
    fn shipped_eds_says_what_cia_301_and_402_say() {
        let mut sections = std::collections::HashMap::new();
        let mut name = String::new();
        for line in SHIPPED_EDS.lines() {
            if let Some(s) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
                name = s.to_string();
            } else if let Some((k, v)) = line.split_once('=') {
                sections.entry(name.clone()).or_insert_with(std::collections::HashMap::new).insert(k.to_string(), v.to_string());
            }
        }
        let get = |section: &str, key: &str| -> String {
            sections.get(section).and_then(|s| s.get(key)).cloned().unwrap_or_else(|| panic!("EDS lacks {key} in [{section}]"))
        };
        // CiA 301 data type codes: INTEGER16 0x0003, INTEGER32 0x0004, UNSIGNED8 0x0005,
        // UNSIGNED16 0x0006, UNSIGNED32 0x0007, INTEGER8 0x0002.
        let standard = [
            ("1000", "0x0007", "const", "0"),
            ("1001", "0x0005", "ro", "0"),
            ("1017", "0x0006", "rw", "0"),
            ("6040", "0x0006", "rw", "1"),
            ("6041", "0x0006", "ro", "1"),
            ("6060", "0x0002", "rw", "0"),
            ("6061", "0x0002", "ro", "0"),
            ("6064", "0x0004", "ro", "1"),
            ("606C", "0x0004", "ro", "1"),
            ("6071", "0x0003", "rw", "1"),
            ("6072", "0x0006", "rw", ""),
            ("6076", "0x0007", "rw", ""),
        ];
        for (index, data_type, access, mappable) in standard {
            assert_eq!(get(index, "DataType"), data_type, "[{index}] DataType");
            assert_eq!(get(index, "AccessType"), access, "[{index}] AccessType");
            // (Whether the limits 0x6072/0x6076 are mappable is the drive's choice.)
            if !mappable.is_empty() {
                assert_eq!(get(index, "PDOMapping"), mappable, "[{index}] PDOMapping");
            }
        }
        // Device profile 402 (0x0192) in the low word, bit 17 of the high word: servo drive.
        let device = u32::from_str_radix(get("1000", "DefaultValue").trim_start_matches("0x"), 16).unwrap();
        assert_eq!((device & 0xFFFF, device >> 16 & 0x2), (402, 0x2));
        // The predefined connection set's COB-IDs, relative to the node id.
        assert_eq!(get("1400sub1", "DefaultValue"), "$NODEID+0x200");
        assert_eq!(get("1800sub1", "DefaultValue"), "$NODEID+0x180");
        assert_eq!(get("1801sub1", "DefaultValue"), "$NODEID+0x280");
        // Mapping entries are index << 16 | subindex << 8 | bits: position actual, 32 bits.
        assert_eq!(get("1A00sub1", "DefaultValue"), "0x60640020");
        assert_eq!(get("1600sub2", "DefaultValue"), "0x60710010");
    }
}
