//! The paper's 6 s scenario (6000 cycles, the proposed law) on the modelled CAN FD bus — the
//! whole protocol stack in virtual time — beside the offline simulation without a bus, which does
//! the same law and plant arithmetic and nothing else. `scripts/modelled-bench.sh` prints the ratio.

use bridge::bus_model::TxOrder;
use bridge::bus_timeline::BusProfile;
use bridge::canopen::{BusConfig, PdoMapping};
use bridge::latency_model::LatencyModel;
use bridge::Rig;
use controller::bus_port::RunOptions;
use controller::cycle::ControlCycle;
use controller::gains::Gains;
use controller::laws::{Law, LawKind};
use controller::modelled_run::{run_modelled, ModelledRig};
use controller::sim::{self, SimOptions};
use controller::trajectory::PaperTrajectory;
use criterion::{criterion_group, criterion_main, Criterion};

const CYCLES: u64 = 6000;

fn cycle() -> ControlCycle {
    ControlCycle::new(Rig::paper(), Law::new(LawKind::Ftsm, &Gains::paper()), PaperTrajectory::new(None), 1e-3, 1.0)
}

fn scenario(c: &mut Criterion) {
    let mut group = c.benchmark_group("paper_scenario_6s_ftsm");
    group.sample_size(10);
    group.bench_function("sim_without_bus", |b| {
        b.iter(|| {
            let mut cy = cycle();
            sim::run(&mut cy, SimOptions::default(), CYCLES).unwrap();
            cy.metrics.max_abs_joint_error_m[0]
        })
    });
    for spec in ["fd:1000000:5000000", "two-bus:classic:1000000"] {
        let rig = ModelledRig {
            profile: BusProfile::parse(spec).unwrap(),
            mapping: PdoMapping::default(),
            bus: BusConfig::default_six(),
            initial_pose: PaperTrajectory::new(None).pose(0.0).pose,
            drive_response: LatencyModel::fixed_s(50e-6),
            heartbeat_ms: 100,
            integrator_step_s: plant_emulator::dynamics::DEFAULT_STEP_S,
            watchdog_periods: 3,
            tx_queue_frames: 32,
            drive_tx_order: TxOrder::ByIdentifier,
            keep_frames: false,
            faults: None,
            bit_errors: None,
        };
        group.bench_function(format!("modelled_bus_{}", spec.replace(':', "_")), |b| {
            b.iter(|| {
                let mut cy = cycle();
                let out = run_modelled(&Rig::paper(), &rig, &mut cy, &RunOptions::default(), CYCLES, &mut |_| {}).unwrap();
                assert_eq!(out.outcome.cycles_run, CYCLES);
                cy.metrics.max_abs_joint_error_m[0]
            })
        });
    }
    group.finish();
}

criterion_group!(benches, scenario);
criterion_main!(benches);
