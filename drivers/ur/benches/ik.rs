//! IK solves per second: `inverse_all` (all eight solutions of a flange pose) and
//! `UrKinematics::inverse` (nearest within limits), on 1024 seeded random reachable poses of a
//! UR5e; plus FK for scale.
#![expect(
    missing_docs,
    reason = "criterion_group! generates an undocumented public function"
)]

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use pickcell_ur::arm::Joints;
use pickcell_ur::kinematics::{DhParams, UrKinematics, forward, inverse_all};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn poses() -> (Vec<Joints>, Vec<nalgebra::Isometry3<f64>>) {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let joints: Vec<Joints> = (0..1024)
        .map(|_| std::array::from_fn(|_| rng.random_range(-3.0..3.0)))
        .collect();
    let poses = joints.iter().map(|q| forward(&DhParams::UR5E, q)).collect();
    (joints, poses)
}

fn bench(c: &mut Criterion) {
    let (joints, poses) = poses();
    let kin = match UrKinematics::new(DhParams::UR5E) {
        Ok(k) => k,
        Err(e) => panic!("UR5e model: {e}"),
    };
    let mut group = c.benchmark_group("ik_ur5e");
    group.throughput(Throughput::Elements(poses.len() as u64));
    group.bench_function("inverse_all_8_solutions", |b| {
        b.iter(|| {
            for pose in &poses {
                let _ = black_box(inverse_all(&DhParams::UR5E, black_box(pose)));
            }
        })
    });
    group.bench_function("inverse_nearest_within_limits", |b| {
        b.iter(|| {
            for (pose, q) in poses.iter().zip(&joints) {
                let _ = black_box(kin.inverse(black_box(pose), black_box(q)));
            }
        })
    });
    group.bench_function("forward", |b| {
        b.iter(|| {
            for q in &joints {
                black_box(forward(&DhParams::UR5E, black_box(q)));
            }
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
