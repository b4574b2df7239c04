//! Motion profiles of the simulated controller: a point moves along a path (joint space for
//! moveJ, a straight TCP line for moveL) with a trapezoidal speed profile under speed and
//! acceleration limits, and can be stopped with a given deceleration. Pure maths, stepped by
//! the controller's tick.

use nalgebra::{Isometry3, Translation3};

use crate::arm::Joints;

/// The geometry of a path.
#[derive(Debug, Clone, PartialEq)]
pub enum PathKind {
    /// Joint space, from `from` to `to`; the path length is the largest joint distance (rad).
    Joint {
        /// Start joints.
        from: Joints,
        /// Target joints.
        to: Joints,
    },
    /// A straight TCP line; the length is the translation (m), or the rotation angle (rad)
    /// for a pure rotation.
    Linear {
        /// Start TCP pose.
        from: Isometry3<f64>,
        /// Target TCP pose.
        to: Isometry3<f64>,
    },
}

/// A motion in progress.
#[derive(Debug, Clone, PartialEq)]
pub struct Motion {
    /// Its path.
    pub path: PathKind,
    /// Path length (rad or m).
    pub length: f64,
    /// Distance travelled along the path.
    pub s: f64,
    /// Current path speed.
    pub v: f64,
    /// Speed limit.
    pub v_max: f64,
    /// Acceleration limit.
    pub a_max: f64,
    /// Deceleration when stopping, if a stop was asked for.
    pub stopping: Option<f64>,
}

/// What a step did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// Still moving.
    Moving,
    /// Reached the target.
    Arrived,
    /// Came to rest after a stop.
    Stopped,
}

impl Motion {
    /// A joint move. Speeds in rad/s, accelerations in rad/s² (both made positive and
    /// non-zero).
    pub fn joint(from: Joints, to: Joints, v_max: f64, a_max: f64) -> Self {
        let length = from
            .iter()
            .zip(&to)
            .map(|(a, b)| (b - a).abs())
            .fold(0.0, f64::max);
        Self::new(PathKind::Joint { from, to }, length, v_max, a_max)
    }

    /// A linear TCP move. Speeds in m/s, accelerations in m/s².
    pub fn linear(from: Isometry3<f64>, to: Isometry3<f64>, v_max: f64, a_max: f64) -> Self {
        let translation = (to.translation.vector - from.translation.vector).norm();
        let angle = from.rotation.angle_to(&to.rotation);
        let length = if translation > 1e-9 { translation } else { angle };
        Self::new(PathKind::Linear { from, to }, length, v_max, a_max)
    }

    fn new(path: PathKind, length: f64, v_max: f64, a_max: f64) -> Self {
        let sane = |x: f64| if x.is_finite() && x > 1e-6 { x } else { 1e-6 };
        Self {
            path,
            length,
            s: 0.0,
            v: 0.0,
            v_max: sane(v_max),
            a_max: sane(a_max),
            stopping: None,
        }
    }

    /// Asks the motion to stop with `decel` (path units/s²).
    pub fn stop(&mut self, decel: f64) {
        let decel = if decel.is_finite() && decel > 1e-6 {
            decel
        } else {
            self.a_max
        };
        self.stopping = Some(decel);
    }

    /// Advances by `dt` seconds.
    pub fn step(&mut self, dt: f64) -> Step {
        if let Some(decel) = self.stopping {
            self.v = (self.v - decel * dt).max(0.0);
            self.s = (self.s + self.v * dt).min(self.length);
            return if self.v <= 0.0 || self.s >= self.length {
                Step::Stopped
            } else {
                Step::Moving
            };
        }
        let remaining = self.length - self.s;
        if remaining <= 1e-12 {
            self.s = self.length;
            self.v = 0.0;
            return Step::Arrived;
        }
        let braking = self.v * self.v / (2.0 * self.a_max);
        self.v = if remaining <= braking + self.v * dt {
            // Decelerate so as to arrive; never below a creep speed so that we do arrive.
            (self.v - self.a_max * dt)
                .max((2.0 * self.a_max * remaining).sqrt().min(self.v))
                .max(1e-4)
        } else {
            (self.v + self.a_max * dt).min(self.v_max)
        };
        self.s += self.v * dt;
        if self.s >= self.length {
            self.s = self.length;
            self.v = 0.0;
            Step::Arrived
        } else {
            Step::Moving
        }
    }

    /// Fraction of the path done, 0..1.
    pub fn fraction(&self) -> f64 {
        if self.length <= 0.0 {
            1.0
        } else {
            (self.s / self.length).clamp(0.0, 1.0)
        }
    }

    /// The joints now, for a joint move.
    pub fn joints_now(&self) -> Option<Joints> {
        let PathKind::Joint { from, to } = &self.path else {
            return None;
        };
        let f = self.fraction();
        Some(std::array::from_fn(|i| from[i] + (to[i] - from[i]) * f))
    }

    /// The TCP pose now, for a linear move.
    pub fn pose_now(&self) -> Option<Isometry3<f64>> {
        let PathKind::Linear { from, to } = &self.path else {
            return None;
        };
        let f = self.fraction();
        let t = from.translation.vector.lerp(&to.translation.vector, f);
        let r = from.rotation.slerp(&to.rotation, f);
        Some(Isometry3::from_parts(Translation3::from(t), r))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trapezoid_respects_limits_and_arrives() {
        let mut m = Motion::joint([0.0; 6], [1.0, -0.5, 0.0, 0.0, 0.0, 0.0], 0.5, 1.0);
        let dt = 0.002;
        let mut last_v = 0.0;
        let mut steps = 0;
        loop {
            let step = m.step(dt);
            assert!(m.v <= 0.5 + 1e-12, "speed {} over the limit", m.v);
            assert!((m.v - last_v) <= 1.0 * dt + 1e-9, "acceleration over the limit");
            last_v = m.v;
            steps += 1;
            if step == Step::Arrived {
                break;
            }
            assert!(steps < 10_000, "never arrived");
        }
        // 1 rad at 0.5 rad/s with 1 rad/s²: 0.5 s ramp up, 1.5 s cruise, 0.5 s down = 2.5 s.
        let t = f64::from(steps) * dt;
        assert!((t - 2.5).abs() < 0.05, "took {t} s");
        assert_eq!(m.joints_now(), Some([1.0, -0.5, 0.0, 0.0, 0.0, 0.0]));
    }

    #[test]
    fn stop_decelerates_to_rest_short_of_the_target() {
        let mut m = Motion::joint([0.0; 6], [3.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0, 2.0);
        for _ in 0..500 {
            m.step(0.002);
        }
        assert!((m.v - 1.0).abs() < 1e-9);
        m.stop(4.0);
        let s0 = m.s;
        let mut steps = 0;
        while m.step(0.002) != Step::Stopped {
            steps += 1;
            assert!(steps < 1000);
        }
        // v²/2a = 1/8 m of braking.
        assert!((m.s - s0 - 0.125).abs() < 0.01, "braked over {}", m.s - s0);
    }
}
