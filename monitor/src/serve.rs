//! `serve`: the live fleet in Foxglove, through a WebSocket server of the Foxglove SDK
//! (`foxglove` crate; subprotocol `foxglove.sdk.v1`, the SDK's name for foxglove.websocket.v1),
//! on the channels of run.mcap ([`crate::topics`]).
//!
//! Three stages, each behind a bounded buffer that drops rather than waits, so that nothing here
//! can slow the fleet (the plant never waits for a monitor anyway: its telemetry port overwrites
//! the oldest sample when this process falls behind):
//!
//! 1. the receive loop (this thread, which owns the iceoryx2 ports) takes every telemetry frame,
//!    keeps one per `1/hz` of wall time when decimating, and hands it to the publisher through
//!    a queue of [`QUEUE`] frames; a full queue drops the frame and counts it;
//! 2. the publisher thread encodes a frame (only when a client is subscribed) and logs it on
//!    the SDK's channels;
//! 3. the SDK queues each message per client (`--backlog` messages) and, when a client does not
//!    read, drops that client's oldest messages: a stalled client loses messages, the others
//!    and the fleet do not notice.
//!
//! Foxglove's protocol has no way for a client to ask for a rate, so decimation (`--hz`) is the
//! same for every client. The SDK (0.30) counts its per-client drops nowhere it exposes (it logs
//! "outbox for client … full", at most every 30 s); this module counts what it drops itself.

use crate::convert;
use crate::error::MonitorError;
use crate::topics::StepEncoder;
use formation::app;
use formation::ipc::{IpcError, MonitorPorts, StepRecordFrame};
use formation::sim::FleetModel;
use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{PartialMetadata, RawChannel};
use std::collections::BTreeSet;
use std::fmt;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

/// Frames the receive loop may queue for the publisher.
pub const QUEUE: usize = 64;

/// How long the server may take to close its connections at the end.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(2);

/// What `serve` was asked to do.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// The scenario the fleet runs: the references and paths come from it.
    pub scenario: PathBuf,
    /// Run name; `None`: the only fleet running under the prefix.
    pub run: Option<String>,
    /// Address to listen on.
    pub host: String,
    /// Port (0: any free port, printed at start).
    pub port: u16,
    /// Frames per second to publish; `None`: every step.
    pub hz: Option<f64>,
    /// Messages the server queues per client before it drops that client's oldest.
    pub backlog: usize,
    /// Silence after the first frame that means the fleet has ended.
    pub idle_timeout: Duration,
    /// iceoryx2 prefix.
    pub prefix: String,
}

/// Checks `--hz`: a finite rate > 0.
pub fn check_hz(hz: Option<f64>) -> Result<Option<f64>, MonitorError> {
    match hz {
        Some(r) if !(r.is_finite() && r > 0.0) => Err(MonitorError::BadInput(format!(
            "--hz {r}: the publish rate must be a finite number of frames per second > 0"
        ))),
        other => Ok(other),
    }
}

/// How the stream ended and what it sent and dropped.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ServeReport {
    /// Run name.
    pub run: String,
    /// Port the server listened on.
    pub port: u16,
    /// Telemetry frames received from the plant.
    pub received: u64,
    /// Steps the telemetry port lost before this process read them (gaps in k).
    pub lost: u64,
    /// Frames left out by decimation.
    pub decimated: u64,
    /// Frames dropped because the publisher was behind (queue full).
    pub dropped: u64,
    /// Frames published to at least one subscribed client.
    pub published: u64,
    /// Client connections that subscribed to something.
    pub clients: u64,
    /// Why it ended.
    pub ending: String,
}

impl fmt::Display for ServeReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "served fleet {:?} on port {}: {} frames received, {} lost before reading, {} left \
             out by --hz, {} dropped (publisher behind), {} published; {} clients; {}",
            self.run,
            self.port,
            self.received,
            self.lost,
            self.decimated,
            self.dropped,
            self.published,
            self.clients,
            self.ending
        )
    }
}

/// Logs who subscribes to what, and counts the clients (the callbacks are rare).
#[derive(Default)]
struct Listener {
    clients: Mutex<BTreeSet<u32>>,
}

impl Listener {
    fn clients(&self) -> MutexGuard<'_, BTreeSet<u32>> {
        self.clients.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

impl ServerListener for Listener {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        let id = u32::from(client.id());
        if self.clients().insert(id) {
            tracing::info!("client {id} connected");
        }
        tracing::info!("client {id} subscribed to {}", channel.topic());
    }

    fn on_unsubscribe(&self, client: Client, channel: ChannelView) {
        tracing::info!(
            "client {} unsubscribed from {}",
            u32::from(client.id()),
            channel.topic()
        );
    }
}

fn channels(
    ctx: &Arc<foxglove::Context>,
    encoder: &StepEncoder,
) -> Result<Vec<Arc<RawChannel>>, MonitorError> {
    let topics = encoder
        .topics()
        .map_err(|e| MonitorError::Internal(format!("channel schemas: {e}")))?;
    topics
        .into_iter()
        .map(|t| {
            ctx.channel_builder(t.name.clone())
                .message_encoding(t.message_encoding)
                .schema(foxglove::Schema::new(
                    t.schema_name,
                    t.schema_encoding,
                    t.schema,
                ))
                .build_raw()
                .map_err(|e| MonitorError::Internal(format!("channel {}: {e}", t.name)))
        })
        .collect()
}

/// The publisher thread: encodes and logs frames until the queue closes; returns the frames
/// it published.
fn publish(
    model: &FleetModel,
    encoder: &StepEncoder,
    chans: &[Arc<RawChannel>],
    rx: &crossbeam::channel::Receiver<StepRecordFrame>,
) -> u64 {
    let mut published = 0;
    let mut warned = false;
    for frame in rx {
        if !chans.iter().any(|c| c.has_sinks()) {
            continue; // no client subscribed: nothing to encode for
        }
        let row = convert::step_row(model, &frame);
        match encoder.encode(&row, &frame) {
            Ok(messages) => {
                for m in messages {
                    if let Some(c) = chans.get(m.topic) {
                        c.log_with_meta(
                            &m.data,
                            PartialMetadata {
                                log_time: Some(m.ns),
                            },
                        );
                    }
                }
                published += 1;
            }
            Err(e) if !warned => {
                warned = true;
                tracing::error!("step {}: {e}; such steps are not sent", row.k);
            }
            Err(_) => {}
        }
    }
    published
}

/// Serves the fleet until it ends or a signal arrives.
pub fn serve(opts: &ServeOptions) -> Result<ServeReport, MonitorError> {
    let hz = check_hz(opts.hz)?;
    let loaded = app::load(&opts.scenario)?;
    let scenario = &loaded.scenario;
    let spec = crate::fleet::spec_for(&opts.prefix, opts.run.as_deref(), scenario)?;
    let (run, n, steps) = (spec.run.clone(), scenario.n(), scenario.steps());
    let mut ports = MonitorPorts::create_telemetry(&spec)?;

    let encoder = StepEncoder::new(&loaded.model, steps);
    let ctx = foxglove::Context::new();
    let chans = channels(&ctx, &encoder)?;
    let listener = Arc::new(Listener::default());
    let server = ctx
        .websocket_server()
        .name(format!("formation {run}"))
        .bind(opts.host.clone(), opts.port)
        .message_backlog_size(opts.backlog.max(1))
        .listener(listener.clone())
        .start_blocking()
        .map_err(|e| {
            MonitorError::BadInput(format!("cannot listen on {}:{}: {e}", opts.host, opts.port))
        })?;
    let port = server.port();
    println!(
        "serving fleet {run:?} to Foxglove on ws://{}:{port} ({} channels)",
        opts.host,
        chans.len()
    );
    tracing::info!(
        "fleet {run:?} (prefix {:?}, {n} robots): Foxglove WebSocket on {}:{port}, {}",
        opts.prefix,
        opts.host,
        hz.map_or("every step".to_owned(), |r| format!("at most {r} frames/s"))
    );

    let (tx, rx) = crossbeam::channel::bounded::<StepRecordFrame>(QUEUE);
    let model = loaded.model;
    let publisher = {
        let chans = chans.clone();
        std::thread::Builder::new()
            .name("serve-publish".to_owned())
            .spawn(move || publish(&model, &encoder, &chans, &rx))
            .map_err(|e| MonitorError::Internal(format!("publisher thread: {e}")))?
    };

    let mut report = ServeReport {
        run: run.clone(),
        port,
        ..ServeReport::default()
    };
    let ending = receive(&mut ports, &tx, steps, hz, opts.idle_timeout, &mut report);
    drop(tx);
    report.published = publisher
        .join()
        .map_err(|_| MonitorError::Internal("the publisher thread panicked".to_owned()))?;
    report.clients = listener.clients().len() as u64;
    report.ending = ending?;
    // A client that stopped reading could hold the graceful close forever: give it a bound.
    let shutdown = server.stop();
    let (done_tx, done_rx) = crossbeam::channel::bounded::<()>(1);
    std::thread::spawn(move || {
        shutdown.wait_blocking();
        let _ = done_tx.send(());
    });
    if done_rx.recv_timeout(SHUTDOWN_GRACE).is_err() {
        tracing::warn!(
            "clients still connected after {:.0} s; closing anyway",
            SHUTDOWN_GRACE.as_secs_f64()
        );
    }
    Ok(report)
}

/// The receive loop; returns how it ended.
fn receive(
    ports: &mut MonitorPorts,
    tx: &crossbeam::channel::Sender<StepRecordFrame>,
    steps: u64,
    hz: Option<f64>,
    idle_timeout: Duration,
    report: &mut ServeReport,
) -> Result<String, MonitorError> {
    let period = hz.map(|r| Duration::from_secs_f64(1.0 / r));
    let mut last_sent: Option<Instant> = None;
    let mut last_frame = Instant::now();
    let mut next_k: Option<u64> = None;
    let mut warned_foreign = false;
    loop {
        match ports.wait(Duration::from_millis(100)) {
            Ok(_) => {}
            Err(IpcError::Interrupted { .. }) => return Ok("interrupted".to_owned()),
            Err(e) => return Err(e.into()),
        }
        while let Some(frame) = ports.try_recv_telemetry()? {
            let k = frame.header.k;
            report.received += 1;
            report.lost += next_k.map_or(0, |next| k.saturating_sub(next));
            next_k = Some(k + 1);
            last_frame = Instant::now();
            let now = Instant::now();
            let due = match (period, last_sent) {
                (Some(p), Some(at)) => now.duration_since(at) >= p || k >= steps,
                _ => true,
            };
            if !due {
                report.decimated += 1;
            } else if tx.try_send(frame.clone()).is_ok() {
                last_sent = Some(now);
            } else {
                report.dropped += 1;
            }
            if k >= steps {
                return Ok("the fleet finished its run".to_owned());
            }
        }
        if ports.node().wait(Duration::ZERO).is_err() {
            return Ok("interrupted".to_owned());
        }
        let stats = ports.stats();
        if report.received == 0
            && stats.count(formation::ipc::Reason::ForeignScenario) > 0
            && !warned_foreign
        {
            warned_foreign = true;
            tracing::error!(
                "fleet runs another scenario file (hash {:#018x}): nothing to serve",
                stats.last_foreign_hash.unwrap_or(0)
            );
        }
        if report.received > 0 && last_frame.elapsed() >= idle_timeout {
            return Ok("the fleet went silent".to_owned());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rate_is_checked() {
        assert_eq!(check_hz(None).ok(), Some(None));
        assert_eq!(check_hz(Some(10.0)).ok(), Some(Some(10.0)));
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let e = check_hz(Some(bad)).expect_err("refused");
            assert_eq!(e.exit_code(), 2);
            assert!(e.to_string().starts_with("--hz"), "{e}");
        }
    }
}
