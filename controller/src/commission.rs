//! Commissioning a new rig by LSS (CiA 305): six identical drives come from the factory with no
//! node id (or all the same one). Fastscan finds each unconfigured drive by its identity; the bus
//! file's `serial` per node says which leg, so which node id, it gets; bit timing and storing
//! on request. Drives already at their node id are checked there (their serial read back), so a
//! second run changes nothing. Every mismatch is an error that names the drive.

use std::time::Duration;

use bridge::bus_file::BusSetup;
use bridge::canopen::{object, Message, NmtCommand, NodeId};
use bridge::lss::{self, Address};
use bridge::lss_master::{LssMaster, LssMasterError};
use bridge::sdo::{parse_response, upload_request, SdoResponse};
use bridge::transport::{deadline_after, time_left, Transport, TransportError};

#[derive(Debug, thiserror::Error)]
pub enum CommissionError {
    #[error("node {node} has no serial in the bus file: commissioning finds drives by 0x1018:4 (serial = ... in [node.{node}])")]
    NoSerial { node: u8 },
    #[error("a drive with serial {serial:#x} (vendor {vendor:#x}, product {product:#x}, revision {revision:#x}) is not in the bus file: add serial = {serial:#x} to the [node.N] of its leg; it was left without a node id")]
    NotInFile { serial: u32, vendor: u32, product: u32, revision: u32 },
    #[error("two drives answer at node {node} (serials {first:#x} and {second:#x}): give one of them another node id (by LSS, or power the others off)")]
    TwoAtOneNode { node: u8, first: u32, second: u32 },
    #[error("node {node} answers with serial {found:#x}, the bus file gives node {node} serial {expected:#x}")]
    WrongSerial { node: u8, found: u32, expected: u32 },
    #[error("node {node} (serial {serial:#x}): found neither as an unconfigured drive nor at its node id")]
    Missing { node: u8, serial: u32 },
    #[error("the bit rate {0} is not in CiA 305's table (1000000, 800000, 500000, 250000, 125000, 50000, 20000, 10000)")]
    BitRate(u32),
    #[error("after the reset: {0}")]
    Boot(#[from] crate::boot::StartUpError),
    #[error(transparent)]
    Lss(#[from] LssMasterError),
    #[error(transparent)]
    Transport(#[from] TransportError),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CommissionOptions {
    /// Configure and activate this bit rate in every drive found.
    pub bitrate: Option<u32>,
    /// Store the configuration in each drive found (it keeps its node id over a power cycle).
    pub store: bool,
    /// How long an LSS or SDO answer may take.
    pub timeout: Duration,
    /// How long the drives may take to boot with their new node ids.
    pub boot_timeout: Duration,
}

impl Default for CommissionOptions {
    fn default() -> Self {
        CommissionOptions { bitrate: None, store: false, timeout: Duration::from_millis(50), boot_timeout: Duration::from_secs(5) }
    }
}

/// What commissioning did for one leg.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Commissioned {
    pub leg: usize,
    pub node: u8,
    pub serial: u32,
    /// Given its node id now (false: it already had it).
    pub assigned: bool,
}

/// What commissioning did: per leg, and the LSS exchanges it took.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Commissioning {
    pub drives: Vec<Commissioned>,
    /// LSS requests sent, fastscan steps nobody answered, and answers that came after their
    /// window (dropped: on a real bus each drive answers in its own time).
    pub lss_requests: u64,
    pub silent_steps: u64,
    pub late_answers: u64,
}

/// Finds every unconfigured drive by fastscan and gives it its node id from the bus file; checks
/// the others at their node ids; resets the communication of the nodes given an id and waits for
/// them to boot. The table in leg order.
pub fn commission(t: &mut dyn Transport, setup: &BusSetup, opts: &CommissionOptions) -> Result<Commissioning, CommissionError> {
    let serials: Vec<u32> = setup.drives.iter().map(|d| d.serial.ok_or(CommissionError::NoSerial { node: d.node.get() })).collect::<Result<_, _>>()?;
    let bit_timing = opts.bitrate.map(|r| lss::bit_timing_index(r).ok_or(CommissionError::BitRate(r))).transpose()?;
    let mut master = LssMaster::new(opts.timeout);
    master.switch_global(t, false)?;
    let mut found: Vec<Option<Commissioned>> = vec![None; setup.drives.len()];
    // Each scan looks for the next leg not found yet by the identity the bus file gives it (the
    // parts it leaves out: those of the drive found last, as a rig's drives are mostly one
    // model): five steps when that drive is there unconfigured; a part no drive has is scanned
    // bit by bit (which finds whichever unconfigured drive has the lowest address).
    let mut last: Option<Address> = None;
    let hint = |found: &[Option<Commissioned>], last: Option<Address>| match found.iter().position(|f| f.is_none()) {
        Some(leg) => {
            let id = setup.drives[leg].identity;
            let before = |part: usize| last.map(|a| a[part]);
            [id.vendor_id.or(before(0)), id.product_code.or(before(1)), id.revision.or(before(2)), Some(serials[leg])]
        }
        None => [None; 4],
    };
    while let Some(address) = master.fastscan(t, hint(&found, last))? {
        last = Some(address);
        let [vendor, product, revision, serial] = address;
        let Some(leg) = serials.iter().position(|s| *s == serial) else {
            master.switch_global(t, false)?;
            return Err(CommissionError::NotInFile { serial, vendor, product, revision });
        };
        let node = setup.drives[leg].node.get();
        master.configure_node_id(t, node)?;
        if let Some(index) = bit_timing {
            master.configure_bit_timing(t, index)?;
        }
        if opts.store {
            master.store(t)?;
        }
        // Back to waiting: a drive given its first node id takes it (CiA 305), and the next scan
        // no longer finds it (it has a pending node id).
        master.switch_global(t, false)?;
        found[leg] = Some(Commissioned { leg, node, serial, assigned: true });
    }
    if let Some(delay_ms) = bit_timing.map(|_| 100u16) {
        master.activate_bit_timing(t, delay_ms)?;
    }
    if found.iter().any(|f| f.is_some()) {
        // The new node ids take effect at a reset of the communication.
        t.send(&setup.bus.encode(&Message::Nmt { command: NmtCommand::ResetCommunication, node: None }))?;
        let guarded: Vec<bool> = setup.drives.iter().map(|d| d.supervision.guard_time().is_some()).collect();
        crate::boot::wait_for_nodes_guarding(t, &setup.bus, &guarded, opts.boot_timeout)?;
    }
    // Every leg answers at its node id with its serial, and only one drive does.
    for (leg, drive) in setup.drives.iter().enumerate() {
        let serial = serials[leg];
        let answers = serials_at(t, setup, drive.node, opts.timeout)?;
        match answers.as_slice() {
            [] => return Err(CommissionError::Missing { node: drive.node.get(), serial }),
            [one] if *one == serial => {}
            [one] => return Err(CommissionError::WrongSerial { node: drive.node.get(), found: *one, expected: serial }),
            [first, second, ..] => return Err(CommissionError::TwoAtOneNode { node: drive.node.get(), first: *first, second: *second }),
        }
        if found[leg].is_none() {
            found[leg] = Some(Commissioned { leg, node: drive.node.get(), serial, assigned: false });
        }
    }
    let drives = found.into_iter().flatten().collect();
    Ok(Commissioning { drives, lss_requests: master.sent, silent_steps: master.silent_steps, late_answers: master.late_answers })
}

/// The serial numbers 0x1018:4 every drive answering at `node` gives, within `timeout` (one
/// expedited upload, every answer collected: two drives at one node id both answer).
fn serials_at(t: &mut dyn Transport, setup: &BusSetup, node: NodeId, timeout: Duration) -> Result<Vec<u32>, CommissionError> {
    while t.recv(Duration::ZERO)?.is_some() {}
    t.send(&setup.bus.encode(&Message::SdoRequest { node, payload: upload_request(object::IDENTITY, 4) }))?;
    let deadline = deadline_after(t, timeout);
    let mut serials = Vec::new();
    loop {
        let left = time_left(t, deadline);
        if left.is_zero() {
            break;
        }
        let Some(rx) = t.recv(left)? else { break };
        if let Ok(Message::SdoResponse { node: from, payload }) = setup.bus.decode(&rx.frame) {
            if from == node {
                if let Ok(SdoResponse::Uploaded { index: object::IDENTITY, subindex: 4, data, .. }) = parse_response(node.get(), &payload) {
                    serials.push(u32::from_le_bytes(data));
                }
            }
        }
    }
    Ok(serials)
}

/// The table in words, and the LSS exchanges it took.
pub fn describe(done: &Commissioning) -> String {
    let mut out = String::from("leg  serial      node  \n");
    for c in &done.drives {
        out.push_str(&format!("{:<4} {:<#11x} {:<5} {}\n", c.leg + 1, c.serial, c.node, if c.assigned { "given its node id by LSS" } else { "already at its node id" }));
    }
    out.push_str(&format!("LSS: {} requests, {} fastscan steps unanswered, {} answers after their window (dropped)\n", done.lss_requests, done.silent_steps, done.late_answers));
    out
}
