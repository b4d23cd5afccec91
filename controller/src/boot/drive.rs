//! One drive's boot as a state machine: the plan's steps in order, each a phase fed by the
//! drive's SDO answers, its boot-up or heartbeat, and the bus clock. At most one SDO exchange is
//! outstanding per drive (CiA 301 serialises SDO per server), so the loop in `mod.rs` runs six of
//! these at once. Every vendor behaviour is a transition here: a Fault leads to `FaultReset`, a
//! mode display of −1 to another poll of `AwaitMode`, a read-only mapping to `FixedMapping`.
//!
//! In a dry run (`Mode::Dry`, `controller check`) the same steps run with uploads only: a write
//! reads the object instead, a wait reads once, a refusal is recorded and the plan goes on.

use bridge::canopen::{object, Message, NmtCommand, NodeId, MODE_CYCLIC_SYNC_TORQUE};
use bridge::cia402::{command, State};
use bridge::sdo::AbortCode;
use bridge::sdo_client::SdoError;
use bridge::sdo_exchange::number;

use super::error::{late_answer, StartUpError, StepFailure};
use super::link::{Clocked, Link};
use super::findings::{check_identity, quick_stop_option, supported_modes, value_of, Identify};
use super::pdo::{ConfigurePdo, PdoNext};
use super::plan::{DrivePlan, Effect, Inspected, PdoTarget, Request, Setting, Step, GUARD_PROBE, POLL, SWITCH_ON_MARGIN};
use super::report::{DriveReport, StepRecord};
use super::walk::{Walk, WalkAction};

/// The boot carries the plan out; a dry run reads only.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Boot,
    Dry,
}

/// Why a request is out: what its answer decides.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Purpose {
    Identify,
    Pdo,
    /// The one exchange of a `Write`, `Rated`, `Heartbeat` or `Inspect` step.
    Single,
    ModeDisplay,
    Statusword,
    Controlword,
    /// The low half of a fault reset's rising edge.
    ResetLow,
    ErrorCode,
}

/// Where the drive's current step is.
#[derive(Debug)]
pub enum Phase {
    /// Not heard yet; a guarded node is asked by node guarding every `GUARD_PROBE`. `reset_ns`:
    /// when the boot reset the node's communication (a dry run does not): until `GUARD_PROBE`
    /// after it, only its boot-up counts (a heartbeat may be from before the reset).
    WaitBootUp { guarded: bool, reset_ns: Option<u64> },
    Identify(Identify),
    ConfigurePdo(ConfigurePdo),
    /// A step of one exchange: a setting, the rated check, the heartbeat, an inspection.
    Single,
    /// 0x6061 asked every `POLL` until it shows mode 10.
    AwaitMode,
    /// Towards Switched on; in Fault, `FaultReset` takes over.
    WalkToSwitchedOn(Walk),
    /// Reset `attempt` sent; the drive has until the walk's `reset_until_ns` to leave Fault.
    FaultReset { attempt: u32, walk: Walk },
    Ready,
    Failed,
}

/// One drive's boot.
pub struct DriveBoot<'p> {
    plan: &'p DrivePlan,
    mode: Mode,
    step: usize,
    phase: Phase,
    link: Link<Purpose>,
    started_ns: u64,
    mode_written_ns: u64,
    watches_controller: bool,
    /// It booted again while an exchange was out (when, bus clock): its boot starts over once
    /// that exchange ends, so that a late answer to it is never taken for the next request's.
    restart_after_ns: Option<u64>,
    failure: Option<StartUpError>,
    pub report: DriveReport,
}

impl<'p> DriveBoot<'p> {
    pub fn new(plan: &'p DrivePlan, mode: Mode, now_ns: u64) -> DriveBoot<'p> {
        let report = DriveReport { leg: plan.leg, ..DriveReport::default() };
        let link = Link::new(plan.node, plan.sdo_timeout);
        let mut d = DriveBoot { plan, mode, step: 0, phase: Phase::Ready, link, started_ns: now_ns, mode_written_ns: now_ns, watches_controller: false, restart_after_ns: None, failure: None, report };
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
        self.link.take_frames()
    }

    /// When the drive next needs the clock: its exchange's deadline or the end of its wait.
    pub fn next_due_ns(&self) -> Option<u64> {
        self.link.next_due_ns()
    }

    /// A boot-up (`boot_up`), heartbeat or guard answer from the node.
    pub fn on_heard(&mut self, boot_up: bool, now_ns: u64) {
        if boot_up && !matches!(self.phase, Phase::WaitBootUp { .. } | Phase::Ready | Phase::Failed) {
            // It booted again while being configured (its reset's own boot-up, after one sent
            // before the reset reached it; or a power cycle): what was written is gone, so its
            // boot starts over from this boot-up (CiA 302-2 restarts a slave's boot likewise),
            // once no answer of the old boot can still come.
            match self.link.is_exchanging() {
                true => self.restart_after_ns = Some(now_ns),
                false => self.start_over(now_ns, now_ns),
            }
            return;
        }
        let Phase::WaitBootUp { reset_ns, .. } = self.phase else { return };
        if !boot_up && reset_ns.is_some_and(|reset| now_ns < reset.saturating_add(GUARD_PROBE.as_nanos() as u64)) {
            return;
        }
        self.link.cancel();
        if self.mode == Mode::Boot {
            // PDO parameters are written in pre-operational: a drive a previous controller
            // left operational goes back there first.
            self.link.send(Message::Nmt { command: NmtCommand::EnterPreOperational, node: Some(self.plan.node) });
        }
        self.report.steps.push(StepRecord::found(format!("heard after {:.0} ms", now_ns.saturating_sub(self.started_ns) as f64 * 1e-6)));
        self.next_step(now_ns);
    }

    /// The boot starts over from a boot-up heard at `booted_ns`.
    fn start_over(&mut self, booted_ns: u64, now_ns: u64) {
        self.link.cancel();
        self.watches_controller = false;
        self.report.steps.push(StepRecord::found(format!("booted again after {:.0} ms, during its boot: the boot starts over", booted_ns.saturating_sub(self.started_ns) as f64 * 1e-6)));
        self.step = self.plan.steps.iter().position(|s| matches!(s, Step::BootUp { .. })).unwrap_or(0);
        let guarded = matches!(self.plan.steps.get(self.step), Some(Step::BootUp { guarded: true }));
        self.phase = Phase::WaitBootUp { guarded, reset_ns: None };
        self.on_heard(true, now_ns);
    }

    /// An SDO response from the node.
    pub fn on_sdo_response(&mut self, payload: &[u8; 8], now_ns: u64) {
        if let Some((purpose, r)) = self.link.on_sdo_response(payload, now_ns) {
            self.handle(purpose, r, now_ns);
        }
    }

    /// The bus clock reads `now_ns`: an exchange past its deadline retries or times out; a wait
    /// that ended acts.
    pub fn on_clock(&mut self, now_ns: u64) {
        match self.link.on_clock(now_ns) {
            Clocked::Ended(purpose, r) => self.handle(purpose, r, now_ns),
            Clocked::Woke => self.on_wake(now_ns),
            Clocked::Nothing => {}
        }
    }

    fn handle(&mut self, purpose: Purpose, r: Result<Vec<u8>, SdoError>, now_ns: u64) {
        self.report.slowest_sdo_answer_ms = self.link.slowest_answer_ms;
        if let Some(booted_ns) = self.restart_after_ns.take() {
            // The old boot's last exchange ended (answered or timed out): it counts for nothing.
            return self.start_over(booted_ns, now_ns);
        }
        if let Err(e) = self.answered(purpose, r, now_ns) {
            self.phase = Phase::Failed;
            self.link.cancel();
            self.failure = Some(e);
        }
    }

    fn upload(&mut self, index: u16, subindex: u8, purpose: Purpose, now_ns: u64) {
        self.link.ask(Request::Upload { index, subindex }, purpose, now_ns);
    }

    fn download(&mut self, index: u16, subindex: u8, value: Vec<u8>, purpose: Purpose, now_ns: u64) {
        self.link.ask(Request::Download { index, subindex, value }, purpose, now_ns);
    }

    fn wait(&mut self, for_ns: u64, now_ns: u64) {
        self.link.wait_until(now_ns.saturating_add(for_ns));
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
                // CiA 302-2's boot of a slave not kept alive: reset its communication, and its
                // boot-up says it is ready, at once, not at its next heartbeat.
                let reset_ns = (!dry).then(|| {
                    self.link.send(Message::Nmt { command: NmtCommand::ResetCommunication, node: Some(self.plan.node) });
                    now_ns
                });
                self.phase = Phase::WaitBootUp { guarded: *guarded, reset_ns };
                if *guarded {
                    self.on_wake(now_ns);
                }
            }
            Step::Identify(_) => {
                let (identify, first) = Identify::start();
                self.phase = Phase::Identify(identify);
                self.link.ask(first, Purpose::Identify, now_ns);
            }
            Step::Pdo(target) => {
                let (pdo, first) = ConfigurePdo::start(target);
                self.phase = Phase::ConfigurePdo(pdo);
                self.link.ask(first, Purpose::Pdo, now_ns);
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
                let deadline_ns = now_ns.saturating_add((*reset_timeout * *attempts + SWITCH_ON_MARGIN).as_nanos() as u64);
                self.phase = Phase::WalkToSwitchedOn(Walk { resets: 0, attempts: *attempts, reset_until_ns: None, deadline_ns });
                self.upload(object::STATUSWORD, 0, Purpose::Statusword, now_ns);
            }
        }
    }

    /// A wait ended: ask again.
    fn on_wake(&mut self, now_ns: u64) {
        match self.phase {
            Phase::WaitBootUp { guarded: true, .. } => {
                self.link.send(Message::GuardRequest { node: self.plan.node });
                self.wait(GUARD_PROBE.as_nanos() as u64, now_ns);
            }
            Phase::AwaitMode => self.upload(object::MODES_OF_OPERATION_DISPLAY, 0, Purpose::ModeDisplay, now_ns),
            Phase::WalkToSwitchedOn(_) | Phase::FaultReset { .. } => self.upload(object::STATUSWORD, 0, Purpose::Statusword, now_ns),
            _ => {}
        }
    }

    /// The transitions: an exchange ended, and what it found decides the next.
    fn answered(&mut self, purpose: Purpose, r: Result<Vec<u8>, SdoError>, now_ns: u64) -> Result<(), StartUpError> {
        let plan = self.plan;
        let Some(step) = plan.steps.get(self.step) else { return Ok(()) };
        match (step, purpose) {
            (Step::Identify(_), _) => self.identify(r, now_ns),
            (Step::Pdo(target), _) => self.pdo(target, r, now_ns),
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
            (Step::SwitchOn { reset_timeout, .. }, _) => self.switch_on(reset_timeout.as_millis() as u64, purpose, r, now_ns),
            (Step::BootUp { .. }, _) => Ok(()),
        }
    }

    fn identify(&mut self, r: Result<Vec<u8>, SdoError>, now_ns: u64) -> Result<(), StartUpError> {
        let Phase::Identify(identify) = &mut self.phase else { return Ok(()) };
        match identify.on_answer(&mut self.report.identity, self.plan.node, r) {
            Ok(Some(next)) => self.link.ask(next, Purpose::Identify, now_ns),
            Ok(None) => return self.check_identity(now_ns),
            Err(StepFailure::Sdo(e)) => return Err(self.sdo_failed(e)),
            Err(StepFailure::Refused(e)) => return Err(e),
        }
        Ok(())
    }

    /// 0x1018:1–3 against what the bus file names; the first that differs is refused.
    fn check_identity(&mut self, now_ns: u64) -> Result<(), StartUpError> {
        let Some(Step::Identify(expected)) = self.plan.steps.get(self.step) else { return Ok(()) };
        let (record, differs, refusal) = check_identity(&self.report.identity, expected, self.plan.node);
        self.report.identity_differs = differs;
        self.decide(record, refusal, now_ns)
    }

    fn setting(&mut self, setting: &Setting, r: Result<Vec<u8>, SdoError>, now_ns: u64) -> Result<(), StartUpError> {
        let Setting { index, subindex, value, what, effect } = setting;
        let writes = vec![format!("{index:#06x}:{subindex} = {}", value_of(value))];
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
                supported_modes(modes)
            }
            Inspected::QuickStopOption => {
                let option = self.optional(r, object::QUICK_STOP_OPTION_CODE, 0)?.map(|v| v as u16 as i16);
                self.report.quick_stop_option = option;
                quick_stop_option(option)
            }
        };
        self.decide(StepRecord::found(found), None, now_ns)
    }
}



impl DriveBoot<'_> {
    /// The PDO's own machine answered: ask the next, record what it read, refuse, or go on.
    fn pdo(&mut self, target: &PdoTarget, r: Result<Vec<u8>, SdoError>, now_ns: u64) -> Result<(), StartUpError> {
        let (node, write) = (self.plan.node, self.mode == Mode::Boot);
        let Phase::ConfigurePdo(pdo) = &mut self.phase else { return Ok(()) };
        let next = match pdo.on_answer(target, node, write, r) {
            Ok(next) => next,
            Err(StepFailure::Sdo(e)) => return Err(self.sdo_failed(e)),
            Err(StepFailure::Refused(e)) => return Err(e),
        };
        match next {
            PdoNext::Ask(request) => self.link.ask(request, Purpose::Pdo, now_ns),
            PdoNext::Read { survey, record, refusal, write: None } => {
                self.report.pdos.push(survey);
                return self.decide(record, refusal, now_ns);
            }
            PdoNext::Read { survey, record, write: Some(first), .. } => {
                self.report.pdos.push(survey);
                self.report.steps.push(record);
                self.link.ask(first, Purpose::Pdo, now_ns);
            }
            PdoNext::Done => self.next_step(now_ns),
        }
        Ok(())
    }

    /// The walk to Switched on: each statusword read decides the next transition (`walk.rs`).
    fn switch_on(&mut self, reset_timeout_ms: u64, purpose: Purpose, r: Result<Vec<u8>, SdoError>, now_ns: u64) -> Result<(), StartUpError> {
        let node = self.plan.node.get();
        let walk = match self.phase {
            Phase::WalkToSwitchedOn(walk) | Phase::FaultReset { walk, .. } => walk,
            _ => return Ok(()),
        };
        match purpose {
            Purpose::Statusword => {}
            Purpose::ErrorCode => {
                let error_code = r.ok().and_then(|d| number(self.plan.node, object::ERROR_CODE, 0, &d).ok()).map(|c| c as u16);
                return Err(StartUpError::FaultPersists { node, attempts: walk.resets, timeout_ms: reset_timeout_ms, error_code });
            }
            Purpose::ResetLow => {
                r.map_err(|e| self.sdo_failed(e))?;
                let walk = Walk { resets: walk.resets + 1, reset_until_ns: Some(now_ns.saturating_add(reset_timeout_ms * 1_000_000)), ..walk };
                self.report.fault_resets = walk.resets;
                self.phase = Phase::FaultReset { attempt: walk.resets, walk };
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
        if state != State::Fault {
            self.phase = Phase::WalkToSwitchedOn(walk);
        }
        match walk.next(state, now_ns) {
            WalkAction::SwitchedOn => self.decide(StepRecord::found(format!("CiA 402: Switched on after {} fault reset(s)", walk.resets)), None, now_ns),
            WalkAction::TimedOut => {
                let waited = std::time::Duration::from_millis(reset_timeout_ms * walk.attempts as u64) + SWITCH_ON_MARGIN;
                Err(StartUpError::NotSwitchedOn { stuck: vec![(node, state)], waited })
            }
            WalkAction::Command(controlword) => {
                self.download(object::CONTROLWORD, 0, controlword.to_le_bytes().to_vec(), Purpose::Controlword, now_ns);
                Ok(())
            }
            WalkAction::Poll => {
                self.wait(POLL.as_nanos() as u64, now_ns);
                Ok(())
            }
            WalkAction::ResetFault => {
                self.download(object::CONTROLWORD, 0, command::DISABLE_VOLTAGE.to_le_bytes().to_vec(), Purpose::ResetLow, now_ns);
                Ok(())
            }
            WalkAction::GiveUp => {
                self.upload(object::ERROR_CODE, 0, Purpose::ErrorCode, now_ns);
                Ok(())
            }
        }
    }
}
