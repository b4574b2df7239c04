//! A long-lived RTDE client: one background task owns the connection, publishes the newest
//! output package, writes input packages, notices a stalled stream and reconnects with capped
//! backoff, running the whole handshake again and re-sending the last inputs.
//!
//! [`RtdeClient::connect`] returns a working client or the error of the first attempt
//! (unknown fields, fields in use, refused version...): configuration problems are not
//! retried. Only a connection that worked once is re-established.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use tokio::sync::{broadcast, mpsc, watch};
use tokio::task::JoinHandle;

use super::codec::{Value, ValueType};
use super::connection::{ControllerVersion, Incoming, InputRecipe, OutputData, RtdeConnection, TextMessage};
use crate::error::UrError;

/// What the client needs to know.
#[derive(Debug, Clone)]
pub struct RtdeClientConfig {
    /// `host:port` of the controller's RTDE server.
    pub addr: String,
    /// Output frequency; `None` takes the controller's rate (500 Hz e-Series, 125 Hz CB3).
    pub frequency_hz: Option<f64>,
    /// Output field names.
    pub outputs: Vec<String>,
    /// Input recipes, each a list of field names; addressed by index in [`RtdeClient::send_inputs`].
    pub inputs: Vec<Vec<String>>,
    /// Limit for the TCP connect.
    pub connect_timeout: Duration,
    /// Limit for each handshake reply.
    pub reply_timeout: Duration,
    /// The stream is stale after this many periods without a data package.
    pub stale_periods: u32,
    /// First reconnect delay.
    pub backoff_initial: Duration,
    /// Longest reconnect delay (the delay doubles up to this).
    pub backoff_max: Duration,
}

impl RtdeClientConfig {
    /// A configuration with the usual limits (1 s connect and reply, stale after 100 periods,
    /// i.e. 0.2 s at 500 Hz, backoff 50 ms doubling to 2 s).
    pub fn new(addr: impl Into<String>, outputs: Vec<String>, inputs: Vec<Vec<String>>) -> Self {
        Self {
            addr: addr.into(),
            frequency_hz: None,
            outputs,
            inputs,
            connect_timeout: Duration::from_secs(1),
            reply_timeout: Duration::from_secs(1),
            stale_periods: 100,
            backoff_initial: Duration::from_millis(50),
            backoff_max: Duration::from_secs(2),
        }
    }
}

/// The state of the link.
#[derive(Debug, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub enum LinkStatus {
    /// Streaming.
    Connected,
    /// Lost and trying again.
    Reconnecting {
        /// Attempts so far.
        attempt: u32,
        /// Why the last connection or attempt ended.
        last_error: String,
    },
    /// The client was shut down.
    Closed,
}

/// Counters of the client's life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RtdeStats {
    /// Data packages received.
    pub received: u64,
    /// Times the connection was re-established.
    pub reconnects: u64,
    /// Times the stream went stale.
    pub stale_events: u64,
    /// Text messages received.
    pub text_messages: u64,
}

#[derive(Debug, Default)]
struct Counters {
    received: AtomicU64,
    reconnects: AtomicU64,
    stale_events: AtomicU64,
    text_messages: AtomicU64,
}

/// The client. Dropping it stops its task (and closes the connection).
#[derive(Debug)]
pub struct RtdeClient {
    peer: String,
    version: ControllerVersion,
    frequency_hz: f64,
    input_types: Vec<Vec<ValueType>>,
    input_names: Vec<Vec<String>>,
    latest: watch::Receiver<Option<Arc<OutputData>>>,
    status: watch::Receiver<LinkStatus>,
    inputs_tx: mpsc::Sender<(usize, Vec<Value>)>,
    texts: broadcast::Sender<TextMessage>,
    counters: Arc<Counters>,
    shutdown_tx: watch::Sender<bool>,
    task: Option<JoinHandle<()>>,
}

struct Link {
    conn: RtdeConnection,
    version: ControllerVersion,
    frequency_hz: f64,
    inputs: Vec<InputRecipe>,
}

async fn handshake(cfg: &RtdeClientConfig) -> Result<Link, UrError> {
    let mut conn = RtdeConnection::connect(&cfg.addr, cfg.connect_timeout, cfg.reply_timeout).await?;
    conn.negotiate_protocol_version().await?;
    let version = conn.controller_version().await?;
    let frequency_hz = cfg.frequency_hz.unwrap_or_else(|| version.max_frequency_hz());
    if !cfg.outputs.is_empty() {
        conn.setup_outputs(frequency_hz, &cfg.outputs).await?;
    }
    let mut inputs = Vec::with_capacity(cfg.inputs.len());
    for names in &cfg.inputs {
        inputs.push(conn.setup_inputs(names).await?);
    }
    if !cfg.outputs.is_empty() {
        conn.start().await?;
    }
    Ok(Link {
        conn,
        version,
        frequency_hz,
        inputs,
    })
}

fn stale_limit(cfg: &RtdeClientConfig, frequency_hz: f64) -> Duration {
    Duration::from_secs_f64(f64::from(cfg.stale_periods.max(1)) / frequency_hz.max(1.0))
}

impl RtdeClient {
    /// Connects, negotiates protocol 2, sets up the recipes, starts the stream and waits for
    /// the first data package (when there is an output recipe).
    pub async fn connect(cfg: RtdeClientConfig) -> Result<Self, UrError> {
        let mut link = handshake(&cfg).await?;
        let (latest_tx, latest) = watch::channel(None);
        let counters = Arc::new(Counters::default());
        if !cfg.outputs.is_empty() {
            let first = link
                .conn
                .recv_data(stale_limit(&cfg, link.frequency_hz).max(cfg.reply_timeout))
                .await?;
            counters.received.fetch_add(1, Ordering::Relaxed);
            let _ = latest_tx.send(Some(Arc::new(first)));
        }
        let (status_tx, status) = watch::channel(LinkStatus::Connected);
        let (inputs_tx, inputs_rx) = mpsc::channel(256);
        let (texts, _) = broadcast::channel(64);
        let (shutdown_tx, shutdown_rx) = watch::channel(false);
        let input_types = link.inputs.iter().map(|r| r.types().to_vec()).collect();
        let input_names = link.inputs.iter().map(|r| r.names().to_vec()).collect();
        let peer = cfg.addr.clone();
        let (version, frequency_hz) = (link.version, link.frequency_hz);
        let worker = Worker {
            cfg,
            latest_tx,
            status_tx,
            inputs_rx,
            texts: texts.clone(),
            counters: counters.clone(),
            shutdown_rx,
        };
        let task = tokio::spawn(worker.run(link));
        Ok(Self {
            peer,
            version,
            frequency_hz,
            input_types,
            input_names,
            latest,
            status,
            inputs_tx,
            texts,
            counters,
            shutdown_tx,
            task: Some(task),
        })
    }

    /// The controller address.
    pub fn peer(&self) -> &str {
        &self.peer
    }

    /// The controller version reported at the first connection.
    pub fn controller_version(&self) -> ControllerVersion {
        self.version
    }

    /// The output frequency in use, Hz.
    pub fn frequency_hz(&self) -> f64 {
        self.frequency_hz
    }

    /// The newest output package.
    pub fn latest(&self) -> Option<Arc<OutputData>> {
        self.latest.borrow().clone()
    }

    /// A receiver that sees every new output package (newest wins).
    pub fn subscribe(&self) -> watch::Receiver<Option<Arc<OutputData>>> {
        self.latest.clone()
    }

    /// The link's state now.
    pub fn status(&self) -> LinkStatus {
        self.status.borrow().clone()
    }

    /// A receiver of the link's state.
    pub fn status_watch(&self) -> watch::Receiver<LinkStatus> {
        self.status.clone()
    }

    /// Text messages from the controller from now on.
    pub fn texts(&self) -> broadcast::Receiver<TextMessage> {
        self.texts.subscribe()
    }

    /// Counters so far.
    pub fn stats(&self) -> RtdeStats {
        RtdeStats {
            received: self.counters.received.load(Ordering::Relaxed),
            reconnects: self.counters.reconnects.load(Ordering::Relaxed),
            stale_events: self.counters.stale_events.load(Ordering::Relaxed),
            text_messages: self.counters.text_messages.load(Ordering::Relaxed),
        }
    }

    /// Queues an input package for recipe `index` (the position in
    /// [`RtdeClientConfig::inputs`]). The values are checked against the recipe's types here;
    /// the write happens on the client's task, in order.
    pub fn send_inputs(&self, index: usize, values: Vec<Value>) -> Result<(), UrError> {
        let Some(types) = self.input_types.get(index) else {
            return Err(UrError::BadValue {
                what: format!("input recipe #{index}"),
                reason: format!("there are {} input recipes", self.input_types.len()),
            });
        };
        let names = self
            .input_names
            .get(index)
            .map(|n| n.join(","))
            .unwrap_or_default();
        if types.len() != values.len() {
            return Err(UrError::BadValue {
                what: format!("input recipe #{index} ({names})"),
                reason: format!("{} values for {} fields", values.len(), types.len()),
            });
        }
        for (i, (t, v)) in types.iter().zip(&values).enumerate() {
            if v.value_type() != *t {
                return Err(UrError::BadValue {
                    what: format!("input recipe #{index} field {i} ({names})"),
                    reason: format!("a {} where the recipe wants {}", v.value_type(), t),
                });
            }
        }
        self.inputs_tx.try_send((index, values)).map_err(|e| match e {
            mpsc::error::TrySendError::Full(_) => UrError::BadValue {
                what: format!("input recipe #{index}"),
                reason: "the input queue is full (the link is not keeping up)".into(),
            },
            mpsc::error::TrySendError::Closed(_) => UrError::ClientGone {
                peer: self.peer.clone(),
            },
        })
    }

    /// Stops the task and closes the connection.
    pub async fn shutdown(mut self) {
        let _ = self.shutdown_tx.send(true);
        if let Some(task) = self.task.take() {
            let _ = task.await;
        }
    }
}

impl Drop for RtdeClient {
    fn drop(&mut self) {
        if let Some(task) = self.task.take() {
            task.abort();
        }
    }
}

struct Worker {
    cfg: RtdeClientConfig,
    latest_tx: watch::Sender<Option<Arc<OutputData>>>,
    status_tx: watch::Sender<LinkStatus>,
    inputs_rx: mpsc::Receiver<(usize, Vec<Value>)>,
    texts: broadcast::Sender<TextMessage>,
    counters: Arc<Counters>,
    shutdown_rx: watch::Receiver<bool>,
}

enum Event {
    Recv(Result<Result<Incoming, UrError>, tokio::time::error::Elapsed>),
    Input(Option<(usize, Vec<Value>)>),
    Shutdown,
}

impl Worker {
    async fn run(mut self, first: Link) {
        let mut last_inputs: Vec<Option<Vec<Value>>> = vec![None; self.cfg.inputs.len()];
        let mut link = first;
        loop {
            let reason = self.serve(&mut link, &mut last_inputs).await;
            let Some(reason) = reason else {
                let _ = self.status_tx.send(LinkStatus::Closed);
                return;
            };
            tracing::warn!(peer = %self.cfg.addr, error = %reason, "RTDE link lost, reconnecting");
            // Close the old connection first: the controller releases its input fields only
            // then, and would answer IN_USE to the new one.
            drop(link);
            match self.reconnect(reason, &last_inputs).await {
                Some(l) => link = l,
                None => {
                    let _ = self.status_tx.send(LinkStatus::Closed);
                    return;
                }
            }
        }
    }

    /// Serves one connection; `None` on shutdown, `Some(error)` when the link broke.
    async fn serve(&mut self, link: &mut Link, last_inputs: &mut [Option<Vec<Value>>]) -> Option<UrError> {
        let has_outputs = !self.cfg.outputs.is_empty();
        let limit = stale_limit(&self.cfg, link.frequency_hz);
        let mut deadline = tokio::time::Instant::now() + limit;
        loop {
            let event = tokio::select! {
                r = tokio::time::timeout_at(deadline, link.conn.recv()), if has_outputs => Event::Recv(r),
                m = self.inputs_rx.recv() => Event::Input(m),
                _ = self.shutdown_rx.changed() => Event::Shutdown,
            };
            match event {
                Event::Shutdown | Event::Input(None) => return None,
                Event::Recv(Err(_)) => {
                    self.counters.stale_events.fetch_add(1, Ordering::Relaxed);
                    return Some(UrError::Stale {
                        peer: self.cfg.addr.clone(),
                        after: limit,
                    });
                }
                Event::Recv(Ok(Err(e))) => return Some(e),
                Event::Recv(Ok(Ok(Incoming::Data(d)))) => {
                    self.counters.received.fetch_add(1, Ordering::Relaxed);
                    deadline = tokio::time::Instant::now() + limit;
                    let _ = self.latest_tx.send(Some(Arc::new(d)));
                }
                Event::Recv(Ok(Ok(Incoming::Text(t)))) => {
                    self.counters.text_messages.fetch_add(1, Ordering::Relaxed);
                    tracing::info!(peer = %self.cfg.addr, level = ?t.level, source = %t.source, message = %t.message, "RTDE text message");
                    let _ = self.texts.send(t);
                }
                Event::Input(Some((index, values))) => {
                    let Some(recipe) = link.inputs.get(index) else {
                        continue;
                    };
                    let sent = link.conn.send_inputs(recipe, &values).await;
                    if let Some(slot) = last_inputs.get_mut(index) {
                        *slot = Some(values);
                    }
                    if let Err(e) = sent {
                        return Some(e);
                    }
                }
            }
        }
    }

    async fn reconnect(&mut self, mut reason: UrError, last_inputs: &[Option<Vec<Value>>]) -> Option<Link> {
        let mut delay = self.cfg.backoff_initial;
        let mut attempt = 0u32;
        loop {
            attempt = attempt.saturating_add(1);
            let _ = self.status_tx.send(LinkStatus::Reconnecting {
                attempt,
                last_error: reason.to_string(),
            });
            tokio::select! {
                _ = tokio::time::sleep(delay) => {}
                _ = self.shutdown_rx.changed() => return None,
            }
            delay = (delay * 2).min(self.cfg.backoff_max);
            let attempt_result = tokio::select! {
                r = handshake(&self.cfg) => r,
                _ = self.shutdown_rx.changed() => return None,
            };
            match attempt_result {
                Ok(mut link) => {
                    let mut resend_failed = None;
                    for (recipe, values) in link.inputs.iter().zip(last_inputs) {
                        if let Some(values) = values
                            && let Err(e) = link.conn.send_inputs(recipe, values).await
                        {
                            resend_failed = Some(e);
                            break;
                        }
                    }
                    if let Some(e) = resend_failed {
                        reason = e;
                        continue;
                    }
                    self.counters.reconnects.fetch_add(1, Ordering::Relaxed);
                    tracing::info!(peer = %self.cfg.addr, attempt, "RTDE link re-established");
                    let _ = self.status_tx.send(LinkStatus::Connected);
                    return Some(link);
                }
                Err(e) => {
                    tracing::debug!(peer = %self.cfg.addr, attempt, error = %e, "RTDE reconnect attempt failed");
                    reason = e;
                }
            }
        }
    }
}
