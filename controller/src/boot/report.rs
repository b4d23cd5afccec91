//! What the boot found on each drive, filled by the steps that read it: the boot and
//! `controller check` fill the same report (the check's JSON is this, its text is `survey.rs`).

/// What a drive says it is, read before anything is written to it.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct DriveIdentity {
    pub node: u8,
    /// 0x1000: the profile (402) in the low word, the drive kind in the high word.
    pub device_type: u32,
    /// 0x1018:1–4 (0 where the drive has fewer entries).
    pub vendor_id: u32,
    pub product_code: u32,
    pub revision: u32,
    pub serial: u32,
    /// 0x1008 by segmented upload (None: the drive has no such object).
    pub name: Option<String>,
}

/// One PDO as the drive held it when the boot read it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PdoSurvey {
    pub name: &'static str,
    pub cob_id: u32,
    pub transmission: u32,
    pub mapped: Vec<(u16, u8, u8)>,
    /// What the boot writes here (None: the drive already has it).
    pub boot_writes: Option<Vec<(u16, u8, u8)>>,
}

/// One step of the plan as it went: what it read, what it writes (or, in a dry run, would
/// write), and the boot's refusal when it refuses the drive there.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StepRecord {
    pub found: String,
    pub writes: Vec<String>,
    pub refusal: Option<String>,
}

/// Everything one drive's boot (or dry run) found.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct DriveReport {
    pub leg: usize,
    pub identity: DriveIdentity,
    /// Where 0x1018:1–3 differ from what the bus file expects: (field, drive's, file's).
    pub identity_differs: Vec<(&'static str, u32, u32)>,
    /// RPDO1, TPDO1, TPDO2 as the drive held them.
    pub pdos: Vec<PdoSurvey>,
    pub rated_object: Option<u32>,
    pub mode_display: Option<i8>,
    /// 0x6502 (None: the drive has no such object).
    pub supported_modes: Option<u32>,
    /// 0x605A (None: absent).
    pub quick_stop_option: Option<i16>,
    /// 0x1017 as found by a dry run (None: absent, or not read: the boot writes it).
    pub heartbeat_producer_ms: Option<u32>,
    /// 0x100C and 0x100D as found by a dry run of a guarded node (None: absent or not read).
    pub guard_time_ms: Option<u32>,
    pub life_time_factor: Option<u32>,
    /// Fault resets the boot sent.
    pub fault_resets: u32,
    /// The longest the drive took to answer one SDO request (ms).
    pub slowest_sdo_answer_ms: f64,
    /// When the drive was done (bus clock, ns since the boot began).
    pub done_after_ns: u64,
    pub steps: Vec<StepRecord>,
}

/// `controller check`'s result for one drive: the report of a dry run.
pub type DriveSurvey = DriveReport;

impl StepRecord {
    pub fn found(found: impl Into<String>) -> StepRecord {
        StepRecord { found: found.into(), writes: Vec::new(), refusal: None }
    }
}

/// Objects as the bus file and `check` write them: `0x6040:0/16 0x6071:0/16`.
pub fn objects_text(list: &[(u16, u8, u8)]) -> String {
    list.iter().map(|(i, s, b)| format!("{i:#06x}:{s}/{b}")).collect::<Vec<_>>().join(" ")
}
