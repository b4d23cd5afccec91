//! The protocol as files for other tools: a DBC of the cyclic frames (with scaling), rendered
//! from the code's own tables (`cob`, `PdoMapping`, `PdoScaling`), and the EDS renderer for any
//! object dictionary (the emulated drive's EDS is the plant emulator's: `plant-emulator eds`).

use std::fmt::Write;

use crate::canopen::{object, BusConfig, PdoMapping};
use crate::scaling::PdoScaling;
use crate::sdo::{Access, ObjectDictionary};

/// The shipped copy (regenerate with `hil-bridge export dbc`).
pub const SHIPPED_DBC: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/../../protocol/hexapod.dbc"));

/// One DBC signal of a mapped object: (name, unit, factor, signed).
fn signal_of(index: u16, scaling: &PdoScaling) -> (&'static str, &'static str, f64, bool) {
    match index {
        object::CONTROLWORD => ("Controlword", "", 1.0, false),
        object::STATUSWORD => ("Statusword", "", 1.0, false),
        object::TARGET_TORQUE => ("TargetForce", "N", scaling.rated_force_n / 1000.0, true),
        object::POSITION_ACTUAL_VALUE => ("PositionActual", "m", scaling.position_m_per_increment, true),
        object::VELOCITY_ACTUAL_VALUE => ("VelocityActual", "m/s", scaling.position_m_per_increment, true),
        _ => ("Object", "", 1.0, false),
    }
}

fn dbc_number(v: f64) -> String {
    let s = format!("{v}");
    if s.contains('e') { format!("{v:E}") } else { s }
}

pub fn render_dbc(bus: &BusConfig, mapping: &PdoMapping, scaling: &PdoScaling) -> String {
    let mut out = String::new();
    let nodes: Vec<String> = bus.nodes.iter().map(|n| format!("Drive{}", n.get())).collect();
    let _ = writeln!(out, "VERSION \"hexapod-hil-bridge\"\n\nNS_ :\n\nBS_:\n\nBU_: Controller {}\n", nodes.join(" "));
    let _ = writeln!(out, "BO_ {} {}: 0 Controller\n", crate::cob::SYNC.base, crate::cob::SYNC.name);
    for n in &bus.nodes {
        let node = n.get() as u32;
        let drive = format!("Drive{node}");
        for pdo in crate::cob::PDOS {
            let (name, base, objects) = (pdo.frame.name, pdo.frame.base, mapping.objects_of(&pdo));
            let (sender, receiver) = match pdo.frame.sender {
                crate::cob::Sender::Controller => ("Controller", drive.as_str()),
                crate::cob::Sender::Drive => (drive.as_str(), "Controller"),
            };
            let len: usize = objects.iter().map(|o| o.bits as usize / 8).sum();
            let _ = writeln!(out, "BO_ {} {name}_{drive}: {len} {sender}", base as u32 + node);
            let mut start = 0u32;
            for o in objects.iter() {
                let (sig, unit, factor, signed) = signal_of(o.index, scaling);
                let bits = o.bits as u32;
                let (min, max) = if signed {
                    (-(2f64.powi(bits as i32 - 1)) * factor, (2f64.powi(bits as i32 - 1) - 1.0) * factor)
                } else {
                    (0.0, (2f64.powi(bits as i32) - 1.0) * factor)
                };
                let _ = writeln!(
                    out,
                    " SG_ {sig}_{node} : {start}|{bits}@1{} ({},0) [{}|{}] \"{unit}\" {receiver}",
                    if signed { '-' } else { '+' },
                    dbc_number(factor),
                    dbc_number(min),
                    dbc_number(max)
                );
                start += bits;
            }
            let _ = writeln!(out);
        }
    }
    out
}

fn eds_access(a: Access) -> &'static str {
    match a {
        Access::ReadOnly => "ro",
        Access::ReadWrite => "rw",
        Access::Const => "const",
    }
}

/// COB-ID defaults written relative to the node id, as EDS files do.
fn eds_default(index: u16, subindex: u8, value: u32, node: u32) -> String {
    let is_cob = matches!(index, object::RPDO1_COMMUNICATION | object::TPDO1_COMMUNICATION | object::TPDO2_COMMUNICATION) && subindex == 1;
    if is_cob || (index == object::IDENTITY && subindex == 4) {
        format!("$NODEID+0x{:X}", value - node)
    } else {
        format!("0x{value:X}")
    }
}

/// The EDS of the emulated drive (node-independent: COB-IDs and the serial number as $NODEID+x).
pub fn render_eds(od: &ObjectDictionary, node: u32, mapping: &PdoMapping) -> String {
    let mut out = String::new();
    let vendor = od.get(object::IDENTITY, 1).unwrap_or(0);
    let product = od.get(object::IDENTITY, 2).unwrap_or(0);
    let revision = od.get(object::IDENTITY, 3).unwrap_or(0);
    let _ = writeln!(out, "[FileInfo]\nFileName=hexapod-drive.eds\nFileVersion=1\nFileRevision=0\nEDSVersion=4.0\nDescription=Emulated CiA 402 linear drive of the hexapod HIL bridge (cyclic synchronous torque: force)\nCreatedBy=hexapod-hil-bridge\n");
    let _ = writeln!(out, "[DeviceInfo]\nVendorName=hexapod-hil-bridge\nVendorNumber=0x{vendor:08X}\nProductName=Emulated leg drive\nProductNumber=0x{product:08X}\nRevisionNumber=0x{revision:08X}\nBaudRate_1000=1\nSimpleBootUpSlave=1\nSimpleBootUpMaster=0\nGranularity=8\nDynamicChannelsSupported=0\nGroupMessaging=0\nNrOfRXPDO=1\nNrOfTXPDO=2\nLSS_Supported=0\n");
    let mut indices: Vec<u16> = od.entries.iter().map(|e| e.index).collect();
    indices.dedup();
    let mandatory = [object::DEVICE_TYPE, object::ERROR_REGISTER, object::IDENTITY];
    let optional: Vec<u16> = indices.iter().copied().filter(|i| !mandatory.contains(i) && *i < 0x6000).collect();
    let profile: Vec<u16> = indices.iter().copied().filter(|i| *i >= 0x6000).collect();
    let _ = writeln!(out, "[MandatoryObjects]\nSupportedObjects={}", mandatory.len());
    for (k, i) in mandatory.iter().enumerate() {
        let _ = writeln!(out, "{}=0x{i:04X}", k + 1);
    }
    let _ = writeln!(out, "\n[OptionalObjects]\nSupportedObjects={}", optional.len() + profile.len());
    for (k, i) in optional.iter().chain(profile.iter()).enumerate() {
        let _ = writeln!(out, "{}=0x{i:04X}", k + 1);
    }
    let _ = writeln!(out, "\n[ManufacturerObjects]\nSupportedObjects=0\n");
    let mapped: Vec<u16> = mapping.rpdo1.iter().chain(&mapping.tpdo1).chain(&mapping.tpdo2).map(|o| o.index).collect();
    for index in indices {
        let subs: Vec<_> = od.entries.iter().filter(|e| e.index == index).collect();
        let entry = |out: &mut String, e: &crate::sdo::Entry, section: String| {
            let _ = writeln!(
                out,
                "[{section}]\nParameterName={}\nObjectType=0x7\nDataType=0x{:04X}\nAccessType={}\nDefaultValue={}\nPDOMapping={}\n",
                e.name,
                e.data_type as u16,
                eds_access(e.access),
                if e.data_type == crate::sdo::DataType::VisibleString { String::from_utf8_lossy(&e.text).into_owned() } else { eds_default(e.index, e.subindex, e.value, node) },
                if mapped.contains(&e.index) { 1 } else { 0 }
            );
        };
        if subs.len() == 1 && subs[0].subindex == 0 {
            entry(&mut out, subs[0], format!("{index:04X}"));
        } else {
            let record = if (0x1400..0x1C00).contains(&index) || index == object::IDENTITY { "0x9" } else { "0x8" };
            let _ = writeln!(out, "[{index:04X}]\nParameterName={}\nObjectType={record}\nSubNumber={}\n", eds_record_name(index), subs.len());
            for e in subs {
                entry(&mut out, e, format!("{index:04X}sub{:X}", e.subindex));
            }
        }
    }
    out
}

fn eds_record_name(index: u16) -> &'static str {
    match index {
        object::HEARTBEAT_CONSUMER_TIME => "Consumer heartbeat time",
        object::IDENTITY => "Identity object",
        object::RPDO1_COMMUNICATION => "RPDO1 communication parameter",
        object::RPDO1_MAPPING => "RPDO1 mapping parameter",
        object::TPDO1_COMMUNICATION => "TPDO1 communication parameter",
        object::TPDO2_COMMUNICATION => "TPDO2 communication parameter",
        object::TPDO1_MAPPING => "TPDO1 mapping parameter",
        object::TPDO2_MAPPING => "TPDO2 mapping parameter",
        _ => "Record",
    }
}

/// The default files: six drives, the default mapping, 0.1 µm, 10 kN rated, 100 kN maximum.
pub fn default_dbc() -> String {
    render_dbc(&BusConfig::default_six(), &PdoMapping::default(), &PdoScaling::new(crate::scaling::DEFAULT_POSITION_M_PER_INCREMENT, 10_000.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_dbc_is_what_the_tables_say() {
        assert_eq!(SHIPPED_DBC, default_dbc(), "protocol/hexapod.dbc drifted: regenerate with `hil-bridge export dbc`");
    }

    /// Parses the shipped DBC with an independent parser (can-dbc) and checks every frame and
    /// signal against the decoder's layout and the PDO scaling.
    #[test]
    fn shipped_dbc_parses_and_matches_the_decoder_and_the_scaling() {
        let dbc = can_dbc::Dbc::try_from(SHIPPED_DBC).unwrap_or_else(|e| panic!("protocol/hexapod.dbc does not parse: {e:?}"));
        let l = BusConfig::default_six().layout;
        let scaling = PdoScaling::new(1e-7, 10_000.0);
        assert_eq!(dbc.messages.len(), 1 + 6 * 3);
        let message = |id: u32| dbc.messages.iter().find(|m| m.id.raw() == id).unwrap_or_else(|| panic!("no frame {id:#x}"));
        let signal = |m: &can_dbc::Message, name: &str| -> (u64, u64, f64) {
            let s = m.signals.iter().find(|s| s.name == name).unwrap_or_else(|| panic!("no signal {name}"));
            (s.start_bit, s.size, s.factor)
        };
        for n in 1..=6u32 {
            let t = message(0x180 + n);
            assert_eq!(t.size as usize, l.tpdo1_len);
            assert_eq!(signal(t, &format!("PositionActual_{n}")), ((l.position_at * 8) as u64, 32, scaling.position_m_per_increment));
            assert_eq!(signal(t, &format!("VelocityActual_{n}")), ((l.velocity_at * 8) as u64, 32, scaling.position_m_per_increment));
            let r = message(0x200 + n);
            assert_eq!(r.size as usize, l.rpdo1_len);
            assert_eq!(signal(r, &format!("TargetForce_{n}")), ((l.target_torque_at * 8) as u64, 16, scaling.decode_force(1)));
            assert_eq!(signal(r, &format!("Controlword_{n}")), ((l.controlword_at * 8) as u64, 16, 1.0));
            assert_eq!(message(0x280 + n).size as usize, l.tpdo2_len);
        }
    }
}
