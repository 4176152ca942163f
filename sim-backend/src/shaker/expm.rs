//! A small dense matrix exponential for the few-state shaker model.
//!
//! Scaling and squaring with a Taylor series: the matrix is scaled by 2^-s until its 1-norm is at
//! most 1/2, the series is summed to 20 terms (truncation error below 0.5^21/21!, far under
//! f64 rounding), and the result is squared s times. For the 5×5 matrices of the zero-order-hold
//! discretisation this is exact to a few ulps times the squaring count, which the tests check
//! against closed forms. Mechanical state matrices mix m and m/s with stiffness ratios of 1e8, so
//! the matrix is first balanced (a diagonal similarity by powers of two, as LAPACK's `gebal`
//! does, exact in floating point); without it the squaring phase loses most digits.
#![allow(clippy::needless_range_loop)] // index loops read like the matrix algebra they do

/// A dense `N×N` matrix, row-major.
pub type Mat<const N: usize> = [[f64; N]; N];

/// The identity matrix.
pub fn identity<const N: usize>() -> Mat<N> {
    let mut m = [[0.0; N]; N];
    for (i, row) in m.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    m
}

/// The matrix product `a · b`.
pub fn matmul<const N: usize>(a: &Mat<N>, b: &Mat<N>) -> Mat<N> {
    let mut c = [[0.0; N]; N];
    for i in 0..N {
        for k in 0..N {
            let aik = a[i][k];
            for j in 0..N {
                c[i][j] += aik * b[k][j];
            }
        }
    }
    c
}

/// The 1-norm (largest absolute column sum).
pub fn norm1<const N: usize>(a: &Mat<N>) -> f64 {
    (0..N)
        .map(|j| (0..N).map(|i| a[i][j].abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

/// Balances `a` in place by a diagonal similarity `D⁻¹ a D` with powers of two; returns `d`.
fn balance<const N: usize>(a: &mut Mat<N>) -> [f64; N] {
    let mut d = [1.0; N];
    let mut converged = false;
    let mut sweeps = 0;
    while !converged && sweeps < 100 {
        converged = true;
        sweeps += 1;
        for i in 0..N {
            let c: f64 = (0..N).filter(|&k| k != i).map(|k| a[k][i].abs()).sum();
            let r: f64 = (0..N).filter(|&k| k != i).map(|k| a[i][k].abs()).sum();
            if c == 0.0 || r == 0.0 {
                continue;
            }
            let mut f = 1.0;
            let (mut cc, mut rr) = (c, r);
            while cc < rr / 2.0 {
                cc *= 2.0;
                rr /= 2.0;
                f *= 2.0;
            }
            while cc >= rr * 2.0 {
                cc /= 2.0;
                rr *= 2.0;
                f /= 2.0;
            }
            if (cc + rr) < 0.95 * (c + r) {
                converged = false;
                d[i] *= f;
                // column i times f, row i divided by f
                for k in 0..N {
                    a[k][i] *= f;
                    a[i][k] /= f;
                }
            }
        }
    }
    d
}

/// `exp(a)` by balancing, then scaling and squaring with a 20-term Taylor series.
pub fn expm<const N: usize>(a: &Mat<N>) -> Mat<N> {
    let mut b = *a;
    let d = balance(&mut b);
    let e = expm_unbalanced(&b);
    // exp(a) = D exp(D⁻¹ a D) D⁻¹
    let mut out = [[0.0; N]; N];
    for i in 0..N {
        for j in 0..N {
            out[i][j] = d[i] * e[i][j] / d[j];
        }
    }
    out
}

fn expm_unbalanced<const N: usize>(a: &Mat<N>) -> Mat<N> {
    let norm = norm1(a);
    let mut s = 0u32;
    if norm > 0.5 {
        s = (norm / 0.5).log2().ceil() as u32;
    }
    let scale = 0.5f64.powi(s as i32);
    let mut x = *a;
    for row in x.iter_mut() {
        for v in row.iter_mut() {
            *v *= scale;
        }
    }
    let mut result = identity::<N>();
    let mut term = identity::<N>();
    for k in 1..=20 {
        term = matmul(&term, &x);
        let inv_k = 1.0 / k as f64;
        for row in term.iter_mut() {
            for v in row.iter_mut() {
                *v *= inv_k;
            }
        }
        for i in 0..N {
            for j in 0..N {
                result[i][j] += term[i][j];
            }
        }
    }
    for _ in 0..s {
        result = matmul(&result, &result);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exponential_of_zero_is_identity() {
        assert_eq!(expm(&[[0.0; 3]; 3]), identity::<3>());
    }

    #[test]
    fn exponential_of_diagonal_is_elementwise_exp() {
        let e = expm(&[[-3.0, 0.0], [0.0, 2.5]]);
        assert!((e[0][0] - (-3.0f64).exp()).abs() < 1e-15);
        assert!((e[1][1] / 2.5f64.exp() - 1.0).abs() < 1e-14);
        assert_eq!(e[0][1], 0.0);
    }

    /// Undamped oscillator x'' = -ω² x: exp(A t) is a rotation with closed form. The tolerance is
    /// relative 1e-12: the argument ω t ≈ 63 needs 7 squarings, each adding a few ulps.
    #[test]
    fn exponential_of_oscillator_matches_closed_form() {
        let w = 2.0 * std::f64::consts::PI * 10.0;
        let t = 1.0;
        let e = expm(&[[0.0, t], [-w * w * t, 0.0]]);
        let (s, c) = (w * t).sin_cos();
        assert!((e[0][0] - c).abs() < 1e-12);
        assert!((e[0][1] - s / w).abs() < 1e-12 / w);
        assert!((e[1][0] + w * s).abs() < 1e-12 * w);
        assert!((e[1][1] - c).abs() < 1e-12);
    }

    /// Damped oscillator: the closed form for ζ < 1, at a step of one 10 kS/s sample.
    #[test]
    fn exponential_of_damped_oscillator_matches_closed_form() {
        let w0 = 2.0 * std::f64::consts::PI * 2500.0;
        let z = 0.03;
        let t = 1e-4;
        let e = expm(&[[0.0, t], [-w0 * w0 * t, -2.0 * z * w0 * t]]);
        let wd = w0 * (1.0 - z * z).sqrt();
        let decay = (-z * w0 * t).exp();
        let (s, c) = (wd * t).sin_cos();
        let e00 = decay * (c + z * w0 / wd * s);
        let e01 = decay * s / wd;
        let e10 = -decay * w0 * w0 / wd * s;
        let e11 = decay * (c - z * w0 / wd * s);
        assert!((e[0][0] - e00).abs() < 1e-13);
        assert!((e[0][1] - e01).abs() < 1e-13 * e01.abs());
        assert!(
            (e[1][0] - e10).abs() < 1e-13 * e10.abs(),
            "{} vs {e10}",
            e[1][0]
        );
        assert!((e[1][1] - e11).abs() < 1e-13);
    }
}
