//! Depth-to-colour alignment against ground truth: an analytically rendered tilted plane,
//! a brute-force per-colour-pixel reprojection on random depth, the identity case, and the
//! extrinsic direction on the real D435 recording.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use pickcell_camera::recorded::{RealSenseBag, align_depth_to_color};
use pickcell_camera::shared_data::shared_path;
use pickcell_camera::{DepthImage, Intrinsics};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SCALE_M: f32 = 0.001;

fn d435_depth() -> Intrinsics {
    Intrinsics {
        width: 640,
        height: 480,
        fx: 390.43145751953125,
        fy: 390.43145751953125,
        cx: 331.38787841796875,
        cy: 242.18734741210938,
    }
}

fn d435_color() -> Intrinsics {
    Intrinsics {
        width: 640,
        height: 480,
        fx: 613.2036743164062,
        fy: 613.4193115234375,
        cx: 319.9388427734375,
        cy: 239.18299865722656,
    }
}

/// The D435's recorded colour-from-depth tf (bag_info.json).
fn d435_color_from_depth() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.01431131362915039, 0.000602306448854506, 0.000610804301686585),
        UnitQuaternion::from_quaternion(Quaternion::new(
            0.9999658465385437,
            -5.319880231421298e-05,
            0.0064634308469817235,
            0.005154853722821664,
        )),
    )
}

fn ray(intr: &Intrinsics, u: f64, v: f64) -> Vector3<f64> {
    Vector3::new((u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1.0)
}

/// Depth (m) along the pixel ray where it meets the plane `n . p = d`, if in front.
fn plane_depth(n: &Vector3<f64>, d: f64, r: &Vector3<f64>) -> Option<f64> {
    let z = d / n.dot(r);
    (z.is_finite() && z > 0.0).then_some(z)
}

#[test]
fn tilted_plane_matches_the_plane_seen_from_the_colour_camera() {
    let (di, ci, color_from_depth) = (d435_depth(), d435_color(), d435_color_from_depth());
    // A plane about 0.8 m away, tilted by about 20 degrees about a skew axis.
    let n = Vector3::new(0.25, -0.2, 1.0).normalize();
    let d = n.dot(&Vector3::new(0.0, 0.0, 0.8));
    let (w, h) = (di.width as usize, di.height as usize);
    let mut data = vec![0u16; w * h];
    for v in 0..h {
        for u in 0..w {
            if let Some(z) = plane_depth(&n, d, &ray(&di, u as f64, v as f64)) {
                data[v * w + u] = (z / f64::from(SCALE_M)).round() as u16;
            }
        }
    }
    // The largest step between neighbouring depth pixels, in units: one depth pixel's footprint
    // can put its value on a colour pixel up to about one depth pixel away.
    let mut max_step = 0u16;
    for v in 0..h {
        for u in 1..w {
            max_step = max_step.max(data[v * w + u].abs_diff(data[v * w + u - 1]));
        }
    }
    for v in 1..h {
        for u in 0..w {
            max_step = max_step.max(data[v * w + u].abs_diff(data[(v - 1) * w + u]));
        }
    }
    let depth = DepthImage {
        width: di.width,
        height: di.height,
        data,
        scale_m: SCALE_M,
    };
    let aligned = align_depth_to_color(&depth, &di, &ci, &color_from_depth).expect("aligns");
    assert_eq!((aligned.width, aligned.height), (ci.width, ci.height));

    // The plane in the colour camera: n_c . p_c = d + n_c . t.
    let n_c = color_from_depth.rotation * n;
    let d_c = d + n_c.dot(&color_from_depth.translation.vector);
    let depth_from_color = color_from_depth.inverse();
    // Quantisation (input rounding, output rounding) plus the plane's slope over a footprint.
    let tol_units = 1.0 + f64::from(max_step);
    assert!(max_step <= 3, "the test plane is gently tilted (step {max_step})");
    let (mut checked, mut holes, mut worst) = (0usize, 0usize, 0.0f64);
    for v in 0..ci.height as usize {
        for u in 0..ci.width as usize {
            let r = ray(&ci, u as f64, v as f64);
            let Some(z_true) = plane_depth(&n_c, d_c, &r) else {
                continue;
            };
            let got = aligned.data[v * ci.width as usize + u];
            // Is this point well inside the depth camera's view? Then it must have depth.
            let p_depth = depth_from_color.transform_point(&Point3::from(r * z_true));
            let (ud, vd) = (
                di.fx * p_depth.x / p_depth.z + di.cx,
                di.fy * p_depth.y / p_depth.z + di.cy,
            );
            let inside = ud > 2.0 && vd > 2.0 && ud < di.width as f64 - 3.0 && vd < di.height as f64 - 3.0;
            if got == 0 {
                if inside {
                    holes += 1;
                }
                continue;
            }
            checked += 1;
            let err_units = (f64::from(got) - z_true / f64::from(SCALE_M)).abs();
            worst = worst.max(err_units);
            assert!(
                err_units <= tol_units,
                "colour pixel ({u}, {v}): aligned {got} units, plane at {:.2} units",
                z_true / f64::from(SCALE_M)
            );
        }
    }
    assert_eq!(holes, 0, "colour pixels inside the depth view left without depth");

    // The test can tell the extrinsic's direction: with the inverse most pixels are off.
    let wrong = align_depth_to_color(&depth, &di, &ci, &depth_from_color).expect("aligns");
    let (mut off, mut valid) = (0usize, 0usize);
    for v in 0..ci.height as usize {
        for u in 0..ci.width as usize {
            let got = wrong.data[v * ci.width as usize + u];
            let Some(z_true) = plane_depth(&n_c, d_c, &ray(&ci, u as f64, v as f64)) else {
                continue;
            };
            if got != 0 {
                valid += 1;
                if (f64::from(got) - z_true / f64::from(SCALE_M)).abs() > tol_units {
                    off += 1;
                }
            }
        }
    }
    assert!(off * 2 > valid, "inverse tf: only {off} of {valid} pixels off");
    assert!(checked > 250_000, "only {checked} colour pixels have depth");
    assert!(worst > 0.0, "errors are measured");
}

/// For one colour pixel: the smallest colour-frame depth among the depth pixels whose
/// projected footprint overlaps it with positive area (the definition in the align docs),
/// computed from scratch per colour pixel.
fn brute_force(
    depth: &DepthImage,
    di: &Intrinsics,
    ci: &Intrinsics,
    color_from_depth: &Isometry3<f64>,
) -> Vec<u16> {
    let project = |p: Point3<f64>| (ci.fx * p.x / p.z + ci.cx, ci.fy * p.y / p.z + ci.cy);
    let scale = f64::from(depth.scale_m);
    let mut footprints = Vec::new();
    for v in 0..di.height as usize {
        for u in 0..di.width as usize {
            let raw = depth.data[v * di.width as usize + u];
            if raw == 0 {
                continue;
            }
            let z = f64::from(raw) * scale;
            let corner = |du: f64, dv: f64| {
                let p = Point3::from(ray(di, u as f64 + du, v as f64 + dv) * z);
                project(color_from_depth.transform_point(&p))
            };
            let (a, b) = (corner(-0.5, -0.5), corner(0.5, 0.5));
            let centre = color_from_depth.transform_point(&Point3::from(ray(di, u as f64, v as f64) * z));
            let value = (centre.z / scale).round() as u16;
            footprints.push((a.0.min(b.0), a.1.min(b.1), a.0.max(b.0), a.1.max(b.1), value));
        }
    }
    let mut out = vec![0u16; (ci.width * ci.height) as usize];
    for y in 0..ci.height as usize {
        for x in 0..ci.width as usize {
            let (lo_x, hi_x, lo_y, hi_y) = (x as f64 - 0.5, x as f64 + 0.5, y as f64 - 0.5, y as f64 + 0.5);
            for &(ax, ay, bx, by, value) in &footprints {
                let overlap_x = hi_x.min(bx) - lo_x.max(ax);
                let overlap_y = hi_y.min(by) - lo_y.max(ay);
                if overlap_x > 1e-6 && overlap_y > 1e-6 {
                    let slot = &mut out[y * ci.width as usize + x];
                    if *slot == 0 || value < *slot {
                        *slot = value;
                    }
                }
            }
        }
    }
    out
}

#[test]
fn random_depth_matches_brute_force_reprojection() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for case in 0..6 {
        let di = Intrinsics {
            width: 32,
            height: 24,
            fx: rng.random_range(20.0..40.0),
            fy: rng.random_range(20.0..40.0),
            cx: rng.random_range(14.0..18.0),
            cy: rng.random_range(10.0..14.0),
        };
        let ci = Intrinsics {
            width: 40,
            height: 30,
            fx: rng.random_range(25.0..70.0),
            fy: rng.random_range(25.0..70.0),
            cx: rng.random_range(18.0..22.0),
            cy: rng.random_range(13.0..17.0),
        };
        let axis = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let color_from_depth = Isometry3::new(
            Vector3::new(
                rng.random_range(-0.05..0.05),
                rng.random_range(-0.02..0.02),
                rng.random_range(-0.01..0.01),
            ),
            axis.normalize() * rng.random_range(0.0..0.1),
        );
        let data = (0..di.width * di.height)
            .map(|_| {
                if rng.random_bool(0.1) {
                    0
                } else {
                    rng.random_range(300..3000)
                }
            })
            .collect();
        let depth = DepthImage {
            width: di.width,
            height: di.height,
            data,
            scale_m: SCALE_M,
        };
        let aligned = align_depth_to_color(&depth, &di, &ci, &color_from_depth).expect("aligns");
        let expected = brute_force(&depth, &di, &ci, &color_from_depth);
        let differ = aligned.data.iter().zip(&expected).filter(|(a, b)| a != b).count();
        assert_eq!(
            differ, 0,
            "case {case}: {differ} colour pixels differ from brute force"
        );
        assert!(
            expected.iter().filter(|&&d| d != 0).count() > 300,
            "case {case} has coverage"
        );
    }
}

#[test]
fn identity_extrinsic_and_equal_intrinsics_give_the_input() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let intr = d435_color();
    let data = (0..intr.width * intr.height)
        .map(|_| {
            if rng.random_bool(0.2) {
                0
            } else {
                rng.random_range(1..60000)
            }
        })
        .collect();
    let depth = DepthImage {
        width: intr.width,
        height: intr.height,
        data,
        scale_m: SCALE_M,
    };
    let aligned = align_depth_to_color(&depth, &intr, &intr, &Isometry3::identity()).expect("aligns");
    assert!(aligned.data == depth.data, "identity alignment changed the image");
    assert_eq!(aligned.scale_m, SCALE_M);
}

#[test]
fn mismatched_depth_buffer_is_an_error() {
    let intr = d435_depth();
    let depth = DepthImage {
        width: 320,
        height: 240,
        data: vec![1000; 320 * 240],
        scale_m: SCALE_M,
    };
    let err =
        align_depth_to_color(&depth, &intr, &d435_color(), &Isometry3::identity()).expect_err("must fail");
    assert!(err.contains("320x240"), "{err}");
    let mut nan = intr;
    nan.fx = f64::NAN;
    let ok_size = DepthImage {
        width: 640,
        height: 480,
        data: vec![1000; 640 * 480],
        scale_m: SCALE_M,
    };
    let err =
        align_depth_to_color(&ok_size, &nan, &d435_color(), &Isometry3::identity()).expect_err("must fail");
    assert!(err.contains("fx"), "{err}");
}

/// Gradient magnitude (central differences) of an image, 0 on the border.
fn gradient(img: &[f32], w: usize, h: usize) -> Vec<f32> {
    let mut out = vec![0.0; w * h];
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let gx = img[y * w + x + 1] - img[y * w + x - 1];
            let gy = img[(y + 1) * w + x] - img[(y - 1) * w + x];
            out[y * w + x] = (gx * gx + gy * gy).sqrt();
        }
    }
    out
}

/// Mean colour gradient at the depth edges of `depth` (pixels whose relative depth gradient
/// is over 5 %, all four neighbours with depth), and how many such edges there are.
fn colour_gradient_at_depth_edges(depth: &[u16], colour_grad: &[f32], w: usize, h: usize) -> (f64, usize) {
    let d: Vec<f32> = depth.iter().map(|&v| f32::from(v)).collect();
    let dg = gradient(&d, w, h);
    let (mut sum, mut n) = (0.0f64, 0usize);
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let i = y * w + x;
            let all = [i - 1, i + 1, i - w, i + w, i].iter().all(|&j| depth[j] != 0);
            if all && dg[i] / d[i] > 0.05 {
                sum += f64::from(colour_grad[i]);
                n += 1;
            }
        }
    }
    (sum / n.max(1) as f64, n)
}

#[test]
fn recorded_tf_direction_lines_depth_edges_up_with_colour_edges() {
    let Some(dir) = shared_path("data/rgbd/d435-office-bag") else {
        return;
    };
    let mut bag = RealSenseBag::open(&dir.join("single_depth_color_640x480.bag")).expect("bag opens");
    let depth = bag.read_depth(0).expect("depth");
    let color = bag.read_color(0).expect("colour");
    let (di, ci) = (bag.depth_intrinsics(), bag.color_intrinsics());
    let grey: Vec<f32> = color
        .data
        .chunks_exact(3)
        .map(|p| 0.299 * f32::from(p[0]) + 0.587 * f32::from(p[1]) + 0.114 * f32::from(p[2]))
        .collect();
    let (w, h) = (ci.width as usize, ci.height as usize);
    let tf = bag.color_from_depth();
    let right = align_depth_to_color(&depth, &di, &ci, &tf).expect("aligns");
    let wrong = align_depth_to_color(&depth, &di, &ci, &tf.inverse()).expect("aligns");
    let cg = gradient(&grey, w, h);
    let (right_score, right_edges) = colour_gradient_at_depth_edges(&right.data, &cg, w, h);
    let (wrong_score, wrong_edges) = colour_gradient_at_depth_edges(&wrong.data, &cg, w, h);
    let mean = cg.iter().map(|&g| f64::from(g)).sum::<f64>() / cg.len() as f64;
    eprintln!(
        "colour gradient at depth edges: tf {right_score:.1} ({right_edges} edges), \
         inverse {wrong_score:.1} ({wrong_edges}), image mean {mean:.1}"
    );
    assert!(
        right_edges > 50 && wrong_edges > 50,
        "enough depth edges to judge"
    );
    // With the recorded tf the depth edges sit on colour edges; with its inverse they are
    // 20-odd pixels off (twice the 15 mm baseline and 0.7 degree tilt).
    assert!(
        right_score > 2.0 * wrong_score,
        "tf {right_score:.1} vs inverse {wrong_score:.1}"
    );
    assert!(
        right_score > 2.0 * mean,
        "tf {right_score:.1} vs image mean {mean:.1}"
    );
}
