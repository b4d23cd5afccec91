//! Helper of the telemetry tests: a publisher that publishes one sample on the service named by
//! its argument, says "ready" and waits to be killed with SIGKILL.

use std::time::Duration;

use bridge::telemetry::{ControllerSample, TelemetryPublisher};

fn main() -> std::process::ExitCode {
    let Some(name) = std::env::args().nth(1) else {
        eprintln!("telemetry-child: usage: telemetry-child SERVICE");
        return std::process::ExitCode::FAILURE;
    };
    let mut p = match TelemetryPublisher::<ControllerSample>::create(&name) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("telemetry-child: {name}: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    p.publish(&ControllerSample::default());
    println!("ready");
    std::thread::sleep(Duration::from_secs(60));
    std::process::ExitCode::SUCCESS
}
