//! Hand-eye calibration: the camera's pose in the robot base frame, `base_from_camera`.
//!
//! Config gives it either as a UR pose vector `[x, y, z, rx, ry, rz]` (metres, rotation vector
//! in radians) or as a rotation matrix with a translation in metres or, as seed 1 prints its
//! calibration, in millimetres. A matrix that is not a rotation (not orthonormal to 1e-3, or a
//! reflection) is refused rather than silently repaired; small rounding (such as the four
//! printed digits of seed 1) is removed by re-orthonormalising.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// How config writes `base_from_camera`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged, deny_unknown_fields)]
pub enum HandEyeConfig {
    /// A UR pose vector.
    Pose {
        /// `[x, y, z, rx, ry, rz]`: metres, rotation vector in radians.
        pose: [f64; 6],
    },
    /// A rotation matrix (rows) and a translation in metres.
    MatrixMetres {
        /// Rows of the 3x3 rotation.
        rotation: [[f64; 3]; 3],
        /// Translation, metres.
        translation_m: [f64; 3],
    },
    /// A rotation matrix (rows) and a translation in millimetres (seed 1's calibration).
    MatrixMillimetres {
        /// Rows of the 3x3 rotation.
        rotation: [[f64; 3]; 3],
        /// Translation, millimetres.
        translation_mm: [f64; 3],
    },
}

/// Largest deviation of `RᵀR` from identity that is treated as rounding.
const ORTHONORMAL_TOLERANCE: f64 = 1e-3;

impl HandEyeConfig {
    /// The transform, or what is wrong with the numbers.
    pub fn base_from_camera(&self) -> Result<Isometry3<f64>, String> {
        let (rotation, translation) = match self {
            Self::Pose { pose } => {
                if pose.iter().any(|v| !v.is_finite()) {
                    return Err(format!("pose {pose:?} has a non-finite value"));
                }
                let r = UnitQuaternion::from_scaled_axis(Vector3::new(pose[3], pose[4], pose[5]));
                return Ok(Isometry3::from_parts(
                    Translation3::new(pose[0], pose[1], pose[2]),
                    r,
                ));
            }
            Self::MatrixMetres {
                rotation,
                translation_m,
            } => (rotation, Vector3::from(*translation_m)),
            Self::MatrixMillimetres {
                rotation,
                translation_mm,
            } => (rotation, Vector3::from(*translation_mm) / 1000.0),
        };
        let m = Matrix3::from_fn(|r, c| rotation[r][c]);
        if m.iter().chain(translation.iter()).any(|v| !v.is_finite()) {
            return Err("rotation or translation has a non-finite value".into());
        }
        let deviation = (m.transpose() * m - Matrix3::identity()).abs().max();
        if deviation > ORTHONORMAL_TOLERANCE {
            return Err(format!(
                "rotation is not orthonormal: |RᵀR - I| reaches {deviation:.2e} (allowed {ORTHONORMAL_TOLERANCE:.0e})"
            ));
        }
        if m.determinant() < 0.0 {
            return Err("rotation has determinant < 0: a reflection, not a rotation".into());
        }
        let r = Rotation3::from_matrix_eps(&m, 1e-12, 100, Rotation3::identity());
        Ok(Isometry3::from_parts(
            Translation3::from(translation),
            UnitQuaternion::from_rotation_matrix(&r),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    /// Seed 1 (Lv et al. 2023, section 4.3): the extrinsic matrix, translation in mm.
    const SEED1_ROTATION: [[f64; 3]; 3] = [
        [-0.6038, -0.3062, 0.7358],
        [-0.7802, 0.4156, -0.4673],
        [-0.1627, -0.8564, -0.4899],
    ];
    const SEED1_TRANSLATION_MM: [f64; 3] = [642.4042, 928.8404, 798.8497];

    #[test]
    fn seed1_extrinsic_maps_camera_points_like_the_printed_matrix() {
        let cfg = HandEyeConfig::MatrixMillimetres {
            rotation: SEED1_ROTATION,
            translation_mm: SEED1_TRANSLATION_MM,
        };
        let base_from_camera = cfg
            .base_from_camera()
            .expect("seed 1 matrix is a rotation to 4 digits");
        // The printed matrix applied by hand, in mm, to points in front of the camera.
        for p_mm in [[0.0, 0.0, 500.0], [100.0, -50.0, 700.0], [-120.0, 80.0, 350.0]] {
            let by_hand: Vec<f64> = (0..3)
                .map(|r| {
                    (0..3).map(|c| SEED1_ROTATION[r][c] * p_mm[c]).sum::<f64>() + SEED1_TRANSLATION_MM[r]
                })
                .collect();
            let ours = base_from_camera * Point3::new(p_mm[0] / 1000.0, p_mm[1] / 1000.0, p_mm[2] / 1000.0);
            for i in 0..3 {
                // The printed rotation is rounded to 1e-4, so re-orthonormalising moves points
                // at 0.7 m by well under a millimetre.
                assert!(
                    (ours[i] * 1000.0 - by_hand[i]).abs() < 0.5,
                    "axis {i}: {} vs {}",
                    ours[i] * 1000.0,
                    by_hand[i]
                );
            }
        }
        // Round trip camera -> base -> camera.
        let p = Point3::new(0.05, -0.02, 0.6);
        assert!((base_from_camera.inverse() * (base_from_camera * p) - p).norm() < 1e-12);
    }

    #[test]
    fn parsed_from_toml_in_each_form() {
        let pose: HandEyeConfig =
            toml::from_str("pose = [0.1, 0.2, 0.3, 0.0, 3.14159, 0.0]").expect("pose form");
        let t = pose.base_from_camera().expect("valid");
        assert!((t.translation.vector - Vector3::new(0.1, 0.2, 0.3)).norm() < 1e-12);
        let metres: HandEyeConfig =
            toml::from_str("rotation = [[1,0,0],[0,1,0],[0,0,1]]\ntranslation_m = [0.5, 0, 1]")
                .expect("matrix form");
        assert!((metres.base_from_camera().expect("valid").translation.vector.x - 0.5).abs() < 1e-12);
        let mm: HandEyeConfig =
            toml::from_str("rotation = [[1,0,0],[0,1,0],[0,0,1]]\ntranslation_mm = [500, 0, 1000]")
                .expect("mm form");
        assert!((mm.base_from_camera().expect("valid").translation.vector.z - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_matrix_that_is_not_a_rotation_is_refused() {
        let scaled = HandEyeConfig::MatrixMetres {
            rotation: [[1.1, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            translation_m: [0.0; 3],
        };
        assert!(
            scaled
                .base_from_camera()
                .expect_err("scaled")
                .contains("not orthonormal")
        );
        let mirror = HandEyeConfig::MatrixMetres {
            rotation: [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            translation_m: [0.0; 3],
        };
        assert!(
            mirror
                .base_from_camera()
                .expect_err("mirror")
                .contains("reflection")
        );
        let nan = HandEyeConfig::Pose {
            pose: [0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0],
        };
        assert!(nan.base_from_camera().expect_err("nan").contains("non-finite"));
    }
}
