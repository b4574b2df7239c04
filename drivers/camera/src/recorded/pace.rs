//! Playback pacing: when each recorded frame is due, on a clock that tests can drive.
//!
//! [`Pacer`] is pure arithmetic: given the clock's reading and the frame's recording stamp it
//! says when the frame is due. The cameras sleep on a [`Clock`] until then: [`SystemClock`] in
//! the daemon, [`ManualClock`] in tests (its sleeps only move its time on and are recorded).

use std::sync::Mutex;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

/// How fast a recording is played.
///
/// In TOML: `pace = "recorded"`, `pace = "max"` or `pace = { fps = 15.0 }`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pace {
    /// At the rate of the recording's own stamps (the gaps between frames are kept).
    Recorded,
    /// At a fixed rate, frames per second.
    Fps(f64),
    /// As fast as the caller asks for frames.
    Max,
}

impl Pace {
    /// Checks the rate: an `Fps` rate must be finite and positive.
    pub fn validate(&self) -> Result<(), String> {
        match *self {
            Pace::Fps(fps) if !(fps.is_finite() && fps > 0.0) => {
                Err(format!("fps = {fps} is not a finite positive frame rate"))
            }
            _ => Ok(()),
        }
    }
}

/// A monotonic clock the cameras wait on. Times are durations since the clock's own origin.
pub trait Clock: Send + Sync + std::fmt::Debug {
    /// The time now.
    fn now(&self) -> Duration;
    /// Blocks until [`Clock::now`] reads at least `t` (returns at once when it already does).
    fn sleep_until(&self, t: Duration);
}

/// The system's monotonic clock ([`Instant`]), with its origin when it was built.
#[derive(Debug, Clone, Copy)]
pub struct SystemClock {
    origin: Instant,
}

impl SystemClock {
    /// A clock whose origin is now.
    pub fn new() -> Self {
        Self {
            origin: Instant::now(),
        }
    }
}

impl Default for SystemClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for SystemClock {
    fn now(&self) -> Duration {
        self.origin.elapsed()
    }

    fn sleep_until(&self, t: Duration) {
        let now = self.now();
        if t > now {
            std::thread::sleep(t - now);
        }
    }
}

/// A clock for tests: time moves only when someone sleeps on it or calls [`ManualClock::advance`].
/// Every sleep is recorded (the time it was asked to wake at) for assertions.
#[derive(Debug, Default)]
pub struct ManualClock {
    // Short critical sections only: reading or bumping two small values.
    state: Mutex<ManualState>,
}

#[derive(Debug, Default)]
struct ManualState {
    now: Duration,
    wakes: Vec<Duration>,
}

impl ManualClock {
    /// A clock reading zero.
    pub fn new() -> Self {
        Self::default()
    }

    /// Moves the time on by `dt` (as if the caller spent that long on a frame).
    pub fn advance(&self, dt: Duration) {
        let mut s = self.lock();
        s.now += dt;
    }

    /// The wake-up times of all sleeps so far that had to wait (target later than now).
    pub fn wakes(&self) -> Vec<Duration> {
        self.lock().wakes.clone()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, ManualState> {
        // A poisoned lock only means a test thread panicked; the two values are still usable.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

impl Clock for ManualClock {
    fn now(&self) -> Duration {
        self.lock().now
    }

    fn sleep_until(&self, t: Duration) {
        let mut s = self.lock();
        if t > s.now {
            s.now = t;
            s.wakes.push(t);
        }
    }
}

/// The playback schedule.
///
/// Frames are never delivered faster than the pace: frame `k` is due at
/// `max(now, due[k-1] + gap)`, where `gap` is the recording's stamp difference (for
/// [`Pace::Recorded`]) or `1 / fps`. A caller slower than the pace gets each frame at once,
/// without a burst afterwards. When the stamps go backwards (a looping stream starting again)
/// the gap is `wrap_gap`.
#[derive(Debug, Clone)]
pub struct Pacer {
    pace: Pace,
    wrap_gap: Duration,
    last: Option<(Duration, Duration)>,
}

impl Pacer {
    /// A schedule at `pace`; `wrap_gap` is the gap used when the stamps go backwards.
    pub fn new(pace: Pace, wrap_gap: Duration) -> Self {
        Self {
            pace,
            wrap_gap,
            last: None,
        }
    }

    /// The pace.
    pub fn pace(&self) -> Pace {
        self.pace
    }

    /// When the next frame, recorded at `stamp`, is due, with the clock reading `now`.
    /// The first frame is due at once.
    pub fn next_due(&mut self, now: Duration, stamp: Duration) -> Duration {
        let due = match (self.pace, self.last) {
            (Pace::Max, _) | (_, None) => now,
            (Pace::Recorded, Some((last_due, last_stamp))) => {
                let gap = if stamp >= last_stamp {
                    stamp - last_stamp
                } else {
                    self.wrap_gap
                };
                (last_due + gap).max(now)
            }
            (Pace::Fps(fps), Some((last_due, _))) => {
                let gap = Duration::try_from_secs_f64(1.0 / fps).unwrap_or(Duration::ZERO);
                (last_due + gap).max(now)
            }
        };
        self.last = Some((due, stamp));
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn recorded_pace_keeps_the_stamp_gaps() {
        let mut p = Pacer::new(Pace::Recorded, ms(50));
        // Stamps 10.000, 10.100, 10.250 s; the clock reads 5 s at the start.
        assert_eq!(p.next_due(ms(5000), ms(10_000)), ms(5000));
        assert_eq!(p.next_due(ms(5001), ms(10_100)), ms(5100));
        assert_eq!(p.next_due(ms(5100), ms(10_250)), ms(5250));
        // The stamps start again (a loop): the wrap gap.
        assert_eq!(p.next_due(ms(5250), ms(10_000)), ms(5300));
    }

    #[test]
    fn a_late_caller_gets_the_frame_now_and_no_burst() {
        let mut p = Pacer::new(Pace::Recorded, ms(50));
        assert_eq!(p.next_due(ms(0), ms(0)), ms(0));
        // The caller took 1 s over the frame; the next two are 100 ms apart in the recording.
        assert_eq!(p.next_due(ms(1000), ms(100)), ms(1000));
        assert_eq!(p.next_due(ms(1001), ms(200)), ms(1100));
    }

    #[test]
    fn fps_pace_is_periodic_and_max_never_waits() {
        let mut p = Pacer::new(Pace::Fps(20.0), ms(0));
        let dues: Vec<Duration> = (0..4).map(|_| p.next_due(ms(0), ms(0))).collect();
        assert_eq!(dues, vec![ms(0), ms(50), ms(100), ms(150)]);
        let mut m = Pacer::new(Pace::Max, ms(50));
        assert_eq!(m.next_due(ms(7), ms(1)), ms(7));
        assert_eq!(m.next_due(ms(8), ms(500)), ms(8));
    }

    #[test]
    fn fps_must_be_finite_and_positive() {
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(Pace::Fps(bad).validate().is_err(), "{bad}");
        }
        assert!(Pace::Fps(30.0).validate().is_ok());
        assert!(Pace::Recorded.validate().is_ok());
    }

    #[test]
    fn manual_clock_records_only_real_waits() {
        let c = ManualClock::new();
        c.sleep_until(ms(0));
        c.advance(ms(10));
        c.sleep_until(ms(5));
        c.sleep_until(ms(30));
        assert_eq!(c.now(), ms(30));
        assert_eq!(c.wakes(), vec![ms(30)]);
    }

    #[test]
    fn pace_reads_from_toml_like_json() {
        let p: Pace = serde_json::from_str(r#""recorded""#).expect("recorded");
        assert_eq!(p, Pace::Recorded);
        let p: Pace = serde_json::from_str(r#"{"fps": 12.5}"#).expect("fps");
        assert_eq!(p, Pace::Fps(12.5));
        let p: Pace = serde_json::from_str(r#""max""#).expect("max");
        assert_eq!(p, Pace::Max);
        assert!(serde_json::from_str::<Pace>(r#""fast""#).is_err());
    }
}
