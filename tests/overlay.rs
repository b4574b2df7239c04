//! Overlay pictures: projected box edges against pixels worked out by hand, labels kept whole
//! inside the image, masks, grasp arrows, points behind the camera, the PNG writer, and a real
//! tote picture with the annotated masks, their boxes and grasp frames.

mod perception_support;

use nalgebra::{Matrix3, Point3, Vector3};
use perception_support::{load_scene, read_png, temp_dir};
use pickcell::geometry::{LocalizeParams, localize_frame};
use pickcell::overlay::{
    GraspMarker, OBB_EDGES, OverlayError, OverlayItem, OverlayStyle, corners_of_obb, instance_color,
    obb_corners, project_to_pixel, render_overlay, render_overlay_with, write_png,
};
use pickcell::perception::mask_file::MaskFileDetector;
use pickcell::perception::{Detector, Mask};
use pickcell_camera::shared_data::shared_path;
use pickcell_camera::{ColorImage, Intrinsics};

const K: Intrinsics = Intrinsics {
    width: 640,
    height: 480,
    fx: 500.0,
    fy: 500.0,
    cx: 320.0,
    cy: 240.0,
};

fn black() -> ColorImage {
    ColorImage {
        width: 640,
        height: 480,
        data: vec![0; 640 * 480 * 3],
    }
}

fn px(img: &ColorImage, x: u32, y: u32) -> [u8; 3] {
    let i = ((y * img.width + x) * 3) as usize;
    [img.data[i], img.data[i + 1], img.data[i + 2]]
}

fn lit(img: &ColorImage) -> Vec<(u32, u32)> {
    (0..img.height)
        .flat_map(|y| (0..img.width).map(move |x| (x, y)))
        .filter(|&(x, y)| px(img, x, y) != [0, 0, 0])
        .collect()
}

fn item(id: u32) -> OverlayItem {
    OverlayItem {
        id,
        class_name: "can".to_owned(),
        score: 0.87,
        mask: None,
        rejection: None,
        obb_corners_in_camera: None,
        grasp: None,
    }
}

const THIN: OverlayStyle = OverlayStyle {
    text_scale: 1,
    line_px: 1,
    mask_alpha: 0.45,
    draw_labels: false,
};

/// Distance from `p` to the segment `a`–`b`.
fn dist_to_segment(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let t = (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / (dx * dx + dy * dy)).clamp(0.0, 1.0);
    ((p.0 - a.0 - t * dx).powi(2) + (p.1 - a.1 - t * dy).powi(2)).sqrt()
}

/// The cube of side 0.2 m centred 1.1 m in front of the camera, axes along the camera's.
fn cube() -> [Point3<f64>; 8] {
    obb_corners(
        &Point3::new(0.0, 0.0, 1.1),
        &Matrix3::identity(),
        &Vector3::repeat(0.1),
    )
}

/// The cube's 12 edges in pixels, worked out by hand: the near face (z = 1.0) spans
/// u, v = 320 ± 50, the far face (z = 1.2) 320 ± 41.67 and 240 ± 41.67.
fn cube_edges_by_hand() -> Vec<((f64, f64), (f64, f64))> {
    let (n, f) = (50.0, 500.0 * 0.1 / 1.2);
    let mut edges = Vec::new();
    for r in [n, f] {
        let c = [
            (320.0 - r, 240.0 - r),
            (320.0 + r, 240.0 - r),
            (320.0 + r, 240.0 + r),
            (320.0 - r, 240.0 + r),
        ];
        for k in 0..4 {
            edges.push((c[k], c[(k + 1) % 4]));
        }
    }
    for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
        edges.push(((320.0 + sx * n, 240.0 + sy * n), (320.0 + sx * f, 240.0 + sy * f)));
    }
    edges
}

#[test]
fn corner_order_and_edges() {
    let c = cube();
    let close = |a: Point3<f64>, b: Point3<f64>| (a - b).norm() < 1e-12;
    assert!(close(c[0], Point3::new(-0.1, -0.1, 1.0)));
    assert!(close(c[1], Point3::new(0.1, -0.1, 1.0)));
    assert!(close(c[2], Point3::new(-0.1, 0.1, 1.0)));
    assert!(close(c[4], Point3::new(-0.1, -0.1, 1.2)));
    assert!(close(c[7], Point3::new(0.1, 0.1, 1.2)));
    let mut seen = std::collections::BTreeSet::new();
    for (a, b) in OBB_EDGES {
        assert_eq!((a ^ b).count_ones(), 1, "edge {a}-{b} is not along one axis");
        assert!(seen.insert((a.min(b), a.max(b))), "edge {a}-{b} twice");
        assert!(((c[a] - c[b]).norm() - 0.2).abs() < 1e-12);
    }
    assert_eq!(seen.len(), 12);
    let (u, v) = project_to_pixel(&K, &c[7]).expect("in front");
    assert!((u - (320.0 + 500.0 * 0.1 / 1.2)).abs() < 1e-9 && (v - (240.0 + 500.0 * 0.1 / 1.2)).abs() < 1e-9);
    assert!(project_to_pixel(&K, &Point3::new(0.0, 0.0, -1.0)).is_none());
}

#[test]
fn projected_box_edges_land_on_the_pixels_worked_out_by_hand() {
    let mut it = item(3);
    it.obb_corners_in_camera = Some(cube());
    let img = render_overlay_with(&black(), &K, &[it], &THIN);
    let edges = cube_edges_by_hand();
    let on = lit(&img);
    assert!(!on.is_empty());
    // Every lit pixel lies on a hand-computed edge (within rounding: 1 px) and has the item's
    // colour.
    for &(x, y) in &on {
        let d = edges
            .iter()
            .map(|&(a, b)| dist_to_segment((f64::from(x), f64::from(y)), a, b))
            .fold(f64::INFINITY, f64::min);
        assert!(d <= 1.0, "pixel ({x}, {y}) is {d:.2} px off every edge");
        assert_eq!(px(&img, x, y), instance_color(3));
    }
    // Every edge is drawn: each point along it has a lit pixel within 1 px.
    for &(a, b) in &edges {
        for k in 0..=50 {
            let t = f64::from(k) / 50.0;
            let p = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
            let near = on
                .iter()
                .any(|&(x, y)| (f64::from(x) - p.0).abs() <= 1.0 && (f64::from(y) - p.1).abs() <= 1.0);
            assert!(near, "edge {a:?}-{b:?} has a gap at {p:?}");
        }
    }
    // Spot checks: near-face left edge, far-face left edge, the centre and between them dark.
    assert_ne!(px(&img, 270, 240), [0, 0, 0]);
    assert_ne!(px(&img, 320, 190), [0, 0, 0]);
    assert_ne!(px(&img, 278, 240), [0, 0, 0]);
    assert_eq!(px(&img, 320, 240), [0, 0, 0]);
    assert_eq!(px(&img, 274, 240), [0, 0, 0]);
}

#[test]
fn rejected_boxes_are_red_and_dashed() {
    let mut accepted = item(3);
    accepted.obb_corners_in_camera = Some(cube());
    let mut rejected = accepted.clone();
    rejected.rejection = Some("out of reach".to_owned());
    let a = lit(&render_overlay_with(&black(), &K, &[accepted], &THIN));
    let img = render_overlay_with(&black(), &K, &[rejected], &THIN);
    let r = lit(&img);
    assert!(r.iter().all(|&(x, y)| px(&img, x, y) == [230, 20, 20]));
    // Dashes: 6 on, 4 off, so about 60 % of the solid pixels.
    let ratio = r.len() as f64 / a.len() as f64;
    assert!((0.5..0.75).contains(&ratio), "dashed/solid = {ratio:.2}");
    assert!(r.iter().all(|p| a.contains(p)), "dashes lie on the solid edges");
}

#[test]
fn points_behind_the_camera_and_far_outside_never_panic() {
    let mut items = Vec::new();
    // Wholly behind: nothing drawn.
    let mut behind = item(1);
    behind.obb_corners_in_camera = Some(obb_corners(
        &Point3::new(0.0, 0.0, -2.0),
        &Matrix3::identity(),
        &Vector3::repeat(0.1),
    ));
    let img = render_overlay_with(&black(), &K, &[behind.clone()], &THIN);
    assert!(lit(&img).is_empty());
    items.push(behind);
    // Straddling the camera: the part in front is clipped and drawn.
    let mut straddle = item(2);
    straddle.obb_corners_in_camera = Some(obb_corners(
        &Point3::new(0.05, 0.0, 0.2),
        &Matrix3::identity(),
        &Vector3::new(0.1, 0.1, 0.5),
    ));
    let img = render_overlay_with(&black(), &K, &[straddle.clone()], &THIN);
    assert!(!lit(&img).is_empty());
    items.push(straddle);
    // Far outside the image, huge, NaN, and degenerate grasps.
    let mut wild = item(3);
    wild.obb_corners_in_camera = Some([
        Point3::new(1.0e12, -1.0e12, 1.0),
        Point3::new(-1.0e12, 1.0e12, 0.011),
        Point3::new(f64::NAN, 0.0, 1.0),
        Point3::new(0.0, f64::INFINITY, 1.0),
        Point3::new(50.0, 50.0, 1.0),
        Point3::new(0.0, 0.0, 1.0e-9),
        Point3::new(0.0, 0.0, 0.0),
        Point3::new(-3.0, 2.0, 1.0),
    ]);
    wild.grasp = Some(GraspMarker {
        origin_in_camera: Point3::new(0.0, 0.0, -1.0),
        approach_in_camera: Vector3::zeros(),
        closing_in_camera: Vector3::new(f64::NAN, 0.0, 0.0),
        length_m: 0.1,
    });
    items.push(wild);
    let mut zero_length = item(4);
    zero_length.grasp = Some(GraspMarker {
        origin_in_camera: Point3::new(0.0, 0.0, 1.0),
        approach_in_camera: Vector3::z(),
        closing_in_camera: Vector3::x(),
        length_m: 0.0,
    });
    items.push(zero_length);
    // A mask of another frame size is skipped, not indexed.
    let mut other = item(5);
    other.mask = Mask::from_full(4, 4, &[true; 16]);
    items.push(other);
    let img = render_overlay(&black(), &K, &items);
    assert_eq!((img.width, img.height, img.data.len()), (640, 480, 640 * 480 * 3));
    // Bad intrinsics and a broken image buffer do not panic either.
    let bad_k = Intrinsics { fx: 0.0, ..K };
    let broken = ColorImage {
        width: 640,
        height: 480,
        data: vec![0; 7],
    };
    let img = render_overlay(&broken, &bad_k, &items);
    assert_eq!(img.data.len(), 640 * 480 * 3);
}

#[test]
fn grasp_arrows_point_along_their_axes() {
    let mut it = item(1);
    it.grasp = Some(GraspMarker {
        origin_in_camera: Point3::new(0.0, 0.0, 1.0),
        // Straight into the image: drawn as a circle with a cross around the origin.
        approach_in_camera: Vector3::new(0.0, 0.0, 2.0),
        // Along +x: 0.1 m at 1 m is 50 px to the right.
        closing_in_camera: Vector3::new(3.0, 0.0, 0.0),
        length_m: 0.1,
    });
    let img = render_overlay_with(&black(), &K, &[it], &THIN);
    let green = [20, 230, 60];
    let blue = [30, 110, 255];
    assert_eq!(px(&img, 345, 240), green);
    assert_eq!(px(&img, 368, 240), green);
    assert_eq!(px(&img, 375, 240), [0, 0, 0], "the arrow ends at 370");
    assert_eq!(px(&img, 300, 240), [0, 0, 0], "nothing to the left");
    // The circle (radius 7 px) around the origin is blue, the origin white.
    assert_eq!(px(&img, 320, 233), blue);
    assert_eq!(px(&img, 320, 240), [255, 255, 255]);
    // The arrow head: pixels above and below the shaft just before the tip.
    assert!((230..240).any(|y| px(&img, 362, y) == green) && (241..250).any(|y| px(&img, 362, y) == green));
}

#[test]
fn masks_are_tinted_and_outlined() {
    let mut full = vec![false; 640 * 480];
    for y in 100..150 {
        for x in 200..260 {
            full[y * 640 + x] = true;
        }
    }
    let grey = ColorImage {
        width: 640,
        height: 480,
        data: vec![100; 640 * 480 * 3],
    };
    let mut it = item(2);
    it.mask = Mask::from_full(640, 480, &full);
    let img = render_overlay_with(&grey, &K, &[it.clone()], &THIN);
    let c = instance_color(2);
    let tint = |k: usize| (100.0 * 0.55 + f32::from(c[k]) * 0.45).round() as u8;
    assert_eq!(px(&img, 230, 125), [tint(0), tint(1), tint(2)]);
    assert_eq!(px(&img, 200, 125), c, "outline in the item's colour");
    assert_eq!(px(&img, 199, 125), [100; 3], "outside untouched");
    // Rejected: greyed under a grey tint with a red outline.
    it.rejection = Some("too small".to_owned());
    let img = render_overlay_with(&grey, &K, &[it], &THIN);
    let inside = px(&img, 230, 125);
    assert!(inside[0] == inside[1] && inside[1] == inside[2], "{inside:?}");
    assert_eq!(px(&img, 200, 125), [230, 20, 20]);
}

/// The white (text) pixels of a rendering, relative to their top-left.
fn text_pattern(img: &ColorImage) -> Vec<(u32, u32)> {
    let white: Vec<(u32, u32)> = lit(img)
        .into_iter()
        .filter(|&(x, y)| px(img, x, y) == [255; 3])
        .collect();
    let x0 = white.iter().map(|p| p.0).min().unwrap_or(0);
    let y0 = white.iter().map(|p| p.1).min().unwrap_or(0);
    white.into_iter().map(|(x, y)| (x - x0, y - y0)).collect()
}

#[test]
fn labels_stay_whole_inside_the_image_and_apart() {
    let style = OverlayStyle {
        draw_labels: true,
        mask_alpha: 0.0,
        ..OverlayStyle::default()
    };
    let mut square = vec![false; 640 * 480];
    let mut corner = vec![false; 640 * 480];
    for y in 0..20 {
        for x in 0..20 {
            square[(200 + y) * 640 + 300 + x] = true;
            corner[(460 + y) * 640 + 620 + x] = true;
        }
    }
    let mut it = item(6);
    it.class_name = "a_rather_long_class_name".to_owned();
    it.rejection = Some("out of reach".to_owned());
    it.mask = Mask::from_full(640, 480, &square);
    let middle = render_overlay_with(&black(), &K, &[it.clone()], &style);
    it.mask = Mask::from_full(640, 480, &corner);
    let edge = render_overlay_with(&black(), &K, &[it.clone()], &style);
    let (a, b) = (text_pattern(&middle), text_pattern(&edge));
    // "#6 a_rather_long_class_name 0.87" and "REJECTED: out of reach": plenty of ink, and the
    // label in the corner is the same picture as the one in the middle: nothing was cut off.
    assert!(a.len() > 300, "{} text pixels", a.len());
    assert_eq!(a, b);
    // Two items anchored at the same place get labels that do not overlap.
    let mut first = item(1);
    first.mask = Mask::from_full(640, 480, &square);
    let second = OverlayItem {
        id: 2,
        ..first.clone()
    };
    let one = text_pattern(&render_overlay_with(&black(), &K, &[first.clone()], &style)).len();
    let two = text_pattern(&render_overlay_with(
        &black(),
        &K,
        std::slice::from_ref(&second),
        &style,
    ))
    .len();
    let both = text_pattern(&render_overlay_with(&black(), &K, &[first, second], &style)).len();
    assert_eq!(both, one + two, "overlapping labels would share text pixels");
}

#[test]
fn png_round_trip_and_errors_name_the_file() {
    let dir = temp_dir("overlay-png");
    let mut img = black();
    img.data[0] = 255;
    img.data[640 * 3 * 10 + 5] = 7;
    let path = dir.join("out.png");
    write_png(&path, &img).expect("write");
    let (w, h, _, _, data) = read_png(&path);
    assert_eq!((w, h), (640, 480));
    assert_eq!(data, img.data);
    let missing = dir.join("no-such-dir").join("out.png");
    match write_png(&missing, &img) {
        Err(err @ OverlayError::Io { .. }) => assert!(err.to_string().contains("no-such-dir"), "{err}"),
        other => panic!("expected an I/O error, got {other:?}"),
    }
    let short = ColorImage {
        width: 640,
        height: 480,
        data: vec![0; 10],
    };
    match write_png(&path, &short) {
        Err(err @ OverlayError::Encode { .. }) => assert!(err.to_string().contains("out.png"), "{err}"),
        other => panic!("expected an encode error, got {other:?}"),
    }
}

/// The tote with its annotated masks, each instance's box from the seed-1 localization, a
/// grasp frame at each box centre (approach along the shortest axis, closing along the middle
/// one) and one item marked rejected. Written to `$PICKCELL_OVERLAY_DIR/tote_overlay.png` when
/// that is set (for a person to look at), else to a temporary folder.
#[test]
fn tote_overlay_renders_and_writes() {
    let Some(dir) = shared_path("data/rgbd/tote-instance-masks") else {
        return;
    };
    let frame = load_scene(&dir);
    let detections = MaskFileDetector::fixed(dir.join("instance_label.png"))
        .expect("labels")
        .detect(&frame)
        .expect("detect");
    let masks: Vec<&Mask> = detections.iter().map(|d| &d.mask).collect();
    let (_, located) = localize_frame(
        &frame.depth,
        &frame.intrinsics,
        &masks,
        &LocalizeParams::default(),
    )
    .expect("localize");
    let items: Vec<OverlayItem> = detections
        .iter()
        .zip(&located)
        .enumerate()
        .map(|(k, (d, loc))| {
            let mut it = OverlayItem::from_detection(k as u32 + 1, d);
            if let Ok(loc) = loc
                && let Some(obb) = &loc.obb
            {
                it.obb_corners_in_camera = Some(corners_of_obb(obb));
                it.grasp = Some(GraspMarker {
                    origin_in_camera: obb.center.cast::<f64>(),
                    approach_in_camera: obb.axis(2).cast::<f64>(),
                    closing_in_camera: obb.axis(1).cast::<f64>(),
                    length_m: 0.05,
                });
            }
            if d.class_name == "fiskars_scissors" {
                it.rejection = Some("too thin to grip".to_owned());
            }
            it
        })
        .collect();
    let img = render_overlay(&frame.color, &frame.intrinsics, &items);
    assert_ne!(img.data, frame.color.data);
    let out_dir = std::env::var_os("PICKCELL_OVERLAY_DIR")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| temp_dir("tote-overlay"));
    let path = out_dir.join("tote_overlay.png");
    write_png(&path, &img).expect("write overlay");
    let (_, _, _, _, back) = read_png(&path);
    assert_eq!(back, img.data);
    eprintln!("tote overlay written to {}", path.display());
}
