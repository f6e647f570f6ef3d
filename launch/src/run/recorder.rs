//! The run's recorder: a non-real-time thread of the launcher that subscribes to the controller's
//! telemetry and events and writes `trace.csv` as they come.
//!
//! It never slows the controller: the telemetry service overwrites the oldest record when the
//! recorder falls behind, and every record lost that way is counted from the sequence gaps and
//! reported. Rows are flushed every second, so the file is readable even after a kill.

use ipc_types::messages::{AxisEvent, AxisState, EventKind, LawCode, Limits, SeqGate, Telemetry};
use ipc_types::services;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Header of the runtime's `trace.csv`: the offline simulator's columns, then what only the
/// runtime has. `x2`, `v2` are the simulated plant's truth; `a1` is not measured (NaN); `v1` is
/// the controller's estimate and `a2` the accelerometer.
pub const RUN_TRACE_HEADER: &str = "t,x1,v1,a1,x2,v2,a2,u,x1_ref,v1_ref,a1_ref,x2_ref,laser,laser_valid,law,axis_state,plan_id,plan_index,wake_latency_ns,compute_ns,period_ns,sensor_age_ns,e2e_ns";

/// A recorded event, for the report.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RecordedEvent {
    pub t_s: f64,
    pub cycle: u64,
    pub kind: String,
    pub value: f64,
    pub limit: f64,
}

/// What the status line and the report read while and after the run.
#[derive(Debug, Default, Clone)]
pub struct Recorded {
    pub records: u64,
    pub lost: u64,
    pub rejected: u64,
    pub last: Option<Telemetry>,
    pub events: Vec<RecordedEvent>,
    /// Every record's (t, x1, x2, x1_ref, x2_ref, u) for the figures.
    pub series: Vec<[f64; 6]>,
    /// Highest latencies seen, ns (sensor age, e2e).
    pub max_sensor_age_ns: u64,
    pub max_e2e_ns: u64,
}

pub struct Recorder {
    pub shared: Arc<Mutex<Recorded>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<anyhow::Result<()>>>,
}

impl Recorder {
    /// Starts the thread and returns once its subscribers exist (so nothing published after
    /// this is missed).
    pub fn start(
        cfg: iceoryx2::config::Config,
        trace_path: PathBuf,
        epoch_ns: u64,
        limits: Limits,
    ) -> anyhow::Result<Self> {
        let shared = Arc::new(Mutex::new(Recorded::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (tx, rx) = std::sync::mpsc::channel::<Result<(), String>>();
        let (sh, st) = (shared.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                let setup = (|| -> anyhow::Result<_> {
                    let node = services::create_node(&cfg, "recorder")?;
                    let telemetry = services::subscriber(&services::telemetry_service(&node)?)?;
                    let events = services::subscriber(&services::events_service(&node)?)?;
                    let file = std::fs::File::create(&trace_path)?;
                    Ok((node, telemetry, events, file))
                })();
                let (_node, telemetry, events, file) = match setup {
                    Ok(v) => {
                        let _ = tx.send(Ok(()));
                        v
                    }
                    Err(e) => {
                        let _ = tx.send(Err(format!("{e:#}")));
                        return Err(e);
                    }
                };
                let mut out = BufWriter::with_capacity(1 << 20, file);
                writeln!(out, "{RUN_TRACE_HEADER}")?;
                let mut telemetry_gate = SeqGate::new();
                let mut event_gate = SeqGate::new();
                let mut last_flush = Instant::now();
                loop {
                    let finishing = st.load(Ordering::SeqCst);
                    let mut batch: Vec<Telemetry> = Vec::new();
                    while let Some(s) = telemetry.receive()? {
                        let t = *s.payload();
                        if telemetry_gate.check(&t, &limits).is_ok() {
                            batch.push(t);
                        }
                    }
                    let mut new_events = Vec::new();
                    while let Some(s) = events.receive()? {
                        let e: AxisEvent = *s.payload();
                        if event_gate.check(&e, &limits).is_ok() {
                            new_events.push(RecordedEvent {
                                t_s: (e.t_ns.saturating_sub(epoch_ns)) as f64 * 1e-9,
                                cycle: e.cycle,
                                kind: e.kind().map_or("unknown", EventKind::name).to_string(),
                                value: e.value,
                                limit: e.limit,
                            });
                        }
                    }
                    for t in &batch {
                        write_row(&mut out, t, epoch_ns)?;
                    }
                    {
                        let mut r = sh.lock().expect("recorder state");
                        for t in &batch {
                            let ts = (t.t_ns.saturating_sub(epoch_ns)) as f64 * 1e-9;
                            let x2 = if t.truth_valid == 1 {
                                t.x2_true
                            } else {
                                f64::NAN
                            };
                            r.series.push([ts, t.x1, x2, t.x1_ref, t.x2_ref, t.u]);
                            r.max_sensor_age_ns = r.max_sensor_age_ns.max(t.sensor_age_ns);
                            r.max_e2e_ns = r.max_e2e_ns.max(t.e2e_ns);
                        }
                        if let Some(t) = batch.last() {
                            r.last = Some(*t);
                        }
                        r.records = telemetry_gate.accepted;
                        r.lost = telemetry_gate.gaps;
                        r.rejected = telemetry_gate.rejects.total() + event_gate.rejects.total();
                        r.events.extend(new_events);
                    }
                    if finishing || last_flush.elapsed() > Duration::from_secs(1) {
                        out.flush()?;
                        last_flush = Instant::now();
                    }
                    if finishing {
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
                out.flush()?;
                Ok(())
            })?;
        match rx.recv_timeout(Duration::from_secs(10)) {
            Ok(Ok(())) => {}
            Ok(Err(e)) => anyhow::bail!("recorder could not start: {e}"),
            Err(_) => anyhow::bail!("recorder did not start within 10 s"),
        }
        Ok(Self {
            shared,
            stop,
            thread: Some(thread),
        })
    }

    pub fn snapshot(&self) -> Recorded {
        self.shared.lock().expect("recorder state").clone()
    }

    pub fn last(&self) -> Option<Telemetry> {
        self.shared.lock().expect("recorder state").last
    }

    /// Drains what is left, flushes and closes the trace.
    pub fn finish(mut self) -> anyhow::Result<Recorded> {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            t.join()
                .map_err(|_| anyhow::anyhow!("recorder thread panicked"))??;
        }
        Ok(self.snapshot())
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn write_row(out: &mut impl Write, t: &Telemetry, epoch_ns: u64) -> std::io::Result<()> {
    let ts = (t.t_ns.saturating_sub(epoch_ns)) as f64 * 1e-9;
    let (x2, v2) = if t.truth_valid == 1 {
        (t.x2_true, t.v2_true)
    } else {
        (f64::NAN, f64::NAN)
    };
    let law = LawCode::from_code("law", t.law).map_or("unknown", |l| match l {
        LawCode::Accfb => "accfb",
        LawCode::Industrial => "industrial",
        LawCode::StopRamp => "stop",
    });
    let state = AxisState::from_code("axis_state", t.axis_state).map_or("unknown", AxisState::name);
    writeln!(
        out,
        "{ts},{},{},NaN,{x2},{v2},{},{},{},{},{},{},{},{},{law},{state},{},{},{},{},{},{},{}",
        t.x1,
        t.v1_est,
        t.a2,
        t.u,
        t.x1_ref,
        t.v1_ref,
        t.a1_ref,
        t.x2_ref,
        if t.laser_valid == 1 {
            t.laser
        } else {
            f64::NAN
        },
        t.laser_valid,
        t.plan_id,
        t.plan_index,
        t.wake_latency_ns,
        t.compute_ns,
        t.period_ns,
        t.sensor_age_ns,
        t.e2e_ns
    )
}
