//! Fault injection on the I/O side, and the drive's own sensor checks.
//!
//! Two parts, used by the I/O loop at every sample instant:
//! - [`SensorChecks`] is what a real drive does with its own sensors, always on: an accelerometer
//!   that reads NaN or sits at its rail ([`ACCEL_FULL_SCALE`]) is flagged
//!   `FaultFlags::ACCELEROMETER` and its value replaced by 0 (never passed on as a measurement);
//!   an encoder count that is not finite or steps further between two samples than the axis can
//!   travel (`Limits::SPEED_MAX` times the interval) is flagged `FaultFlags::ENCODER`, latched
//!   for the life of the process (the position reference is lost). A stuck or silent
//!   accelerometer and a frozen count look plausible to the drive: the controller's
//!   plausibility checks catch those.
//! - [`IoFaults`] corrupts readings and frames as a scenario says (stuck, dropped-out,
//!   saturated, biased, noisy or NaN accelerometer; encoder jump or frozen count; laser out of
//!   range; frames dropped, delayed or repeated) and gives the extra sleep of the I/O loop's
//!   timing faults. Without a scenario ([`IoFaults::none`]) it does nothing.
//!
//! On a machine of several axes the sensor faults act on ONE axis, the one their `axis` key
//! names (the first axis without it; the name is resolved against the machine's axis names
//! when the faults are built, [`IoFaults::new`]), and each axis's drive has its own
//! [`SensorChecks`]. The frame faults (dropped, delayed, repeated) and the loop's timing
//! faults act on the whole [`MachineFrame`]: every axis's frame of a sample instant is one
//! sample.
//!
//! Everything is preallocated in the constructors; the per-sample calls do not allocate, block
//! or format. This module must not decide what the controller does with a flagged frame.

use crate::sensors::SensorReading;
use ipc_types::faults::{
    DelaySchedule, Fault, FaultKind, FaultSite, Scenario, ScenarioError, StartClock,
};
use ipc_types::machine::MAX_AXES;
use ipc_types::messages::{FaultFlags, Limits, MachineFrame};
use ipc_types::summary::{FaultSummary, InjectedFault};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// Range of the load accelerometer, m/s^2 (+-50 g): a reading at or beyond it is the rail.
pub const ACCEL_FULL_SCALE: f64 = 490.0;
/// Machine frames a delay fault can hold at once (0.1 s at 1 kHz plus slack); more are dropped.
pub const PENDING_FRAMES: usize = 128;

/// The drive's checks of its own sensors. See the module doc.
#[derive(Debug, Clone, Copy)]
pub struct SensorChecks {
    speed_max: f64,
    last_x1: f64,
    last_t_ns: u64,
    encoder_latched: bool,
    /// Samples flagged, per sensor.
    pub accel_flagged: u64,
    pub encoder_flagged: u64,
}

impl Default for SensorChecks {
    fn default() -> Self {
        Self::new(Limits::SPEED_MAX)
    }
}

impl SensorChecks {
    /// Checks against a largest plausible speed `speed_max`, m/s.
    pub fn new(speed_max: f64) -> Self {
        Self {
            speed_max,
            last_x1: f64::NAN,
            last_t_ns: 0,
            encoder_latched: false,
            accel_flagged: 0,
            encoder_flagged: 0,
        }
    }

    /// Checks the reading of sample instant `t_ns`, repairs what must not travel (NaN, rail
    /// values) and returns the `FaultFlags` bits to report.
    #[inline]
    pub fn check(&mut self, t_ns: u64, r: &mut SensorReading) -> u32 {
        let mut bits = 0;
        if !r.a2.is_finite() || r.a2.abs() >= ACCEL_FULL_SCALE {
            bits |= FaultFlags::ACCELEROMETER;
            r.a2 = 0.0;
            self.accel_flagged += 1;
        }
        if !r.x1.is_finite() {
            self.encoder_latched = true;
            r.x1 = if self.last_x1.is_finite() {
                self.last_x1
            } else {
                0.0
            };
        } else if self.last_t_ns != 0 && t_ns > self.last_t_ns {
            // Farthest the axis can travel in the interval at its largest plausible speed.
            let reach = self.speed_max * (t_ns - self.last_t_ns) as f64 * 1e-9;
            if (r.x1 - self.last_x1).abs() > reach {
                self.encoder_latched = true;
            }
        }
        self.last_x1 = r.x1;
        self.last_t_ns = t_ns;
        if self.encoder_latched {
            bits |= FaultFlags::ENCODER;
            self.encoder_flagged += 1;
        }
        bits
    }
}

/// What to do with the frame of one sample instant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameAction {
    Publish,
    /// Not published at all.
    Drop,
    /// Published at the first I/O wake-up at or after this instant, ns.
    DelayUntil(u64),
    /// Published twice (the copy has the same sequence number).
    Twice,
}

#[derive(Debug, Clone)]
struct Armed {
    fault: Fault,
    /// The axis a sensor fault acts on (index into the machine's axes).
    axis: usize,
    /// Value latched at onset (stuck accelerometer, frozen count), NaN before.
    held: f64,
    /// Samples (or frames) this fault changed.
    hits: u64,
}

/// The scenario's I/O faults. See the module doc.
pub struct IoFaults {
    armed: Vec<Armed>,
    clock: Option<StartClock>,
    delay: Option<DelaySchedule>,
    rng: ChaCha8Rng,
    /// The drive's own checks, per axis.
    checks: [SensorChecks; MAX_AXES],
    /// Axis names for the summary (empty without a scenario).
    axis_names: Vec<String>,
    /// Held frames, a ring of [`PENDING_FRAMES`] (allocated once, in the constructor).
    pending: Box<[MachineFrame]>,
    pending_due: [u64; PENDING_FRAMES],
    pending_head: usize,
    pending_len: usize,
    pending_overflow: u64,
    loop_delays: u64,
}

impl Default for IoFaults {
    fn default() -> Self {
        Self::none()
    }
}

impl IoFaults {
    /// No fault injected; the drive's own checks still run (on every axis).
    pub fn none() -> Self {
        Self {
            armed: Vec::new(),
            clock: None,
            delay: None,
            rng: ChaCha8Rng::seed_from_u64(0),
            checks: [SensorChecks::default(); MAX_AXES],
            axis_names: Vec::new(),
            pending: vec![MachineFrame::empty(0, 0); PENDING_FRAMES].into_boxed_slice(),
            pending_due: [0; PENDING_FRAMES],
            pending_head: 0,
            pending_len: 0,
            pending_overflow: 0,
            loop_delays: 0,
        }
    }

    /// The I/O faults of `scenario` on the machine of axes `axis_names` (in axis order), timed
    /// by `clock`; noise and jitter seeded with `seed`. Refuses a fault whose `axis` is none of
    /// `axis_names` ([`Scenario::axis_indices`]: naming the fault, the field and the names).
    pub fn new<S: AsRef<str>>(
        scenario: &Scenario,
        clock: StartClock,
        seed: u64,
        axis_names: &[S],
    ) -> Result<Self, ScenarioError> {
        let axes = scenario.axis_indices(axis_names)?;
        let mut s = Self::none();
        s.armed = scenario
            .faults
            .iter()
            .zip(axes)
            .filter(|(f, _)| f.kind.site() == FaultSite::Io && f.kind.spec().loop_delay.is_none())
            .map(|(f, axis)| Armed {
                fault: f.clone(),
                axis,
                held: f64::NAN,
                hits: 0,
            })
            .collect();
        s.axis_names = axis_names.iter().map(|n| n.as_ref().to_string()).collect();
        let delay = DelaySchedule::at_site(scenario, FaultSite::Io, seed);
        s.delay = (!delay.is_empty()).then_some(delay);
        s.rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_fa17);
        s.clock = Some(clock);
        Ok(s)
    }

    /// Whether a scenario with I/O faults is loaded.
    pub fn is_active(&self) -> bool {
        !self.armed.is_empty() || self.delay.is_some()
    }

    /// The drive's own sensor checks of axis `axis`.
    pub fn checks(&self, axis: usize) -> &SensorChecks {
        &self.checks[axis]
    }

    #[inline]
    fn since_start(&self, now_ns: u64) -> Option<u64> {
        self.clock.as_ref().and_then(|c| c.since_start(now_ns))
    }

    /// Applies the sensor faults of axis `axis` to its reading of sample instant `t_ns`, then
    /// that axis's drive's own checks; returns the `FaultFlags` bits its drive reports.
    #[inline]
    pub fn sense(&mut self, axis: usize, t_ns: u64, r: &mut SensorReading) -> u32 {
        if let Some(t) = self.since_start(t_ns) {
            for i in 0..self.armed.len() {
                if self.armed[i].axis != axis || !self.armed[i].fault.active(t) {
                    continue;
                }
                let noise: f64 = if self.armed[i].fault.kind == FaultKind::AccelNoise {
                    self.rng.sample(StandardNormal)
                } else {
                    0.0
                };
                let a = &mut self.armed[i];
                let m = a.fault.magnitude;
                let hit = match a.fault.kind {
                    FaultKind::AccelStuck => {
                        if a.held.is_nan() {
                            a.held = r.a2;
                        }
                        r.a2 = a.held;
                        true
                    }
                    FaultKind::AccelDropout => {
                        r.a2 = 0.0;
                        true
                    }
                    FaultKind::AccelSaturated => {
                        r.a2 = if r.a2 < 0.0 { -m } else { m };
                        true
                    }
                    FaultKind::AccelBias => {
                        r.a2 += m;
                        true
                    }
                    FaultKind::AccelNoise => {
                        r.a2 += m * noise;
                        true
                    }
                    FaultKind::AccelNan => {
                        r.a2 = f64::NAN;
                        true
                    }
                    FaultKind::EncoderJump => {
                        r.x1 += m;
                        true
                    }
                    FaultKind::EncoderFrozen => {
                        if a.held.is_nan() {
                            a.held = r.x1;
                        }
                        r.x1 = a.held;
                        true
                    }
                    FaultKind::LaserOutOfRange => {
                        r.laser = None;
                        true
                    }
                    _ => false,
                };
                if hit {
                    a.hits += 1;
                }
            }
        }
        self.checks[axis].check(t_ns, r)
    }

    /// What to do with the machine frame sampled at `t_ns` (every axis's frame at once).
    #[inline]
    pub fn frame_action(&mut self, t_ns: u64) -> FrameAction {
        let Some(t) = self.since_start(t_ns) else {
            return FrameAction::Publish;
        };
        let mut action = FrameAction::Publish;
        for a in self.armed.iter_mut() {
            if !a.fault.active(t) {
                continue;
            }
            let this = match a.fault.kind {
                FaultKind::FramesDropped => FrameAction::Drop,
                FaultKind::FramesDelayed => {
                    FrameAction::DelayUntil(t_ns + (a.fault.magnitude * 1e9) as u64)
                }
                FaultKind::FramesRepeated => FrameAction::Twice,
                _ => continue,
            };
            a.hits += 1;
            // Several frame faults at once: dropping wins, then delaying.
            action = match (action, this) {
                (FrameAction::Drop, _) | (_, FrameAction::Drop) => FrameAction::Drop,
                (FrameAction::DelayUntil(x), FrameAction::DelayUntil(y)) => {
                    FrameAction::DelayUntil(x.max(y))
                }
                (FrameAction::DelayUntil(x), _) | (_, FrameAction::DelayUntil(x)) => {
                    FrameAction::DelayUntil(x)
                }
                (_, other) => other,
            };
        }
        action
    }

    /// Holds `frame` until `due_ns`; false (and counted) when the holding buffer is full.
    pub fn hold(&mut self, frame: &MachineFrame, due_ns: u64) -> bool {
        if self.pending_len == PENDING_FRAMES {
            self.pending_overflow += 1;
            return false;
        }
        let i = (self.pending_head + self.pending_len) % PENDING_FRAMES;
        self.pending[i] = *frame;
        self.pending_due[i] = due_ns;
        self.pending_len += 1;
        true
    }

    /// The oldest held frame due at `now_ns`, if any (frames leave in sampling order).
    #[inline]
    pub fn pop_due(&mut self, now_ns: u64) -> Option<MachineFrame> {
        if self.pending_len == 0 || self.pending_due[self.pending_head] > now_ns {
            return None;
        }
        let f = self.pending[self.pending_head];
        self.pending_head = (self.pending_head + 1) % PENDING_FRAMES;
        self.pending_len -= 1;
        Some(f)
    }

    /// Extra sleep of the I/O loop's timing faults at `now_ns`, ns.
    #[inline]
    pub fn loop_delay_ns(&mut self, now_ns: u64) -> u64 {
        let since = self.since_start(now_ns);
        match self.delay.as_mut() {
            Some(d) => {
                let x = d.extra_ns(since);
                if x > 0 {
                    self.loop_delays += 1;
                }
                x
            }
            None => 0,
        }
    }

    /// What was injected and flagged, for `io_summary.json`: the drive's own checks of the
    /// first axis at the top level (as for a single axis); a sensor fault names its axis.
    pub fn summary(&self) -> FaultSummary {
        let injected = self
            .armed
            .iter()
            .map(|a| InjectedFault {
                name: a.fault.name.clone(),
                kind: a.fault.kind.name().to_string(),
                hits: a.hits,
                axis: a.fault.kind.spec().sensor.then(|| {
                    self.axis_names
                        .get(a.axis)
                        .cloned()
                        .unwrap_or_else(|| a.axis.to_string())
                }),
            })
            .collect();
        FaultSummary {
            injected,
            loop_delays: self.loop_delays,
            delayed_frames_overflow: self.pending_overflow,
            accel_flagged: self.checks[0].accel_flagged,
            encoder_flagged: self.checks[0].encoder_flagged,
            t0_ns: self.clock.as_ref().map_or(0, StartClock::t0_ns),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn reading(x1: f64, a2: f64) -> SensorReading {
        SensorReading {
            x1,
            v1: 0.0,
            v1_valid: false,
            a2,
            laser: Some(x1),
        }
    }

    fn scenario(kind: &str, magnitude: f64, at_s: f64, duration_s: f64) -> Scenario {
        Scenario::from_toml_str(&format!(
            "[[fault]]\nname = \"f\"\nkind = \"{kind}\"\nat_s = {at_s}\nduration_s = {duration_s}\nmagnitude = {magnitude}\nexpect = \"continue\"\n"
        ))
        .unwrap()
    }

    const MS: u64 = 1_000_000;

    #[test]
    fn checks_flag_nan_and_rail_accelerometer_and_zero_it() {
        let mut c = SensorChecks::default();
        let mut r = reading(0.0, f64::NAN);
        assert_eq!(c.check(MS, &mut r), FaultFlags::ACCELEROMETER);
        assert_eq!(r.a2, 0.0);
        let mut r = reading(0.0, -ACCEL_FULL_SCALE);
        assert_eq!(c.check(2 * MS, &mut r), FaultFlags::ACCELEROMETER);
        let mut r = reading(0.0, 400.0);
        assert_eq!(c.check(3 * MS, &mut r), 0);
        assert_eq!(r.a2, 400.0);
    }

    #[test]
    fn checks_latch_an_encoder_step_beyond_reach() {
        let mut c = SensorChecks::new(10.0);
        assert_eq!(c.check(MS, &mut reading(0.1, 0.0)), 0);
        // 10 m/s x 1 ms = 10 mm of reach: 9 mm passes, 11 mm more does not.
        assert_eq!(c.check(2 * MS, &mut reading(0.109, 0.0)), 0);
        assert_eq!(
            c.check(3 * MS, &mut reading(0.120, 0.0)),
            FaultFlags::ENCODER
        );
        // Latched even once the count is plausible again.
        assert_eq!(
            c.check(4 * MS, &mut reading(0.120, 0.0)),
            FaultFlags::ENCODER
        );
    }

    proptest! {
        #[test]
        fn checks_never_flag_a_plausible_trajectory(v in -9.9f64..9.9, a in -480.0f64..480.0, n in 2usize..200) {
            let mut c = SensorChecks::new(10.0);
            for k in 0..n {
                let t = (k as u64 + 1) * MS;
                let mut r = reading(0.5 + v * k as f64 * 1e-3 * 0.01, a);
                prop_assert_eq!(c.check(t, &mut r), 0);
            }
        }
    }

    #[test]
    fn no_scenario_changes_nothing() {
        let mut f = IoFaults::none();
        let mut r = reading(0.3, 1.5);
        assert_eq!(f.sense(0, MS, &mut r), 0);
        assert_eq!(r, reading(0.3, 1.5));
        assert_eq!(f.frame_action(MS), FrameAction::Publish);
        assert_eq!(f.loop_delay_ns(MS), 0);
    }

    #[test]
    fn sensor_faults_act_only_in_their_window() {
        let t0 = 1_000 * MS;
        let mut f = IoFaults::new(
            &scenario("accel_stuck", 0.0, 0.01, 0.01),
            StartClock::fixed(t0),
            1,
            &["x"],
        )
        .unwrap();
        let mut r = reading(0.0, 1.0);
        f.sense(0, t0 + 9 * MS, &mut r);
        assert_eq!(r.a2, 1.0);
        let mut r = reading(0.0, 2.0);
        f.sense(0, t0 + 10 * MS, &mut r);
        assert_eq!(r.a2, 2.0, "stuck at its value at onset");
        let mut r = reading(0.0, 3.0);
        f.sense(0, t0 + 15 * MS, &mut r);
        assert_eq!(r.a2, 2.0);
        let mut r = reading(0.0, 4.0);
        f.sense(0, t0 + 20 * MS, &mut r);
        assert_eq!(r.a2, 4.0, "window closed");
    }

    #[test]
    fn each_sensor_kind_does_what_it_says() {
        let t0 = MS;
        let at = t0 + 5 * MS;
        let run = |kind: &str, m: f64, r: SensorReading| {
            let mut f = IoFaults::new(
                &scenario(kind, m, 0.0, 0.0),
                StartClock::fixed(t0),
                3,
                &["x"],
            )
            .unwrap();
            let mut r = r;
            let bits = f.sense(0, at, &mut r);
            (r, bits)
        };
        let (r, bits) = run("accel_nan", 0.0, reading(0.2, 1.0));
        assert_eq!((r.a2, bits), (0.0, FaultFlags::ACCELEROMETER));
        let (r, bits) = run("accel_saturated", 490.0, reading(0.2, -1.0));
        assert_eq!((r.a2, bits), (0.0, FaultFlags::ACCELEROMETER));
        let (r, bits) = run("accel_dropout", 0.0, reading(0.2, 1.0));
        assert_eq!(
            (r.a2, bits),
            (0.0, 0),
            "a silent accelerometer looks plausible"
        );
        let (r, _) = run("accel_bias", 2.5, reading(0.2, 1.0));
        assert_eq!(r.a2, 3.5);
        let (r, _) = run("laser_out_of_range", 0.0, reading(0.2, 1.0));
        assert_eq!(r.laser, None);
        // A jump needs a previous sample to be seen.
        let mut f = IoFaults::new(
            &scenario("encoder_jump", 0.05, 0.002, 0.0),
            StartClock::fixed(t0),
            3,
            &["x"],
        )
        .unwrap();
        assert_eq!(f.sense(0, t0 + MS, &mut reading(0.2, 0.0)), 0);
        let mut r = reading(0.2, 0.0);
        assert_eq!(f.sense(0, t0 + 2 * MS, &mut r), FaultFlags::ENCODER);
        assert!((r.x1 - 0.25).abs() < 1e-12);
        let mut f = IoFaults::new(
            &scenario("encoder_frozen", 0.0, 0.0, 0.0),
            StartClock::fixed(t0),
            3,
            &["x"],
        )
        .unwrap();
        let mut r = reading(0.2, 0.0);
        f.sense(0, t0 + MS, &mut r);
        let mut r = reading(0.21, 0.0);
        assert_eq!(
            f.sense(0, t0 + 2 * MS, &mut r),
            0,
            "a frozen count looks plausible"
        );
        assert_eq!(r.x1, 0.2);
    }

    #[test]
    fn a_sensor_fault_acts_on_its_axis_only_and_an_unknown_axis_is_refused() {
        let t0 = MS;
        let text = "[[fault]]\nname = \"yb\"\nkind = \"accel_bias\"\nmagnitude = 2.0\naxis = \"y\"\nexpect = \"continue\"\n";
        let s = Scenario::from_toml_str(text).unwrap();
        let mut f = IoFaults::new(&s, StartClock::fixed(t0), 1, &["x", "y", "z"]).unwrap();
        let mut rs = [reading(0.1, 1.0), reading(0.2, 1.0), reading(0.3, 1.0)];
        for (i, r) in rs.iter_mut().enumerate() {
            f.sense(i, t0 + MS, r);
        }
        assert_eq!([rs[0].a2, rs[1].a2, rs[2].a2], [1.0, 3.0, 1.0]);
        assert_eq!(f.summary().injected[0].axis.as_deref(), Some("y"));
        // Each axis has its own encoder check: a step on z latches z only.
        let mut z = reading(0.3 + 0.5, 1.0);
        assert_eq!(f.sense(2, t0 + 2 * MS, &mut z), FaultFlags::ENCODER);
        let mut x = reading(0.1, 1.0);
        assert_eq!(f.sense(0, t0 + 2 * MS, &mut x), 0);
        assert_eq!(
            (f.checks(0).encoder_flagged, f.checks(2).encoder_flagged),
            (0, 1)
        );

        let e = IoFaults::new(&s, StartClock::fixed(t0), 1, &["x"])
            .err()
            .unwrap();
        let msg = e.to_string();
        assert!(
            msg.contains("`yb`") && msg.contains("`axis`") && msg.contains("\"x\""),
            "{msg}"
        );
    }

    #[test]
    fn noise_burst_has_its_rms() {
        let t0 = MS;
        let mut f = IoFaults::new(
            &scenario("accel_noise", 5.0, 0.0, 30.0),
            StartClock::fixed(t0),
            9,
            &["x"],
        )
        .unwrap();
        let n = 20_000;
        let mut sum2 = 0.0;
        for k in 0..n {
            let mut r = reading(0.0, 0.0);
            f.sense(0, t0 + k * MS, &mut r);
            sum2 += r.a2 * r.a2;
        }
        let rms = (sum2 / n as f64).sqrt();
        assert!((rms - 5.0).abs() < 0.2, "rms {rms}");
    }

    #[test]
    fn frame_faults_and_the_holding_buffer() {
        let t0 = MS;
        let mut f = IoFaults::new(
            &scenario("frames_dropped", 0.0, 0.0, 0.002),
            StartClock::fixed(t0),
            1,
            &["x"],
        )
        .unwrap();
        assert_eq!(f.frame_action(t0), FrameAction::Drop);
        assert_eq!(f.frame_action(t0 + 2 * MS), FrameAction::Publish);
        let mut f = IoFaults::new(
            &scenario("frames_repeated", 0.0, 0.0, 0.0),
            StartClock::fixed(t0),
            1,
            &["x"],
        )
        .unwrap();
        assert_eq!(f.frame_action(t0), FrameAction::Twice);
        let mut f = IoFaults::new(
            &scenario("frames_delayed", 0.0015, 0.0, 0.0),
            StartClock::fixed(t0),
            1,
            &["x"],
        )
        .unwrap();
        assert_eq!(f.frame_action(t0), FrameAction::DelayUntil(t0 + 1_500_000));
        for k in 0..3u64 {
            let frame = MachineFrame::empty(k + 1, 0);
            assert!(f.hold(&frame, 10 + k));
        }
        assert_eq!(f.pop_due(9), None);
        assert_eq!(f.pop_due(11).map(|x| x.seq), Some(1));
        assert_eq!(f.pop_due(11).map(|x| x.seq), Some(2));
        assert_eq!(f.pop_due(11), None);
        assert_eq!(f.pop_due(100).map(|x| x.seq), Some(3));
        for _ in 0..PENDING_FRAMES {
            assert!(f.hold(&MachineFrame::empty(0, 0), 0));
        }
        assert!(!f.hold(&MachineFrame::empty(0, 0), 0));
    }

    #[test]
    fn loop_delay_follows_the_schedule() {
        let t0 = MS;
        let mut f = IoFaults::new(
            &scenario("io_latency", 0.001, 0.01, 0.01),
            StartClock::fixed(t0),
            1,
            &["x"],
        )
        .unwrap();
        assert_eq!(f.loop_delay_ns(t0), 0);
        assert_eq!(f.loop_delay_ns(t0 + 10 * MS), MS);
        assert_eq!(f.loop_delay_ns(t0 + 20 * MS), 0);
        let mut before = IoFaults::new(
            &scenario("io_latency", 0.001, 0.0, 0.0),
            StartClock::fixed(0),
            1,
            &["x"],
        )
        .unwrap();
        assert_eq!(
            before.loop_delay_ns(5 * MS),
            0,
            "nothing before the start is known"
        );
    }
}
