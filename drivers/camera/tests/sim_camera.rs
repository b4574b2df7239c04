//! The simulated camera end to end: determinism, frame sequence, the D415 noise statistics,
//! edge holes, labels against brute-force ray casting, world edits, presets and config errors.

use std::f64::consts::PI;
use std::time::Duration;

use nalgebra::{Point3, Vector3};
use pickcell_camera::sim::{
    GroundTruth, LitterClass, NoiseConfig, ObjectSpec, Scene, SimCamera, SimConfig, SimPreset,
};
use pickcell_camera::{Camera, CameraError, Frame};

/// A config with exact depth and no pacing.
fn exact(config: SimConfig) -> SimConfig {
    SimConfig {
        noise: NoiseConfig {
            enabled: false,
            ..NoiseConfig::default()
        },
        realtime: false,
        ..config
    }
}

fn capture(camera: &SimCamera) -> (Frame, GroundTruth) {
    camera
        .capture_with_truth()
        .expect("the simulator always delivers")
}

fn camera(config: &SimConfig) -> SimCamera {
    SimCamera::new(config).expect("valid config")
}

/// Camera looking straight down from `height_m` above the ground at the base origin.
fn straight_down(height_m: f64) -> [f64; 6] {
    [0.0, 0.0, height_m, PI, 0.0, 0.0]
}

#[test]
fn same_seed_gives_the_same_bytes_and_another_seed_does_not() {
    let config = SimConfig {
        seed: 4,
        object_count: 6,
        realtime: false,
        ..SimConfig::default()
    };
    let (a, b) = (camera(&config), camera(&config));
    for _ in 0..2 {
        let ((fa, ta), (fb, tb)) = (capture(&a), capture(&b));
        assert_eq!(fa.color, fb.color);
        assert_eq!(fa.depth, fb.depth);
        assert_eq!(ta, tb);
    }
    let other = camera(&SimConfig {
        seed: 5,
        ..config.clone()
    });
    let (a0, b0) = (capture(&camera(&config)).0, capture(&other).0);
    assert_ne!(a0.color.data, b0.color.data);
    assert_ne!(a0.depth.data, b0.depth.data);
    // Noise is fresh each frame, the picture is not.
    let c = camera(&config);
    let (f0, f1) = (capture(&c).0, capture(&c).0);
    assert_eq!(f0.color, f1.color);
    let differing = f0
        .depth
        .data
        .iter()
        .zip(&f1.depth.data)
        .filter(|(x, y)| x != y)
        .count();
    assert!(
        differing > f0.depth.data.len() / 10,
        "only {differing} depth pixels differ between frames"
    );
}

#[test]
fn frames_count_up_with_device_time_at_the_frame_rate() {
    let config = SimConfig {
        fps: 15.0,
        object_count: 3,
        realtime: false,
        ..SimConfig::default()
    };
    let cam = camera(&config);
    for seq in 0..4u64 {
        let frame = cam.capture().expect("frame");
        assert_eq!(frame.seq, seq);
        assert_eq!(frame.device_time, Duration::from_secs_f64(seq as f64 / 15.0));
        frame.validate().expect("well-formed frame");
        assert_eq!(frame.intrinsics, cam.intrinsics());
        assert_eq!(frame.depth.scale_m, 0.001);
        assert!(frame.source.is_none());
    }
    let (frame, truth) = capture(&cam);
    assert_eq!((frame.seq, truth.seq), (4, 4));
    assert_eq!(cam.stats().delivered, 5);
}

#[test]
fn realtime_capture_waits_for_the_frame_time() {
    let config = SimConfig {
        fps: 50.0,
        object_count: 1,
        realtime: true,
        ..SimConfig::default()
    };
    let cam = camera(&config);
    let start = std::time::Instant::now();
    for _ in 0..4 {
        cam.capture().expect("frame");
    }
    // Frame 3 is due 60 ms after the camera was built.
    assert!(
        start.elapsed() >= Duration::from_millis(55),
        "{:?}",
        start.elapsed()
    );
}

#[test]
fn depth_error_on_flat_ground_grows_with_the_square_of_depth() {
    // Model: σ_z = z² s / (f b) = z² · 0.08 / (615 · 0.055) = 2.365 mm · z². The measured
    // spread includes 1 mm quantisation (variance 1/12 mm²), taken off before comparing.
    // Tolerance 8 % on σ (307 200 samples give about 0.2 % sampling error).
    let noise = NoiseConfig {
        dropout_fraction: 0.0,
        ..NoiseConfig::default()
    };
    let mut sigmas = Vec::new();
    for z in [0.7, 1.0, 2.0, 3.0] {
        let config = SimConfig {
            base_from_camera: straight_down(z),
            objects: Some(Vec::new()),
            noise,
            realtime: false,
            ..SimConfig::default()
        };
        let (frame, truth) = capture(&camera(&config));
        let errors: Vec<f64> = frame
            .depth
            .data
            .iter()
            .zip(&truth.depth_exact_m)
            .filter(|(d, _)| **d > 0)
            .map(|(d, exact)| *d as f64 * 0.001 - *exact as f64)
            .collect();
        assert!(
            errors.len() > 300_000,
            "z = {z}: only {} valid pixels",
            errors.len()
        );
        assert!(truth.depth_exact_m.iter().all(|e| (*e as f64 - z).abs() < 1e-6));
        let n = errors.len() as f64;
        let mean = errors.iter().sum::<f64>() / n;
        let var = errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n;
        let sigma = (var - 1e-6 / 12.0).sqrt();
        let model = noise.depth_sigma_m(z);
        assert!(
            (sigma / model - 1.0).abs() < 0.08,
            "z = {z}: σ {sigma} vs model {model}"
        );
        assert!(mean.abs() < 0.2 * model + 1e-4, "z = {z}: bias {mean}");
        sigmas.push(sigma);
    }
    let ratio = sigmas[3] / sigmas[1];
    assert!(
        (ratio / 9.0 - 1.0).abs() < 0.1,
        "σ(3 m) / σ(1 m) = {ratio}, z² predicts 9"
    );
}

/// One box in the middle of the view of a camera 0.7 m straight above the ground.
fn box_scene(noise: NoiseConfig) -> SimConfig {
    SimConfig {
        base_from_camera: straight_down(0.7),
        objects: Some(vec![ObjectSpec {
            class: LitterClass::Box,
            size_m: Some([0.15, 0.10, 0.08]),
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: 0.0,
            rest: None,
        }]),
        noise,
        realtime: false,
        ..SimConfig::default()
    }
}

#[test]
fn depth_holes_lie_beside_discontinuities_and_the_stereo_shadow_is_on_the_left() {
    let noise = NoiseConfig {
        dropout_fraction: 0.0,
        ..NoiseConfig::default()
    };
    let (frame, truth) = capture(&camera(&box_scene(noise)));
    let (w, h) = (truth.width as usize, truth.height as usize);
    let invalid =
        |u: usize, v: usize| frame.depth.data[v * w + u] == 0 && truth.depth_exact_m[v * w + u] > 0.0;
    let label = |u: usize, v: usize| truth.labels[v * w + u];
    let holes: Vec<(usize, usize)> = (0..h)
        .flat_map(|v| (0..w).map(move |u| (u, v)))
        .filter(|&(u, v)| invalid(u, v))
        .collect();
    assert!(holes.len() > 200, "only {} holes", holes.len());
    // Every hole is ground beside the box: an object pixel within 12 px to its right (shadow)
    // or within 1 px (edge band).
    for &(u, v) in &holes {
        assert_eq!(label(u, v), 0, "hole on the box at ({u}, {v})");
        let right = (u..(u + 12).min(w)).any(|x| label(x, v) != 0);
        let near = (v.saturating_sub(1)..=(v + 1).min(h - 1))
            .any(|y| (u.saturating_sub(1)..=(u + 1).min(w - 1)).any(|x| label(x, y) != 0));
        assert!(right || near, "hole at ({u}, {v}) away from any edge");
    }
    // Through the box's middle row: the shadow left of it is f b (1/z_top - 1/z_ground) =
    // 615 · 0.055 · (1/0.62 - 1/0.7) = 6.2 px wide; on the right only the 1 px edge band.
    let v = h / 2;
    let first = (0..w).find(|&u| label(u, v) != 0).expect("box in the middle row");
    let last = (0..w)
        .rev()
        .find(|&u| label(u, v) != 0)
        .expect("box in the middle row");
    let left_band = (0..first).rev().take_while(|&u| invalid(u, v)).count();
    let right_band = (last + 1..w).take_while(|&u| invalid(u, v)).count();
    assert!((5..=8).contains(&left_band), "left band {left_band} px");
    assert!(right_band <= 1, "right band {right_band} px");
    // The box's own pixels keep their depth.
    assert!((first..=last).all(|u| frame.depth.data[v * w + u] > 0));

    // Without shadow and edge band (and dropout) there are no holes at all.
    let clean = NoiseConfig {
        stereo_shadow: false,
        edge_band_px: 0,
        ..noise
    };
    let (frame, truth) = capture(&camera(&box_scene(clean)));
    let holes = frame
        .depth
        .data
        .iter()
        .zip(&truth.depth_exact_m)
        .filter(|(d, e)| **d == 0 && **e > 0.0)
        .count();
    assert_eq!(holes, 0);
}

#[test]
fn dropout_removes_about_the_configured_fraction() {
    let noise = NoiseConfig {
        stereo_shadow: false,
        edge_band_px: 0,
        dropout_fraction: 0.05,
        ..NoiseConfig::default()
    };
    let config = SimConfig {
        base_from_camera: straight_down(0.7),
        objects: Some(Vec::new()),
        noise,
        realtime: false,
        ..SimConfig::default()
    };
    let (frame, _) = capture(&camera(&config));
    let dropped = frame.depth.data.iter().filter(|d| **d == 0).count() as f64 / frame.depth.data.len() as f64;
    assert!((dropped - 0.05).abs() < 0.003, "dropped {dropped}");
}

/// Brute force: the nearest surface along pixel (u, v)'s ray over every object (no screen
/// rectangles) and the ground, as (label, optical z).
fn cast(truth: &GroundTruth, scene: &Scene, config: &SimConfig, u: u32, v: u32) -> (u16, f64) {
    let k = config.intrinsics;
    let d_cam = Vector3::new((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0);
    let dir = truth.base_from_camera.rotation * d_cam;
    let origin = Point3::from(truth.base_from_camera.translation.vector);
    let mut best = (
        0u16,
        if dir.z < 0.0 {
            (scene.ground_z_m - origin.z) / dir.z
        } else {
            f64::INFINITY
        },
    );
    for o in &scene.objects {
        let o_local = o.base_from_object.inverse_transform_point(&origin);
        let d_local = o.base_from_object.inverse_transform_vector(&dir);
        if let Some(hit) = o.shape.intersect(&o.size_m, &o_local, &d_local)
            && hit.t < best.1
        {
            best = (o.id as u16, hit.t);
        }
    }
    best
}

#[test]
fn labels_and_depth_agree_with_brute_force_ray_casting_without_noise() {
    let config = exact(SimConfig {
        seed: 3,
        object_count: 10,
        ..SimConfig::default()
    });
    let cam = camera(&config);
    let scene = cam.world().lock().expect("world lock").clone();
    let (frame, truth) = capture(&cam);
    // Every column of every other row (debug builds are slow): the screen rectangles' column
    // edges are checked exactly, their row edges to within a row.
    for v in (0..truth.height).step_by(2) {
        for u in 0..truth.width {
            let i = (v * truth.width + u) as usize;
            let (label, z) = cast(&truth, &scene, &config, u, v);
            assert_eq!(truth.labels[i], label, "label at ({u}, {v})");
            let exact = truth.depth_exact_m[i] as f64;
            assert!(
                (exact - z).abs() < 1e-6 * z,
                "exact depth {exact} vs {z} at ({u}, {v})"
            );
            // 1 mm quantisation of the f32 depth: within half a unit (plus f32 rounding).
            assert!(
                (frame.depth.data[i] as f64 * 0.001 - z).abs() <= 0.0005 + 1e-6,
                "depth at ({u}, {v})"
            );
        }
    }
    let mut counts = [0u32; 11];
    truth.labels.iter().for_each(|&l| counts[l as usize] += 1);
    for o in &truth.objects {
        assert_eq!(o.visible_pixels, counts[o.id as usize], "object {}", o.id);
        assert!(o.visible_pixels > 500, "object {} barely visible", o.id);
        assert!(o.projected_pixels >= o.visible_pixels);
        assert!(!o.truncated);
        let expected = truth.base_from_camera.inverse() * o.base_from_object;
        assert!((o.camera_from_object.to_homogeneous() - expected.to_homogeneous()).norm() < 1e-12);
    }
}

#[test]
fn occlusion_is_counted_from_unoccluded_projections() {
    // A standing can in front of a box, seen obliquely, so the can hides part of the box.
    let objects = vec![
        ObjectSpec {
            class: LitterClass::Box,
            size_m: Some([0.2, 0.15, 0.12]),
            x_m: 0.0,
            y_m: -0.05,
            yaw_rad: 0.0,
            rest: None,
        },
        ObjectSpec {
            class: LitterClass::Can,
            size_m: Some([0.066, 0.066, 0.122]),
            x_m: 0.0,
            y_m: 0.07,
            yaw_rad: PI / 2.0,
            rest: Some(pickcell_camera::sim::Rest::Upright),
        },
    ];
    let config = exact(SimConfig {
        base_from_camera: [0.0, 0.45, 0.35, PI - 1.0, 0.0, 0.0],
        objects: Some(objects),
        ..SimConfig::default()
    });
    let (_, truth) = capture(&camera(&config));
    let (boxed, can) = (truth.object(1).expect("box"), truth.object(2).expect("can"));
    assert!(
        can.occlusion_fraction < 1e-9,
        "the near can is not hidden: {}",
        can.occlusion_fraction
    );
    assert!(
        boxed.occlusion_fraction > 0.05,
        "the box is partly hidden: {}",
        boxed.occlusion_fraction
    );
    let expected = 1.0 - boxed.visible_pixels as f64 / boxed.projected_pixels as f64;
    assert!((boxed.occlusion_fraction - expected).abs() < 1e-12);
}

#[test]
fn removing_an_object_from_the_world_makes_it_vanish_and_putting_it_back_restores_it() {
    let config = exact(SimConfig {
        seed: 2,
        object_count: 6,
        ..SimConfig::default()
    });
    let cam = camera(&config);
    let (_, before) = capture(&cam);
    let gone = before.objects[2].id;
    let object = cam
        .world()
        .lock()
        .expect("world lock")
        .remove_object(gone)
        .expect("object is there");
    let (_, after) = capture(&cam);
    assert!(after.labels.iter().all(|&l| u32::from(l) != gone));
    assert!(after.object(gone).is_none());
    assert_eq!(after.objects.len(), 5);
    for (i, &l) in before.labels.iter().enumerate() {
        if u32::from(l) == gone {
            // What was behind it is farther away (ground here: the objects are apart).
            assert!(after.depth_exact_m[i] > before.depth_exact_m[i]);
            assert_eq!(after.labels[i], 0);
        }
    }
    cam.world()
        .lock()
        .expect("world lock")
        .insert(object)
        .expect("id is free again");
    let (_, again) = capture(&cam);
    assert_eq!(again.labels, before.labels);
    assert_eq!(again.depth_exact_m, before.depth_exact_m);
}

#[test]
fn two_cameras_can_share_one_world() {
    let config = exact(SimConfig {
        object_count: 4,
        ..SimConfig::default()
    });
    let first = camera(&config);
    let second = SimCamera::with_world(
        &SimConfig {
            base_from_camera: [0.45, 0.0, 0.9, PI, 0.0, 0.0],
            ..config.clone()
        },
        first.world(),
    )
    .expect("valid");
    let id = capture(&second).1.objects[0].id;
    first.world().lock().expect("world lock").remove_object(id);
    assert!(capture(&second).1.labels.iter().all(|&l| u32::from(l) != id));
}

#[test]
fn near_far_preset_shows_separate_unoccluded_objects_between_0_4_and_1_0_m() {
    let config = exact(SimPreset::UnoccludedNearFar.config());
    let (frame, truth) = capture(&camera(&config));
    assert_eq!(truth.objects.len(), 5);
    let (mut nearest, mut farthest) = (f64::INFINITY, 0.0f64);
    for o in &truth.objects {
        assert!(
            o.visible_pixels > 400,
            "object {} ({:?}): {} px",
            o.id,
            o.class,
            o.visible_pixels
        );
        assert_eq!(
            o.visible_pixels, o.projected_pixels,
            "object {} is occluded",
            o.id
        );
        assert!(!o.truncated, "object {} is cut by the border", o.id);
        for (i, &l) in truth.labels.iter().enumerate() {
            if u32::from(l) == o.id {
                let z = frame.depth.data[i] as f64 * 0.001;
                assert!((0.4..=1.0).contains(&z), "object {} pixel at {z} m", o.id);
                nearest = nearest.min(z);
                farthest = farthest.max(z);
            }
        }
    }
    assert!(
        nearest < 0.55 && farthest > 0.85,
        "objects span {nearest}..{farthest} m"
    );
    // Noise is on in the preset itself.
    assert!(SimPreset::UnoccludedNearFar.config().noise.enabled);
}

#[test]
fn explicit_objects_rest_where_the_config_puts_them() {
    let config = exact(SimConfig {
        ground_z_m: -0.1,
        base_from_camera: [0.0, 0.0, 0.6, PI, 0.0, 0.0],
        objects: Some(vec![ObjectSpec {
            class: LitterClass::Can,
            size_m: Some([0.066, 0.066, 0.122]),
            x_m: 0.05,
            y_m: -0.02,
            yaw_rad: 0.3,
            rest: None,
        }]),
        ..SimConfig::default()
    });
    let (frame, truth) = capture(&camera(&config));
    let can = &truth.objects[0];
    assert_eq!(can.class, LitterClass::Can);
    let t = can.base_from_object.translation.vector;
    // Lying on its side: axis 33 mm above the ground.
    assert!(
        (t - Vector3::new(0.05, -0.02, -0.1 + 0.033)).norm() < 1e-12,
        "{t:?}"
    );
    // The camera sees the top of the can at 0.7 - 0.066 = 0.634 m at the least.
    let min_depth = frame.depth.data.iter().filter(|d| **d > 0).min().copied();
    assert_eq!(min_depth, Some(634));
}

fn config_error(config: &SimConfig) -> String {
    match SimCamera::new(config) {
        Err(CameraError::Config(what)) => what,
        Err(other) => panic!("expected a config error, got {other}"),
        Ok(_) => panic!("config {config:?} was accepted"),
    }
}

#[test]
fn bad_configs_are_refused_naming_the_key() {
    let below = SimConfig {
        ground_z_m: 0.8,
        ..SimConfig::default()
    };
    assert!(config_error(&below).contains("sim.base_from_camera[2]"));
    let mut nan = SimConfig::default();
    nan.base_from_camera[4] = f64::NAN;
    assert!(config_error(&nan).contains("sim.base_from_camera[4]"));
    let fps = SimConfig {
        fps: 0.0,
        ..SimConfig::default()
    };
    assert!(config_error(&fps).contains("sim.fps"));
    let intrinsics = SimConfig {
        intrinsics: pickcell_camera::Intrinsics {
            fx: -1.0,
            ..SimConfig::default().intrinsics
        },
        ..SimConfig::default()
    };
    assert!(config_error(&intrinsics).contains("sim.intrinsics: fx"));
    let object = SimConfig {
        objects: Some(vec![ObjectSpec {
            class: LitterClass::Box,
            size_m: Some([0.1, -0.1, 0.1]),
            x_m: f64::INFINITY,
            y_m: 0.0,
            yaw_rad: 0.0,
            rest: None,
        }]),
        ..SimConfig::default()
    };
    let what = config_error(&object);
    assert!(
        what.contains("sim.objects[0].x_m") && what.contains("sim.objects[0].size_m[1]"),
        "{what}"
    );
    // Every problem is reported at once.
    let many = SimConfig {
        fps: f64::NAN,
        noise: NoiseConfig {
            dropout_fraction: 2.0,
            min_range_m: 20.0,
            ..NoiseConfig::default()
        },
        ..SimConfig::default()
    };
    let what = config_error(&many);
    for key in ["sim.fps", "sim.noise.dropout_fraction", "sim.noise.min_range_m"] {
        assert!(what.contains(key), "{key} missing from {what}");
    }
    let cluster = SimConfig {
        cluster_radius_m: Some(-0.1),
        ..SimConfig::default()
    };
    assert!(config_error(&cluster).contains("sim.cluster_radius_m"));
    let too_many = SimConfig {
        object_count: 1000,
        ..SimConfig::default()
    };
    assert!(config_error(&too_many).contains("sim.object_count"));
}

#[test]
fn config_reads_from_json_and_refuses_unknown_keys() {
    let text = r#"{ "seed": 9, "object_count": 2, "realtime": false,
                    "noise": { "enabled": false },
                    "objects": [ { "class": "bottle", "x_m": 0.4, "y_m": 0.0, "rest": "upright" } ] }"#;
    let config: SimConfig = serde_json::from_str(text).expect("valid JSON config");
    assert_eq!(config.seed, 9);
    assert!(!config.noise.enabled);
    assert_eq!(config.noise.baseline_m, 0.055);
    let (_, truth) = capture(&camera(&config));
    assert_eq!(truth.objects.len(), 1);
    assert_eq!(truth.objects[0].class, LitterClass::Bottle);
    let round_trip: SimConfig =
        serde_json::from_str(&serde_json::to_string(&config).expect("serialises")).expect("reads back");
    assert_eq!(round_trip, config);
    let err = serde_json::from_str::<SimConfig>(r#"{ "sed": 1 }"#).expect_err("unknown key");
    assert!(err.to_string().contains("sed"), "{err}");
    let err =
        serde_json::from_str::<SimConfig>(r#"{ "noise": { "baseline": 0.05 } }"#).expect_err("unknown key");
    assert!(err.to_string().contains("baseline"), "{err}");
}

#[test]
fn frames_do_not_depend_on_the_number_of_threads() {
    let config = SimConfig {
        seed: 6,
        object_count: 8,
        realtime: false,
        ..SimConfig::default()
    };
    let frame_with = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("thread pool");
        pool.install(|| {
            let cam = camera(&config);
            capture(&cam);
            capture(&cam)
        })
    };
    let ((f1, t1), (f3, t3)) = (frame_with(1), frame_with(3));
    assert_eq!(f1.seq, 1);
    assert_eq!(f1.color, f3.color);
    assert_eq!(f1.depth, f3.depth);
    assert_eq!(t1, t3);
}

#[test]
fn rendering_over_a_cached_ground_equals_rendering_from_scratch() {
    use pickcell_camera::sim::render;
    let config = exact(SimConfig {
        seed: 8,
        object_count: 7,
        ..SimConfig::default()
    });
    let scene = config.build_scene().expect("fits");
    let pose = config.base_from_camera_pose();
    let ground = render::background(&config.intrinsics, &pose, scene.ground_z_m, config.seed);
    let fresh = render::render(&scene, &config.intrinsics, &pose, config.seed);
    assert_eq!(
        render::render_on(&ground, &scene, &config.intrinsics, &pose),
        fresh
    );
    // The ground layer is the scene without objects.
    let empty = pickcell_camera::sim::Scene::new(scene.ground_z_m);
    let bare = render::render_on(&ground, &empty, &config.intrinsics, &pose);
    assert_eq!((bare.depth_m, bare.color), (ground.depth_m, ground.color));
}

#[test]
fn an_object_across_the_border_is_flagged_truncated() {
    let config = exact(SimConfig {
        base_from_camera: straight_down(0.7),
        objects: Some(vec![
            ObjectSpec {
                class: LitterClass::Box,
                size_m: Some([0.1, 0.1, 0.05]),
                // Image half-width at the ground: 320 / 615 · 0.7 = 0.364 m.
                x_m: 0.36,
                y_m: 0.0,
                yaw_rad: 0.0,
                rest: None,
            },
            ObjectSpec {
                class: LitterClass::Box,
                size_m: Some([0.1, 0.1, 0.05]),
                x_m: 0.0,
                y_m: 0.0,
                yaw_rad: 0.0,
                rest: None,
            },
        ]),
        ..SimConfig::default()
    });
    let (_, truth) = capture(&camera(&config));
    let (edge, middle) = (
        truth.object(1).expect("edge box"),
        truth.object(2).expect("middle box"),
    );
    assert!(edge.truncated && edge.visible_pixels > 0);
    assert!(!middle.truncated);
    // Cut in half by the border: about half the pixels of the whole box in the middle.
    let ratio = edge.projected_pixels as f64 / middle.projected_pixels as f64;
    assert!((0.3..0.7).contains(&ratio), "{ratio}");
}

#[test]
fn the_colour_image_is_textured_and_tells_classes_apart() {
    let config = exact(SimPreset::UnoccludedNearFar.config());
    let (frame, truth) = capture(&camera(&config));
    let rgb = |i: usize| {
        let p = &frame.color.data[i * 3..i * 3 + 3];
        [p[0] as f64, p[1] as f64, p[2] as f64]
    };
    // Ground: not flat, its grey level spreads by more than 5 of 255.
    let ground: Vec<f64> = (0..truth.labels.len())
        .filter(|&i| truth.labels[i] == 0)
        .map(|i| rgb(i).iter().sum::<f64>() / 3.0)
        .collect();
    let mean = ground.iter().sum::<f64>() / ground.len() as f64;
    let std = (ground.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / ground.len() as f64).sqrt();
    assert!(std > 5.0, "ground grey std {std}");
    // Each object's mean colour differs from the ground's and from every other object's.
    let mean_rgb = |id: u16| {
        let pixels: Vec<[f64; 3]> = (0..truth.labels.len())
            .filter(|&i| truth.labels[i] == id)
            .map(rgb)
            .collect();
        let n = pixels.len() as f64;
        [0, 1, 2].map(|c| pixels.iter().map(|p| p[c]).sum::<f64>() / n)
    };
    let means: Vec<[f64; 3]> = (0..=5).map(mean_rgb).collect();
    for a in 0..means.len() {
        for b in a + 1..means.len() {
            let d = (0..3)
                .map(|c| (means[a][c] - means[b][c]).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(
                d > 20.0,
                "labels {a} and {b} look alike: {:?} vs {:?}",
                means[a],
                means[b]
            );
        }
    }
}

#[test]
fn a_simulated_gripper_can_find_the_object_under_its_fingers() {
    let config = exact(SimPreset::UnoccludedNearFar.config());
    let cam = camera(&config);
    let world = cam.world();
    let mut scene = world.lock().expect("world lock");
    let target = scene.objects[2].clone();
    let centre = nalgebra::Point3::from(target.base_from_object.translation.vector);
    assert_eq!(scene.objects_containing(&centre), vec![target.id]);
    let above = centre + Vector3::new(0.0, 0.0, 0.5);
    assert!(scene.objects_containing(&above).is_empty());
    assert!(scene.remove_object(target.id).is_some());
    assert!(scene.objects_containing(&centre).is_empty());
}

#[test]
fn the_toml_example_in_the_module_docs_is_a_valid_config() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/src/sim/mod.rs");
    let source = std::fs::read_to_string(path).expect("module source");
    let example: String = source
        .lines()
        .skip_while(|l| l.trim() != "//! ```toml")
        .skip(1)
        .take_while(|l| l.trim() != "//! ```")
        .map(|l| format!("{}\n", l.trim_start_matches("//!").trim_start()))
        .collect();
    assert!(example.contains("[[objects]]"), "example not found in {path}");
    let config: SimConfig = toml::from_str(&example).expect("the documented TOML parses");
    assert_eq!(config.objects.as_ref().map(Vec::len), Some(1));
    assert_eq!(config.base_from_camera[3], 2.8798);
    config.validate().expect("and is valid");
}

#[test]
fn truth_masks_and_boxes_match_the_labelled_depth() {
    // Deprojected pixels of each object's mask (exact depth) lie inside its true box, and the
    // mask has the visible pixel count.
    let config = exact(SimPreset::UnoccludedNearFar.config());
    let (frame, truth) = capture(&camera(&config));
    let k = frame.intrinsics;
    for o in &truth.objects {
        let mask = truth.mask_of(o.id);
        assert_eq!(mask.iter().filter(|m| **m).count() as u32, o.visible_pixels);
        let corners = o.corners_in_camera();
        let centre = corners.iter().fold(Vector3::zeros(), |s, c| s + c.coords) / 8.0;
        assert!((centre - o.camera_from_object.translation.vector).norm() < 1e-12);
        let object_from_camera = o.camera_from_object.inverse();
        for (i, _) in mask.iter().enumerate().filter(|(_, m)| **m) {
            let (u, v) = ((i % k.width as usize) as f64, (i / k.width as usize) as f64);
            let z = truth.depth_exact_m[i] as f64;
            let p = Point3::new(z * (u - k.cx) / k.fx, z * (v - k.cy) / k.fy, z);
            let local = object_from_camera * p;
            let margin = Vector3::repeat(1e-5);
            assert!(
                local
                    .coords
                    .abs()
                    .iter()
                    .zip((o.size_m * 0.5 + margin).iter())
                    .all(|(a, h)| a <= h),
                "object {} pixel {i} deprojects outside its box: {local:?}",
                o.id
            );
        }
    }
    assert!(truth.mask_of(999).iter().all(|m| !m));
}

#[test]
fn a_slanted_empty_ground_has_no_holes() {
    // Depth changes smoothly along rows and columns; neither the stereo shadow nor the edge
    // band may fire on it (regression guard for the half-pixel slack and the jump threshold).
    let tilt = nalgebra::UnitQuaternion::from_euler_angles(PI - 0.6, 0.4, 0.2);
    let r = tilt.scaled_axis();
    let config = SimConfig {
        base_from_camera: [0.3, 0.2, 0.7, r.x, r.y, r.z],
        objects: Some(Vec::new()),
        noise: NoiseConfig {
            dropout_fraction: 0.0,
            ..NoiseConfig::default()
        },
        realtime: false,
        ..SimConfig::default()
    };
    let (frame, truth) = capture(&camera(&config));
    let span = truth
        .depth_exact_m
        .iter()
        .fold((f32::INFINITY, 0.0f32), |(lo, hi), z| (lo.min(*z), hi.max(*z)));
    assert!(
        span.1 - span.0 > 0.4,
        "the ground should be strongly slanted: {span:?}"
    );
    let holes = frame
        .depth
        .data
        .iter()
        .zip(&truth.depth_exact_m)
        .filter(|(d, e)| **d == 0 && **e > 0.0)
        .count();
    assert_eq!(holes, 0);
}
