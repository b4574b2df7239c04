//! Speed of the simulated camera: the exact render of a 640×480 frame with ten objects (from
//! scratch, and over the cached ground as the camera does after a scene change), and a whole
//! `capture` of a static scene (cached render, fresh D415 noise).
//!
//! `cargo bench -p pickcell-camera --bench sim_render` (`RAYON_NUM_THREADS=1` for one core).

// criterion_group! generates an undocumented public function.
#![allow(missing_docs)]

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use pickcell_camera::Camera;
use pickcell_camera::sim::{SimCamera, SimConfig, render};

fn config() -> SimConfig {
    SimConfig {
        object_count: 10,
        realtime: false,
        ..SimConfig::default()
    }
}

fn bench_render(c: &mut Criterion) {
    let config = config();
    let scene = match config.build_scene() {
        Ok(scene) => scene,
        Err(e) => panic!("default scene with ten objects: {e}"),
    };
    let pose = config.base_from_camera_pose();
    c.bench_function("sim render 640x480, 10 objects, ground included", |b| {
        b.iter(|| {
            black_box(render::render(
                black_box(&scene),
                &config.intrinsics,
                &pose,
                config.seed,
            ))
        })
    });
    c.bench_function("sim ground alone 640x480", |b| {
        b.iter(|| {
            black_box(render::background(
                &config.intrinsics,
                &pose,
                scene.ground_z_m,
                config.seed,
            ))
        })
    });
    let ground = render::background(&config.intrinsics, &pose, scene.ground_z_m, config.seed);
    c.bench_function("sim render 640x480, 10 objects over the cached ground", |b| {
        b.iter(|| {
            black_box(render::render_on(
                &ground,
                black_box(&scene),
                &config.intrinsics,
                &pose,
            ))
        })
    });
    let camera = match SimCamera::new(&config) {
        Ok(camera) => camera,
        Err(e) => panic!("sim camera: {e}"),
    };
    c.bench_function("sim capture (static scene, noise on)", |b| {
        b.iter(|| black_box(camera.capture()))
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .sample_size(20)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3));
    targets = bench_render
}
criterion_main!(benches);
