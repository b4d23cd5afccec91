//! One drive's boot as a state machine: the plan's steps in order, each a phase fed by the
//! drive's SDO answers, its boot-up or heartbeat, and the bus clock. At most one SDO exchange is
//! outstanding per drive (CiA 301 serialises SDO per server), so the loop in `mod.rs` runs six of
//! these at once. Every vendor behaviour is a transition here: a Fault leads to `FaultReset`, a
//! mode display of −1 to another poll of `AwaitMode`, a read-only mapping to `FixedMapping`.
//!
//! In a dry run (`Mode::Dry`, `controller check`) the same steps run with uploads only: a write
//! reads the object instead, a wait reads once, a refusal is recorded and the plan goes on.

use bridge::canopen::{object, MappedObject, Message, NmtCommand, NodeId, MODE_CYCLIC_SYNC_TORQUE};
use bridge::cia402::{command, State};
use bridge::sdo::AbortCode;
use bridge::sdo_client::{SdoError, DEFAULT_RETRIES};
use bridge::sdo_exchange::{number, text, SdoExchange};

use super::error::{late_answer, StartUpError};
use super::plan::{DrivePlan, Effect, Inspected, PdoTarget, Setting, Step, GUARD_PROBE, POLL, SWITCH_ON_MARGIN};
use super::report::{objects_text, DriveReport, PdoSurvey, StepRecord};

/// The boot carries the plan out; a dry run reads only.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Boot,
    Dry,
}

/// Why a request is out: what its answer decides.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Purpose {
    DeviceType,
    IdentityCount,
    IdentityEntry(u8),
    DeviceName,
    PdoCobId,
    PdoTransmission,
    PdoCount,
    PdoEntry(u8),
    PdoWrite(usize),
    /// The one exchange of a `Write`, `Rated`, `Heartbeat` or `Inspect` step.
    Single,
    ModeDisplay,
    Statusword,
    Controlword,
    /// The low half of a fault reset's rising edge.
    ResetLow,
    ErrorCode,
}

/// A PDO as the drive holds it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PdoHeld {
    pub cob_id: u32,
    pub transmission: u32,
    pub mapped: Vec<MappedObject>,
}

/// One write of CiA 301's PDO sequence; `count_zero` marks the one a fixed mapping refuses.
#[derive(Debug, Clone)]
pub struct PdoWrite {
    index: u16,
    subindex: u8,
    value: Vec<u8>,
    count_zero: bool,
}

/// Where the drive's current step is.
#[derive(Debug)]
pub enum Phase {
    /// Not heard yet; a guarded node is asked by node guarding every `GUARD_PROBE`.
    WaitBootUp { guarded: bool },
    Identify { entries: u8 },
    ConfigurePdo { held: PdoHeld, count: u8, writes: Vec<PdoWrite>, read_back: bool },
    /// A step of one exchange: a setting, the rated check, the heartbeat, an inspection.
    Single,
    /// 0x6061 asked every `POLL` until it shows mode 10.
    AwaitMode,
    WalkToSwitchedOn { deadline_ns: u64 },
    /// Reset `attempt` sent; the drive has until `until_ns` to leave Fault.
    FaultReset { attempt: u32, until_ns: u64, deadline_ns: u64 },
    Ready,
    Failed,
}

/// One drive's boot.
pub struct DriveBoot<'p> {
    plan: &'p DrivePlan,
    mode: Mode,
    step: usize,
    phase: Phase,
    outstanding: Option<(SdoExchange, Purpose)>,
    /// When a wait (a poll, a guard probe) ends (bus clock, ns).
    wake_ns: Option<u64>,
    outbox: Vec<Message>,
    started_ns: u64,
    mode_written_ns: u64,
    watches_controller: bool,
    failure: Option<StartUpError>,
    pub report: DriveReport,
}

impl<'p> DriveBoot<'p> {
    pub fn new(plan: &'p DrivePlan, mode: Mode, now_ns: u64) -> DriveBoot<'p> {
        let report = DriveReport { leg: plan.leg, ..DriveReport::default() };
        let mut d = DriveBoot { plan, mode, step: 0, phase: Phase::Ready, outstanding: None, wake_ns: None, outbox: Vec::new(), started_ns: now_ns, mode_written_ns: now_ns, watches_controller: false, failure: None, report };
        d.report.identity.node = plan.node.get();
        d.enter_step(now_ns);
        d
    }

    pub fn node(&self) -> NodeId {
        self.plan.node
    }

    pub fn phase(&self) -> &Phase {
        &self.phase
    }

    pub fn is_ready(&self) -> bool {
        matches!(self.phase, Phase::Ready)
    }

    pub fn is_waiting_for_boot_up(&self) -> bool {
        matches!(self.phase, Phase::WaitBootUp { .. })
    }

    /// The drive watches the controller's heartbeat (its 0x1016 is written).
    pub fn watches_controller(&self) -> bool {
        self.watches_controller
    }

    pub fn take_failure(&mut self) -> Option<StartUpError> {
        self.failure.take()
    }

    /// The frames to send for this drive now (SDO requests, a guard request, NMT).
    pub fn take_frames(&mut self) -> Vec<Message> {
        std::mem::take(&mut self.outbox)
    }

    /// When the drive next needs the clock: its exchange's deadline or the end of its wait.
    pub fn next_due_ns(&self) -> Option<u64> {
        self.outstanding.as_ref().map(|(x, _)| x.deadline_ns()).or(self.wake_ns)
    }

    /// A boot-up, heartbeat or guard answer from the node.
    pub fn on_heard(&mut self, now_ns: u64) {
        if !matches!(self.phase, Phase::WaitBootUp { .. }) {
            return;
        }
        self.wake_ns = None;
        if self.mode == Mode::Boot {
            // PDO parameters are written in pre-operational: a drive a previous controller
            // left operational goes back there first.
            self.outbox.push(Message::Nmt { command: NmtCommand::EnterPreOperational, node: Some(self.plan.node) });
        }
        self.report.steps.push(StepRecord::found(format!("heard after {:.0} ms", now_ns.saturating_sub(self.started_ns) as f64 * 1e-6)));
        self.next_step(now_ns);
    }

    /// An SDO response from the node.
    pub fn on_sdo_response(&mut self, payload: &[u8; 8], now_ns: u64) {
        if let Some((x, _)) = self.outstanding.as_mut() {
            x.on_response(payload, now_ns);
            self.collect(now_ns);
        }
    }

    /// The bus clock reads `now_ns`: an exchange past its deadline retries or times out; a wait
    /// that ended acts.
    pub fn on_clock(&mut self, now_ns: u64) {
        if let Some((x, _)) = self.outstanding.as_mut() {
            x.on_clock(now_ns);
            self.collect(now_ns);
        } else if self.wake_ns.is_some_and(|w| now_ns >= w) {
            self.wake_ns = None;
            self.on_wake(now_ns);
        }
    }

    fn fail(&mut self, e: StartUpError) {
        self.phase = Phase::Failed;
        self.outstanding = None;
        self.wake_ns = None;
        self.failure = Some(e);
    }

    /// Moves the exchange's requests to the outbox and, once it ended, hands its outcome on.
    fn collect(&mut self, now_ns: u64) {
        let Some((x, purpose)) = self.outstanding.as_mut() else { return };
        let node = x.node();
        let purpose = *purpose;
        self.outbox.extend(x.take_requests().into_iter().map(|payload| Message::SdoRequest { node, payload }));
        let Some(outcome) = x.take_outcome() else { return };
        let slowest_ms = x.slowest_answer.as_secs_f64() * 1e3;
        self.report.slowest_sdo_answer_ms = self.report.slowest_sdo_answer_ms.max(slowest_ms);
        self.outstanding = None;
        if let Err(e) = self.answered(purpose, outcome, now_ns) {
            self.fail(e);
        }
    }

    fn upload(&mut self, index: u16, subindex: u8, purpose: Purpose, now_ns: u64) {
        let x = SdoExchange::upload(self.plan.node, index, subindex, self.plan.sdo_timeout, DEFAULT_RETRIES, now_ns);
        self.outstanding = Some((x, purpose));
        self.collect(now_ns);
    }

    fn download(&mut self, index: u16, subindex: u8, value: Vec<u8>, purpose: Purpose, now_ns: u64) {
        let x = SdoExchange::download(self.plan.node, index, subindex, value, self.plan.sdo_timeout, DEFAULT_RETRIES, now_ns);
        self.outstanding = Some((x, purpose));
        self.collect(now_ns);
    }

    fn wait(&mut self, for_ns: u64, now_ns: u64) {
        self.wake_ns = Some(now_ns.saturating_add(for_ns));
    }

    /// An SDO error as the boot reports it: a timeout names the node's `sdo_timeout_ms`.
    fn sdo_failed(&self, e: SdoError) -> StartUpError {
        late_answer(e, self.plan.node.get(), self.plan.sdo_timeout.as_millis() as u64)
    }

    fn number(&self, r: Result<Vec<u8>, SdoError>, index: u16, subindex: u8) -> Result<u32, StartUpError> {
        let data = r.map_err(|e| self.sdo_failed(e))?;
        number(self.plan.node, index, subindex, &data).map_err(StartUpError::Sdo)
    }

    /// An object a drive need not have: None when it has not.
    fn optional(&self, r: Result<Vec<u8>, SdoError>, index: u16, subindex: u8) -> Result<Option<u32>, StartUpError> {
        match r {
            Err(e) if e.is_absent() => Ok(None),
            r => self.number(r, index, subindex).map(Some),
        }
    }

    fn next_step(&mut self, now_ns: u64) {
        self.step += 1;
        self.enter_step(now_ns);
    }

    /// Records what the step found; refuses the drive there (a dry run records the refusal and
    /// goes on), or moves to the next step.
    fn decide(&mut self, mut record: StepRecord, refusal: Option<StartUpError>, now_ns: u64) -> Result<(), StartUpError> {
        record.refusal = refusal.as_ref().map(|e| e.to_string());
        self.report.steps.push(record);
        match refusal {
            Some(e) if self.mode == Mode::Boot => Err(e),
            _ => {
                self.next_step(now_ns);
                Ok(())
            }
        }
    }

    fn enter_step(&mut self, now_ns: u64) {
        let plan = self.plan;
        let Some(step) = plan.steps.get(self.step) else {
            self.phase = Phase::Ready;
            self.report.done_after_ns = now_ns.saturating_sub(self.started_ns);
            return;
        };
        let dry = self.mode == Mode::Dry;
        match step {
            Step::BootUp { guarded } => {
                self.phase = Phase::WaitBootUp { guarded: *guarded };
                if *guarded {
                    self.on_wake(now_ns);
                }
            }
            Step::Identify(_) => {
                self.phase = Phase::Identify { entries: 0 };
                self.upload(object::DEVICE_TYPE, 0, Purpose::DeviceType, now_ns);
            }
            Step::Pdo(target) => {
                self.phase = Phase::ConfigurePdo { held: PdoHeld::default(), count: 0, writes: Vec::new(), read_back: false };
                self.upload(target.kind.communication, 1, Purpose::PdoCobId, now_ns);
            }
            Step::Write(Setting { index, subindex, value, .. }) => {
                self.phase = Phase::Single;
                match dry {
                    true => self.upload(*index, *subindex, Purpose::Single, now_ns),
                    false => self.download(*index, *subindex, value.clone(), Purpose::Single, now_ns),
                }
            }
            Step::Rated { .. } | Step::Inspect(_) | Step::Heartbeat { .. } => {
                self.phase = Phase::Single;
                let index = match step {
                    Step::Rated { .. } => object::MOTOR_RATED_TORQUE,
                    Step::Inspect(Inspected::SupportedModes) => object::SUPPORTED_DRIVE_MODES,
                    Step::Inspect(Inspected::QuickStopOption) => object::QUICK_STOP_OPTION_CODE,
                    _ => object::HEARTBEAT_PRODUCER_TIME,
                };
                match step {
                    Step::Heartbeat { producer_ms, guarded } if !dry => {
                        let ms = if *guarded { 0 } else { *producer_ms };
                        self.download(index, 0, ms.to_le_bytes().to_vec(), Purpose::Single, now_ns);
                    }
                    _ => self.upload(index, 0, Purpose::Single, now_ns),
                }
            }
            Step::AwaitMode { .. } => {
                self.phase = Phase::AwaitMode;
                self.upload(object::MODES_OF_OPERATION_DISPLAY, 0, Purpose::ModeDisplay, now_ns);
            }
            Step::SwitchOn { attempts, reset_timeout } => {
                let walk = *reset_timeout * *attempts + SWITCH_ON_MARGIN;
                self.phase = Phase::WalkToSwitchedOn { deadline_ns: now_ns.saturating_add(walk.as_nanos() as u64) };
                self.upload(object::STATUSWORD, 0, Purpose::Statusword, now_ns);
            }
        }
    }

    /// A wait ended: ask again.
    fn on_wake(&mut self, now_ns: u64) {
        match self.phase {
            Phase::WaitBootUp { guarded: true } => {
                self.outbox.push(Message::GuardRequest { node: self.plan.node });
                self.wait(GUARD_PROBE.as_nanos() as u64, now_ns);
            }
            Phase::AwaitMode => self.upload(object::MODES_OF_OPERATION_DISPLAY, 0, Purpose::ModeDisplay, now_ns),
            Phase::WalkToSwitchedOn { .. } | Phase::FaultReset { .. } => self.upload(object::STATUSWORD, 0, Purpose::Statusword, now_ns),
            _ => {}
        }
    }

    /// The transitions: an exchange ended, and what it found decides the next.
    fn answered(&mut self, purpose: Purpose, r: Result<Vec<u8>, SdoError>, now_ns: u64) -> Result<(), StartUpError> {
        let plan = self.plan;
        let Some(step) = plan.steps.get(self.step) else { return Ok(()) };
        match (step, purpose) {
            (Step::Identify(_), _) => self.identify(purpose, r, now_ns),
            (Step::Pdo(target), _) => self.pdo(target, purpose, r, now_ns),
            (Step::Write(setting), _) => self.setting(setting, r, now_ns),
            (Step::Rated { expected, force }, _) => {
                let rated = self.number(r, object::MOTOR_RATED_TORQUE, 0)?;
                self.report.rated_object = Some(rated);
                let (what, unit) = force.rated_object();
                let as_file = if rated == *expected { "as the bus file says".to_string() } else { format!("the bus file says {expected}") };
                let refusal = (rated != *expected).then(|| StartUpError::Rated { node: plan.node.get(), what, unit, drive: rated, configured: *expected });
                self.decide(StepRecord::found(format!("rated 0x6076 = {rated} {unit} ({as_file})")), refusal, now_ns)
            }
            (Step::Heartbeat { producer_ms, guarded }, _) => self.heartbeat(*producer_ms, *guarded, r, now_ns),
            (Step::Inspect(what), _) => self.inspect(*what, r, now_ns),
            (Step::AwaitMode { timeout }, _) => {
                let mode = self.number(r, object::MODES_OF_OPERATION_DISPLAY, 0)? as u8 as i8;
                self.report.mode_display = Some(mode);
                let waited_ns = now_ns.saturating_sub(self.mode_written_ns);
                if mode == MODE_CYCLIC_SYNC_TORQUE || self.mode == Mode::Dry {
                    let found = format!("mode display 0x6061 = {mode}{}", if self.mode == Mode::Dry { format!(" (the boot waits up to {} ms for 10 after writing 0x6060)", timeout.as_millis()) } else { format!(" after {} ms", waited_ns / 1_000_000) });
                    return self.decide(StepRecord::found(found), None, now_ns);
                }
                if waited_ns >= timeout.as_nanos() as u64 {
                    return Err(StartUpError::Mode { node: plan.node.get(), mode, waited_ms: waited_ns / 1_000_000 });
                }
                self.wait(POLL.as_nanos() as u64, now_ns);
                Ok(())
            }
            (Step::SwitchOn { attempts, reset_timeout }, _) => self.switch_on(*attempts, reset_timeout.as_millis() as u64, purpose, r, now_ns),
            (Step::BootUp { .. }, _) => Ok(()),
        }
    }

    fn identify(&mut self, purpose: Purpose, r: Result<Vec<u8>, SdoError>, now_ns: u64) -> Result<(), StartUpError> {
        let node = self.plan.node;
        match purpose {
            Purpose::DeviceType => {
                let device_type = self.number(r, object::DEVICE_TYPE, 0)?;
                self.report.identity.device_type = device_type;
                if device_type & 0xFFFF != 402 {
                    return Err(StartUpError::NotCia402 { node: node.get(), device_type });
                }
                self.upload(object::IDENTITY, 0, Purpose::IdentityCount, now_ns);
            }
            Purpose::IdentityCount | Purpose::IdentityEntry(_) => {
                let sub = match purpose {
                    Purpose::IdentityEntry(sub) => sub,
                    _ => 0,
                };
                let value = self.number(r, object::IDENTITY, sub)?;
                let id = &mut self.report.identity;
                let entries = match (&mut self.phase, sub) {
                    (Phase::Identify { entries }, 0) => {
                        *entries = value.min(4) as u8;
                        *entries
                    }
                    (Phase::Identify { entries }, _) => *entries,
                    _ => 0,
                };
                match sub {
                    1 => id.vendor_id = value,
                    2 => id.product_code = value,
                    3 => id.revision = value,
                    4 => id.serial = value,
                    _ => {}
                }
                match sub < entries {
                    true => self.upload(object::IDENTITY, sub + 1, Purpose::IdentityEntry(sub + 1), now_ns),
                    false => self.upload(object::DEVICE_NAME, 0, Purpose::DeviceName, now_ns),
                }
            }
            _ => {
                self.report.identity.name = match r {
                    Ok(data) => Some(text(&data)),
                    Err(e) if e.is_abort(AbortCode::NoObject) => None,
                    Err(e) => return Err(self.sdo_failed(e)),
                };
                return self.check_identity(now_ns);
            }
        }
        Ok(())
    }

    /// 0x1018:1–3 against what the bus file names; the first that differs is refused.
    fn check_identity(&mut self, now_ns: u64) -> Result<(), StartUpError> {
        let Some(Step::Identify(expected)) = self.plan.steps.get(self.step) else { return Ok(()) };
        let id = &self.report.identity;
        let differs: Vec<(u8, &'static str, u32, u32)> = [(1, "vendor_id", id.vendor_id, expected.vendor_id), (2, "product_code", id.product_code, expected.product_code), (3, "revision", id.revision, expected.revision)]
            .into_iter()
            .filter_map(|(sub, what, found, wanted)| wanted.filter(|w| *w != found).map(|w| (sub, what, found, w)))
            .collect();
        self.report.identity_differs = differs.iter().map(|&(_, what, found, wanted)| (what, found, wanted)).collect();
        let found = match differs.is_empty() {
            true => "identity: as the bus file expects".to_string(),
            false => format!("identity: {}", differs.iter().map(|(_, what, found, wanted)| format!("{what} is {found:#x}, the bus file expects {wanted:#x}")).collect::<Vec<_>>().join("; ")),
        };
        let refusal = differs.first().map(|&(sub, what, found, expected)| StartUpError::Identity { node: self.plan.node.get(), sub, what, found, expected });
        self.decide(StepRecord::found(found), refusal, now_ns)
    }

    fn setting(&mut self, setting: &Setting, r: Result<Vec<u8>, SdoError>, now_ns: u64) -> Result<(), StartUpError> {
        let Setting { index, subindex, value, what, effect } = setting;
        let mut b = [0u8; 4];
        b[..value.len().min(4)].copy_from_slice(&value[..value.len().min(4)]);
        let writes = vec![format!("{index:#06x}:{subindex} = {}", u32::from_le_bytes(b))];
        let found = match self.mode {
            Mode::Boot => {
                r.map_err(|e| self.sdo_failed(e))?;
                match effect {
                    Effect::ModeWritten => self.mode_written_ns = now_ns,
                    Effect::WatchesController => self.watches_controller = true,
                    Effect::None => {}
                }
                format!("{what} {index:#06x}:{subindex}")
            }
            Mode::Dry => {
                let now = match r {
                    Err(SdoError::Aborted { code, .. }) => format!("not readable ({})", AbortCode::describe(code)),
                    r => self.number(r, *index, *subindex)?.to_string() + " now",
                };
                let value = now.strip_suffix(" now").and_then(|v| v.parse::<u32>().ok());
                match *index {
                    object::GUARD_TIME => self.report.guard_time_ms = value,
                    object::LIFE_TIME_FACTOR => self.report.life_time_factor = value,
                    _ => {}
                }
                format!("{what} {index:#06x}:{subindex}: {now}")
            }
        };
        self.decide(StepRecord { found, writes, refusal: None }, None, now_ns)
    }

    fn heartbeat(&mut self, producer_ms: u16, guarded: bool, r: Result<Vec<u8>, SdoError>, now_ns: u64) -> Result<(), StartUpError> {
        let node = self.plan.node.get();
        let ms = if guarded { 0 } else { producer_ms };
        let writes = vec![format!("0x1017:0 = {ms} ms{}", if guarded { " (off: the node is guarded)" } else { "" })];
        let (found, writes, absent) = match (self.mode, r) {
            (_, Err(e)) if e.is_abort(AbortCode::NoObject) => ("heartbeat producer 0x1017 absent: node guarding only".to_string(), Vec::new(), true),
            (_, Err(e)) => return Err(self.sdo_failed(e)),
            (Mode::Boot, Ok(_)) => ("heartbeat producer 0x1017".to_string(), writes, false),
            (Mode::Dry, Ok(data)) => {
                let now = number(self.plan.node, object::HEARTBEAT_PRODUCER_TIME, 0, &data)?;
                self.report.heartbeat_producer_ms = Some(now);
                (format!("heartbeat producer 0x1017 = {now} ms now"), writes, false)
            }
        };
        let refusal = (absent && !guarded).then_some(StartUpError::NoHeartbeat { node });
        self.decide(StepRecord { found, writes, refusal: None }, refusal, now_ns)
    }

    fn inspect(&mut self, what: Inspected, r: Result<Vec<u8>, SdoError>, now_ns: u64) -> Result<(), StartUpError> {
        let found = match what {
            Inspected::SupportedModes => {
                let modes = self.optional(r, object::SUPPORTED_DRIVE_MODES, 0)?;
                self.report.supported_modes = modes;
                match modes {
                    Some(m) if m & SUPPORTS_CYCLIC_SYNC_TORQUE != 0 => format!("supported modes 0x6502 {m:#010x}: cyclic synchronous torque supported"),
                    Some(m) => format!("supported modes 0x6502 {m:#010x}: NO cyclic synchronous torque (bit 9)"),
                    None => "supported modes 0x6502 absent".to_string(),
                }
            }
            Inspected::QuickStopOption => {
                let option = self.optional(r, object::QUICK_STOP_OPTION_CODE, 0)?.map(|v| v as u16 as i16);
                self.report.quick_stop_option = option;
                let meaning = match option {
                    Some(q @ 0..=4) => format!("{q}: a quick stop ends in Switch on disabled by itself"),
                    Some(q @ 5..=8) => format!("{q}: a quick stop stays in Quick stop active until disabled"),
                    Some(q) => format!("{q}: a vendor's code"),
                    None => "absent".to_string(),
                };
                format!("quick stop option 0x605A {meaning}")
            }
        };
        self.decide(StepRecord::found(found), None, now_ns)
    }
}

/// CiA 402 0x6502 bit 9: cyclic synchronous torque.
const SUPPORTS_CYCLIC_SYNC_TORQUE: u32 = 1 << 9;

impl PdoHeld {
    /// Enabled on its predefined identifier, with this transmission type and these objects.
    pub fn is(&self, target: &PdoTarget, node: NodeId) -> bool {
        self.cob_id & 0x8000_0000 == 0 && self.cob_id & 0x7FF == target.kind.frame.cob_id(node) as u32 && self.transmission == target.transmission as u32 && self.mapped == target.objects
    }
}

fn triples(list: &[MappedObject]) -> Vec<(u16, u8, u8)> {
    list.iter().map(|o| (o.index, o.subindex, o.bits)).collect()
}

/// CiA 301's sequence for one PDO, writing only what differs: disable (bit 31 of the COB-ID),
/// number of mapped objects 0, the entries, the number, the transmission type, enable on the
/// predefined identifier.
fn pdo_writes(target: &PdoTarget, held: &PdoHeld, node: NodeId) -> Vec<PdoWrite> {
    let cob = target.kind.frame.cob_id(node) as u32;
    let (comm, map) = (target.kind.communication, target.kind.mapping);
    let write = |index, subindex, value: Vec<u8>| PdoWrite { index, subindex, value, count_zero: false };
    let mut writes = vec![write(comm, 1, (cob | 0x8000_0000).to_le_bytes().to_vec())];
    if held.mapped != target.objects {
        writes.push(PdoWrite { count_zero: true, ..write(map, 0, vec![0]) });
        writes.extend(target.objects.iter().enumerate().map(|(k, o)| write(map, k as u8 + 1, o.entry().to_le_bytes().to_vec())));
        writes.push(write(map, 0, vec![target.objects.len() as u8]));
    }
    writes.push(write(comm, 2, vec![target.transmission]));
    writes.push(write(comm, 1, cob.to_le_bytes().to_vec()));
    writes
}

impl DriveBoot<'_> {
    /// Reads the PDO (COB-ID, transmission type, count, entries); then writes what differs and
    /// reads it back, or (dry, or `configure = false`) only says what differs.
    fn pdo(&mut self, target: &PdoTarget, purpose: Purpose, r: Result<Vec<u8>, SdoError>, now_ns: u64) -> Result<(), StartUpError> {
        let (comm, map) = (target.kind.communication, target.kind.mapping);
        let Phase::ConfigurePdo { writes, read_back, .. } = &self.phase else { return Ok(()) };
        let read_back = *read_back;
        let next = match purpose {
            Purpose::PdoWrite(k) => {
                let (count_zero, next_write) = (writes.get(k).is_some_and(|w| w.count_zero), writes.get(k + 1).cloned());
                if count_zero && matches!(&r, Err(e) if e.is_abort(AbortCode::ReadOnly)) {
                    let found = match &mut self.phase {
                        Phase::ConfigurePdo { held, .. } => std::mem::take(&mut held.mapped),
                        _ => Vec::new(),
                    };
                    return Err(StartUpError::FixedMapping { node: self.plan.node.get(), pdo: target.name, index: map, found, wanted: target.objects.clone() });
                }
                r.map_err(|e| self.sdo_failed(e))?;
                match next_write {
                    Some(w) => Some((w.index, w.subindex, Some(w.value), Purpose::PdoWrite(k + 1))),
                    None => {
                        self.phase = Phase::ConfigurePdo { held: PdoHeld::default(), count: 0, writes: Vec::new(), read_back: true };
                        Some((comm, 1, None, Purpose::PdoCobId))
                    }
                }
            }
            _ => {
                let (index, sub) = match purpose {
                    Purpose::PdoCobId => (comm, 1),
                    Purpose::PdoTransmission => (comm, 2),
                    Purpose::PdoEntry(sub) => (map, sub),
                    _ => (map, 0),
                };
                let value = self.number(r, index, sub)?;
                let Phase::ConfigurePdo { held, count, .. } = &mut self.phase else { return Ok(()) };
                match purpose {
                    Purpose::PdoCobId => held.cob_id = value,
                    Purpose::PdoTransmission => held.transmission = value,
                    Purpose::PdoCount => *count = value.min(64) as u8,
                    _ => held.mapped.push(MappedObject::from_entry(value)),
                }
                let read = held.mapped.len() as u8;
                match purpose {
                    Purpose::PdoCobId => Some((comm, 2, None, Purpose::PdoTransmission)),
                    Purpose::PdoTransmission => Some((map, 0, None, Purpose::PdoCount)),
                    _ if read < *count => Some((map, read + 1, None, Purpose::PdoEntry(read + 1))),
                    _ => None,
                }
            }
        };
        match next {
            Some((index, sub, Some(value), purpose)) => self.download(index, sub, value, purpose, now_ns),
            Some((index, sub, None, purpose)) => self.upload(index, sub, purpose, now_ns),
            None if read_back => return self.pdo_read_back(target, now_ns),
            None => return self.pdo_read(target, now_ns),
        }
        Ok(())
    }

    /// The PDO as the drive holds it: equal, to be written, or (not configured) refused.
    fn pdo_read(&mut self, target: &PdoTarget, now_ns: u64) -> Result<(), StartUpError> {
        let node = self.plan.node;
        let Phase::ConfigurePdo { held, .. } = &self.phase else { return Ok(()) };
        let held = held.clone();
        let same = held.is(target, node);
        let state = if held.cob_id & 0x8000_0000 != 0 { "disabled" } else { "enabled" };
        let mut record = StepRecord::found(format!("{}: COB-ID {:#x} ({state}), transmission {}, mapped [{}]", target.name, held.cob_id & 0x7FF, held.transmission, objects_text(&triples(&held.mapped))));
        self.report.pdos.push(PdoSurvey { name: target.name, cob_id: held.cob_id, transmission: held.transmission, mapped: triples(&held.mapped), boot_writes: (!same).then(|| triples(&target.objects)) });
        if same {
            record.found.push_str(" — as the bus file says");
            return self.decide(record, None, now_ns);
        }
        if !target.configure {
            let refusal = (held.mapped != target.objects).then(|| StartUpError::Mapping { node: node.get(), pdo: target.name, index: target.kind.mapping, found: held.mapped.clone(), expected: target.objects.clone() });
            return self.decide(record, refusal, now_ns);
        }
        record.writes.push(format!("[{}], transmission {}", objects_text(&triples(&target.objects)), target.transmission));
        if self.mode == Mode::Dry {
            return self.decide(record, None, now_ns);
        }
        self.report.steps.push(record);
        let writes = pdo_writes(target, &held, node);
        let Some(first) = writes.first().cloned() else { return Ok(()) };
        self.phase = Phase::ConfigurePdo { held, count: 0, writes, read_back: false };
        self.download(first.index, first.subindex, first.value, Purpose::PdoWrite(0), now_ns);
        Ok(())
    }

    /// What the drive holds after the writes must be what was written.
    fn pdo_read_back(&mut self, target: &PdoTarget, now_ns: u64) -> Result<(), StartUpError> {
        let node = self.plan.node.get();
        let Phase::ConfigurePdo { held, .. } = &self.phase else { return Ok(()) };
        if held.mapped != target.objects {
            return Err(StartUpError::Mapping { node, pdo: target.name, index: target.kind.mapping, found: held.mapped.clone(), expected: target.objects.clone() });
        }
        if held.transmission != target.transmission as u32 {
            return Err(StartUpError::Transmission { node, pdo: target.name, index: target.kind.communication, found: held.transmission, expected: target.transmission });
        }
        self.next_step(now_ns);
        Ok(())
    }

    /// The walk to Switched on by SDO (0x6040 written, 0x6041 read back), which acts at once
    /// whatever RPDO1's transmission type; a Fault is reset by a rising edge of bit 7.
    fn switch_on(&mut self, attempts: u32, reset_timeout_ms: u64, purpose: Purpose, r: Result<Vec<u8>, SdoError>, now_ns: u64) -> Result<(), StartUpError> {
        let node = self.plan.node.get();
        match purpose {
            Purpose::Statusword => {}
            Purpose::ErrorCode => {
                let error_code = r.ok().and_then(|d| number(self.plan.node, object::ERROR_CODE, 0, &d).ok()).map(|c| c as u16);
                return Err(StartUpError::FaultPersists { node, attempts: self.report.fault_resets, timeout_ms: reset_timeout_ms, error_code });
            }
            Purpose::ResetLow => {
                r.map_err(|e| self.sdo_failed(e))?;
                self.report.fault_resets += 1;
                let deadline_ns = self.walk_deadline_ns();
                let until_ns = now_ns.saturating_add(reset_timeout_ms * 1_000_000);
                self.phase = Phase::FaultReset { attempt: self.report.fault_resets, until_ns, deadline_ns };
                self.download(object::CONTROLWORD, 0, command::FAULT_RESET.to_le_bytes().to_vec(), Purpose::Controlword, now_ns);
                return Ok(());
            }
            _ => {
                r.map_err(|e| self.sdo_failed(e))?;
                self.upload(object::STATUSWORD, 0, Purpose::Statusword, now_ns);
                return Ok(());
            }
        }
        let sw = self.number(r, object::STATUSWORD, 0)? as u16;
        let state = State::from_statusword(sw).ok_or(StartUpError::Statusword { node, statusword: sw })?;
        if self.mode == Mode::Dry {
            return self.decide(StepRecord::found(format!("statusword 0x6041 = {sw:#06x}: {state:?} (the boot walks it to Switched on)")), None, now_ns);
        }
        if state == State::SwitchedOn {
            let found = format!("CiA 402: Switched on after {} fault reset(s)", self.report.fault_resets);
            return self.decide(StepRecord::found(found), None, now_ns);
        }
        let deadline_ns = self.walk_deadline_ns();
        if now_ns >= deadline_ns {
            let waited = std::time::Duration::from_millis(reset_timeout_ms * attempts as u64) + SWITCH_ON_MARGIN;
            return Err(StartUpError::NotSwitchedOn { stuck: vec![(node, state)], waited });
        }
        let resetting = match self.phase {
            Phase::FaultReset { until_ns, .. } => Some(until_ns),
            _ => None,
        };
        if state != State::Fault && resetting.is_some() {
            self.phase = Phase::WalkToSwitchedOn { deadline_ns };
        }
        let controlword = match state {
            State::OperationEnabled => command::DISABLE_OPERATION,
            // The reset sent has its time to act: ask again.
            State::Fault if resetting.is_some_and(|until| now_ns < until) => return self.poll(now_ns),
            State::Fault if self.report.fault_resets >= attempts => {
                self.upload(object::ERROR_CODE, 0, Purpose::ErrorCode, now_ns);
                return Ok(());
            }
            // A rising edge of bit 7: low first, whatever the drive last had.
            State::Fault => {
                self.download(object::CONTROLWORD, 0, command::DISABLE_VOLTAGE.to_le_bytes().to_vec(), Purpose::ResetLow, now_ns);
                return Ok(());
            }
            // The drive moves by itself (power-up, fault reaction): wait for it.
            State::NotReadyToSwitchOn | State::FaultReactionActive => return self.poll(now_ns),
            s => s.command_towards_operation().unwrap_or(command::DISABLE_VOLTAGE),
        };
        self.download(object::CONTROLWORD, 0, controlword.to_le_bytes().to_vec(), Purpose::Controlword, now_ns);
        Ok(())
    }

    fn poll(&mut self, now_ns: u64) -> Result<(), StartUpError> {
        self.wait(POLL.as_nanos() as u64, now_ns);
        Ok(())
    }

    fn walk_deadline_ns(&self) -> u64 {
        match self.phase {
            Phase::WalkToSwitchedOn { deadline_ns } | Phase::FaultReset { deadline_ns, .. } => deadline_ns,
            _ => u64::MAX,
        }
    }
}
