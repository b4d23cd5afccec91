//! The house's seams, checked from `Cargo.lock` (what is actually linked, not what a file says):
//! the control laws and the model link no transport, telemetry or plotting crate.

use std::collections::{BTreeMap, BTreeSet};

/// Each package's dependencies by name, from the workspace's lock file.
fn lock_graph() -> BTreeMap<String, Vec<String>> {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../Cargo.lock")).expect("Cargo.lock");
    let lock: toml::Value = toml::from_str(&text).expect("Cargo.lock is TOML");
    let mut graph = BTreeMap::new();
    for p in lock["package"].as_array().expect("packages") {
        let name = p["name"].as_str().unwrap().to_string();
        // A dependency is "name" or "name version" when several versions are locked.
        let deps = p.get("dependencies").and_then(|d| d.as_array()).map(|d| d.iter().map(|x| x.as_str().unwrap().split(' ').next().unwrap().to_string()).collect()).unwrap_or_default();
        graph.entry(name).or_insert_with(Vec::new).extend::<Vec<String>>(deps);
    }
    graph
}

fn closure(graph: &BTreeMap<String, Vec<String>>, root: &str) -> BTreeSet<String> {
    let mut seen = BTreeSet::new();
    let mut todo = vec![root.to_string()];
    while let Some(n) = todo.pop() {
        if seen.insert(n.clone()) {
            todo.extend(graph.get(&n).cloned().unwrap_or_default());
        }
    }
    seen
}

const IO_CRATES: [&str; 5] = ["iceoryx2", "socketcan", "plotters", "socket2", "hdrhistogram"];

#[test]
fn the_laws_and_the_model_link_no_io_crate() {
    let graph = lock_graph();
    for root in ["hexapod-laws", "hexapod-model"] {
        let linked = closure(&graph, root);
        assert!(linked.len() > 3, "{root} is in the lock file with its dependencies: {linked:?}");
        for io in IO_CRATES {
            assert!(!linked.contains(io), "{root} links {io}");
        }
    }
    // The check itself can fail: the bus-facing crates do link them.
    let bridge = closure(&graph, "bridge");
    assert!(IO_CRATES.iter().all(|c| bridge.contains(*c)), "{bridge:?}");
}
