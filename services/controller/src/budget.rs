//! The jitter budget: how much sensor-to-actuation latency each law may see, derived from the
//! stability margin, and the per-cycle check that degrades or stops the axis when it is broken.
//!
//! The margin analysis gives, per law, the largest constant latency at which the sampled loop is
//! still stable over the stroke and the model-error set ([`crate::margin`]), and the largest
//! interval [0, J] of time-varying latency it provably survives ([`crate::jitter`]). The budget
//! divides the smaller of the two by a safety factor (the analysis is linear) and records which
//! one bound it. Three limits are checked every
//! cycle: one sample above the maximum, a high percentile over a sliding window above its limit,
//! and consecutive deadline misses. Pure logic: fixed storage allocated in `new`, nothing in
//! `check` allocates, locks or reads a clock.

use ipc_types::LawKind;

pub use ipc_types::budget::{BudgetLimits, LawBudget};

/// What one cycle's check concluded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Ok,
    /// Acceleration feedback must hand over to the industrial loop.
    Degrade(BudgetBreach),
    /// The axis must make a controlled stop.
    Stop(BudgetBreach),
}

/// Which limit was broken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BudgetBreach {
    /// One latency sample above the maximum: (sample, limit) ns.
    Max { latency_ns: u64, limit_ns: u64 },
    /// The window percentile above its limit: (percentile value, limit) ns.
    Percentile { latency_ns: u64, limit_ns: u64 },
    /// Deadline misses in a row.
    DeadlineMisses { count: u32, limit: u32 },
}

/// Histogram bucket width for the sliding-window percentile, ns.
const BUCKET_NS: u64 = 10_000;
/// Buckets: 10 us wide up to 20 ms; everything above lands in the last one.
const BUCKETS: usize = 2000;

/// Sliding-window latency statistics and the budget check.
pub struct JitterBudget {
    limits: BudgetLimits,
    ring: Box<[u16]>,
    head: usize,
    filled: usize,
    buckets: Box<[u32]>,
    consecutive_misses: u32,
}

impl JitterBudget {
    pub fn new(limits: BudgetLimits) -> Self {
        let window = limits.window.max(1);
        Self {
            limits: BudgetLimits { window, ..limits },
            ring: vec![0; window].into_boxed_slice(),
            head: 0,
            filled: 0,
            buckets: vec![0; BUCKETS].into_boxed_slice(),
            consecutive_misses: 0,
        }
    }

    pub fn limits(&self) -> &BudgetLimits {
        &self.limits
    }

    fn bucket(latency_ns: u64) -> u16 {
        ((latency_ns / BUCKET_NS) as usize).min(BUCKETS - 1) as u16
    }

    /// Upper edge of the bucket holding the window's `percentile`, ns (0 while empty).
    pub fn window_percentile_ns(&self) -> u64 {
        if self.filled == 0 {
            return 0;
        }
        let rank =
            ((self.limits.percentile * self.filled as f64).ceil() as usize).clamp(1, self.filled);
        let mut seen = 0usize;
        for (i, &n) in self.buckets.iter().enumerate() {
            seen += n as usize;
            if seen >= rank {
                return (i as u64 + 1) * BUCKET_NS;
            }
        }
        BUCKETS as u64 * BUCKET_NS
    }

    /// Counts the deadlines the loop skipped before this cycle (0: on time), one by one: a
    /// stall of `n` periods is `n` misses in a row, and a cycle on time ends the run. Call
    /// every cycle, with or without a fresh frame. This many in a row stop the axis.
    pub fn on_cycle(&mut self, missed_periods: u32) -> Verdict {
        self.consecutive_misses = if missed_periods > 0 {
            self.consecutive_misses.saturating_add(missed_periods)
        } else {
            0
        };
        if self.consecutive_misses >= self.limits.max_consecutive_misses {
            let b = BudgetBreach::DeadlineMisses {
                count: self.consecutive_misses,
                limit: self.limits.max_consecutive_misses,
            };
            // Counted once per run of misses.
            self.consecutive_misses = 0;
            return Verdict::Stop(b);
        }
        Verdict::Ok
    }

    /// Records this cycle's loop latency (`AxisController`'s largest of the frame's age at
    /// use, the drive's end-to-end latency and its held-command age less one period) and
    /// checks the budget of the law in use. The percentile check waits for a full window.
    pub fn check(&mut self, latency_ns: u64, law: LawKind) -> Verdict {
        let b = Self::bucket(latency_ns);
        if self.filled == self.ring.len() {
            let old = self.ring[self.head] as usize;
            self.buckets[old] -= 1;
        } else {
            self.filled += 1;
        }
        self.ring[self.head] = b;
        self.buckets[b as usize] += 1;
        self.head = (self.head + 1) % self.ring.len();

        let budget = self.limits.for_law(law);
        let breach = if latency_ns > budget.max_ns {
            Some(BudgetBreach::Max {
                latency_ns,
                limit_ns: budget.max_ns,
            })
        } else if self.filled == self.ring.len() {
            let p = self.window_percentile_ns();
            (p > budget.percentile_ns).then_some(BudgetBreach::Percentile {
                latency_ns: p,
                limit_ns: budget.percentile_ns,
            })
        } else {
            None
        };
        match (breach, law) {
            (None, _) => Verdict::Ok,
            (Some(b), LawKind::Accfb) => Verdict::Degrade(b),
            (Some(b), LawKind::Industrial) => Verdict::Stop(b),
        }
    }

    /// Forgets the window (after a law change the old samples judged another budget).
    pub fn reset_window(&mut self) {
        self.ring.iter_mut().for_each(|v| *v = 0);
        self.buckets.iter_mut().for_each(|v| *v = 0);
        self.head = 0;
        self.filled = 0;
        self.consecutive_misses = 0;
    }
}

/// Why a configuration's budget was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BudgetError {
    /// An override beyond what the law's stability margin allows.
    #[error(
        "invalid `{key}` = {value_us} us: must be at most the {law} loop's {bound} margin \
         {margin_us:.1} us (the smaller of its constant-delay and jitter margins, `flexaxis \
         margin --jitter`) / budget.safety_factor {safety_factor} = {limit_us:.1} us"
    )]
    AboveMargin {
        key: &'static str,
        law: &'static str,
        /// Which margin bounds it: "constant-delay" or "jitter".
        bound: &'static str,
        value_us: f64,
        margin_us: f64,
        safety_factor: f64,
        limit_us: f64,
    },
    /// An override for a law that is unstable already at zero latency.
    #[error("invalid `{key}` = {value_us} us: the {law} loop is unstable already at zero latency (see `flexaxis margin`), so it may not run at all")]
    Unstable {
        key: &'static str,
        law: &'static str,
        value_us: f64,
    },
}

/// The run's budget from its configuration: for each law the smaller of the constant-delay and
/// the jitter margin of `flexaxis margin --jitter` (the configured plant, gains and sensors, over
/// `stroke_points` points and the model-error set) divided by `budget.safety_factor`, or a
/// `[budget]` override below it. Both
/// laws are always analysed; an override above margin / safety factor is refused, whatever
/// timing profile asked for it.
pub fn resolve(cfg: &ipc_types::Config, stroke_points: usize) -> Result<BudgetLimits, BudgetError> {
    resolve_loop(
        &LoopModel {
            plant: cfg.plant.params(),
            controller: cfg.controller.params(),
            sensors: cfg.sensors.params(),
        },
        &cfg.budget,
        stroke_points,
    )
}

/// What a budget is derived for: one flexible axis's loop (for an axis of a machine, its plant
/// spanning the stiffness its coupled axis gives it: `AxisParams::stiffness_span_plant`).
#[derive(Debug, Clone, Copy)]
pub struct LoopModel {
    pub plant: ipc_types::PlantParams,
    pub controller: ipc_types::ControllerParams,
    pub sensors: ipc_types::SensorParams,
}

/// As [`resolve`], for the loop `model` and the `[budget]` section `b`.
pub fn resolve_loop(
    model: &LoopModel,
    b: &ipc_types::config::BudgetSection,
    stroke_points: usize,
) -> Result<BudgetLimits, BudgetError> {
    let [accfb, industrial] = loop_margins(model, stroke_points);
    from_margins_and_section(accfb, industrial, b)
}

/// [constant-delay, jitter] margins, s, of each law of `model` ([accfb, industrial]) over
/// `stroke_points` stroke points and the model-error set; both are searched up to 20 ms
/// (acceleration feedback) and 50 ms (industrial).
pub fn loop_margins(model: &LoopModel, stroke_points: usize) -> [[Option<f64>; 2]; 2] {
    use crate::margin::{latency_limit, scenarios, MarginQuery};
    let plant = model.plant;
    let sc = scenarios(&plant, stroke_points.max(1));
    let margin_of = |law: LawKind, max_s: f64| {
        let q = MarginQuery {
            plant,
            controller: model.controller,
            sensors: model.sensors,
            law,
        };
        let constant = latency_limit(&q, &sc, max_s).latency_limit_s;
        // The jitter bound never exceeds the constant-delay margin (a constant latency is one of
        // the sequences it covers): no need to search past it.
        let jitter = constant.and_then(|c| crate::jitter::jitter_limit(&q, &sc, c).jitter_limit_s);
        [constant, jitter]
    };
    [
        margin_of(LawKind::Accfb, 0.02),
        margin_of(LawKind::Industrial, 0.05),
    ]
}

/// The budget of axis `i` of `machine`: a flexible axis's from its loop over the stiffness
/// range its coupled axis spans ([`resolve_loop`] on
/// [`ipc_types::machine::AxisParams::stiffness_span_plant`]); a rigid axis's from its
/// industrial loop on the rigid mass ([`crate::margin::rigid_latency_limit`]), with a zero
/// acceleration-feedback budget (it has no accelerometer loop; `b.accfb_max_us` does not apply
/// to it).
pub fn resolve_axis(
    machine: &ipc_types::machine::MachineParams,
    i: usize,
    b: &ipc_types::config::BudgetSection,
    stroke_points: usize,
) -> Result<BudgetLimits, BudgetError> {
    let axis = &machine.axes[i];
    match (&axis.plant, axis.stiffness_span_plant(machine)) {
        (_, Some(plant)) => resolve_loop(
            &LoopModel {
                plant,
                controller: axis.controller,
                sensors: axis.sensors,
            },
            b,
            stroke_points,
        ),
        (ipc_types::machine::AxisPlant::Rigid(r), None) => {
            let section = ipc_types::config::BudgetSection {
                accfb_max_us: None,
                ..*b
            };
            from_margins_and_section([None, None], rigid_margins(r, axis), &section)
        }
        (ipc_types::machine::AxisPlant::Flexible { .. }, None) => {
            unreachable!("a flexible axis always spans a plant")
        }
    }
}

/// [constant-delay, jitter] margins, s, of a rigid axis's industrial loop (its mass x 0.75 / 1 /
/// 1.25, searched up to 50 ms).
pub fn rigid_margins(
    r: &ipc_types::machine::RigidParams,
    axis: &ipc_types::machine::AxisParams,
) -> [Option<f64>; 2] {
    let constant = crate::margin::rigid_latency_limit(r, &axis.controller, &axis.sensors, 0.05)
        .latency_limit_s;
    let jitter = constant.and_then(|c| {
        crate::jitter::rigid_jitter_limit(r, &axis.controller, &axis.sensors, c).jitter_limit_s
    });
    [constant, jitter]
}

/// The budget of a loop whose [constant-delay, jitter] margins per law (s; constant-delay None:
/// unstable at any latency; jitter None: not analysed) are known: the smaller margin /
/// `b.safety_factor` per law, or `b`'s override below it.
pub fn from_margins_and_section(
    accfb: [Option<f64>; 2],
    industrial: [Option<f64>; 2],
    b: &ipc_types::config::BudgetSection,
) -> Result<BudgetLimits, BudgetError> {
    let mut limits = BudgetLimits::from_all_margins(accfb, industrial, b.safety_factor);
    let derived = limits;
    let overridden = |key: &'static str,
                      law: LawKind,
                      us: Option<f64>,
                      margins: [Option<f64>; 2]|
     -> Result<Option<LawBudget>, BudgetError> {
        let Some(us) = us else { return Ok(None) };
        let (margin_s, bound) = ipc_types::budget::bounding_margin(margins[0], margins[1]);
        let Some(m) = margin_s else {
            return Err(BudgetError::Unstable {
                key,
                law: law.name(),
                value_us: us,
            });
        };
        let limit_us = m / b.safety_factor * 1e6;
        // The derived maximum itself is written back as an override (config.toml of a run):
        // allow the rounding to whole ns.
        if us > limit_us + 1e-3 {
            return Err(BudgetError::AboveMargin {
                key,
                law: law.name(),
                bound: match bound {
                    ipc_types::budget::MarginBound::ConstantDelay => "constant-delay",
                    ipc_types::budget::MarginBound::Jitter => "jitter",
                },
                value_us: us,
                margin_us: m * 1e6,
                safety_factor: b.safety_factor,
                limit_us,
            });
        }
        let max_ns = (us * 1e3) as u64;
        Ok(Some(LawBudget {
            max_ns,
            percentile_ns: derived.for_law(law).percentile_ns.min(max_ns),
        }))
    };
    if let Some(l) = overridden("budget.accfb_max_us", LawKind::Accfb, b.accfb_max_us, accfb)? {
        limits.accfb = l;
    }
    if let Some(l) = overridden(
        "budget.industrial_max_us",
        LawKind::Industrial,
        b.industrial_max_us,
        industrial,
    )? {
        limits.industrial = l;
    }
    limits.percentile = b.percentile;
    limits.window = b.window as usize;
    limits.max_consecutive_misses = b.max_consecutive_misses;
    Ok(limits)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> BudgetLimits {
        let mut l = BudgetLimits::from_margins(Some(2e-3), Some(8e-3), 2.0);
        l.window = 100;
        l
    }

    #[test]
    fn the_smaller_margin_bounds_the_maximum_and_the_constant_one_the_percentile() {
        use ipc_types::budget::MarginBound;
        // accfb: jitter margin 1.4 ms below the constant 2.7 ms; industrial: constant smaller.
        let l = BudgetLimits::from_all_margins(
            [Some(2.7e-3), Some(1.4e-3)],
            [Some(8e-3), Some(9e-3)],
            2.0,
        );
        assert_eq!(l.accfb.max_ns, 700_000);
        assert_eq!(l.accfb_bound, MarginBound::Jitter);
        // Sustained latency: half the constant-delay budget, 675 us, below the maximum.
        assert_eq!(l.accfb.percentile_ns, 675_000);
        assert_eq!(l.industrial.max_ns, 4_000_000);
        assert_eq!(l.industrial_bound, MarginBound::ConstantDelay);
        assert_eq!(l.industrial.percentile_ns, 2_000_000);
        // A jitter margin far below the constant one: the percentile never exceeds the maximum.
        let l = BudgetLimits::from_all_margins([Some(2.7e-3), Some(0.5e-3)], [None, None], 2.0);
        assert_eq!(l.accfb.percentile_ns, l.accfb.max_ns);
        assert_eq!(l.industrial.max_ns, 0);
        // An override above the jitter bound is refused naming that bound.
        let section = ipc_types::config::BudgetSection {
            accfb_max_us: Some(900.0),
            ..Default::default()
        };
        let e =
            from_margins_and_section([Some(2.7e-3), Some(1.4e-3)], [Some(8e-3), None], &section)
                .unwrap_err()
                .to_string();
        assert!(e.contains("jitter") && e.contains("700.0 us"), "{e}");
        let section = ipc_types::config::BudgetSection {
            accfb_max_us: Some(600.0),
            ..Default::default()
        };
        let l =
            from_margins_and_section([Some(2.7e-3), Some(1.4e-3)], [Some(8e-3), None], &section)
                .unwrap();
        assert_eq!((l.accfb.max_ns, l.accfb.percentile_ns), (600_000, 600_000));
    }

    #[test]
    fn derived_from_the_margin_by_the_safety_factor() {
        let l = BudgetLimits::from_margins(Some(2e-3), None, 2.0);
        assert_eq!(l.accfb.max_ns, 1_000_000);
        assert_eq!(l.accfb.percentile_ns, 500_000);
        assert_eq!(l.industrial.max_ns, 0);
    }

    #[test]
    fn within_budget_is_ok() {
        let mut b = JitterBudget::new(limits());
        for _ in 0..1000 {
            assert_eq!(b.check(200_000, LawKind::Accfb), Verdict::Ok);
        }
        assert_eq!(b.window_percentile_ns(), 210_000);
    }

    #[test]
    fn one_sample_over_the_maximum_degrades_accfb_and_stops_industrial() {
        let mut b = JitterBudget::new(limits());
        assert!(matches!(
            b.check(1_000_001, LawKind::Accfb),
            Verdict::Degrade(BudgetBreach::Max {
                latency_ns: 1_000_001,
                limit_ns: 1_000_000
            })
        ));
        assert!(matches!(
            b.check(4_000_001, LawKind::Industrial),
            Verdict::Stop(BudgetBreach::Max { .. })
        ));
        assert_eq!(b.check(3_000_000, LawKind::Industrial), Verdict::Ok);
    }

    #[test]
    fn percentile_over_a_full_window() {
        let mut b = JitterBudget::new(limits());
        // 98 samples at 100 us, then samples at 700 us (below the 1 ms max, above the 500 us p99
        // limit): the p99 of 100 samples is the 99th, so the second slow sample trips it.
        for _ in 0..98 {
            assert_eq!(b.check(100_000, LawKind::Accfb), Verdict::Ok);
        }
        assert_eq!(b.check(700_000, LawKind::Accfb), Verdict::Ok);
        assert!(matches!(
            b.check(700_000, LawKind::Accfb),
            Verdict::Degrade(BudgetBreach::Percentile { .. })
        ));
        // Old slow samples leave the window again.
        b.reset_window();
        for _ in 0..200 {
            assert_eq!(b.check(100_000, LawKind::Accfb), Verdict::Ok);
        }
    }

    #[test]
    fn missed_periods_count_one_by_one() {
        let mut b = JitterBudget::new(limits());
        // One cycle late by one period, then on time: the run of misses is over.
        assert_eq!(b.on_cycle(1), Verdict::Ok);
        assert_eq!(b.on_cycle(0), Verdict::Ok);
        assert_eq!(b.on_cycle(2), Verdict::Ok);
        assert_eq!(
            b.on_cycle(1),
            Verdict::Stop(BudgetBreach::DeadlineMisses { count: 3, limit: 3 })
        );
        // A single stall of 50 periods is 50 misses in a row, not one.
        let mut b = JitterBudget::new(limits());
        assert_eq!(
            b.on_cycle(50),
            Verdict::Stop(BudgetBreach::DeadlineMisses {
                count: 50,
                limit: 3
            })
        );
        assert_eq!(b.on_cycle(0), Verdict::Ok);
    }

    #[test]
    fn sliding_window_percentile_matches_a_sort() {
        let mut b = JitterBudget::new(limits());
        let mut all = Vec::new();
        let mut x: u64 = 12345;
        for _ in 0..537 {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let lat = (x >> 33) % 900_000;
            all.push(lat);
            b.check(lat, LawKind::Industrial);
        }
        let mut last: Vec<u64> = all[all.len() - 100..].to_vec();
        last.sort_unstable();
        let p99 = last[98];
        let got = b.window_percentile_ns();
        assert!(got > p99 && got <= p99 + BUCKET_NS, "p99 {p99} got {got}");
    }
}
