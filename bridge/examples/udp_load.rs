//! Diagnostic: the HIL loop's traffic without the HIL — every `period_us`, a burst of `burst`
//! frames sent on the UDP bus from one thread and received by `receivers` other sockets, for
//! `seconds`. Used by `scripts/stall-sources.sh` to tell which part of the loop's pattern the host
//! reacts to.   cargo run --release --example udp_load -- [burst 13] [receivers 2] [period_us 1000] [seconds 6]
use bridge::frame::Frame;
use bridge::transport::BusSpec;
use std::time::{Duration, Instant};

fn main() {
    let arg = |i: usize, d: u64| std::env::args().nth(i).and_then(|a| a.parse().ok()).unwrap_or(d);
    let (burst, receivers, period_us, seconds) = (arg(1, 13), arg(2, 2), arg(3, 1000), arg(4, 6));
    let spec = BusSpec::parse(&format!("udp:239.74.163.97:{}", bridge::transport::private_port(std::process::id()))).unwrap();
    let mut tx = spec.open().unwrap();
    let until = Instant::now() + Duration::from_secs(seconds) + Duration::from_millis(200);
    let handles: Vec<_> = (0..receivers)
        .map(|_| {
            let mut rx = spec.open().unwrap();
            std::thread::spawn(move || {
                let mut n = 0u64;
                while Instant::now() < until {
                    if rx.recv(Duration::from_millis(50)).unwrap().is_some() {
                        n += 1;
                    }
                }
                n
            })
        })
        .collect();
    let f = Frame::parse_candump("181#0011223344556677").unwrap();
    let start = bridge::timing::now_ns();
    let cycles = seconds * 1_000_000 / period_us.max(1);
    for k in 1..=cycles {
        bridge::timing::sleep_until_ns(start + k * period_us * 1000);
        for _ in 0..burst {
            tx.send(&f).unwrap();
        }
    }
    let got: Vec<u64> = handles.into_iter().map(|h| h.join().unwrap()).collect();
    println!("sent {} frames, received {got:?}", cycles * burst);
}
