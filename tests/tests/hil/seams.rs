//! The house's seams, checked from `Cargo.lock` and the members' manifests (what is actually
//! linked, not what a file says): the control laws and the model link no transport, telemetry or
//! plotting crate; the bus contract links no I/O crate at all; the emulator links neither Zenoh
//! nor plotters (those are the report's and the relay's).

use std::collections::{BTreeMap, BTreeSet};

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

/// Each package's normal dependencies by name. Third-party packages: from the lock file (which
/// holds no dev-dependencies of theirs). Workspace members: from their own `[dependencies]`
/// (the lock file lists a member's dev-dependencies too, which are not linked into it).
fn dependency_graph() -> BTreeMap<String, Vec<String>> {
    let read = |path: &str| -> toml::Value {
        let text = std::fs::read_to_string(format!("{ROOT}/{path}")).unwrap_or_else(|e| panic!("{path}: {e}"));
        toml::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
    };
    let mut graph = BTreeMap::new();
    for p in read("Cargo.lock")["package"].as_array().expect("packages") {
        let name = p["name"].as_str().unwrap().to_string();
        // A dependency is "name" or "name version" when several versions are locked.
        let deps = p.get("dependencies").and_then(|d| d.as_array()).map(|d| d.iter().map(|x| x.as_str().unwrap().split(' ').next().unwrap().to_string()).collect()).unwrap_or_default();
        graph.entry(name).or_insert_with(Vec::new).extend::<Vec<String>>(deps);
    }
    let workspace = read("Cargo.toml");
    for member in workspace["workspace"]["members"].as_array().expect("members") {
        let manifest = read(&format!("{}/Cargo.toml", member.as_str().unwrap()));
        let name = manifest["package"]["name"].as_str().unwrap().to_string();
        let normal = manifest.get("dependencies").and_then(|d| d.as_table()).map(|d| d.keys().cloned().collect()).unwrap_or_default();
        graph.insert(name, normal);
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
fn the_laws_the_model_and_the_protocol_link_no_io_crate() {
    let graph = dependency_graph();
    for root in ["hexapod-laws", "hexapod-model", "hexapod-protocol"] {
        let linked = closure(&graph, root);
        assert!(linked.len() > 3, "{root} is in the lock file with its dependencies: {linked:?}");
        for io in IO_CRATES.iter().chain(&["zenoh"]) {
            assert!(!linked.contains(*io), "{root} links {io}");
        }
    }
    // The check itself can fail: the bus-facing crates do link them.
    let bridge = closure(&graph, "bridge");
    assert!(["iceoryx2", "socketcan", "socket2", "hdrhistogram"].iter().all(|c| bridge.contains(*c)), "{bridge:?}");
}

#[test]
fn the_emulator_and_the_bridge_link_no_zenoh_plotters_or_mcap() {
    let graph = dependency_graph();
    for root in ["plant-emulator", "bridge"] {
        let linked = closure(&graph, root);
        for heavy in ["zenoh", "plotters", "mcap"] {
            assert!(!linked.contains(heavy), "{root} links {heavy}");
        }
    }
    // Those who need them do link them: the report plots and records, the relay speaks Zenoh, the
    // controller writes its report but never touches Zenoh.
    assert!(closure(&graph, "hil-report").contains("plotters") && closure(&graph, "hil-report").contains("mcap"));
    assert!(closure(&graph, "hil-remote").contains("zenoh"));
    let controller = closure(&graph, "controller");
    assert!(controller.contains("plotters") && !controller.contains("zenoh"), "{controller:?}");
}

/// The plant (dynamics, quantisation, brakes; where the actuator models go) is a crate of its own
/// that knows no bus: the controller's offline simulation links it without the emulated drives.
#[test]
fn the_plant_links_no_transport_telemetry_or_emulator() {
    let graph = dependency_graph();
    let plant = closure(&graph, "hexapod-plant");
    assert!(plant.contains("hexapod-model") && plant.contains("nalgebra"), "hexapod-plant is in the lock file with its dependencies: {plant:?}");
    for heavy in ["iceoryx2", "socketcan", "socket2", "zenoh", "plotters", "mcap", "plant-emulator", "bridge"] {
        assert!(!plant.contains(heavy), "hexapod-plant links {heavy}");
    }
    assert!(closure(&graph, "plant-emulator").contains("hexapod-plant"));
}

#[test]
fn controller_lib_does_not_link_the_emulator() {
    let graph = dependency_graph();
    let controller = closure(&graph, "controller");
    assert!(controller.contains("hexapod-plant"), "{controller:?}");
    assert!(!controller.contains("plant-emulator"), "the controller's library links the emulated drives");
}
