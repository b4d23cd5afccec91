//! Vendor behaviours of CiA 402 drives as they are in the field, named and combinable: each is a
//! small, documented deviation of the emulated drive from the ideal one (which is what a drive
//! without any does). A controller is tested against them (`tests/tests/hil/drive_behaviours.rs`);
//! `plant-emulator --quirks NAME[,NAME...]` gives them to every drive, a drive profile file
//! (`--drive-profile FILE`, examples in `protocol/drives/`) per node.

use std::collections::HashMap;
use std::path::Path;

use bridge::ConfigError;
use hexapod_plant::{ActuatorSpec, LegActuators};
use serde::Deserialize;

/// One behaviour, with its parameter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quirk {
    /// The drive powers up in Fault (EMCY 0x3220, DC link under-voltage) and must be reset.
    FaultAtBoot,
    /// A fault reset (rising edge of controlword bit 7) takes this long (ms) to leave Fault.
    FaultResetDelay(u32),
    /// Quick stop option code 0x605A (CiA 402: 0 disable drive function, 1–4 stop then Switch
    /// on disabled by itself, 5–8 stop and stay in Quick stop active).
    QuickStopOption(u8),
    /// Modes of operation display 0x6061 reads −1 for this long (ms) after a mode is written.
    SlowModeSwitch(u32),
    /// A mode change (0x6060) is refused (abort 0x08000022) while controlword bit 8 (halt) is
    /// set; the drive powers up with the halt bit set, as a previous master left it.
    HaltBlocksModeChange,
    /// The drive leaves Switch on disabled only once a mode of operation has been written.
    ModeBeforeEnable,
    /// Writing a PDO mapping entry while the mapping's count is not 0 aborts 0x06010000.
    CountZeroFirst,
    /// The TPDO mappings are fixed: every write to 0x1A00/0x1A01 aborts 0x06010002 (read only).
    FixedTpdoMapping,
    /// Every SDO answer comes this long (ms) after its request.
    SlowSdo(u32),
    /// Identity 0x1018:3 (revision number) holds this value.
    IdentityRevision(u32),
    /// The drive boots (and says so) this long (ms) after power-up; until then it is silent.
    LateBoot(u32),
    /// No boot-up message: the drive was already running (its heartbeats still come).
    NoBootUp,
    /// An NMT reset (node or communication) takes this long (ms): silent and deaf until its
    /// boot-up ends it.
    SlowReset(u32),
    /// No heartbeat producer (0x1017 absent): the drive supports node guarding only.
    GuardingOnly,
    /// Once operational, the drive faults (EMCY 0x8100) after this many periods without SYNC,
    /// in any CiA 402 state.
    SyncAlarm(u32),
    /// A synchronous RPDO1 (transmission type 0..=240) acts on receipt anyway, not at the SYNC.
    RpdoOnReceipt,
    /// Each LSS answer comes after a delay of the drive's own, drawn in
    /// [`LSS_ANSWER_MIN`, this many ms] (0: at once), as CANopenNode slaves answer one by one.
    LssSpread(u32),
}

/// A behaviour's name, its parameter's unit (None: no parameter) and what it does.
pub const QUIRKS: [(&str, Option<&str>, &str); 17] = [
    ("fault-at-boot", None, "powers up in Fault (EMCY 0x3220): a fault reset is needed"),
    ("fault-reset-delay", Some("MS"), "a fault reset takes MS ms to leave Fault"),
    ("quick-stop-option", Some("N"), "0x605A = N (0-4: quick stop ends in Switch on disabled by itself; 5-8: stays in Quick stop active)"),
    ("slow-mode-switch", Some("MS"), "0x6061 reads -1 for MS ms after a mode is written"),
    ("halt-blocks-mode-change", None, "0x6060 refused while controlword bit 8 (halt) is set; powers up with it set"),
    ("mode-before-enable", None, "leaves Switch on disabled only once 0x6060 has been written"),
    ("count-zero-first", None, "a mapping entry written while the count is not 0 aborts 0x06010000"),
    ("fixed-tpdo-mapping", None, "TPDO mappings 0x1A00/0x1A01 are read only (abort 0x06010002)"),
    ("slow-sdo", Some("MS"), "every SDO answer comes MS ms late"),
    ("identity-revision", Some("N"), "0x1018:3 revision number = N"),
    ("late-boot", Some("MS"), "boots MS ms after power-up, silent until then"),
    ("no-boot-up", None, "sends no boot-up message (already running); heartbeats still come"),
    ("slow-reset", Some("MS"), "an NMT reset takes MS ms: silent and deaf until its boot-up"),
    ("guarding-only", None, "no heartbeat (0x1017 absent): node guarding only"),
    ("sync-alarm", Some("N"), "once operational, faults after N periods without SYNC"),
    ("rpdo-on-receipt", None, "a synchronous RPDO1 acts on receipt, not at the SYNC"),
    ("lss-spread", Some("MS"), "each LSS answer comes 0.2..=MS ms late, every drive its own delay (default 3; 0: at once)"),
];

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum QuirkError {
    #[error("unknown drive behaviour {0:?} (known: {known})", known = QUIRKS.iter().map(|(n, p, _)| match p { Some(p) => format!("{n}:{p}"), None => n.to_string() }).collect::<Vec<_>>().join(", "))]
    Unknown(String),
    #[error("drive behaviour {name:?} needs a value: {name}:{unit}")]
    MissingValue { name: String, unit: &'static str },
    #[error("drive behaviour {name:?} takes no value, got {value:?}")]
    UnexpectedValue { name: String, value: String },
    #[error("drive behaviour {name:?}: {value:?} is not {expected}")]
    BadValue { name: String, value: String, expected: &'static str },
}

impl std::str::FromStr for Quirk {
    type Err = QuirkError;
    fn from_str(text: &str) -> Result<Quirk, QuirkError> {
        let text = text.trim();
        let (name, value) = match text.split_once(':') {
            Some((n, v)) => (n.trim(), Some(v.trim())),
            None => (text, None),
        };
        let Some((_, unit, _)) = QUIRKS.iter().find(|(n, _, _)| *n == name) else { return Err(QuirkError::Unknown(name.to_string())) };
        let number = |expected: &'static str, max: u32| -> Result<u32, QuirkError> {
            let Some(v) = value else { return Err(QuirkError::MissingValue { name: name.to_string(), unit: unit.unwrap_or("") }) };
            let parsed = match v.strip_prefix("0x").or_else(|| v.strip_prefix("0X")) {
                Some(hex) => u32::from_str_radix(hex, 16).ok(),
                None => v.parse::<u32>().ok(),
            };
            parsed.filter(|n| *n <= max).ok_or_else(|| QuirkError::BadValue { name: name.to_string(), value: v.to_string(), expected })
        };
        if unit.is_none() {
            if let Some(v) = value {
                return Err(QuirkError::UnexpectedValue { name: name.to_string(), value: v.to_string() });
            }
        }
        const MS: &str = "a time in ms (0..=600000)";
        Ok(match name {
            "fault-at-boot" => Quirk::FaultAtBoot,
            "fault-reset-delay" => Quirk::FaultResetDelay(number(MS, 600_000)?),
            "quick-stop-option" => Quirk::QuickStopOption(number("a CiA 402 quick stop option code 0..=8", 8)? as u8),
            "slow-mode-switch" => Quirk::SlowModeSwitch(number(MS, 600_000)?),
            "halt-blocks-mode-change" => Quirk::HaltBlocksModeChange,
            "mode-before-enable" => Quirk::ModeBeforeEnable,
            "count-zero-first" => Quirk::CountZeroFirst,
            "fixed-tpdo-mapping" => Quirk::FixedTpdoMapping,
            "slow-sdo" => Quirk::SlowSdo(number(MS, 600_000)?),
            "identity-revision" => Quirk::IdentityRevision(number("a revision number (u32)", u32::MAX)?),
            "late-boot" => Quirk::LateBoot(number(MS, 600_000)?),
            "no-boot-up" => Quirk::NoBootUp,
            "slow-reset" => Quirk::SlowReset(number(MS, 600_000)?),
            "guarding-only" => Quirk::GuardingOnly,
            "sync-alarm" => Quirk::SyncAlarm(number("a number of periods (1..=1000)", 1000).and_then(|n| if n == 0 { Err(QuirkError::BadValue { name: name.to_string(), value: "0".into(), expected: "a number of periods (1..=1000)" }) } else { Ok(n) })?),
            "rpdo-on-receipt" => Quirk::RpdoOnReceipt,
            "lss-spread" => Quirk::LssSpread(number("a time in ms (0..=1000)", 1000)?),
            _ => unreachable!("every name of QUIRKS is matched"),
        })
    }
}

impl std::fmt::Display for Quirk {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Quirk::FaultAtBoot => write!(f, "fault-at-boot"),
            Quirk::FaultResetDelay(ms) => write!(f, "fault-reset-delay:{ms}"),
            Quirk::QuickStopOption(n) => write!(f, "quick-stop-option:{n}"),
            Quirk::SlowModeSwitch(ms) => write!(f, "slow-mode-switch:{ms}"),
            Quirk::HaltBlocksModeChange => write!(f, "halt-blocks-mode-change"),
            Quirk::ModeBeforeEnable => write!(f, "mode-before-enable"),
            Quirk::CountZeroFirst => write!(f, "count-zero-first"),
            Quirk::FixedTpdoMapping => write!(f, "fixed-tpdo-mapping"),
            Quirk::SlowSdo(ms) => write!(f, "slow-sdo:{ms}"),
            Quirk::IdentityRevision(n) => write!(f, "identity-revision:{n}"),
            Quirk::LateBoot(ms) => write!(f, "late-boot:{ms}"),
            Quirk::NoBootUp => write!(f, "no-boot-up"),
            Quirk::SlowReset(ms) => write!(f, "slow-reset:{ms}"),
            Quirk::GuardingOnly => write!(f, "guarding-only"),
            Quirk::SyncAlarm(n) => write!(f, "sync-alarm:{n}"),
            Quirk::RpdoOnReceipt => write!(f, "rpdo-on-receipt"),
            Quirk::LssSpread(ms) => write!(f, "lss-spread:{ms}"),
        }
    }
}

/// What one drive does differently from the ideal drive (`Default`: nothing).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Quirks {
    pub fault_at_boot: bool,
    pub fault_reset_delay_ms: u32,
    /// None: the ideal drive's 0x605A = 6 (quick stop ramp, stay in Quick stop active).
    pub quick_stop_option: Option<u8>,
    pub slow_mode_switch_ms: u32,
    pub halt_blocks_mode_change: bool,
    pub mode_before_enable: bool,
    pub count_zero_first: bool,
    pub fixed_tpdo_mapping: bool,
    pub slow_sdo_ms: u32,
    pub identity_revision: Option<u32>,
    pub late_boot_ms: u32,
    pub no_boot_up: bool,
    pub slow_reset_ms: u32,
    pub guarding_only: bool,
    pub sync_alarm_periods: Option<u32>,
    pub rpdo_on_receipt: bool,
    /// None: the field's drive, answering LSS within [`LSS_ANSWER_MIN`, `LSS_ANSWER_MAX`].
    pub lss_spread_ms: Option<u32>,
}

/// The ideal drive's quick stop option: quick stop ramp, then stay in Quick stop active.
pub const IDEAL_QUICK_STOP_OPTION: u8 = 6;

/// A drive's LSS answer comes this long after the request at the earliest (the default window
/// 0.2–3 ms stands for real CANopenNode slaves, each answering at its own time: six of them were
/// measured spread over up to 3.5 ms).
pub const LSS_ANSWER_MIN: std::time::Duration = std::time::Duration::from_micros(200);
/// ... and this long at the latest, unless `lss-spread` says otherwise.
pub const LSS_ANSWER_MAX: std::time::Duration = std::time::Duration::from_millis(3);

impl Quirks {
    /// These behaviours together (a later one of the same name wins).
    pub fn of(list: &[Quirk]) -> Quirks {
        let mut q = Quirks::default();
        for quirk in list {
            q.add(*quirk);
        }
        q
    }

    pub fn add(&mut self, quirk: Quirk) {
        match quirk {
            Quirk::FaultAtBoot => self.fault_at_boot = true,
            Quirk::FaultResetDelay(ms) => self.fault_reset_delay_ms = ms,
            Quirk::QuickStopOption(n) => self.quick_stop_option = Some(n),
            Quirk::SlowModeSwitch(ms) => self.slow_mode_switch_ms = ms,
            Quirk::HaltBlocksModeChange => self.halt_blocks_mode_change = true,
            Quirk::ModeBeforeEnable => self.mode_before_enable = true,
            Quirk::CountZeroFirst => self.count_zero_first = true,
            Quirk::FixedTpdoMapping => self.fixed_tpdo_mapping = true,
            Quirk::SlowSdo(ms) => self.slow_sdo_ms = ms,
            Quirk::IdentityRevision(n) => self.identity_revision = Some(n),
            Quirk::LateBoot(ms) => self.late_boot_ms = ms,
            Quirk::NoBootUp => self.no_boot_up = true,
            Quirk::SlowReset(ms) => self.slow_reset_ms = ms,
            Quirk::GuardingOnly => self.guarding_only = true,
            Quirk::SyncAlarm(n) => self.sync_alarm_periods = Some(n),
            Quirk::RpdoOnReceipt => self.rpdo_on_receipt = true,
            Quirk::LssSpread(ms) => self.lss_spread_ms = Some(ms),
        }
    }

    /// The earliest and latest delay of this drive's LSS answers (ns): `lss-spread:0` answers
    /// at once.
    pub fn lss_answer_window_ns(&self) -> (u64, u64) {
        let max_ns = self.lss_spread_ms.map_or(LSS_ANSWER_MAX.as_nanos() as u64, |ms| ms as u64 * 1_000_000);
        ((LSS_ANSWER_MIN.as_nanos() as u64).min(max_ns), max_ns)
    }

    /// 0x605A as the drive holds it.
    pub fn quick_stop_option_code(&self) -> u8 {
        self.quick_stop_option.unwrap_or(IDEAL_QUICK_STOP_OPTION)
    }

    /// Whether a quick stop ends in Switch on disabled by itself (0x605A 0–4).
    pub fn quick_stop_ends_disabled(&self) -> bool {
        self.quick_stop_option_code() <= 4
    }
}

/// `a,b:3,c`: behaviours separated by commas.
pub fn parse_list(text: &str) -> Result<Vec<Quirk>, QuirkError> {
    text.split(',').filter(|s| !s.trim().is_empty()).map(str::parse).collect()
}

/// clap's value parser for `--quirks`.
pub fn quirk_list(text: &str) -> Result<Vec<Quirk>, String> {
    parse_list(text).map_err(|e| e.to_string())
}

/// A drive profile file: the behaviours of every drive and of single nodes, and the actuators
/// behind them (an actuator file's format, `hexapod_plant::actuator_file`).
///
/// ```toml
/// quirks = ["fault-at-boot", "fault-reset-delay:200"]   # every drive
/// actuator = "ballscrew-servo"                          # or a file, or an [actuator] table
/// [node.3]
/// quirks = ["slow-sdo:25"]                              # node 3 as well
/// [node.3.actuator]
/// coulomb_n = 400.0                                     # node 3's actuator differs in this
/// ```
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DriveProfile {
    pub all: Vec<Quirk>,
    pub nodes: HashMap<u8, Vec<Quirk>>,
    /// Every drive's actuator (None: `--actuator`'s, else ideal).
    pub actuator: Option<ActuatorSpec>,
    /// Single nodes' actuator fields, over every drive's.
    pub node_actuators: Vec<(u8, toml::Table)>,
    /// The file it came from, for errors.
    pub file: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ProfileFile {
    #[serde(default)]
    quirks: Vec<String>,
    actuator: Option<toml::Value>,
    #[serde(default)]
    node: HashMap<String, NodeFile>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct NodeFile {
    #[serde(default)]
    quirks: Vec<String>,
    actuator: Option<toml::Table>,
}

impl DriveProfile {
    /// The same behaviours for every drive.
    pub fn every_drive(all: Vec<Quirk>) -> DriveProfile {
        DriveProfile { all, ..DriveProfile::default() }
    }

    pub fn load(path: &Path) -> Result<DriveProfile, ConfigError> {
        DriveProfile::parse(&ConfigError::read(path)?, &path.display().to_string(), path.parent())
    }

    pub fn from_toml_str(text: &str, file: &str) -> Result<DriveProfile, ConfigError> {
        DriveProfile::parse(text, file, None)
    }

    /// `dir`: where an `actuator = "FILE"` is looked for (the profile's own directory).
    fn parse(text: &str, file: &str, dir: Option<&Path>) -> Result<DriveProfile, ConfigError> {
        let f: ProfileFile = ConfigError::parse(text, file)?;
        let invalid = |field: String, reason: String| ConfigError::Invalid { file: file.to_string(), field, reason };
        let list = |field: &str, items: &[String]| -> Result<Vec<Quirk>, ConfigError> {
            items.iter().enumerate().map(|(k, s)| s.parse::<Quirk>().map_err(|e| invalid(format!("{field}[{k}]"), e.to_string()))).collect()
        };
        let all = list("quirks", &f.quirks)?;
        let mut nodes = HashMap::new();
        let mut node_actuators = Vec::new();
        for (key, n) in &f.node {
            let id = key.parse::<u8>().ok().filter(|n| (1..=127).contains(n)).ok_or_else(|| invalid(format!("node.{key}"), format!("{key:?} is not a node id 1..=127")))?;
            nodes.insert(id, list(&format!("node.{key}.quirks"), &n.quirks)?);
            if let Some(t) = &n.actuator {
                node_actuators.push((id, t.clone()));
            }
        }
        node_actuators.sort_by_key(|(id, _)| *id);
        let actuator = match f.actuator {
            None => None,
            Some(toml::Value::String(name)) => {
                let path = if hexapod_plant::actuator_file::PRESETS.iter().any(|(p, _)| *p == name) { name } else { dir.map_or(name.clone(), |d| d.join(&name).display().to_string()) };
                Some(ActuatorSpec::load(&path).map_err(|e| invalid("actuator".into(), e.to_string()))?)
            }
            Some(toml::Value::Table(t)) => Some(ActuatorSpec::from_table(t, &format!("{file} [actuator]")).map_err(|e| invalid("actuator".into(), e.to_string()))?),
            Some(other) => return Err(invalid("actuator".into(), format!("must be a preset's name, a file or a table, got {}", other.type_str()))),
        };
        Ok(DriveProfile { all, nodes, actuator, node_actuators, file: Some(file.to_string()) })
    }

    /// The six legs' actuators, leg i behind `nodes[i]`: the profile's (or `flag`'s, the
    /// `--actuator` given beside it) with its nodes' own fields over them. Checked, naming the
    /// file and the field; a profile and a flag that both name one are refused.
    pub fn actuators(&self, nodes: &[u8], flag: Option<&str>) -> Result<Option<LegActuators>, String> {
        let file = self.file.as_deref().unwrap_or("drive profile");
        let spec = match (&self.actuator, flag) {
            (Some(_), Some(f)) => return Err(format!("--actuator {f}: {file} names the actuators already (actuator); give one of the two")),
            (Some(s), None) => Some(s.clone()),
            (None, Some(f)) => Some(ActuatorSpec::load(f).map_err(|e| format!("--actuator: {e}"))?),
            (None, None) => None,
        };
        let mut overrides = Vec::new();
        for (node, fields) in &self.node_actuators {
            let leg = nodes.iter().position(|n| n == node).ok_or_else(|| format!("{file}: node.{node}.actuator: node {node} is not one of the bus's drives ({nodes:?})"))?;
            overrides.push((leg, format!("node.{node}.actuator"), fields.clone()));
        }
        match spec {
            None if overrides.is_empty() => Ok(None),
            None => Err(format!("{file}: {}: sets an actuator's fields, but neither the profile (actuator) nor --actuator names the actuator they change", overrides[0].1)),
            Some(spec) => spec.resolve(&overrides).map_err(|e| if overrides.is_empty() { e.to_string() } else { format!("{file} over {e}") }),
        }
    }

    /// Everything `other` says, after what this one says.
    pub fn merged(mut self, other: DriveProfile) -> DriveProfile {
        self.all.extend(other.all);
        self.actuator = other.actuator.or(self.actuator);
        self.node_actuators.extend(other.node_actuators);
        for (node, list) in other.nodes {
            self.nodes.entry(node).or_default().extend(list);
        }
        self
    }

    /// What node `node` does: every drive's behaviours, then its own.
    pub fn quirks_of(&self, node: u8) -> Quirks {
        let mut q = Quirks::of(&self.all);
        for quirk in self.nodes.get(&node).into_iter().flatten() {
            q.add(*quirk);
        }
        q
    }

    /// No vendor behaviour on any drive (the actuators aside).
    pub fn is_ideal(&self) -> bool {
        self.all.is_empty() && self.nodes.values().all(Vec::is_empty)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_named_behaviour_parses_and_prints_back() {
        for (name, unit, _) in QUIRKS {
            let text = match unit {
                Some("N") if name == "quick-stop-option" => format!("{name}:3"),
                Some(_) => format!("{name}:25"),
                None => name.to_string(),
            };
            let q: Quirk = text.parse().unwrap_or_else(|e| panic!("{text}: {e}"));
            assert_eq!(q.to_string(), text);
        }
    }

    #[test]
    fn bad_behaviours_are_named() {
        assert_eq!("fault-at-bot".parse::<Quirk>(), Err(QuirkError::Unknown("fault-at-bot".into())));
        assert!(matches!("slow-sdo".parse::<Quirk>(), Err(QuirkError::MissingValue { .. })));
        assert!(matches!("no-boot-up:3".parse::<Quirk>(), Err(QuirkError::UnexpectedValue { .. })));
        assert!(matches!("quick-stop-option:9".parse::<Quirk>(), Err(QuirkError::BadValue { .. })));
        assert!(matches!("sync-alarm:0".parse::<Quirk>(), Err(QuirkError::BadValue { .. })));
        let e = parse_list("late-boot:20,slow-sdo:x").unwrap_err().to_string();
        assert!(e.contains("slow-sdo") && e.contains("\"x\""), "{e}");
    }

    #[test]
    fn a_profile_gives_every_drive_its_behaviours_and_a_node_its_own() {
        let p = DriveProfile::from_toml_str("quirks = [\"fault-at-boot\"]\n[node.3]\nquirks = [\"slow-sdo:25\", \"quick-stop-option:2\"]\n", "t.toml").unwrap();
        assert_eq!(p.quirks_of(1), Quirks { fault_at_boot: true, ..Quirks::default() });
        assert_eq!(p.quirks_of(3), Quirks { fault_at_boot: true, slow_sdo_ms: 25, quick_stop_option: Some(2), ..Quirks::default() });
        assert!(p.quirks_of(3).quick_stop_ends_disabled() && !p.quirks_of(1).quick_stop_ends_disabled());
        let e = DriveProfile::from_toml_str("[node.3]\nquirks = [\"slow-sdo\"]\n", "t.toml").unwrap_err().to_string();
        assert!(e.contains("t.toml") && e.contains("node.3.quirks[0]"), "{e}");
        let e = DriveProfile::from_toml_str("[node.200]\nquirks = []\n", "t.toml").unwrap_err().to_string();
        assert!(e.contains("node.200"), "{e}");
    }

    #[test]
    fn a_profile_sets_every_drives_actuator_and_a_nodes_own_fields() {
        let nodes = [11, 12, 13, 14, 15, 16];
        let p = DriveProfile::from_toml_str("actuator = \"ballscrew-servo\"\n[node.13.actuator]\ncoulomb_n = 400.0\nbreakaway_n = 600.0\n", "p.toml").unwrap();
        let legs = p.actuators(&nodes, None).unwrap().unwrap();
        let base = *hexapod_plant::load_actuator("ballscrew-servo").unwrap().unwrap().leg(0);
        assert_eq!(legs.leg(2), &hexapod_plant::ActuatorParams { coulomb_n: 400.0, breakaway_n: 600.0, ..base }, "node 13 is the third drive");
        assert!([0, 1, 3, 4, 5].iter().all(|&i| legs.leg(i) == &base));
        // The same node's fields over `--actuator`'s when the profile names none.
        let only_node = DriveProfile::from_toml_str("[node.13.actuator]\ncoulomb_n = 400.0\nbreakaway_n = 600.0\n", "n.toml").unwrap();
        assert_eq!(only_node.actuators(&nodes, Some("ballscrew-servo")).unwrap(), Some(legs));
        let refused = |p: &DriveProfile, flag: Option<&str>| p.actuators(&nodes, flag).unwrap_err();
        assert!(refused(&p, Some("ideal")).contains("--actuator ideal: p.toml names the actuators already"), "{}", refused(&p, Some("ideal")));
        assert!(refused(&only_node, None).contains("n.toml: node.13.actuator: sets an actuator's fields, but neither"), "{}", refused(&only_node, None));
        let elsewhere = DriveProfile::from_toml_str("actuator = \"ballscrew-servo\"\n[node.3.actuator]\ncoulomb_n = 1.0\n", "e.toml").unwrap();
        assert!(refused(&elsewhere, None).contains("e.toml: node.3.actuator: node 3 is not one of the bus's drives"), "{}", refused(&elsewhere, None));
        let negative = DriveProfile::from_toml_str("actuator = \"ballscrew-servo\"\n[node.12.actuator]\nviscous_n_s_per_m = -1.0\n", "v.toml").unwrap();
        assert!(refused(&negative, None).contains("node.12.actuator.viscous_n_s_per_m must be a finite number >= 0"), "{}", refused(&negative, None));
        let e = DriveProfile::from_toml_str("actuator = \"no-such.toml\"\n", "m.toml").unwrap_err().to_string();
        assert!(e.contains("m.toml") && e.contains("actuator") && e.contains("no-such.toml: cannot read"), "{e}");
        let inline = DriveProfile::from_toml_str("[actuator]\nmodel = \"ideal\"\n", "i.toml").unwrap();
        assert_eq!(inline.actuators(&nodes, None).unwrap(), None);
    }

    /// One shipped, documented example per behaviour in `protocol/drives/`, each loading.
    #[test]
    fn protocol_drives_holds_one_example_per_behaviour() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../protocol/drives");
        for (name, _, _) in QUIRKS {
            let file = dir.join(format!("{name}.toml"));
            let p = DriveProfile::load(&file).unwrap_or_else(|e| panic!("{e}"));
            let text = std::fs::read_to_string(&file).unwrap();
            assert!(text.lines().take_while(|l| l.starts_with('#')).count() >= 2, "{}: say what the behaviour is in a comment", file.display());
            let every: Vec<Quirk> = p.all.iter().chain(p.nodes.values().flatten()).copied().collect();
            assert!(every.iter().any(|q| q.to_string().split(':').next() == Some(name)), "{} does not use {name}", file.display());
        }
    }
}
