//! The inference thread: owns a [`Detector`] (and so its session), takes frames from a
//! one-slot mailbox where the newest frame wins, and sends results that carry the frame's
//! sequence number and timestamps on a bounded channel.
//!
//! The detector is built *on* the thread by the closure given to [`InferenceThread::spawn`];
//! when that fails, `spawn` returns the error and no thread is left running, so a detector that
//! fails at start stops the start. Dropping the handle (or [`InferenceThread::shutdown`]) stops
//! the thread after the frame in progress and joins it.

use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use pickcell_camera::Frame;

use crate::perception::{Detection, Detector, PerceptionError};

/// The outcome of one frame.
#[derive(Debug)]
pub struct InferenceResult {
    /// The frame's sequence number.
    pub seq: u64,
    /// When the device took the frame.
    pub device_time: Duration,
    /// When inference on the frame began (this process's monotonic clock).
    pub inference_start: Instant,
    /// When it ended.
    pub inference_end: Instant,
    /// Frames that were replaced in the mailbox, unprocessed, since the previous result.
    pub frames_replaced: u64,
    /// The detections, or why the frame failed (the thread goes on with the next frame).
    pub detections: Result<Vec<Detection>, PerceptionError>,
}

#[derive(Debug, Default)]
struct Mailbox {
    frame: Option<Frame>,
    replaced: u64,
    stop: bool,
}

/// Mailbox plus its wake-up; the mutex is held only to swap a frame in or out, never across
/// inference.
#[derive(Debug, Default)]
struct Shared {
    mailbox: Mutex<Mailbox>,
    wake: Condvar,
}

/// Handle to a running inference thread.
#[derive(Debug)]
pub struct InferenceThread {
    shared: Arc<Shared>,
    results: Receiver<InferenceResult>,
    handle: Option<JoinHandle<()>>,
    detector_name: String,
}

impl InferenceThread {
    /// Starts the thread, builds the detector on it with `make`, and returns once it is ready,
    /// or the error `make` returned. `result_capacity` (at least 1) bounds the results waiting
    /// to be read; when it is full, new results are dropped with a warning.
    pub fn spawn<D, F>(make: F, result_capacity: usize) -> Result<Self, PerceptionError>
    where
        D: Detector + 'static,
        F: FnOnce() -> Result<D, PerceptionError> + Send + 'static,
    {
        let shared = Arc::new(Shared::default());
        let (result_tx, results) = std::sync::mpsc::sync_channel(result_capacity.max(1));
        let (ready_tx, ready_rx) = std::sync::mpsc::sync_channel::<Result<String, PerceptionError>>(1);
        let thread_shared = Arc::clone(&shared);
        let handle = std::thread::Builder::new()
            .name("inference".into())
            .spawn(move || match make() {
                Ok(detector) => {
                    let _ = ready_tx.send(Ok(detector.name().to_string()));
                    run(detector, &thread_shared, &result_tx);
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                }
            })
            .map_err(|e| PerceptionError::Startup(format!("cannot start the inference thread: {e}")))?;
        match ready_rx.recv() {
            Ok(Ok(detector_name)) => Ok(Self {
                shared,
                results,
                handle: Some(handle),
                detector_name,
            }),
            Ok(Err(e)) => {
                let _ = handle.join();
                Err(e)
            }
            Err(_) => {
                let _ = handle.join();
                Err(PerceptionError::Startup(
                    "the inference thread died while starting".into(),
                ))
            }
        }
    }

    /// The detector's name.
    pub fn detector_name(&self) -> &str {
        &self.detector_name
    }

    /// Hands a frame to the thread. Returns `true` when it replaced a frame still waiting
    /// (that frame is dropped unprocessed: the newest frame wins).
    pub fn submit(&self, frame: Frame) -> bool {
        let mut mb = self.shared.mailbox.lock().unwrap_or_else(|e| e.into_inner());
        let replaced = mb.frame.replace(frame).is_some();
        if replaced {
            mb.replaced += 1;
        }
        drop(mb);
        self.shared.wake.notify_one();
        replaced
    }

    /// The next result, waiting at most `timeout`.
    pub fn recv_timeout(&self, timeout: Duration) -> Option<InferenceResult> {
        self.results.recv_timeout(timeout).ok()
    }

    /// A result if one is waiting.
    pub fn try_recv(&self) -> Option<InferenceResult> {
        self.results.try_recv().ok()
    }

    /// Stops the thread after the frame in progress and waits for it.
    pub fn shutdown(mut self) {
        self.stop_and_join();
    }

    fn stop_and_join(&mut self) {
        {
            let mut mb = self.shared.mailbox.lock().unwrap_or_else(|e| e.into_inner());
            mb.stop = true;
        }
        self.shared.wake.notify_all();
        if let Some(h) = self.handle.take()
            && h.join().is_err()
        {
            tracing::error!("the inference thread panicked");
        }
    }
}

impl Drop for InferenceThread {
    fn drop(&mut self) {
        self.stop_and_join();
    }
}

fn run<D: Detector>(mut detector: D, shared: &Shared, results: &SyncSender<InferenceResult>) {
    loop {
        let (frame, replaced) = {
            let mut mb = shared.mailbox.lock().unwrap_or_else(|e| e.into_inner());
            loop {
                if mb.stop {
                    return;
                }
                if let Some(f) = mb.frame.take() {
                    let replaced = std::mem::take(&mut mb.replaced);
                    break (f, replaced);
                }
                mb = shared.wake.wait(mb).unwrap_or_else(|e| e.into_inner());
            }
        };
        let inference_start = Instant::now();
        let detections = detector.detect(&frame);
        let inference_end = Instant::now();
        if let Err(e) = &detections {
            tracing::warn!(seq = frame.seq, error = %e, detector = detector.name(), "frame failed");
        }
        let result = InferenceResult {
            seq: frame.seq,
            device_time: frame.device_time,
            inference_start,
            inference_end,
            frames_replaced: replaced,
            detections,
        };
        match results.try_send(result) {
            Ok(()) => {}
            Err(TrySendError::Full(r)) => {
                tracing::warn!(seq = r.seq, "result queue full; result dropped");
            }
            Err(TrySendError::Disconnected(_)) => return,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pickcell_camera::{ColorImage, DepthImage, Intrinsics};
    use std::sync::mpsc::{Sender, channel};

    fn frame(seq: u64) -> Frame {
        Frame {
            seq,
            device_time: Duration::from_millis(seq * 33),
            color: ColorImage {
                width: 1,
                height: 1,
                data: vec![0; 3],
            },
            depth: DepthImage {
                width: 1,
                height: 1,
                data: vec![0],
                scale_m: 0.001,
            },
            intrinsics: Intrinsics {
                width: 1,
                height: 1,
                fx: 1.0,
                fy: 1.0,
                cx: 0.5,
                cy: 0.5,
            },
            source: None,
        }
    }

    /// A stand-in model: reports each frame it starts on, then waits for the test's go-ahead,
    /// so the test decides exactly which frames are in the mailbox while it is busy.
    struct Gated {
        started: Sender<u64>,
        go: Arc<Mutex<Receiver<()>>>,
    }

    impl Detector for Gated {
        fn name(&self) -> &str {
            "gated"
        }
        fn detect(&mut self, frame: &Frame) -> Result<Vec<Detection>, PerceptionError> {
            let _ = self.started.send(frame.seq);
            let go = self.go.lock().unwrap_or_else(|e| e.into_inner());
            let _ = go.recv_timeout(Duration::from_secs(5));
            if frame.seq == 99 {
                return Err(PerceptionError::BadFrame {
                    seq: 99,
                    what: "test".into(),
                });
            }
            Ok(Vec::new())
        }
    }

    const WAIT: Duration = Duration::from_secs(5);

    #[test]
    fn newest_frame_wins_and_results_carry_seq_and_times() {
        let (started_tx, started) = channel();
        let (go_tx, go_rx) = channel();
        let go = Arc::new(Mutex::new(go_rx));
        let t = InferenceThread::spawn(
            move || {
                Ok(Gated {
                    started: started_tx,
                    go,
                })
            },
            4,
        )
        .expect("starts");
        assert_eq!(t.detector_name(), "gated");
        assert!(!t.submit(frame(0)));
        assert_eq!(started.recv_timeout(WAIT), Ok(0));
        // While frame 0 runs, three frames arrive: only the last survives.
        assert!(!t.submit(frame(1)));
        assert!(t.submit(frame(2)));
        assert!(t.submit(frame(3)));
        go_tx.send(()).expect("thread alive");
        let r0 = t.recv_timeout(WAIT).expect("result 0");
        assert_eq!((r0.seq, r0.frames_replaced), (0, 0));
        assert_eq!(r0.device_time, Duration::ZERO);
        assert!(r0.inference_end >= r0.inference_start);
        assert_eq!(started.recv_timeout(WAIT), Ok(3));
        go_tx.send(()).expect("thread alive");
        let r3 = t.recv_timeout(WAIT).expect("result 3");
        assert_eq!((r3.seq, r3.frames_replaced), (3, 2));
        assert_eq!(r3.device_time, Duration::from_millis(99));
        // A failing frame yields an error result and the thread goes on.
        t.submit(frame(99));
        assert_eq!(started.recv_timeout(WAIT), Ok(99));
        go_tx.send(()).expect("thread alive");
        assert!(t.recv_timeout(WAIT).expect("result 99").detections.is_err());
        t.submit(frame(100));
        assert_eq!(started.recv_timeout(WAIT), Ok(100));
        go_tx.send(()).expect("thread alive");
        assert!(t.recv_timeout(WAIT).expect("result 100").detections.is_ok());
        t.shutdown();
    }

    #[test]
    fn a_detector_that_fails_to_build_stops_the_start() {
        let err = InferenceThread::spawn(
            || -> Result<Gated, PerceptionError> { Err(PerceptionError::Startup("no model".into())) },
            1,
        )
        .expect_err("must fail");
        assert!(err.to_string().contains("no model"));
    }
}
