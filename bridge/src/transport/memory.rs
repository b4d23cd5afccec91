//! An in-process bus for tests: every frame one endpoint sends reaches all the others.

use std::time::Duration;

use super::{IdFilter, Received, Transport, TransportError};
use crate::frame::Frame;

/// An in-process bus (tests and lockstep simulations): every frame one endpoint sends reaches all
/// the others, in order, with nothing dropped.
pub struct MemoryTransport {
    id: usize,
    peers: std::sync::Arc<std::sync::Mutex<Vec<(usize, crossbeam_channel::Sender<Frame>)>>>,
    rx: crossbeam_channel::Receiver<Frame>,
    filters: Vec<IdFilter>,
}

/// A memory bus with `n` endpoints.
pub fn memory_bus(n: usize) -> Vec<MemoryTransport> {
    let peers = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    (0..n)
        .map(|id| {
            let (tx, rx) = crossbeam_channel::unbounded();
            peers.lock().unwrap_or_else(|e| e.into_inner()).push((id, tx));
            MemoryTransport { id, peers: peers.clone(), rx, filters: Vec::new() }
        })
        .collect()
}

impl Transport for MemoryTransport {
    fn name(&self) -> String {
        format!("memory:{}", self.id)
    }
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        let peers = self.peers.lock().unwrap_or_else(|e| e.into_inner());
        for (id, tx) in peers.iter() {
            if *id != self.id {
                let _ = tx.send(*frame);
            }
        }
        Ok(())
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, TransportError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            match self.rx.recv_deadline(deadline) {
                Ok(frame) if self.filters.is_empty() || self.filters.iter().any(|f| f.accepts(&frame)) => {
                    return Ok(Some(Received::now(frame)))
                }
                Ok(_) => continue,
                Err(_) => return Ok(None),
            }
        }
    }
    fn set_filters(&mut self, filters: &[IdFilter]) -> Result<(), TransportError> {
        self.filters = filters.to_vec();
        Ok(())
    }
}

