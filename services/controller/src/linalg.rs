//! Dense linear algebra the stability analysis needs and nalgebra does not give in the form
//! wanted: the matrix exponential (scaling and squaring with the degree-13 Padé approximant of
//! Higham 2005, "The scaling and squaring method for the matrix exponential revisited"), diagonal
//! balancing (Parlett and Reinsch 1969, radix 2, as LAPACK `dgebal` without permutations) and the
//! spectral radius.
//!
//! Owns numerical routines only; it must not know about plants or laws. Not for the hot path:
//! everything here allocates.

use nalgebra::DMatrix;

/// Padé(13) numerator coefficients b_0..b_13 (Higham 2005, Table 2.3 / Algorithm 2.3).
const PADE13: [f64; 14] = [
    64_764_752_532_480_000.0,
    32_382_376_266_240_000.0,
    7_771_770_303_897_600.0,
    1_187_353_796_428_800.0,
    129_060_195_264_000.0,
    10_559_470_521_600.0,
    670_442_572_800.0,
    33_522_128_640.0,
    1_323_241_920.0,
    40_840_800.0,
    960_960.0,
    16_380.0,
    182.0,
    1.0,
];

/// Largest 1-norm for which Padé(13) is accurate to unit roundoff in double (Higham 2005).
const THETA13: f64 = 5.371_920_351_148_152;

fn norm1(a: &DMatrix<f64>) -> f64 {
    a.column_iter()
        .map(|c| c.iter().map(|x| x.abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

/// e^A of a square matrix.
///
/// A is balanced first (`e^A = D e^(D^-1 A D) D^-1`): the plant matrices mix stiffness over
/// mass (1e3 s^-2) with unit entries, and without balancing their 1-norm forces needless
/// squarings that cost accuracy.
///
/// # Panics
/// If `a` is not square or not finite.
pub fn expm(a: &DMatrix<f64>) -> DMatrix<f64> {
    assert!(
        a.is_square(),
        "expm of a {}x{} matrix",
        a.nrows(),
        a.ncols()
    );
    assert!(
        a.iter().all(|x| x.is_finite()),
        "expm of a non-finite matrix"
    );
    let mut b = a.clone();
    let d = balance(&mut b);
    let mut e = expm_pade13(&b);
    for i in 0..e.nrows() {
        for j in 0..e.ncols() {
            e[(i, j)] *= d[i] / d[j];
        }
    }
    e
}

fn expm_pade13(a: &DMatrix<f64>) -> DMatrix<f64> {
    let n = a.nrows();
    let nrm = norm1(a);
    let s = if nrm > THETA13 {
        (nrm / THETA13).log2().ceil() as i32
    } else {
        0
    };
    let a = a * 2f64.powi(-s);
    let id = DMatrix::<f64>::identity(n, n);
    let b = &PADE13;
    let a2 = &a * &a;
    let a4 = &a2 * &a2;
    let a6 = &a2 * &a4;
    let u_inner = &a6 * (&a6 * b[13] + &a4 * b[11] + &a2 * b[9])
        + &a6 * b[7]
        + &a4 * b[5]
        + &a2 * b[3]
        + &id * b[1];
    let u = &a * u_inner;
    let v = &a6 * (&a6 * b[12] + &a4 * b[10] + &a2 * b[8])
        + &a6 * b[6]
        + &a4 * b[4]
        + &a2 * b[2]
        + &id * b[0];
    // V - U = q(A) is nonsingular for ||A||_1 <= theta13 (Higham 2005, section 2).
    let mut r = (&v - &u)
        .lu()
        .solve(&(&v + &u))
        .expect("Padé denominator is nonsingular within theta13");
    for _ in 0..s {
        r = &r * &r;
    }
    r
}

/// Balances `a` in place by a diagonal similarity with powers of 2 (exact, eigenvalues
/// unchanged) so that each row and column have comparable norms; eigenvalue solvers are then
/// accurate for matrices mixing metres and newtons. Returns the diagonal of D, the balanced
/// matrix being `D^-1 A D`.
pub fn balance(a: &mut DMatrix<f64>) -> Vec<f64> {
    const RADIX: f64 = 2.0;
    let n = a.nrows();
    let mut d = vec![1.0; n];
    loop {
        let mut converged = true;
        for i in 0..n {
            let mut c = 0.0;
            let mut r = 0.0;
            for j in 0..n {
                if j != i {
                    c += a[(j, i)].abs();
                    r += a[(i, j)].abs();
                }
            }
            if c == 0.0 || r == 0.0 {
                continue;
            }
            let s = c + r;
            let mut f = 1.0;
            let mut g = r / RADIX;
            while c < g {
                f *= RADIX;
                c *= RADIX * RADIX;
            }
            g = r * RADIX;
            while c >= g {
                f /= RADIX;
                c /= RADIX * RADIX;
            }
            if (c + r) / f < 0.95 * s {
                converged = false;
                d[i] *= f;
                for j in 0..n {
                    a[(i, j)] /= f;
                    a[(j, i)] *= f;
                }
            }
        }
        if converged {
            return d;
        }
    }
}

/// max |lambda| over the eigenvalues of a square matrix (balanced first).
pub fn spectral_radius(a: &DMatrix<f64>) -> f64 {
    eigenvalues(a).iter().map(|z| z.norm()).fold(0.0, f64::max)
}

/// The eigenvalues of a square matrix (balanced first), in no particular order.
pub fn eigenvalues(a: &DMatrix<f64>) -> Vec<nalgebra::Complex<f64>> {
    let mut b = a.clone();
    balance(&mut b);
    b.complex_eigenvalues().iter().copied().collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn max_abs_diff(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
        (a - b).iter().map(|x| x.abs()).fold(0.0, f64::max)
    }

    proptest! {
        #[test]
        fn rotation_matches_cos_sin(w in -60.0..60.0f64) {
            // exp([[0, w], [-w, 0]]) = [[cos w, sin w], [-sin w, cos w]]; |w| up to 60 exercises
            // up to 4 squarings.
            let e = expm(&DMatrix::from_row_slice(2, 2, &[0.0, w, -w, 0.0]));
            let exact = DMatrix::from_row_slice(2, 2, &[w.cos(), w.sin(), -w.sin(), w.cos()]);
            prop_assert!(max_abs_diff(&e, &exact) < 1e-13 * (1.0 + w.abs()));
        }

        #[test]
        fn double_integrator_zoh_matches_closed_form(h in 1e-6..10.0f64) {
            // Augmented [[A, B], [0, 0]] with A = [[0, 1], [0, 0]], B = [0, 1]:
            // expm(M h) = [[1, h, h^2/2], [0, 1, h], [0, 0, 1]].
            let m = DMatrix::from_row_slice(3, 3, &[0.0, h, 0.0, 0.0, 0.0, h, 0.0, 0.0, 0.0]);
            let exact = DMatrix::from_row_slice(
                3, 3, &[1.0, h, h * h / 2.0, 0.0, 1.0, h, 0.0, 0.0, 1.0]);
            let e = expm(&m);
            prop_assert!(max_abs_diff(&e, &exact) < 1e-14 * (1.0 + h * h));
        }

        #[test]
        fn damped_oscillator_matches_closed_form(wn in 1.0..100.0f64, zeta in 0.0..0.9f64,
                                                 t in 0.0..0.2f64) {
            // x'' + 2 zeta wn x' + wn^2 x = 0: exp(A t) from the underdamped solution.
            let wd = wn * (1.0 - zeta * zeta).sqrt();
            let sg = zeta * wn;
            let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -wn * wn, -2.0 * sg]) * t;
            let (c, s, ex) = ((wd * t).cos(), (wd * t).sin(), (-sg * t).exp());
            let exact = DMatrix::from_row_slice(2, 2, &[
                ex * (c + sg / wd * s), ex * s / wd,
                -ex * wn * wn / wd * s, ex * (c - sg / wd * s),
            ]);
            let e = expm(&a);
            // Relative to the size of each entry's scale: the v row is wn times the x row.
            let err = max_abs_diff(&e, &exact);
            prop_assert!(err < 1e-13 * (1.0 + wn * wn / wd), "{}", err);
        }

        #[test]
        fn balancing_keeps_the_eigenvalues(seed in 0u64..1000) {
            // Badly scaled: entries from 1e-8 to 1e8; the balanced copy must have the same
            // spectral radius (a diagonal similarity) and a smaller norm.
            let mut x = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let mut next = || {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            };
            let n = 6;
            let d: Vec<f64> = (0..n).map(|i| 10f64.powi(2 * i as i32 - 5)).collect();
            let base = DMatrix::from_fn(n, n, |_, _| next());
            let skewed = DMatrix::from_fn(n, n, |i, j| base[(i, j)] * d[j] / d[i]);
            let mut b = skewed.clone();
            let dd = balance(&mut b);
            prop_assert!(norm1(&b) <= norm1(&skewed));
            let back = DMatrix::from_fn(n, n, |i, j| b[(i, j)] * dd[i] / dd[j]);
            prop_assert!(max_abs_diff(&back, &skewed) == 0.0, "powers of 2 are exact");
            let rho_base = base.complex_eigenvalues().iter().map(|z| z.norm()).fold(0.0, f64::max);
            prop_assert!((spectral_radius(&skewed) - rho_base).abs() < 1e-9 * (1.0 + rho_base));
        }
    }

    #[test]
    fn agrees_with_nalgebra_exp_on_a_plant_like_matrix() {
        // The two-mass plant at 1 ms, augmented with its input column.
        let (m1, m2, k, c, h) = (350.0, 46.0, 1.27e5, 90.89, 1e-3);
        #[rustfmt::skip]
        let a = DMatrix::from_row_slice(5, 5, &[
            0.0, 1.0, 0.0, 0.0, 0.0,
            -k / m1, -c / m1, k / m1, c / m1, 1.0 / m1,
            0.0, 0.0, 0.0, 1.0, 0.0,
            k / m2, c / m2, -k / m2, -c / m2, 0.0,
            0.0, 0.0, 0.0, 0.0, 0.0,
        ]) * h;
        let mine = expm(&a);
        let theirs = a.exp();
        assert!(
            max_abs_diff(&mine, &theirs) < 1e-14,
            "{}",
            max_abs_diff(&mine, &theirs)
        );
        // exp(A) exp(-A) = I
        let prod = &mine * expm(&(-&a));
        assert!(max_abs_diff(&prod, &DMatrix::identity(5, 5)) < 1e-14);
    }
}
