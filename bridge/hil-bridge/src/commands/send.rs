//! `hil-bridge send`: one frame in cansend syntax.

use bridge::frame::Frame;

use super::Outcome;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    bus: bridge::cli::BusArgs,
    frame: String,
}

pub fn main(a: Args) -> Outcome {
    let f = Frame::parse_candump(&a.frame).map_err(|e| e.to_string())?;
    let mut transport = super::open_bus(&a.bus)?;
    transport.send(&f).map_err(|e| e.to_string())
}
