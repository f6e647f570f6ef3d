//! Metrics on small synthetic traces whose values are computed by hand.

use flexaxis_trajectory::metrics::{compute, MoveMetrics, TraceView};

struct Trace {
    t: Vec<f64>,
    x1: Vec<f64>,
    x2: Vec<f64>,
    x1_ref: Vec<f64>,
    x2_ref: Vec<f64>,
    u: Vec<f64>,
    a1_ref: Vec<f64>,
}

impl Trace {
    fn view(&self) -> TraceView<'_> {
        TraceView {
            t: &self.t,
            x1: &self.x1,
            x2: &self.x2,
            x1_ref: &self.x1_ref,
            x2_ref: &self.x2_ref,
            u: &self.u,
            a1_ref: &self.a1_ref,
        }
    }
}

fn close(got: Option<f64>, want: f64, what: &str) {
    let g = got.unwrap_or_else(|| panic!("{what} is null, expected {want}"));
    assert!((g - want).abs() < 1e-9, "{what}: {g} vs {want}");
}

fn ramp(t: f64) -> f64 {
    (0.1 * t).clamp(0.0, 1.0)
}

/// Motor and both references: a ramp 0 -> 1 m over 10 s; load: the same ramp 1.2 s late.
/// Samples every 0.4 s over [0, 20] s.
fn ramps() -> Trace {
    let t: Vec<f64> = (0..=50).map(|i| 0.4 * i as f64).collect();
    let x1: Vec<f64> = t.iter().map(|&t| ramp(t)).collect();
    let x2: Vec<f64> = t.iter().map(|&t| ramp(t - 1.2)).collect();
    let mut u = vec![1.0; t.len()];
    u[7] = -3.0;
    let mut a1_ref = vec![0.0; t.len()];
    a1_ref[3] = -0.5;
    Trace {
        x1_ref: x1.clone(),
        x2_ref: x1.clone(),
        t,
        x1,
        x2,
        u,
        a1_ref,
    }
}

#[test]
fn linear_ramps() {
    let tr = ramps();
    let m = compute(&tr.view(), 1.0, 0.0);
    close(m.t_ref_end, 10.0, "t_ref_end");
    // 95 % at 9.5 s lies between the samples at 9.2 and 9.6: interpolated.
    close(m.m_t95, 9.5, "m_t95");
    close(m.l_t95, 10.7, "l_t95");
    // |x - 1| <= X mm first at t = 10 - X/100 (motor), 11.2 - X/100 (load); monotone, so settle
    // at the same instants.
    let bands = [0.05, 0.2, 0.5, 1.0];
    let m_reach = [m.m_reach_0_05, m.m_reach_0_2, m.m_reach_0_5, m.m_reach_1];
    let l_reach = [m.l_reach_0_05, m.l_reach_0_2, m.l_reach_0_5, m.l_reach_1];
    let m_settle = [
        m.m_settle_0_05,
        m.m_settle_0_2,
        m.m_settle_0_5,
        m.m_settle_1,
    ];
    let l_settle = [
        m.l_settle_0_05,
        m.l_settle_0_2,
        m.l_settle_0_5,
        m.l_settle_1,
    ];
    for i in 0..4 {
        let x = bands[i];
        close(m_reach[i], 10.0 - x / 100.0, "m_reach");
        close(l_reach[i], 11.2 - x / 100.0, "l_reach");
        close(m_settle[i], 10.0 - x / 100.0, "m_settle");
        close(l_settle[i], 11.2 - x / 100.0, "l_settle");
    }
    close(m.m_overshoot, 0.0, "m_overshoot");
    close(m.l_overshoot, 0.0, "l_overshoot");
    // From t_ref_end = 10 s the load is still ramping: x2 = 0.88, 0.92, 0.96 at 10.0, 10.4,
    // 10.8 s.
    close(m.res_pp, 0.04, "res_pp");
    close(m.res_pp_1s, 0.08, "res_pp_1s");
    close(m.res_amp, 0.12, "res_amp");
    close(m.e1_max, 0.0, "e1_max");
    close(m.e1_rms, 0.0, "e1_rms");
    // x2_ref - x2 = ramp(t) - ramp(t - 1.2): 0.1 t on [0, 1.2], 0.12 on [1.2, 10],
    // 1.12 - 0.1 t on [10, 11.2]. Samples up to t_ref_end + 0.5 = 10.5 s: 0, 0.04, 0.08, then
    // 23 x 0.12 (1.2 .. 10.0 s), then 0.08 at 10.4 s.
    close(m.e2_max, 0.12, "e2_max");
    let sq = 0.04f64.powi(2) + 0.08f64.powi(2) + 23.0 * 0.0144 + 0.08f64.powi(2);
    close(m.e2_rms, (sq / 27.0).sqrt(), "e2_rms");
    close(m.u_max, 3.0, "u_max");
    close(m.a1ref_max, 0.5, "a1ref_max");
}

/// Load: ramp 0 -> 1 m over [0, 1] s, then deviations (mm) from D = 1 m every 0.1 s; motor and
/// references: the ramp then D.
fn ringing(neg: bool) -> Trace {
    let dev_mm = [2.0, -1.5, 0.8, -0.4, 0.1, -0.03];
    let mut t = Vec::new();
    let mut x2 = Vec::new();
    let mut xr = Vec::new();
    for i in 0..=10 {
        t.push(0.1 * i as f64);
        x2.push(0.1 * i as f64);
        xr.push(0.1 * i as f64);
    }
    for i in 0..30 {
        t.push(1.1 + 0.1 * i as f64);
        x2.push(1.0 + dev_mm.get(i).copied().unwrap_or(0.0) * 1e-3);
        xr.push(1.0);
    }
    let flip = |v: Vec<f64>| {
        if neg {
            v.into_iter().map(|x| 1.0 - x).collect()
        } else {
            v
        }
    };
    let (x2, xr) = (flip(x2), flip(xr));
    let n = t.len();
    Trace {
        t,
        x1: xr.clone(),
        x2,
        x1_ref: xr.clone(),
        x2_ref: xr,
        u: vec![0.0; n],
        a1_ref: vec![0.0; n],
    }
}

#[test]
fn ringing_load_settles_at_interpolated_last_exits_in_both_directions() {
    for neg in [false, true] {
        let tr = ringing(neg);
        let target = if neg { 0.0 } else { 1.0 };
        let m = compute(&tr.view(), target, 0.0);
        close(m.t_ref_end, 1.0, "t_ref_end");
        // Deviations +2, -1.5, +0.8, -0.4, +0.1, -0.03 mm at 1.1 .. 1.6 s; last exits:
        // 1 mm between -1.5 (1.2 s) and +0.8: fraction 0.5/2.3; 0.5 mm between +0.8 and -0.4:
        // 0.3/1.2; 0.2 mm between -0.4 and +0.1: 0.2/0.5; 0.05 mm between +0.1 and -0.03: 5/13.
        close(m.l_settle_1, 1.2 + 0.1 * 0.5 / 2.3, "l_settle_1");
        close(m.l_settle_0_5, 1.3 + 0.1 * 0.3 / 1.2, "l_settle_0.5");
        close(m.l_settle_0_2, 1.4 + 0.1 * 0.2 / 0.5, "l_settle_0.2");
        close(m.l_settle_0_05, 1.5 + 0.1 * 5.0 / 13.0, "l_settle_0.05");
        // Reached first on the ramp: |x - D| <= 1 mm at 0.999 s.
        close(m.l_reach_1, 0.999, "l_reach_1");
        close(m.l_overshoot, 2e-3, "l_overshoot");
        close(m.m_overshoot, 0.0, "m_overshoot");
        close(m.res_pp, 3.5e-3, "res_pp");
        close(m.res_pp_1s, 3.5e-3, "res_pp_1s");
        close(m.res_amp, 2e-3, "res_amp");
        close(m.l_t95, 0.95, "l_t95");
        close(m.m_settle_0_05, 0.99995, "m_settle_0.05");
        close(m.e2_max, 2e-3, "e2_max");
    }
}

#[test]
fn nulls_when_never_and_samples_before_the_move_are_ignored() {
    let mut tr = ringing(false);
    // Record ends outside every band: settle null, reach still defined.
    *tr.x2.last_mut().unwrap() = 1.01;
    let m = compute(&tr.view(), 1.0, 0.0);
    assert_eq!((m.l_settle_1, m.l_settle_0_05), (None, None));
    assert!(m.l_reach_1.is_some());
    // A reference that never ends: t_ref_end and everything measured from it null.
    *tr.x2_ref.last_mut().unwrap() = 1.0 + 1e-6;
    let m = compute(&tr.view(), 1.0, 0.0);
    assert_eq!(
        (m.t_ref_end, m.res_pp, m.res_pp_1s, m.res_amp),
        (None, None, None, None)
    );
    // Never reaching the target.
    let m = compute(&tr.view(), 5.0, 0.0);
    assert_eq!((m.m_t95, m.l_reach_1, m.m_reach_0_05), (None, None, None));
    assert!(m.m_overshoot.unwrap() < 0.0);

    // A record shorter than the residual window: null, not a partial window.
    let tr = ramps();
    let cut = 27; // last sample at 10.8 s < t_ref_end + 0.5
    let view = TraceView {
        t: &tr.t[..cut],
        x1: &tr.x1[..cut],
        x2: &tr.x2[..cut],
        x1_ref: &tr.x1_ref[..cut],
        x2_ref: &tr.x2_ref[..cut],
        u: &tr.u[..cut],
        a1_ref: &tr.a1_ref[..cut],
    };
    let m = compute(&view, 1.0, 0.0);
    assert_eq!((m.res_pp, m.res_pp_1s), (None, None));
    assert!(m.res_amp.is_some());

    // Shifted record with junk before the move start: same metrics as the unshifted one.
    let mut shifted = ramps();
    for t in shifted.t.iter_mut() {
        *t += 2.0;
    }
    for v in [
        &mut shifted.t,
        &mut shifted.x1,
        &mut shifted.x2,
        &mut shifted.x1_ref,
        &mut shifted.x2_ref,
        &mut shifted.u,
        &mut shifted.a1_ref,
    ] {
        v.insert(0, if v[0] == 2.0 { 1.6 } else { 99.0 });
    }
    let a = compute(&ramps().view(), 1.0, 0.0);
    let b = compute(&shifted.view(), 1.0, 2.0);
    for ((k, va), (_, vb)) in a.entries().iter().zip(b.entries()) {
        match (va, vb) {
            (Some(x), Some(y)) => assert!((x - y).abs() < 1e-9, "{k}: {x} vs {y}"),
            (x, y) => assert_eq!(*x, y, "{k}"),
        }
    }
    assert_eq!(compute(&ramps().view(), 1.0, 100.0), MoveMetrics::default());
}

#[test]
fn always_inside_settles_at_the_first_sample() {
    let n = 20;
    let t: Vec<f64> = (0..n).map(|i| i as f64 * 1e-3).collect();
    let x = vec![0.5; n];
    let z = vec![0.0; n];
    let view = TraceView {
        t: &t,
        x1: &x,
        x2: &x,
        x1_ref: &x,
        x2_ref: &x,
        u: &z,
        a1_ref: &z,
    };
    let m = compute(&view, 0.5, 0.0);
    assert_eq!(
        (m.m_settle_0_05, m.l_settle_1, m.t_ref_end),
        (Some(0.0), Some(0.0), Some(0.0))
    );
    assert_eq!((m.m_reach_0_05, m.m_t95), (Some(0.0), Some(0.0)));
}

#[test]
fn entries_carry_the_exact_key_names_in_table_order() {
    let m = compute(&ramps().view(), 1.0, 0.0);
    let keys: Vec<String> = m.entries().into_iter().map(|(k, _)| k).collect();
    let mut want = vec!["t_ref_end", "m_t95", "l_t95"];
    for kind in ["reach", "settle"] {
        for who in ["m", "l"] {
            for x in ["0.05", "0.2", "0.5", "1"] {
                want.push(Box::leak(format!("{who}_{kind}_{x}").into_boxed_str()));
            }
        }
    }
    // reach then settle, each motor then load.
    want.extend([
        "m_overshoot",
        "l_overshoot",
        "res_pp",
        "res_pp_1s",
        "res_amp",
        "e1_max",
        "e1_rms",
        "e2_max",
        "e2_rms",
        "u_max",
        "a1ref_max",
    ]);
    assert_eq!(keys, want);
    assert_eq!(m.get("m_settle_0.2"), Some(m.m_settle_0_2));
    assert_eq!(m.get("l_reach_1"), Some(m.l_reach_1));
    assert_eq!(m.get("nope"), None);
}
