//! Boxes of objects that rest on a support plane (ground, table, tote floor).
//!
//! A camera sees only the top and the near sides of an object lying on the ground, so the box
//! of its visible points is too flat and, for round objects whose visible part is a curved
//! strip, tilted. An object resting on a plane has a box with one axis along the plane normal
//! that reaches down to the plane: [`box_on_plane`] fits that box, the footprint being the
//! minimal-area rectangle of the points projected onto the plane.

use nalgebra::{Matrix3, Point2, Point3, Vector3};

use super::obb::min_area_rectangle;
use super::{Obb, Plane};

/// The box with one axis along `plane`'s normal, from the plane up to the highest point, whose
/// footprint is the minimal-area rectangle of the points projected onto the plane. Camera (or
/// any) frame, metres; `plane.normal` points to the side the points lie on.
///
/// `None` when fewer than three points are given, a point is not finite, or the footprint is
/// degenerate (all points on a line).
pub fn box_on_plane(points: &[Point3<f32>], plane: &Plane) -> Option<Obb> {
    if points.len() < 3 || points.iter().any(|p| !p.coords.iter().all(|v| v.is_finite())) {
        return None;
    }
    let n: Vector3<f64> = plane.normal.cast::<f64>().normalize();
    let offset = f64::from(plane.offset);
    // Any two unit vectors spanning the plane.
    let helper = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let u = n.cross(&helper).normalize();
    let v = n.cross(&u);
    let projected: Vec<Point2<f64>> = points
        .iter()
        .map(|p| {
            let q = p.coords.cast::<f64>();
            Point2::new(q.dot(&u), q.dot(&v))
        })
        .collect();
    let (d, _) = min_area_rectangle(&projected)?;
    let a = (u * d.x + v * d.y).normalize();
    let b = n.cross(&a);
    let (mut lo_a, mut hi_a, mut lo_b, mut hi_b) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    let mut top = f64::NEG_INFINITY;
    for p in points {
        let q = p.coords.cast::<f64>();
        let (x, y) = (q.dot(&a), q.dot(&b));
        lo_a = lo_a.min(x);
        hi_a = hi_a.max(x);
        lo_b = lo_b.min(y);
        hi_b = hi_b.max(y);
        top = top.max(q.dot(&n) + offset);
    }
    let height = top.max(0.0);
    // Heights are measured from the plane: n·p + offset = h, so the plane is at n·p = -offset.
    let center = a * ((lo_a + hi_a) / 2.0) + b * ((lo_b + hi_b) / 2.0) + n * (height / 2.0 - offset);
    let ext = Vector3::new(hi_a - lo_a, hi_b - lo_b, height);
    Some(Obb::canonical(center, Matrix3::from_columns(&[a, b, n]), ext))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, UnitQuaternion};

    /// Points on the top and one side of a box resting on a tilted plane, never its bottom.
    #[test]
    fn recovers_a_box_resting_on_a_tilted_plane_from_its_visible_faces() {
        let tilt = UnitQuaternion::from_euler_angles(0.4, -0.2, 0.9);
        let normal = tilt * Vector3::z();
        let plane_point = Vector3::new(0.1, -0.05, 0.8);
        let plane = Plane {
            normal: normal.cast(),
            offset: -(normal.dot(&plane_point)) as f32,
        };
        let (ex, ey, ez) = (0.12, 0.07, 0.05);
        let yaw = Rotation3::from_axis_angle(&Vector3::z_axis(), 0.6);
        let box_from_local = |x: f64, y: f64, z: f64| tilt * (yaw * Vector3::new(x, y, z)) + plane_point;
        let mut points = Vec::new();
        for i in 0..=40 {
            for j in 0..=40 {
                let (s, t) = (i as f64 / 40.0 - 0.5, j as f64 / 40.0 - 0.5);
                points.push(Point3::from(box_from_local(s * ex, t * ey, ez)).cast::<f32>()); // top
                points.push(Point3::from(box_from_local(ex / 2.0, s * ey, (t + 0.5) * ez)).cast::<f32>()); // side
            }
        }
        let b = box_on_plane(&points, &plane).expect("a box");
        let center = box_from_local(0.0, 0.0, ez / 2.0);
        assert!(
            (b.center.coords.cast::<f64>() - center).norm() < 1e-5,
            "centre {:?} vs {center:?}",
            b.center
        );
        assert!(
            (b.extents.cast::<f64>() - Vector3::new(ex, ey, ez)).norm() < 1e-5,
            "extents {:?}",
            b.extents
        );
        // The shortest axis (canonical order: longest first) is the plane normal.
        assert!((b.axis(2).cast::<f64>().dot(&normal).abs() - 1.0).abs() < 1e-6);
        assert!((b.axis(0).cast::<f64>().dot(&(tilt * (yaw * Vector3::x()))).abs() - 1.0).abs() < 1e-6);
    }

    #[test]
    fn degenerate_input_gives_none() {
        let plane = Plane {
            normal: Vector3::z(),
            offset: 0.0,
        };
        assert!(box_on_plane(&[], &plane).is_none());
        let line: Vec<Point3<f32>> = (0..10).map(|i| Point3::new(i as f32 * 0.01, 0.0, 0.02)).collect();
        assert!(box_on_plane(&line, &plane).is_none());
        let nan = vec![Point3::new(f32::NAN, 0.0, 0.0); 5];
        assert!(box_on_plane(&nan, &plane).is_none());
    }
}
