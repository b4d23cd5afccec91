//! The bus's share of a lockstep cycle over the UDP bus on this host (diagnostic): a lockstep
//! cycle's frames with no work on either side. A controller thread sends six RPDO1s (one burst)
//! and a SYNC, as the lockstep port does, and waits for six TPDO1s; a drives thread answers the
//! sixth RPDO1 with six TPDO1s (one burst): in a lockstep run the SYNC comes in while the drives
//! step the plant, off the cycle's critical path, so it is not waited for here either. Both
//! poll as lockstep does (`recv_spinning`). A lockstep cycle is the sim's law and plant step
//! plus about this (`scripts/lockstep-bench.sh` prints both).
//!   cargo run --release --example lockstep_floor -- [cycles 6000]
use bridge::frame::Frame;
use bridge::transport::{recv_spinning, BusSpec, LOCKSTEP_SPIN};
use std::time::Duration;

const LEGS: u16 = 6;

fn main() {
    let cycles: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(6000);
    let spec = BusSpec::parse(&format!("udp:239.74.163.96:{}", bridge::transport::private_port(std::process::id()))).expect("a bus spec");
    let mut controller = spec.open().expect("the controller's socket");
    let mut drives = spec.open().expect("the drives' socket");
    let rpdos: Vec<Frame> = (1..=LEGS).map(|n| Frame::standard(0x200 + n, &[0x0F, 0x00, 0x10, 0x00])).collect();
    let tpdos: Vec<Frame> = (1..=LEGS).map(|n| Frame::standard(0x180 + n, &[0x37, 0x12, 0x00, 0x00, 0x10, 0x00, 0x00, 0x00])).collect();
    let sync = Frame::standard(0x080, &[]);
    let timeout = Duration::from_secs(1);
    let answering = std::thread::spawn(move || {
        let (mut commands, mut answered) = (0u16, 0usize);
        while answered < cycles {
            let Some(rx) = recv_spinning(&mut *drives, LOCKSTEP_SPIN, timeout).expect("the drives' receive") else { panic!("the drives heard nothing for {timeout:?}") };
            if (0x201..=0x206).contains(&rx.frame.id) {
                commands += 1;
                if commands == LEGS {
                    drives.send_all(&tpdos).expect("the TPDO1s' send");
                    (commands, answered) = (0, answered + 1);
                }
            }
        }
    });
    std::thread::sleep(Duration::from_millis(100));
    let mut took_ns = Vec::with_capacity(cycles);
    for _ in 0..cycles {
        let start = bridge::timing::now_ns();
        controller.send_all(&rpdos).expect("the RPDO1s' send");
        controller.send(&sync).expect("the SYNC's send");
        let mut feedback = 0u16;
        while feedback < LEGS {
            let Some(rx) = recv_spinning(&mut *controller, LOCKSTEP_SPIN, timeout).expect("the controller's receive") else { panic!("no feedback for {timeout:?}") };
            if (0x181..=0x186).contains(&rx.frame.id) {
                feedback += 1;
            }
        }
        took_ns.push(bridge::timing::now_ns() - start);
    }
    answering.join().expect("the drives' thread");
    let total_s = took_ns.iter().sum::<u64>() as f64 * 1e-9;
    took_ns.sort_unstable();
    let q = |p: f64| took_ns[((took_ns.len() - 1) as f64 * p) as usize] as f64 * 1e-3;
    println!(
        "lockstep floor over {}: {cycles} cycles in {total_s:.3} s, a cycle mean {:.1} µs, p50 {:.1}, p90 {:.1}, p99 {:.1} µs (six RPDO1s and a SYNC out, six TPDO1s back at the sixth RPDO1, no work on either side)",
        spec,
        total_s * 1e6 / cycles as f64,
        q(0.5),
        q(0.9),
        q(0.99)
    );
}
