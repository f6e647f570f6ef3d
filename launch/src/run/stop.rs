//! How a run brings its axes to rest and takes the drives' power off, whatever ended it. With
//! several axes every condition below must hold of every axis's newest record.
//!
//! The sequence: a controlled stop (the controller's ramp), the motor at standstill, the load at
//! rest (it rings on its spring after a stop), then Disable: the drive quick-stops what motion is
//! left, removes torque and engages the holding brake; the run waits (bounded) until the drive
//! reports its power stage off. A second Ctrl-C (or SIGTERM) during the sequence skips to
//! Disable at once: the drive's own quick stop, never an abandoned axis. It reads the axis only
//! through the recorder's telemetry and commands it only through the trajectory supervisor; what
//! it cannot reach (a dead controller or trajectory process) the processes' own ways out cover:
//! a controller asked to exit disables the drive first, an I/O process asked to exit with torque
//! on quick-stops it, and a silent controller trips the drive's watchdog.

use super::recorder::Recorder;
use ipc_types::messages::{AxisState, DriveStatus, SupervisorCommandKind, Telemetry};
use serde::Serialize;
use std::time::{Duration, Instant};

/// Bound on the controlled stop reaching standstill (a ramp from 2 m/s at 4 m/s^2 is 0.5 s).
pub const STANDSTILL_TIMEOUT: Duration = Duration::from_secs(3);
/// Bound on the load coming to rest after the motor stopped: the load's mode is barely damped
/// (zeta 0.02 at 9 Hz: its amplitude falls by e per second), so a stop from full speed can take
/// a few seconds to ring out.
pub const LOAD_REST_TIMEOUT: Duration = Duration::from_secs(6);
/// Bound on the drive reporting its power stage off after Disable.
pub const TORQUE_OFF_TIMEOUT: Duration = Duration::from_secs(3);
/// The load is at rest below this speed, m/s (simulated truth).
pub const LOAD_REST_SPEED: f64 = 0.005;
/// Without the simulated truth, the load is at rest when the accelerometer stays below this,
/// m/s^2: a 9 Hz ring of 5 mm/s is 0.28 m/s^2, five times the accelerometer's noise.
pub const LOAD_REST_ACCEL: f64 = 0.3;
/// The motor is at standstill below this estimated speed, m/s.
pub const MOTOR_STANDSTILL_SPEED: f64 = 1e-3;
/// A condition holds once it held for this long (longer than the load's period, 0.11-0.16 s).
pub const HOLD_FOR: Duration = Duration::from_millis(200);

/// Where the stop sequence got to, for the report.
#[derive(Debug, Clone, Default, Serialize)]
pub struct StopReport {
    /// The motor reached standstill (terminal axis state, zero reference speed).
    pub standstill: bool,
    /// The load came to rest before Disable.
    pub load_at_rest: bool,
    /// The drive reported its power stage off.
    pub torque_off: bool,
    /// A second interrupt asked for the drive's quick stop at once.
    pub quick_stop_requested: bool,
    /// Seconds the sequence took.
    pub took_s: f64,
    /// What the last telemetry record showed (for the report).
    pub last_state: Option<String>,
    pub last_v2: Option<f64>,
}

/// Sends a supervisor command; errors are the caller's to note (a dead trajectory process).
pub trait SendCommand {
    fn send(&mut self, kind: SupervisorCommandKind) -> anyhow::Result<u64>;
}

fn motor_at_standstill(t: &Telemetry) -> bool {
    matches!(
        t.axis_state(),
        Ok(AxisState::Stopped | AxisState::Holding | AxisState::Idle | AxisState::Fault)
    ) && t.v1_ref == 0.0
        && t.v1_est.abs() < MOTOR_STANDSTILL_SPEED
}

fn load_at_rest(t: &Telemetry) -> bool {
    if t.truth_valid == 1 {
        t.v2_true.abs() < LOAD_REST_SPEED
    } else {
        t.a2.abs() < LOAD_REST_ACCEL
    }
}

fn torque_off(t: &Telemetry) -> bool {
    let s = DriveStatus(t.drive_status);
    s.contains(DriveStatus::TORQUE_OFF) && !s.contains(DriveStatus::QUICK_STOPPING)
}

/// Telemetry older than this means the controller is silent (dead or frozen): nothing can be
/// watched through it, and the wait ends.
pub const SILENT_CONTROLLER: Duration = Duration::from_millis(200);

/// Waits until `ok` holds of every axis's newest telemetry for [`HOLD_FOR`], or `timeout`, or
/// `abort`, or the controller falls silent.
fn wait_until(
    recorder: &Recorder,
    timeout: Duration,
    abort: &dyn Fn() -> bool,
    ok: &dyn Fn(&Telemetry) -> bool,
) -> bool {
    let deadline = Instant::now() + timeout;
    let mut since: Option<Instant> = None;
    while Instant::now() < deadline && !abort() {
        let silent = recorder.last().is_none_or(|t| {
            flexaxis_rt::monotonic_ns().saturating_sub(t.t_ns) > SILENT_CONTROLLER.as_nanos() as u64
        });
        if silent {
            return false;
        }
        let records = recorder.last_of_every_axis();
        match records.first() {
            Some(_) if records.iter().all(ok) => {
                let s = *since.get_or_insert_with(Instant::now);
                if s.elapsed() >= HOLD_FOR {
                    return true;
                }
            }
            _ => since = None,
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    false
}

/// Brings the axis to rest and the drive's power off (see the module doc). `interrupts` counts
/// the user's Ctrl-C / SIGTERM so far; one more than `interrupts_at_start` asks for the quick
/// stop at once.
pub fn stop_axis(
    supervisor: &mut dyn SendCommand,
    recorder: &Recorder,
    interrupts: &dyn Fn() -> u32,
    interrupts_at_start: u32,
) -> StopReport {
    let started = Instant::now();
    let mut report = StopReport::default();
    let hurry = || interrupts() > interrupts_at_start;
    if let Err(e) = supervisor.send(SupervisorCommandKind::Stop) {
        tracing::error!("could not ask for the controlled stop: {e:#}");
    }
    report.standstill = wait_until(recorder, STANDSTILL_TIMEOUT, &hurry, &motor_at_standstill);
    if report.standstill && !hurry() {
        report.load_at_rest = wait_until(recorder, LOAD_REST_TIMEOUT, &hurry, &|t| {
            motor_at_standstill(t) && load_at_rest(t)
        });
    }
    if hurry() {
        report.quick_stop_requested = true;
        tracing::warn!("interrupted again: the drive's quick stop now");
    }
    if let Err(e) = supervisor.send(SupervisorCommandKind::Disable) {
        tracing::error!("could not ask for the power stage off: {e:#}");
    }
    report.torque_off = wait_until(recorder, TORQUE_OFF_TIMEOUT, &|| false, &torque_off);
    if let Some(t) = recorder.last() {
        report.last_state = t.axis_state().ok().map(|s| s.name().to_string());
        report.last_v2 = (t.truth_valid == 1).then_some(t.v2_true);
    }
    report.took_s = started.elapsed().as_secs_f64();
    report
}
