//! One 1 ms plant step of the full 13-body model at the default RK4 step (two of 0.5 ms).

use bridge::Rig;
use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Vector6;
use plant_emulator::dynamics::{PlantState, PlatformDynamics, Rk4Integrator, DEFAULT_STEP_S};
use std::hint::black_box;

fn plant_step(c: &mut Criterion) {
    let rk = Rk4Integrator::new(PlatformDynamics::new(Rig::paper()), DEFAULT_STEP_S);
    let state = PlantState {
        pose: Vector6::new(0.1, 0.1, 2.5, 0.0, 0.0, 0.0),
        rates: Vector6::new(0.2, 0.0, 0.5, 0.025, 0.0, 0.0),
    };
    let forces = Vector6::from_element(3500.0);
    c.bench_function("plant_step_1ms", |b| {
        b.iter(|| rk.advance(black_box(&state), black_box(&forces), 1e-3).unwrap())
    });
}

criterion_group!(benches, plant_step);
criterion_main!(benches);
