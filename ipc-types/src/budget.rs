//! The jitter budget's limits as data: what latency each law of an axis may see, derived
//! from its stability margin (`flexaxis_controller::budget` derives and checks them). Shared by
//! the launcher, which resolves them once into the run description, and the controller, which
//! enforces them. Plain data: no analysis, no check here.

use crate::LawKind;
use serde::{Deserialize, Serialize};

/// Latency limits of one law, ns.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LawBudget {
    /// No single cycle may exceed this.
    pub max_ns: u64,
    /// The window's percentile may not exceed this.
    pub percentile_ns: u64,
}

/// Which stability margin bounds a law's maximum: the smaller of the two.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MarginBound {
    /// The constant-delay margin (`flexaxis margin`).
    #[default]
    ConstantDelay,
    /// The jitter margin (`flexaxis margin --jitter`): the time-varying latency bound.
    Jitter,
}

impl MarginBound {
    pub fn name(self) -> &'static str {
        match self {
            MarginBound::ConstantDelay => "constant_delay",
            MarginBound::Jitter => "jitter",
        }
    }
}

/// The bound used for one law: the smaller of the constant-delay margin and the jitter margin
/// (a jitter margin of None, not analysed, leaves the constant-delay one; a None constant-delay
/// margin, unstable at zero latency, stays None).
pub fn bounding_margin(
    constant_s: Option<f64>,
    jitter_s: Option<f64>,
) -> (Option<f64>, MarginBound) {
    match (constant_s, jitter_s) {
        (Some(c), Some(j)) if j < c => (Some(j), MarginBound::Jitter),
        (c, _) => (c, MarginBound::ConstantDelay),
    }
}

/// The configured budget (`budget.json` of a run folder, which the controller process reads).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BudgetLimits {
    pub accfb: LawBudget,
    pub industrial: LawBudget,
    /// Percentile checked over the window, e.g. 0.99.
    pub percentile: f64,
    /// Window length, cycles.
    pub window: usize,
    /// This many deadline misses in a row stop the axis.
    pub max_consecutive_misses: u32,
    /// The stability margin of each law, s (None: unstable already at zero latency), which
    /// bounds its maximum: at most margin / `safety_factor`.
    pub accfb_margin_s: Option<f64>,
    pub industrial_margin_s: Option<f64>,
    /// The jitter margin of each law, s (`flexaxis margin --jitter`: the largest J such that
    /// every latency sequence in [0, J] is proven stable; None: not analysed or unstable).
    #[serde(default)]
    pub accfb_jitter_margin_s: Option<f64>,
    #[serde(default)]
    pub industrial_jitter_margin_s: Option<f64>,
    /// Which margin bounds each law's maximum (the smaller one).
    #[serde(default)]
    pub accfb_bound: MarginBound,
    #[serde(default)]
    pub industrial_bound: MarginBound,
    /// Safety factor applied to the margin.
    pub safety_factor: f64,
}

impl BudgetLimits {
    /// Budget from the constant-delay margins (s) of both laws alone (no jitter margin):
    /// [`BudgetLimits::from_all_margins`] with the jitter margins None.
    pub fn from_margins(
        accfb_margin_s: Option<f64>,
        industrial_margin_s: Option<f64>,
        safety_factor: f64,
    ) -> Self {
        Self::from_all_margins(
            [accfb_margin_s, None],
            [industrial_margin_s, None],
            safety_factor,
        )
    }

    /// Budget from each law's [constant-delay, jitter] margins (s): maximum = the smaller margin
    /// / safety_factor ([`bounding_margin`]), percentile limit = half the maximum. A law without
    /// a constant-delay margin (unstable at zero latency) gets a zero budget, so it is never
    /// allowed to run.
    pub fn from_all_margins(
        accfb: [Option<f64>; 2],
        industrial: [Option<f64>; 2],
        safety_factor: f64,
    ) -> Self {
        // Any latency sequence below the jitter margin is stable, so it bounds every sample;
        // a sustained latency is a constant one, so the window's percentile keeps half the
        // constant-delay budget (as before the jitter bound), never above the maximum.
        let law = |m: [Option<f64>; 2]| {
            let (bound, which) = bounding_margin(m[0], m[1]);
            let max_ns = bound.map_or(0, |m| (m / safety_factor * 1e9) as u64);
            let sustained_ns = m[0].map_or(0, |m| (m / safety_factor * 1e9) as u64 / 2);
            (
                LawBudget {
                    max_ns,
                    percentile_ns: sustained_ns.min(max_ns),
                },
                which,
            )
        };
        let (a, accfb_bound) = law(accfb);
        let (i, industrial_bound) = law(industrial);
        Self {
            accfb: a,
            industrial: i,
            percentile: 0.99,
            window: 1000,
            max_consecutive_misses: 3,
            accfb_margin_s: accfb[0],
            industrial_margin_s: industrial[0],
            accfb_jitter_margin_s: accfb[1],
            industrial_jitter_margin_s: industrial[1],
            accfb_bound,
            industrial_bound,
            safety_factor,
        }
    }

    /// The margin (s) that bounds `law`'s maximum and which one it is.
    pub fn bound_of(&self, law: LawKind) -> (Option<f64>, MarginBound) {
        match law {
            LawKind::Accfb => bounding_margin(self.accfb_margin_s, self.accfb_jitter_margin_s),
            LawKind::Industrial => {
                bounding_margin(self.industrial_margin_s, self.industrial_jitter_margin_s)
            }
        }
    }

    pub fn for_law(&self, law: LawKind) -> LawBudget {
        match law {
            LawKind::Accfb => self.accfb,
            LawKind::Industrial => self.industrial,
        }
    }
}
