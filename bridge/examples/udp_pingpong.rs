//! Round-trip time of one frame over the UDP multicast bus on this host (diagnostic).
use bridge::frame::Frame;
use bridge::transport::BusSpec;
use std::time::{Duration, Instant};

fn main() {
    let spec = BusSpec::parse(&std::env::args().nth(1).unwrap_or(format!("udp:239.74.163.98:{}", bridge::transport::private_port(std::process::id())))).unwrap();
    let mut a = spec.open().unwrap();
    let mut b = spec.open().unwrap();
    let echo = std::thread::spawn(move || {
        for _ in 0..2000 {
            if let Some(rx) = b.recv(Duration::from_secs(2)).unwrap() {
                b.send(&rx.frame).unwrap();
            }
        }
    });
    let f = Frame::parse_candump("181#0011223344556677").unwrap();
    let mut rtt = Vec::new();
    std::thread::sleep(Duration::from_millis(100));
    for _ in 0..2000 {
        let t = Instant::now();
        a.send(&f).unwrap();
        a.recv(Duration::from_secs(2)).unwrap().unwrap();
        rtt.push(t.elapsed().as_secs_f64() * 1e6);
    }
    echo.join().unwrap();
    rtt.sort_by(|x, y| x.partial_cmp(y).unwrap());
    println!("rtt µs p50 {:.1} p99 {:.1} max {:.1}", rtt[1000], rtt[1980], rtt[1999]);
}
