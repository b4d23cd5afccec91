//! The paper's 6 s scenario (6000 cycles, the proposed law) on the modelled CAN FD bus — the
//! whole protocol stack in virtual time — beside the offline simulation without a bus, which does
//! the same law and plant arithmetic and nothing else. `scripts/modelled-bench.sh` prints the ratio.

use bridge::bus_timeline::BusProfile;
use bridge::Rig;
use controller::bus_port::RunOptions;
use controller::cycle::ControlCycle;
use controller::gains::Gains;
use controller::laws::{Law, LawKind};
use controller_cli::modelled_run::{run_modelled, ModelledRig};
use controller::sim::{self, SimOptions};
use controller::trajectory::PaperTrajectory;
use criterion::{criterion_group, criterion_main, Criterion};

const CYCLES: u64 = 6000;

fn cycle() -> ControlCycle {
    ControlCycle::new(Rig::paper(), Law::new(LawKind::Ftsm, &Gains::paper(), &Rig::paper()), PaperTrajectory::new(None), 1e-3, 1.0)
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
        let rig = ModelledRig::defaults(BusProfile::parse(spec).unwrap(), PaperTrajectory::new(None).pose(0.0).pose);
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
