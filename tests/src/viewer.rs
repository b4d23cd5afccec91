//! A viewer of a `--live` server for the tests, on the bare WebSocket protocol (the node client in
//! scripts/live-check.sh is the independent one): it connects, subscribes to every channel
//! advertised, then reads every message, or stalls (never reads again) until told to go.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tungstenite::client::IntoClientRequest;
use tungstenite::Message;

/// What a viewer saw: channels advertised, binary messages read.
#[derive(Debug, Default, Clone, Copy)]
pub struct Viewed {
    pub channels: usize,
    pub messages: u64,
}

/// A free port on loopback, for a server the test starts (a small race with other binds).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).map(|a| a.port()).unwrap_or(18765)
}

/// Starts a viewer of the server at `addr` (retrying while it is not up, at most `connect_for`).
/// `stall`: after subscribing it reads nothing more, holding the connection until `go` is set.
pub fn spawn(addr: SocketAddr, stall: bool, connect_for: Duration, go: Arc<AtomicBool>) -> JoinHandle<Result<Viewed, String>> {
    std::thread::spawn(move || {
        let deadline = Instant::now() + connect_for;
        let mut socket = loop {
            let mut request = format!("ws://{addr}").into_client_request().map_err(|e| e.to_string())?;
            request.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().map_err(|_| "header")?);
            match tungstenite::connect(request) {
                Ok((socket, _)) => break socket,
                Err(_) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(20)),
                Err(e) => return Err(format!("no server at {addr}: {e}")),
            }
        };
        let mut viewed = Viewed::default();
        let mut subscribed = false;
        loop {
            let message = match socket.read() {
                Ok(m) => m,
                Err(_) => return Ok(viewed),
            };
            match message {
                Message::Text(text) => {
                    let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| e.to_string())?;
                    if value["op"] == "advertise" {
                        let channels = value["channels"].as_array().cloned().unwrap_or_default();
                        viewed.channels += channels.len();
                        let subscriptions: Vec<serde_json::Value> = channels.iter().enumerate().map(|(i, c)| serde_json::json!({ "id": i + 100 * viewed.channels, "channelId": c["id"] })).collect();
                        socket.send(Message::text(serde_json::json!({ "op": "subscribe", "subscriptions": subscriptions }).to_string())).map_err(|e| e.to_string())?;
                        subscribed = true;
                    }
                }
                Message::Binary(_) => viewed.messages += 1,
                Message::Close(_) => return Ok(viewed),
                _ => {}
            }
            if stall && subscribed && viewed.messages > 0 {
                while !go.load(Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_millis(10));
                }
                return Ok(viewed);
            }
        }
    })
}
