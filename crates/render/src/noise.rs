//! Gaussian sensor noise from a lookup table.
//!
//! A frame needs one normal deviate per pixel (307,200 at 640×480). Drawing them with
//! `rand_distr`'s ziggurat from ChaCha8 costs 1.7 ms a frame, a third of the renderer's 5 ms
//! budget; 16 random bits and a table lookup per pixel cost 0.4 ms (the bench measures both).
//! The table splits N(0, 1) into 4096 equally likely bins and stores each bin's conditional
//! mean, scaled so the table's variance is exactly 1. A uniform 12-bit index then gives a
//! deviate whose distribution function matches the normal's at every bin edge; what is lost is
//! the spread inside a bin (nothing at 1-DN output quantisation) and the tail beyond ±3.5σ,
//! which folds into the outermost bins.

use std::sync::OnceLock;

/// Table size, as a bit count of the index.
pub(crate) const TABLE_BITS: u32 = 12;
const N: usize = 1 << TABLE_BITS;

/// The table, computed once.
pub(crate) fn table() -> &'static [f32; N] {
    static TABLE: OnceLock<Box<[f32; N]>> = OnceLock::new();
    TABLE.get_or_init(build)
}

fn pdf(z: f64) -> f64 {
    (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt()
}

/// Simpson's rule on one interval.
fn simpson(a: f64, b: f64) -> f64 {
    (b - a) / 6.0 * (pdf(a) + 4.0 * pdf(0.5 * (a + b)) + pdf(b))
}

fn build() -> Box<[f32; N]> {
    // The normal CDF on a fine grid (Simpson per cell: error far below a bin's probability).
    const LO: f64 = -9.0;
    const STEP: f64 = 1.0 / 1024.0;
    let cells = (18.0 / STEP) as usize;
    let mut cdf = Vec::with_capacity(cells + 1);
    cdf.push(0.0f64);
    for k in 0..cells {
        let a = LO + k as f64 * STEP;
        let last = cdf[k];
        cdf.push(last + simpson(a, a + STEP));
    }
    // Bin edges z_k = Φ⁻¹(k/N) for the lower half (the table is odd-symmetric): bracket on the
    // grid, then two Newton steps with Φ integrated from the bracket's left end.
    let mut pdf_at_edge = vec![0.0f64; N / 2 + 1];
    for (k, e) in pdf_at_edge.iter_mut().enumerate().skip(1) {
        let p = k as f64 / N as f64;
        let i = cdf.partition_point(|&c| c < p).clamp(1, cells) - 1;
        let a = LO + i as f64 * STEP;
        let mut z = a + STEP * (p - cdf[i]) / (cdf[i + 1] - cdf[i]);
        for _ in 0..2 {
            z -= (cdf[i] + simpson(a, z) - p) / pdf(z);
        }
        *e = pdf(z);
    }
    // Bin k's conditional mean is N·(φ(z_k) − φ(z_{k+1})), with φ(−∞) = 0.
    let mut means = vec![0.0f64; N];
    for k in 0..N / 2 {
        let m = N as f64 * (pdf_at_edge[k] - pdf_at_edge[k + 1]);
        means[k] = m;
        means[N - 1 - k] = -m;
    }
    let variance = means.iter().map(|m| m * m).sum::<f64>() / N as f64;
    let scale = variance.sqrt().recip();
    let mut table = Box::new([0.0f32; N]);
    for (t, m) in table.iter_mut().zip(&means) {
        *t = (m * scale) as f32;
    }
    table
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_is_a_standard_normal() {
        let t = table();
        let mean = t.iter().map(|&x| f64::from(x)).sum::<f64>() / N as f64;
        let var = t.iter().map(|&x| f64::from(x).powi(2)).sum::<f64>() / N as f64;
        assert!(
            mean.abs() < 1e-9 && (var - 1.0).abs() < 1e-6,
            "{mean} {var}"
        );
        // Sorted, and the quartile bins sit at ±0.6745 (Φ⁻¹(0.75)).
        assert!(t.windows(2).all(|w| w[0] <= w[1]));
        let q = f64::from(t[3 * N / 4]);
        assert!((q - 0.6745).abs() < 2e-3, "{q}");
        // Fraction within one sigma: 68.27 %.
        let within = t.iter().filter(|x| x.abs() < 1.0).count() as f64 / N as f64;
        assert!((within - 0.6827).abs() < 1e-3, "{within}");
    }
}
