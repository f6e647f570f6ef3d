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
    /// Safety factor applied to the margin.
    pub safety_factor: f64,
}

impl BudgetLimits {
    /// Budget from the margins (s) of both laws: maximum = margin / safety_factor, percentile
    /// limit = half the maximum. A law without a margin (unstable at zero latency) gets a zero
    /// budget, so it is never allowed to run.
    pub fn from_margins(
        accfb_margin_s: Option<f64>,
        industrial_margin_s: Option<f64>,
        safety_factor: f64,
    ) -> Self {
        let law = |m: Option<f64>| {
            let max_ns = m.map_or(0, |m| (m / safety_factor * 1e9) as u64);
            LawBudget {
                max_ns,
                percentile_ns: max_ns / 2,
            }
        };
        Self {
            accfb: law(accfb_margin_s),
            industrial: law(industrial_margin_s),
            percentile: 0.99,
            window: 1000,
            max_consecutive_misses: 3,
            accfb_margin_s,
            industrial_margin_s,
            safety_factor,
        }
    }

    pub fn for_law(&self, law: LawKind) -> LawBudget {
        match law {
            LawKind::Accfb => self.accfb,
            LawKind::Industrial => self.industrial,
        }
    }
}
