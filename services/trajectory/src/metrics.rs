//! The metrics of a move (NOTES "Metrics of a move"), computed from a recorded trace.
//!
//! Owns the definitions below; it must not run anything or read files.
//!
//! Conventions (D = target, times relative to the move start `t_move_start`; samples before
//! it are ignored; the start position is x2_ref at the first sample; s = +1 if D >= start, -1
//! otherwise; lengths in metres, the band widths X in millimetres only in the key names):
//! - crossings are linearly interpolated between the two samples around them;
//! - `t_ref_end`: time of the first sample from which x2_ref stays within 1e-9 m of D to the end
//!   of the record (not interpolated); null if the last sample is outside;
//! - `m_t95` / `l_t95`: first time s (x - start) >= 0.95 |D - start| (motor x1 / load x2); the
//!   first sample's time if it already holds (a zero move); null if never;
//! - `*_reach_X`: first time |x - D| <= X (interpolated on the band edge last outside); null if
//!   never;
//! - `*_settle_X`: the time of the last exit from the band, interpolated between the last
//!   sample outside and the next; the first sample's time (0) if the record is always inside;
//!   null if the last sample is outside;
//! - `*_overshoot`: max of s (x - D), i.e. max(x) - D for a positive move, D - min(x) for a
//!   negative one; negative if the target is never reached;
//! - `res_pp`, `res_pp_1s`: max(x2) - min(x2) over samples in [t_ref_end, t_ref_end + 0.5 s]
//!   (resp. 1 s); null if t_ref_end is null or the record ends before the window does;
//! - `res_amp`: max |x2 - D| over samples at t >= t_ref_end; null if t_ref_end is null;
//! - `e1_max`, `e2_max`: max |x1_ref - x1|, |x2_ref - x2| over the record; `e1_rms`, `e2_rms`:
//!   root mean square over the samples in [0, t_ref_end + 0.5 s] (whole record if t_ref_end is
//!   null; uniform sampling assumed);
//! - `u_max`, `a1ref_max`: max |u|, max |x1''_ref| over the record.
//!
//! Every value is an `Option`: all are null for a record without samples after the move start.

/// Views of the recorded signals, one value per sample, all the same length.
#[derive(Debug, Clone, Copy)]
pub struct TraceView<'a> {
    /// Sample times, s (increasing).
    pub t: &'a [f64],
    pub x1: &'a [f64],
    pub x2: &'a [f64],
    pub x1_ref: &'a [f64],
    pub x2_ref: &'a [f64],
    /// Applied force, N.
    pub u: &'a [f64],
    pub a1_ref: &'a [f64],
}

/// Band half-widths of the reach and settle metrics, mm (key suffixes).
pub const BANDS_MM: [f64; 4] = [0.05, 0.2, 0.5, 1.0];
/// x2_ref within this of D counts as ended, m.
pub const REF_END_TOL: f64 = 1e-9;
/// Residual windows after t_ref_end, s (`res_pp`, `res_pp_1s`).
pub const RES_WINDOW: f64 = 0.5;
pub const RES_WINDOW_LONG: f64 = 1.0;
/// Slack on window ends, s (sample times are sums of periods).
const T_EPS: f64 = 1e-9;

/// Every key of the NOTES table; see the module doc for the exact definitions.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MoveMetrics {
    pub t_ref_end: Option<f64>,
    pub m_t95: Option<f64>,
    pub l_t95: Option<f64>,
    pub m_reach_0_05: Option<f64>,
    pub m_reach_0_2: Option<f64>,
    pub m_reach_0_5: Option<f64>,
    pub m_reach_1: Option<f64>,
    pub l_reach_0_05: Option<f64>,
    pub l_reach_0_2: Option<f64>,
    pub l_reach_0_5: Option<f64>,
    pub l_reach_1: Option<f64>,
    pub m_settle_0_05: Option<f64>,
    pub m_settle_0_2: Option<f64>,
    pub m_settle_0_5: Option<f64>,
    pub m_settle_1: Option<f64>,
    pub l_settle_0_05: Option<f64>,
    pub l_settle_0_2: Option<f64>,
    pub l_settle_0_5: Option<f64>,
    pub l_settle_1: Option<f64>,
    pub m_overshoot: Option<f64>,
    pub l_overshoot: Option<f64>,
    pub res_pp: Option<f64>,
    pub res_pp_1s: Option<f64>,
    pub res_amp: Option<f64>,
    pub e1_max: Option<f64>,
    pub e1_rms: Option<f64>,
    pub e2_max: Option<f64>,
    pub e2_rms: Option<f64>,
    pub u_max: Option<f64>,
    pub a1ref_max: Option<f64>,
}

impl MoveMetrics {
    /// (key, value) in the order of the NOTES table, with its exact key names.
    pub fn entries(&self) -> Vec<(String, Option<f64>)> {
        let m = self;
        let list: [(&str, Option<f64>); 30] = [
            ("t_ref_end", m.t_ref_end),
            ("m_t95", m.m_t95),
            ("l_t95", m.l_t95),
            ("m_reach_0.05", m.m_reach_0_05),
            ("m_reach_0.2", m.m_reach_0_2),
            ("m_reach_0.5", m.m_reach_0_5),
            ("m_reach_1", m.m_reach_1),
            ("l_reach_0.05", m.l_reach_0_05),
            ("l_reach_0.2", m.l_reach_0_2),
            ("l_reach_0.5", m.l_reach_0_5),
            ("l_reach_1", m.l_reach_1),
            ("m_settle_0.05", m.m_settle_0_05),
            ("m_settle_0.2", m.m_settle_0_2),
            ("m_settle_0.5", m.m_settle_0_5),
            ("m_settle_1", m.m_settle_1),
            ("l_settle_0.05", m.l_settle_0_05),
            ("l_settle_0.2", m.l_settle_0_2),
            ("l_settle_0.5", m.l_settle_0_5),
            ("l_settle_1", m.l_settle_1),
            ("m_overshoot", m.m_overshoot),
            ("l_overshoot", m.l_overshoot),
            ("res_pp", m.res_pp),
            ("res_pp_1s", m.res_pp_1s),
            ("res_amp", m.res_amp),
            ("e1_max", m.e1_max),
            ("e1_rms", m.e1_rms),
            ("e2_max", m.e2_max),
            ("e2_rms", m.e2_rms),
            ("u_max", m.u_max),
            ("a1ref_max", m.a1ref_max),
        ];
        list.iter().map(|&(k, v)| (k.to_string(), v)).collect()
    }

    /// The value of `key` (a name of [`entries`](Self::entries)); `None` for an unknown key.
    pub fn get(&self, key: &str) -> Option<Option<f64>> {
        self.entries()
            .into_iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v)
    }
}

/// Computes every metric of the move that starts at `t_move_start` towards `target`.
///
/// # Panics
/// If the slices of `trace` differ in length.
pub fn compute(trace: &TraceView, target: f64, t_move_start: f64) -> MoveMetrics {
    let n = trace.t.len();
    for (name, len) in [
        ("x1", trace.x1.len()),
        ("x2", trace.x2.len()),
        ("x1_ref", trace.x1_ref.len()),
        ("x2_ref", trace.x2_ref.len()),
        ("u", trace.u.len()),
        ("a1_ref", trace.a1_ref.len()),
    ] {
        assert_eq!(len, n, "trace.{name} has {len} samples, trace.t has {n}");
    }
    let i0 = trace.t.partition_point(|&t| t < t_move_start - T_EPS);
    if i0 == n {
        return MoveMetrics::default();
    }
    let t: Vec<f64> = trace.t[i0..].iter().map(|&t| t - t_move_start).collect();
    let (x1, x2) = (&trace.x1[i0..], &trace.x2[i0..]);
    let (x1_ref, x2_ref) = (&trace.x1_ref[i0..], &trace.x2_ref[i0..]);
    let d = target;
    let start = x2_ref[0];
    let s = if d >= start { 1.0 } else { -1.0 };
    let t95_level = 0.95 * (d - start).abs();

    let t_ref_end = settle_time(&t, x2_ref, d, REF_END_TOL).map(|_| {
        // Not interpolated: the first sample of the final run inside the band.
        let last_out = x2_ref.iter().rposition(|&x| (x - d).abs() > REF_END_TOL);
        last_out.map_or(t[0], |i| t[i + 1])
    });
    let reach = |x: &[f64], mm: f64| first_entry(&t, x, d, mm * 1e-3);
    let settle = |x: &[f64], mm: f64| settle_time(&t, x, d, mm * 1e-3);
    let t95 = |x: &[f64]| first_at_least(&t, x, |x| s * (x - start), t95_level);
    let overshoot = |x: &[f64]| max_of(x.iter().map(|&x| s * (x - d)));

    let window = |w: f64| -> Option<f64> {
        let tr = t_ref_end?;
        if t[t.len() - 1] < tr + w - T_EPS {
            return None;
        }
        let inside = t
            .iter()
            .zip(x2)
            .filter(|&(&ti, _)| ti >= tr - T_EPS && ti <= tr + w + T_EPS);
        let (lo, hi) = inside.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (_, &x)| {
            (lo.min(x), hi.max(x))
        });
        Some(hi - lo)
    };
    let res_amp = t_ref_end.and_then(|tr| {
        max_of(
            t.iter()
                .zip(x2)
                .filter(|&(&ti, _)| ti >= tr - T_EPS)
                .map(|(_, &x)| (x - d).abs()),
        )
    });
    let rms_end = t_ref_end.map_or(f64::INFINITY, |tr| tr + RES_WINDOW + T_EPS);
    let err_max = |r: &[f64], x: &[f64]| max_of(r.iter().zip(x).map(|(r, x)| (r - x).abs()));
    let err_rms = |r: &[f64], x: &[f64]| {
        let (sum, count) = t
            .iter()
            .zip(r.iter().zip(x))
            .filter(|&(&ti, _)| ti <= rms_end)
            .fold((0.0, 0usize), |(sum, c), (_, (r, x))| {
                (sum + (r - x) * (r - x), c + 1)
            });
        (count > 0).then(|| (sum / count as f64).sqrt())
    };
    let abs_max = |v: &[f64]| max_of(v.iter().map(|v| v.abs()));

    let [b0, b1, b2, b3] = BANDS_MM;
    MoveMetrics {
        t_ref_end,
        m_t95: t95(x1),
        l_t95: t95(x2),
        m_reach_0_05: reach(x1, b0),
        m_reach_0_2: reach(x1, b1),
        m_reach_0_5: reach(x1, b2),
        m_reach_1: reach(x1, b3),
        l_reach_0_05: reach(x2, b0),
        l_reach_0_2: reach(x2, b1),
        l_reach_0_5: reach(x2, b2),
        l_reach_1: reach(x2, b3),
        m_settle_0_05: settle(x1, b0),
        m_settle_0_2: settle(x1, b1),
        m_settle_0_5: settle(x1, b2),
        m_settle_1: settle(x1, b3),
        l_settle_0_05: settle(x2, b0),
        l_settle_0_2: settle(x2, b1),
        l_settle_0_5: settle(x2, b2),
        l_settle_1: settle(x2, b3),
        m_overshoot: overshoot(x1),
        l_overshoot: overshoot(x2),
        res_pp: window(RES_WINDOW),
        res_pp_1s: window(RES_WINDOW_LONG),
        res_amp,
        e1_max: err_max(x1_ref, x1),
        e1_rms: err_rms(x1_ref, x1),
        e2_max: err_max(x2_ref, x2),
        e2_rms: err_rms(x2_ref, x2),
        u_max: abs_max(&trace.u[i0..]),
        a1ref_max: abs_max(&trace.a1_ref[i0..]),
    }
}

fn max_of(values: impl Iterator<Item = f64>) -> Option<f64> {
    values.fold(None, |m, v| Some(m.map_or(v, |m: f64| m.max(v))))
}

/// Linear interpolation of the time at which the segment from (ta, ya) to (tb, yb) has y = level.
fn crossing(ta: f64, ya: f64, tb: f64, yb: f64, level: f64) -> f64 {
    if yb == ya {
        return tb;
    }
    ta + (level - ya) / (yb - ya) * (tb - ta)
}

/// First time g(x) >= level.
fn first_at_least(t: &[f64], x: &[f64], g: impl Fn(f64) -> f64, level: f64) -> Option<f64> {
    let i = x.iter().position(|&x| g(x) >= level)?;
    Some(if i == 0 {
        t[0]
    } else {
        crossing(t[i - 1], g(x[i - 1]), t[i], g(x[i]), level)
    })
}

/// First time |x - d| <= band, interpolated on the band edge on the side of the last sample
/// outside.
fn first_entry(t: &[f64], x: &[f64], d: f64, band: f64) -> Option<f64> {
    let i = x.iter().position(|&x| (x - d).abs() <= band)?;
    if i == 0 {
        return Some(t[0]);
    }
    let edge = d + band * (x[i - 1] - d).signum();
    Some(crossing(t[i - 1], x[i - 1], t[i], x[i], edge))
}

/// Time after which |x - d| <= band to the end of the record (see the module doc).
fn settle_time(t: &[f64], x: &[f64], d: f64, band: f64) -> Option<f64> {
    let Some(i) = x.iter().rposition(|&x| x.is_nan() || (x - d).abs() > band) else {
        return Some(t[0]);
    };
    if i + 1 == x.len() {
        return None;
    }
    let edge = d + band * (x[i] - d).signum();
    Some(crossing(t[i], x[i], t[i + 1], x[i + 1], edge))
}
