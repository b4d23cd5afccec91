//! The live view: a run's channels served over Foxglove's WebSocket protocol by the SDK's server,
//! for Foxglove or Lichtblick (Open connection → Foxglove WebSocket → ws://127.0.0.1:8765).
//!
//! Safe by default: loopback unless an address is given (a wider one is announced with a
//! warning); the server advertises no capability (no services, parameters or client publishing),
//! so a viewer can subscribe and nothing else: it cannot command the rig.
//!
//! It never waits on a viewer: logging a message queues it for each viewer (at most `BACKLOG`
//! each, all channels together: about 10 s of a real-time run's), and a viewer that falls that
//! far behind loses its oldest messages, dropped by the SDK. What our side loses before the server (the monitor's samples)
//! is counted where it is lost; a viewer sees either loss as gaps in `/controller`'s `cycle`.

use std::collections::BTreeMap;
use std::net::{SocketAddr, ToSocketAddrs};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{Context, FoxgloveError, WebSocketServerHandle};

/// Where `--live` serves when given no address: this host only.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// Messages queued per viewer (all channels together) before its oldest are dropped: about 10 s
/// of a real-time run (`/controller`, `/plant` and `/can` a message a period each, `/platform`
/// every tenth), a few MB for a viewer that stalled.
pub const BACKLOG: usize = 1 << 15;

#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error("--live {addr}: cannot serve there: {source} (another server on that address?)")]
    Bind { addr: String, source: std::io::Error },
    #[error("--live {addr}: {source}")]
    Address { addr: String, source: std::io::Error },
    #[error("--live {addr}: no address")]
    NoAddress { addr: String },
    #[error("--live {addr}: {source}")]
    Sdk { addr: String, source: FoxgloveError },
}

/// `--live [ADDR]`: HOST:PORT (a name resolves; the first address is taken).
pub fn parse_addr(text: &str) -> Result<SocketAddr, LiveError> {
    let text = if text.is_empty() { DEFAULT_ADDR } else { text };
    let mut addrs = text.to_socket_addrs().map_err(|source| LiveError::Address { addr: text.to_string(), source })?;
    addrs.next().ok_or_else(|| LiveError::NoAddress { addr: text.to_string() })
}

/// What the server's listener saw: subscriptions per topic, viewers that connected.
#[derive(Default)]
struct Watch {
    subscribed: Mutex<BTreeMap<String, usize>>,
    changed: Condvar,
    connects: AtomicU64,
}

impl ServerListener for Watch {
    fn on_subscribe(&self, _client: Client, channel: ChannelView) {
        let mut subscribed = self.subscribed.lock().unwrap_or_else(|e| e.into_inner());
        *subscribed.entry(channel.topic().to_string()).or_default() += 1;
        self.changed.notify_all();
    }

    fn on_unsubscribe(&self, _client: Client, channel: ChannelView) {
        let mut subscribed = self.subscribed.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(n) = subscribed.get_mut(channel.topic()) {
            *n = n.saturating_sub(1);
        }
    }

    fn on_client_connect(&self) {
        self.connects.fetch_add(1, Ordering::Relaxed);
    }
}

/// A running live server on a context's channels; stops when dropped.
pub struct LiveServer {
    handle: Option<WebSocketServerHandle>,
    addr: SocketAddr,
    watch: Arc<Watch>,
}

impl LiveServer {
    /// Serves `ctx`'s channels on `addr` (port 0: any free port, see `addr()`), named `name` in
    /// the viewer. A second server on an address in use is refused, naming it.
    pub fn start(ctx: &Arc<Context>, addr: SocketAddr, name: &str) -> Result<LiveServer, LiveError> {
        let watch = Arc::new(Watch::default());
        let server = ctx.websocket_server().name(name).bind(addr.ip().to_string(), addr.port()).message_backlog_size(BACKLOG).listener(watch.clone());
        let handle = server.start_blocking().map_err(|e| match e {
            FoxgloveError::Bind(source) => LiveError::Bind { addr: addr.to_string(), source },
            source => LiveError::Sdk { addr: addr.to_string(), source },
        })?;
        let bound = SocketAddr::new(addr.ip(), handle.port());
        Ok(LiveServer { handle: Some(handle), addr: bound, watch })
    }

    /// The address served (with the port bound).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    pub fn url(&self) -> String {
        format!("ws://{}", self.addr)
    }

    /// What to tell the user: where to connect, and a warning when others can.
    pub fn announce(&self) -> String {
        let mut text = format!("live: {} (Foxglove or Lichtblick: Open connection → Foxglove WebSocket)", self.url());
        if !self.addr.ip().is_loopback() {
            text.push_str(&format!("\nlive: WARNING: {} is not loopback: anyone who reaches it sees the rig's telemetry (viewing only: the server offers no services)", self.addr.ip()));
        }
        text
    }

    /// Waits until a viewer subscribes to `topic`, at most `timeout`: true if one did (and then
    /// a moment more, for the other subscriptions it sent with that one).
    pub fn wait_for_subscriber(&self, topic: &str, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        let mut subscribed = self.watch.subscribed.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            if subscribed.get(topic).is_some_and(|n| *n > 0) {
                drop(subscribed);
                std::thread::sleep(SUBSCRIPTIONS_SETTLE);
                return true;
            }
            let now = Instant::now();
            if now >= deadline {
                return false;
            }
            subscribed = self.watch.changed.wait_timeout(subscribed, deadline - now).unwrap_or_else(|e| e.into_inner()).0;
        }
    }

    /// Viewers connected now, and all that connected since the start.
    pub fn viewers(&self) -> (usize, u64) {
        (self.handle.as_ref().map_or(0, |h| h.client_count()), self.watch.connects.load(Ordering::Relaxed))
    }
}

/// After a viewer's first subscription, how long its others (sent at once) are given to arrive.
const SUBSCRIPTIONS_SETTLE: Duration = Duration::from_millis(100);

/// How long a server with viewers stays up after the run's last message: the SDK stops without
/// sending what its viewers' queues still hold (a viewer keeping up holds a few messages).
const LINGER: Duration = Duration::from_millis(300);

impl Drop for LiveServer {
    fn drop(&mut self) {
        if let Some(handle) = self.handle.take() {
            if handle.client_count() > 0 {
                std::thread::sleep(LINGER);
            }
            // Not waited for: the SDK's graceful stop sends each viewer a Close and waits for it,
            // which a viewer that reads nothing never lets end. Dropping the stop's handle aborts
            // the viewers' tasks at once (their connections close).
            drop(handle.stop());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_is_loopback_and_a_wider_address_is_announced_as_such() {
        assert!(parse_addr("").unwrap().ip().is_loopback());
        assert_eq!(parse_addr("").unwrap().port(), 8765);
        let ctx = Context::new();
        let wide = LiveServer::start(&ctx, parse_addr("0.0.0.0:0").unwrap(), "test").unwrap();
        assert!(wide.announce().contains("WARNING: 0.0.0.0 is not loopback"), "{}", wide.announce());
        let local = LiveServer::start(&Context::new(), parse_addr("127.0.0.1:0").unwrap(), "test").unwrap();
        assert!(!local.announce().contains("WARNING"), "{}", local.announce());
    }

    #[test]
    fn a_second_server_on_the_same_address_is_refused_naming_it() {
        let first = LiveServer::start(&Context::new(), parse_addr("127.0.0.1:0").unwrap(), "first").unwrap();
        let e = LiveServer::start(&Context::new(), first.addr(), "second").err().expect("a second server bound the same address").to_string();
        assert!(e.starts_with(&format!("--live {}: cannot serve there", first.addr())), "{e}");
    }

    #[test]
    fn a_bad_address_is_named() {
        let e = parse_addr("localhost:notaport").unwrap_err().to_string();
        assert!(e.starts_with("--live localhost:notaport: "), "{e}");
    }

    #[test]
    fn waiting_for_a_viewer_ends_at_its_timeout() {
        let server = LiveServer::start(&Context::new(), parse_addr("127.0.0.1:0").unwrap(), "test").unwrap();
        let start = Instant::now();
        assert!(!server.wait_for_subscriber("/controller", Duration::from_millis(50)));
        assert!(start.elapsed() >= Duration::from_millis(50));
        assert_eq!(server.viewers(), (0, 0));
    }
}
