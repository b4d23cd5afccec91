//! Reading a run: the latency report (`report`: percentile tables, verdict, HdrHistogram interval
//! logs; `findings`: what the run knows beyond its samples, in words; `html`: the same as one
//! self-contained page), its plots (`plot`, plotters with an embedded font: no system
//! libraries), and the local monitor (`monitor`: subscribes to a rig's iceoryx2 services,
//! records, reports), and recordings the field's tools open (`mcap`: the MCAP writer;
//! `recording`: a run's topics on it, for Foxglove, Lichtblick, PlotJuggler).
//!
//! Above the bridge and beside the controller: the emulator links none of it.

pub mod findings;
pub mod html;
pub mod live;
pub mod mcap;
pub mod messages;
pub mod monitor;
pub mod plot;
pub mod recording;
pub mod report;
