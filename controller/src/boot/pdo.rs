//! One PDO's step of a drive's boot, its own small machine: read what the drive holds (COB-ID,
//! transmission type, count, entries); then equal (left alone), written by CiA 301's sequence
//! and read back, or refused; a count-0 write refused read-only is a fixed mapping.

use bridge::canopen::{MappedObject, NodeId};
use bridge::sdo::AbortCode;
use bridge::sdo_client::SdoError;
use bridge::sdo_exchange::number;

use super::error::{StartUpError, StepFailure};
use super::plan::{PdoTarget, Request};
use super::report::{objects_text, PdoSurvey, StepRecord};

/// A PDO as the drive holds it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PdoHeld {
    pub cob_id: u32,
    pub transmission: u32,
    pub mapped: Vec<MappedObject>,
}

impl PdoHeld {
    /// Enabled on its predefined identifier, with this transmission type and these objects.
    pub fn is(&self, target: &PdoTarget, node: NodeId) -> bool {
        self.cob_id & 0x8000_0000 == 0 && self.cob_id & 0x7FF == target.kind.frame.cob_id(node) as u32 && self.transmission == target.transmission as u32 && self.mapped == target.objects
    }
}

/// One write of CiA 301's sequence; `count_zero` marks the one a fixed mapping refuses.
#[derive(Debug, Clone)]
struct PdoWrite {
    request: Request,
    count_zero: bool,
}

/// Which part of the PDO an upload reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Part {
    CobId,
    Transmission,
    Count,
    Entry(u8),
}

#[derive(Debug)]
enum Stage {
    Reading(Part),
    Writing { writes: Vec<PdoWrite>, k: usize },
    ReadingBack(Part),
}

/// Where the PDO's step is.
#[derive(Debug)]
pub struct ConfigurePdo {
    held: PdoHeld,
    count: u8,
    stage: Stage,
}

/// What the PDO step asks for next.
#[derive(Debug)]
pub enum PdoNext {
    /// This exchange with the drive.
    Ask(Request),
    /// Read: what it found (`survey` for the report, `record` for the step, a `refusal`);
    /// `write`: the first write of the sequence when the boot is to write the PDO.
    Read { survey: PdoSurvey, record: StepRecord, refusal: Option<StartUpError>, write: Option<Request> },
    /// Written and read back as it should be.
    Done,
}

pub fn triples(list: &[MappedObject]) -> Vec<(u16, u8, u8)> {
    list.iter().map(|o| (o.index, o.subindex, o.bits)).collect()
}

/// CiA 301's sequence for one PDO, writing only what differs: disable (bit 31 of the COB-ID),
/// number of mapped objects 0, the entries, the number, the transmission type, enable on the
/// predefined identifier.
fn pdo_writes(target: &PdoTarget, held: &PdoHeld, node: NodeId) -> Vec<PdoWrite> {
    let cob = target.kind.frame.cob_id(node) as u32;
    let (comm, map) = (target.kind.communication, target.kind.mapping);
    let write = |index, subindex, value: Vec<u8>| PdoWrite { request: Request::Download { index, subindex, value }, count_zero: false };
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

fn ask(target: &PdoTarget, part: Part) -> Request {
    let (index, subindex) = match part {
        Part::CobId => (target.kind.communication, 1),
        Part::Transmission => (target.kind.communication, 2),
        Part::Count => (target.kind.mapping, 0),
        Part::Entry(sub) => (target.kind.mapping, sub),
    };
    Request::Upload { index, subindex }
}

impl ConfigurePdo {
    /// The step begins: its first upload.
    pub fn start(target: &PdoTarget) -> (ConfigurePdo, Request) {
        (ConfigurePdo { held: PdoHeld::default(), count: 0, stage: Stage::Reading(Part::CobId) }, ask(target, Part::CobId))
    }

    /// The drive answered the exchange asked for. `write`: the boot writes what differs (a dry
    /// run does not).
    pub fn on_answer(&mut self, target: &PdoTarget, node: NodeId, write: bool, answer: Result<Vec<u8>, SdoError>) -> Result<PdoNext, StepFailure> {
        let (part, reading_back) = match &mut self.stage {
            Stage::Reading(part) => (*part, false),
            Stage::ReadingBack(part) => (*part, true),
            Stage::Writing { writes, k } => {
                let count_zero = writes.get(*k).is_some_and(|w| w.count_zero);
                if count_zero && matches!(&answer, Err(e) if e.is_abort(AbortCode::ReadOnly)) {
                    let found = std::mem::take(&mut self.held.mapped);
                    return Err(StepFailure::Refused(StartUpError::FixedMapping { node: node.get(), pdo: target.name, index: target.kind.mapping, found, wanted: target.objects.clone() }));
                }
                answer.map_err(StepFailure::Sdo)?;
                *k += 1;
                if let Some(w) = writes.get(*k) {
                    return Ok(PdoNext::Ask(w.request.clone()));
                }
                self.held = PdoHeld::default();
                self.stage = Stage::ReadingBack(Part::CobId);
                return Ok(PdoNext::Ask(ask(target, Part::CobId)));
            }
        };
        let Request::Upload { index, subindex } = ask(target, part) else { return Ok(PdoNext::Done) };
        let value = number(node, index, subindex, &answer.map_err(StepFailure::Sdo)?).map_err(StepFailure::Sdo)?;
        let next = match part {
            Part::CobId => {
                self.held.cob_id = value;
                Some(Part::Transmission)
            }
            Part::Transmission => {
                self.held.transmission = value;
                Some(Part::Count)
            }
            Part::Count | Part::Entry(_) => {
                match part {
                    Part::Count => self.count = value.min(64) as u8,
                    _ => self.held.mapped.push(MappedObject::from_entry(value)),
                }
                let read = self.held.mapped.len() as u8;
                (read < self.count).then_some(Part::Entry(read + 1))
            }
        };
        match (next, reading_back) {
            (Some(part), _) => {
                self.stage = if reading_back { Stage::ReadingBack(part) } else { Stage::Reading(part) };
                Ok(PdoNext::Ask(ask(target, part)))
            }
            (None, true) => self.read_back(target, node),
            (None, false) => Ok(self.read(target, node, write)),
        }
    }

    /// The PDO as the drive holds it: equal, to be written, or (not configured) refused.
    fn read(&mut self, target: &PdoTarget, node: NodeId, write: bool) -> PdoNext {
        let held = &self.held;
        let same = held.is(target, node);
        let state = if held.cob_id & 0x8000_0000 != 0 { "disabled" } else { "enabled" };
        let mut record = StepRecord::found(format!("{}: COB-ID {:#x} ({state}), transmission {}, mapped [{}]", target.name, held.cob_id & 0x7FF, held.transmission, objects_text(&triples(&held.mapped))));
        let survey = PdoSurvey { name: target.name, cob_id: held.cob_id, transmission: held.transmission, mapped: triples(&held.mapped), boot_writes: (!same).then(|| triples(&target.objects)) };
        if same {
            record.found.push_str(" — as the bus file says");
            return PdoNext::Read { survey, record, refusal: None, write: None };
        }
        if !target.configure {
            let refusal = (held.mapped != target.objects).then(|| StartUpError::Mapping { node: node.get(), pdo: target.name, index: target.kind.mapping, found: held.mapped.clone(), expected: target.objects.clone() });
            return PdoNext::Read { survey, record, refusal, write: None };
        }
        record.writes.push(format!("[{}], transmission {}", objects_text(&triples(&target.objects)), target.transmission));
        let writes = pdo_writes(target, held, node);
        let first = writes.first().map(|w| w.request.clone()).filter(|_| write);
        if first.is_some() {
            self.stage = Stage::Writing { writes, k: 0 };
        }
        PdoNext::Read { survey, record, refusal: None, write: first }
    }

    /// What the drive holds after the writes must be what was written.
    fn read_back(&self, target: &PdoTarget, node: NodeId) -> Result<PdoNext, StepFailure> {
        let node = node.get();
        if self.held.mapped != target.objects {
            return Err(StepFailure::Refused(StartUpError::Mapping { node, pdo: target.name, index: target.kind.mapping, found: self.held.mapped.clone(), expected: target.objects.clone() }));
        }
        if self.held.transmission != target.transmission as u32 {
            return Err(StepFailure::Refused(StartUpError::Transmission { node, pdo: target.name, index: target.kind.communication, found: self.held.transmission, expected: target.transmission }));
        }
        Ok(PdoNext::Done)
    }
}
