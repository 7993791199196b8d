//! The exact fast path (docs/design.md §4): given the joint marginal covariance of the old
//! variables a candidate involves (current pose first, then the map landmarks it re-identifies),
//! run the candidate's predicted factors forward in covariance form over a small state
//! `[current pose | those landmarks | new instances]`.
//!
//! Why this is exact: the predicted factors touch only the involved old variables and new ones,
//! so the old map enters only through that joint marginal. Each step's odometry factor
//! `‖A δx_{t−1} + B δx_t + e‖²` determines the new pose as `δx_t = −B⁻¹(A δx_{t−1} + e)`; the
//! previous pose is never touched again, so overwriting its slot marginalises it exactly. An
//! observation `‖H_x δx_t + H_l δl + e‖²` of a known variable is a Kalman update; the first
//! observation of a new instance (no prior) initialises it as `δl = −H_l⁻¹(H_x δx_t + e)`. For a
//! linear-Gaussian model these give the same posterior as re-factorising the whole augmented
//! information matrix, after every step, which the naive reference checks.
//!
//! What keeps it small and fast, all exact:
//! - A variable leaves the state after its last observation in the candidate: no later factor
//!   touches it, so dropping its rows and columns is its marginalisation. An instance seen only
//!   once never enters (its one factor carries no information about anything else).
//! - A step's observations are one batched update of rank 3k (`P ← P − W S⁻¹ Wᵀ`, `W = P Hᵀ`,
//!   `S = H P Hᵀ + I`; factors commute, so spawns go first). Only the lower triangle is updated
//!   and then mirrored.
//! - A step's observations go in groups of [`GROUP`] (the triangular solve grows with the square
//!   of the group, the Gram update does not).
//! - The whole pass is compiled twice, with AVX2 and FMA (picked at run time where the CPU has
//!   them; the gather, solve, Gram update and mirror are then hand-written register-blocked
//!   kernels) and portable (loops over contiguous rows in fixed chunks of 8); a test checks both
//!   against the naive reference. The two differ in the last bits (fused multiply-adds), each is
//!   deterministic.
//! - Buffers are kept per worker thread ([`Scratch`]), so a candidate allocates almost nothing.
//!
//! The cost per step is O(n²·k) in the live state's size n and the step's observations k,
//! independent of the SLAM graph.

// Index loops mirror the block formulas and keep the inner loops vectorisable.
#![allow(clippy::needless_range_loop)]

use nalgebra::{DMatrix, Matrix3, Matrix4};

use super::predict::{Prediction, Target};

/// Buffers of the forward pass, kept from one candidate to the next (one per worker thread), so
/// that evaluating a candidate allocates almost nothing. Their contents carry no meaning between
/// calls.
#[derive(Debug, Default)]
pub(crate) struct Scratch {
    p: Vec<f64>,
    w: Vec<f64>,
    sm: Vec<f64>,
    batch: Vec<(usize, usize)>,
    keep: Vec<usize>,
    vars: Vec<Var>,
}

/// Per step: predicted position covariance of that step's pose, given all factors up to it.
/// `Err(step)` (1-based) where the predicted problem is not positive definite.
pub(crate) fn forward_pass(
    pred: &Prediction,
    prior: &DMatrix<f64>,
    scratch: &mut Scratch,
) -> Result<Vec<Matrix3<f64>>, usize> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            return unsafe { forward_pass_avx2_fma(pred, prior, scratch) };
        }
    }
    forward_pass_with::<false>(pred, prior, scratch)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn forward_pass_avx2_fma(
    pred: &Prediction,
    prior: &DMatrix<f64>,
    scratch: &mut Scratch,
) -> Result<Vec<Matrix3<f64>>, usize> {
    forward_pass_with::<true>(pred, prior, scratch)
}

/// `a·b + c`, fused where the pass is compiled with FMA.
#[inline(always)]
fn fmadd<const FMA: bool>(a: f64, b: f64, c: f64) -> f64 {
    if FMA { a.mul_add(b, c) } else { a * b + c }
}

/// Observations per batched update (rank 3·GROUP).
const GROUP: usize = 4;

/// Width of the fixed chunks the inner loops run over (one AVX-512 register, two AVX2 ones).
const LANES: usize = 8;

/// A variable of the small state other than the pose.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Var {
    Old(usize),
    Instance(usize),
}

/// The dense covariance of the live state, row-major with a fixed stride (a multiple of
/// [`LANES`], so chunked loops may run past the live size into padding that is never read).
struct State {
    p: Vec<f64>,
    stride: usize,
    /// Live size: 4 (pose) + 3 per live variable.
    n: usize,
    /// Live variables in state order; variable `i` sits at `4 + 3·i`.
    vars: Vec<Var>,
    /// Scratch for [`State::drop_vars`].
    keep: Vec<usize>,
}

impl State {
    fn offset(&self, v: Var) -> Option<usize> {
        self.vars.iter().position(|&w| w == v).map(|i| 4 + 3 * i)
    }

    /// Copies the lower triangle onto the upper one.
    #[inline(always)]
    fn mirror_lower(&mut self) {
        let s = self.stride;
        for i in 0..self.n {
            for j in i + 1..self.n {
                self.p[i * s + j] = self.p[j * s + i];
            }
        }
    }

    /// Removes the variables `gone` (rows and columns): their marginalisation.
    fn drop_vars(&mut self, gone: impl Fn(Var) -> bool) {
        if !self.vars.iter().any(|v| gone(*v)) {
            return;
        }
        let mut keep = std::mem::take(&mut self.keep);
        keep.clear();
        keep.extend(
            (0..4).chain(
                self.vars
                    .iter()
                    .enumerate()
                    .filter(|(_, v)| !gone(**v))
                    .flat_map(|(i, _)| 4 + 3 * i..7 + 3 * i),
            ),
        );
        let s = self.stride;
        // Destinations never pass their sources, so compacting in place in order is safe.
        for (a, &ka) in keep.iter().enumerate() {
            for (b, &kb) in keep.iter().enumerate() {
                self.p[a * s + b] = self.p[ka * s + kb];
            }
        }
        self.vars.retain(|v| !gone(*v));
        self.n = keep.len();
        self.keep = keep;
    }
}

#[inline(always)]
fn forward_pass_with<const FMA: bool>(
    pred: &Prediction,
    prior: &DMatrix<f64>,
    scratch: &mut Scratch,
) -> Result<Vec<Matrix3<f64>>, usize> {
    let m = pred.old.len();
    let n0 = 4 + 3 * m;
    debug_assert_eq!(prior.nrows(), n0);
    // Last step observing each variable; instances also their spawn step.
    let mut last_old = vec![0usize; m];
    let mut spawn_at = vec![usize::MAX; pred.n_instances];
    let mut last_inst = vec![0usize; pred.n_instances];
    for (t, step) in pred.steps.iter().enumerate() {
        for o in &step.observations {
            match o.target {
                Target::Old(k) => last_old[k] = t,
                Target::Instance(k) => {
                    if o.spawn {
                        spawn_at[k] = t;
                    }
                    last_inst[k] = t;
                }
            }
        }
    }
    let tracked = |k: usize| spawn_at[k] != usize::MAX && last_inst[k] > spawn_at[k];
    let most = n0 + 3 * (0..pred.n_instances).filter(|&k| tracked(k)).count();
    let stride = most.div_ceil(LANES) * LANES;
    // Buffers from the scratch: stale values beyond what is written are padding, never read
    // into a result (rows and columns enter the live state only by being written).
    let mut p = std::mem::take(&mut scratch.p);
    if p.len() < stride * stride {
        p.resize(stride * stride, 0.0);
    }
    let mut vars = std::mem::take(&mut scratch.vars);
    vars.clear();
    vars.extend((0..m).map(Var::Old));
    let mut st = State {
        p,
        stride,
        n: n0,
        vars,
        keep: std::mem::take(&mut scratch.keep),
    };
    for i in 0..n0 {
        for j in 0..n0 {
            st.p[i * stride + j] = prior[(i, j)];
        }
    }
    // Scratch: up to `rows` rows of length `stride` for W = P Hᵀ (then Y = L⁻¹ W), row-major.
    let max_obs = pred
        .steps
        .iter()
        .map(|s| s.observations.len())
        .max()
        .unwrap_or(0);
    let mut w = std::mem::take(&mut scratch.w);
    if w.len() < 3 * max_obs.max(2) * stride {
        w.resize(3 * max_obs.max(2) * stride, 0.0);
    }
    // (offset, observation) of the step's updates.
    let mut batch = std::mem::take(&mut scratch.batch);
    let mut sm = std::mem::take(&mut scratch.sm);
    let out = steps_forward::<FMA>(
        pred,
        &mut st,
        &mut w,
        &mut batch,
        &mut sm,
        &Lifetimes {
            last_old: &last_old,
            spawn_at: &spawn_at,
            last_inst: &last_inst,
        },
    );
    *scratch = Scratch {
        p: st.p,
        w,
        sm,
        batch,
        keep: st.keep,
        vars: st.vars,
    };
    out
}

/// When each variable of the small state is first and last observed.
struct Lifetimes<'a> {
    last_old: &'a [usize],
    spawn_at: &'a [usize],
    last_inst: &'a [usize],
}

impl Lifetimes<'_> {
    /// Whether instance `k` is seen again after its spawn (and so enters the state).
    fn tracked(&self, k: usize) -> bool {
        self.spawn_at[k] != usize::MAX && self.last_inst[k] > self.spawn_at[k]
    }
}

#[inline(always)]
fn steps_forward<const FMA: bool>(
    pred: &Prediction,
    st: &mut State,
    w: &mut [f64],
    batch: &mut Vec<(usize, usize)>,
    sm: &mut Vec<f64>,
    life: &Lifetimes<'_>,
) -> Result<Vec<Matrix3<f64>>, usize> {
    let tracked = |k: usize| life.tracked(k);
    let (last_old, last_inst) = (life.last_old, life.last_inst);
    let mut out = Vec::with_capacity(pred.steps.len());
    for (t, step) in pred.steps.iter().enumerate() {
        // Odometry: x_t = G x_{t-1} + noise, in the pose slot.
        let b_inv = step.odo_next.try_inverse().ok_or(t + 1)?;
        let g: Matrix4<f64> = -b_inv * step.odo_prev;
        let q = b_inv * b_inv.transpose();
        propagate::<FMA>(st, &g, &q, w);

        // Spawns first (factors commute): a tracked instance enters as l = G_v x + noise.
        for o in &step.observations {
            if let (Target::Instance(k), true) = (o.target, o.spawn) {
                if !tracked(k) {
                    continue;
                }
                let hl_inv = o.h_l.try_inverse().ok_or(t + 1)?;
                let gv = -hl_inv * o.h_pose;
                let rv = hl_inv * hl_inv.transpose();
                spawn::<FMA>(st, &gv, &rv);
                st.vars.push(Var::Instance(k));
            }
        }

        batch.clear();
        for (i, o) in step.observations.iter().enumerate() {
            let v = match o.target {
                Target::Old(k) => Var::Old(k),
                Target::Instance(k) if !o.spawn => Var::Instance(k),
                Target::Instance(_) => continue,
            };
            // Every variable observed now is live: it leaves only after its last observation.
            let off = st.offset(v).ok_or(t + 1)?;
            batch.push((off, i));
        }
        // In groups: the update's cost is shared by the group, while the triangular solve
        // grows with the square of its size.
        for group in batch.chunks(GROUP) {
            update::<FMA>(st, step, group, w, sm).ok_or(t + 1)?;
        }

        let s = st.stride;
        let cov = Matrix3::from_fn(|i, j| st.p[i * s + j]);
        if !(cov.trace() > 0.0 && cov.iter().all(|x| x.is_finite())) {
            return Err(t + 1);
        }
        out.push(cov);
        st.drop_vars(|v| match v {
            Var::Old(k) => last_old[k] <= t,
            Var::Instance(k) => last_inst[k] <= t,
        });
    }
    Ok(out)
}

/// The pose slot through the odometry: `P_xj ← G P_xj`, `P_xx ← G P_xx Gᵀ + Q`.
#[inline(always)]
fn propagate<const FMA: bool>(st: &mut State, g: &Matrix4<f64>, q: &Matrix4<f64>, w: &mut [f64]) {
    let (s, n) = (st.stride, st.n);
    let chunks = n.div_ceil(LANES);
    for i in 0..4 {
        let gi = [g[(i, 0)], g[(i, 1)], g[(i, 2)], g[(i, 3)]];
        for c in 0..chunks {
            let j0 = c * LANES;
            let mut acc = [0.0; LANES];
            for k in 0..4 {
                let r: &[f64; LANES] = st.p[k * s + j0..k * s + j0 + LANES].try_into().unwrap();
                for l in 0..LANES {
                    acc[l] = fmadd::<FMA>(gi[k], r[l], acc[l]);
                }
            }
            w[i * s + j0..i * s + j0 + LANES].copy_from_slice(&acc);
        }
    }
    for i in 0..4 {
        for j in 4..n {
            let v = w[i * s + j];
            st.p[i * s + j] = v;
            st.p[j * s + i] = v;
        }
    }
    // The pose block from the old one (rows 0..4 of w hold G·P_x·).
    let gp = Matrix4::from_fn(|i, j| w[i * s + j]);
    let pxx = gp * g.transpose() + q;
    for i in 0..4 {
        for j in 0..4 {
            st.p[i * s + j] = 0.5 * (pxx[(i, j)] + pxx[(j, i)]);
        }
    }
}

/// Appends a new instance `l = G_v x + noise` (noise covariance `R_v`) after the live state.
#[inline(always)]
fn spawn<const FMA: bool>(st: &mut State, gv: &nalgebra::Matrix3x4<f64>, rv: &Matrix3<f64>) {
    let (s, n) = (st.stride, st.n);
    for c in 0..3 {
        for j in 0..n {
            let mut acc = 0.0;
            for k in 0..4 {
                acc = fmadd::<FMA>(gv[(c, k)], st.p[k * s + j], acc);
            }
            st.p[(n + c) * s + j] = acc;
            st.p[j * s + n + c] = acc;
        }
    }
    let pxx = Matrix4::from_fn(|i, j| st.p[i * s + j]);
    let pvv = gv * pxx * gv.transpose() + rv;
    for a in 0..3 {
        for b in 0..3 {
            st.p[(n + a) * s + n + b] = 0.5 * (pvv[(a, b)] + pvv[(b, a)]);
        }
    }
    st.n = n + 3;
}

/// One Kalman update with every observation of the step (`batch`: target offset, index into
/// `step.observations`), whitened so the noise is the identity. `None` if `S` is not positive
/// definite.
#[inline(always)]
fn update<const FMA: bool>(
    st: &mut State,
    step: &super::predict::PredictedStep,
    batch: &[(usize, usize)],
    w: &mut [f64],
    sm: &mut Vec<f64>,
) -> Option<()> {
    let (s, n) = (st.stride, st.n);
    let chunks = n.div_ceil(LANES);
    let rows = 3 * batch.len();
    // W = H P: row 3c+a = Σ_k H_x[a,k] P_k + Σ_k H_l[a,k] P_{v+k}, the three rows of an
    // observation from one pass over its seven rows of P.
    #[cfg(target_arch = "x86_64")]
    if FMA {
        for (c, &(v, oi)) in batch.iter().enumerate() {
            let o = &step.observations[oi];
            let h = o.stacked_rows();
            // SAFETY: only instantiated inside the AVX2+FMA pass; the bounds hold by the
            // stride's construction (checked in the kernel's debug assertions).
            unsafe { avx2::gather(&st.p, s, n, [0, 1, 2, 3, v, v + 1, v + 2], &h, w, 3 * c) };
        }
    }
    for (c, &(v, oi)) in batch.iter().enumerate() {
        if cfg!(target_arch = "x86_64") && FMA {
            break;
        }
        let o = &step.observations[oi];
        let h = o.stacked_rows();
        let src = [0, 1, 2, 3, v, v + 1, v + 2];
        for ch in 0..chunks {
            let j0 = ch * LANES;
            let mut acc = [[0.0; LANES]; 3];
            for k in 0..7 {
                let pr: &[f64; LANES] = st.p[src[k] * s + j0..src[k] * s + j0 + LANES]
                    .try_into()
                    .unwrap();
                for a in 0..3 {
                    for l in 0..LANES {
                        acc[a][l] = fmadd::<FMA>(h[a][k], pr[l], acc[a][l]);
                    }
                }
            }
            for a in 0..3 {
                let r = 3 * c + a;
                w[r * s + j0..r * s + j0 + LANES].copy_from_slice(&acc[a]);
            }
        }
    }
    // S = H P Hᵀ + I, lower triangle, then its Cholesky factor in place.
    sm.clear();
    sm.resize(rows * rows, 0.0);
    for (c, &(v, oi)) in batch.iter().enumerate() {
        let o = &step.observations[oi];
        let h = o.stacked_rows();
        for r2 in 0..3 * c + 3 {
            // W[r2] at this observation's seven positions.
            let wr = &w[r2 * s..r2 * s + s];
            let x: [f64; 7] = [wr[0], wr[1], wr[2], wr[3], wr[v], wr[v + 1], wr[v + 2]];
            for a in 0..3 {
                let r1 = 3 * c + a;
                if r2 > r1 {
                    continue;
                }
                let mut acc = if r1 == r2 { 1.0 } else { 0.0 };
                for k in 0..7 {
                    acc = fmadd::<FMA>(h[a][k], x[k], acc);
                }
                sm[r1 * rows + r2] = acc;
            }
        }
    }
    // Cholesky, column by column (rows ≤ 3·GROUP, so the factor is small and dense).
    for j in 0..rows {
        let lj = &mut sm[j * rows..j * rows + rows];
        let mut d = lj[j];
        for k in 0..j {
            d -= lj[k] * lj[k];
        }
        if d.is_nan() || d <= 0.0 {
            return None;
        }
        let d = d.sqrt();
        lj[j] = d;
        // Column j of the rows below, from row j (whose entries left of j are final).
        let inv = 1.0 / d;
        let (upper, lower) = sm.split_at_mut((j + 1) * rows);
        let lj = &upper[j * rows..j * rows + j];
        for li in lower.chunks_exact_mut(rows) {
            let mut v = li[j];
            for (a, b) in li[..j].iter().zip(lj) {
                v -= a * b;
            }
            li[j] = v * inv;
        }
    }
    // Y = L⁻¹ W, row by row (forward substitution over the rows of W), chunk by chunk.
    #[cfg(target_arch = "x86_64")]
    if FMA {
        // SAFETY: as for the gather.
        unsafe { avx2::forward_substitute(w, s, n, sm, rows) };
    }
    for ch in 0..chunks {
        if cfg!(target_arch = "x86_64") && FMA {
            break;
        }
        let j0 = ch * LANES;
        for b in 0..rows {
            let mut acc: [f64; LANES] = w[b * s + j0..b * s + j0 + LANES].try_into().unwrap();
            for c in 0..b {
                let lbc = -sm[b * rows + c];
                let yc: &[f64; LANES] = w[c * s + j0..c * s + j0 + LANES].try_into().unwrap();
                for l in 0..LANES {
                    acc[l] = fmadd::<FMA>(lbc, yc[l], acc[l]);
                }
            }
            let inv = 1.0 / sm[b * rows + b];
            for l in 0..LANES {
                acc[l] *= inv;
            }
            w[b * s + j0..b * s + j0 + LANES].copy_from_slice(&acc);
        }
    }
    // P ← P − Yᵀ Y on the lower triangle, four rows at a time so each chunk of Y loaded serves
    // four rows (chunks may run into the upper triangle or past the live size; the mirror below
    // overwrites the one, the other is never read).
    // Always four whole rows: rows past the live size are padding (the stride is a multiple of
    // 8, so they exist), and fixed-size blocks keep the accumulators in registers.
    #[cfg(target_arch = "x86_64")]
    if FMA {
        // SAFETY: as for the gather.
        unsafe {
            avx2::subtract_gram_lower(&mut st.p, s, n, w, rows);
            avx2::mirror_lower(&mut st.p, s, n);
        }
        return Some(());
    }
    let mut i0 = 0;
    while i0 < n {
        let row_chunks = (i0 + 4).min(n).div_ceil(LANES);
        for ch in 0..row_chunks {
            let j0 = ch * LANES;
            let mut acc: [[f64; LANES]; 4] = std::array::from_fn(|r| {
                st.p[(i0 + r) * s + j0..(i0 + r) * s + j0 + LANES]
                    .try_into()
                    .unwrap()
            });
            for b in 0..rows {
                let yb = &w[b * s..b * s + s];
                let y: &[f64; LANES] = yb[j0..j0 + LANES].try_into().unwrap();
                let a = [-yb[i0], -yb[i0 + 1], -yb[i0 + 2], -yb[i0 + 3]];
                for r in 0..4 {
                    for l in 0..LANES {
                        acc[r][l] = fmadd::<FMA>(a[r], y[l], acc[r][l]);
                    }
                }
            }
            for r in 0..4 {
                st.p[(i0 + r) * s + j0..(i0 + r) * s + j0 + LANES].copy_from_slice(&acc[r]);
            }
        }
        i0 += 4;
    }
    st.mirror_lower();
    Some(())
}

/// The AVX2 + FMA kernels of the batched update. Each works on row-major blocks of stride `s` (a
/// multiple of 8, at least the live size `n` rounded up to 8), reading and writing whole chunks
/// of 4 or 8 columns past `n` into the padding, never past the stride.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    // Each kernel checks the bounds its pointer arithmetic relies on with `assert!` at entry,
    // in release builds too: a handful of comparisons per call against a loop over a whole row
    // block, so a wrong size is a panic, never an out-of-bounds read or write.
    use std::arch::x86_64::*;

    /// Rows `r0..r0+3` of `w`: `w[r0+a][j] = Σ_k h[a][k]·p[src[k]][j]` for j < n (rounded up to
    /// 8), eight columns at a time with the pose and landmark halves of the sum accumulated apart
    /// (twelve independent chains keep both FMA ports busy).
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn gather(
        p: &[f64],
        s: usize,
        n: usize,
        src: [usize; 7],
        h: &[[f64; 7]; 3],
        w: &mut [f64],
        r0: usize,
    ) {
        assert!(s.is_multiple_of(8) && n <= s && (r0 + 3) * s <= w.len());
        assert!(src.iter().all(|&k| (k + 1) * s <= p.len()));
        let pp = p.as_ptr();
        let wp = w.as_mut_ptr();
        let mut j = 0;
        while j < n {
            // SAFETY: src[k] < s rows and j + 8 <= s columns (asserted above, in every build); rows
            // r0..r0+3 of w exist.
            unsafe {
                let mut lo = [[_mm256_setzero_pd(); 2]; 3];
                let mut hi = [[_mm256_setzero_pd(); 2]; 3];
                for k in 0..4 {
                    let x0 = _mm256_loadu_pd(pp.add(src[k] * s + j));
                    let x1 = _mm256_loadu_pd(pp.add(src[k] * s + j + 4));
                    for a in 0..3 {
                        let c = _mm256_broadcast_sd(&h[a][k]);
                        lo[a][0] = _mm256_fmadd_pd(c, x0, lo[a][0]);
                        lo[a][1] = _mm256_fmadd_pd(c, x1, lo[a][1]);
                    }
                }
                for k in 4..7 {
                    let x0 = _mm256_loadu_pd(pp.add(src[k] * s + j));
                    let x1 = _mm256_loadu_pd(pp.add(src[k] * s + j + 4));
                    for a in 0..3 {
                        let c = _mm256_broadcast_sd(&h[a][k]);
                        hi[a][0] = _mm256_fmadd_pd(c, x0, hi[a][0]);
                        hi[a][1] = _mm256_fmadd_pd(c, x1, hi[a][1]);
                    }
                }
                for a in 0..3 {
                    let row = wp.add((r0 + a) * s + j);
                    _mm256_storeu_pd(row, _mm256_add_pd(lo[a][0], hi[a][0]));
                    _mm256_storeu_pd(row.add(4), _mm256_add_pd(lo[a][1], hi[a][1]));
                }
            }
            j += 8;
        }
    }

    /// `Y = L⁻¹ W` in place on the first `rows` rows of `w`, with the lower Cholesky factor `l`
    /// (`rows × rows`, row-major), sixteen columns at a time (or eight where fewer remain).
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn forward_substitute(
        w: &mut [f64],
        s: usize,
        n: usize,
        l: &[f64],
        rows: usize,
    ) {
        assert!(s.is_multiple_of(8) && n <= s && rows * s <= w.len() && rows * rows <= l.len());
        let wp = w.as_mut_ptr();
        let mut j = 0;
        while j < n {
            let wide = j + 16 <= s && j + 8 < n;
            for b in 0..rows {
                // SAFETY: rows b, c < rows and columns j..j+16 <= s (or j..j+8 when not wide).
                unsafe {
                    let rb = wp.add(b * s + j);
                    let mut a = [
                        _mm256_loadu_pd(rb),
                        _mm256_loadu_pd(rb.add(4)),
                        _mm256_setzero_pd(),
                        _mm256_setzero_pd(),
                    ];
                    if wide {
                        a[2] = _mm256_loadu_pd(rb.add(8));
                        a[3] = _mm256_loadu_pd(rb.add(12));
                    }
                    for c in 0..b {
                        let f = _mm256_set1_pd(*l.get_unchecked(b * rows + c));
                        let rc = wp.add(c * s + j);
                        a[0] = _mm256_fnmadd_pd(f, _mm256_loadu_pd(rc), a[0]);
                        a[1] = _mm256_fnmadd_pd(f, _mm256_loadu_pd(rc.add(4)), a[1]);
                        if wide {
                            a[2] = _mm256_fnmadd_pd(f, _mm256_loadu_pd(rc.add(8)), a[2]);
                            a[3] = _mm256_fnmadd_pd(f, _mm256_loadu_pd(rc.add(12)), a[3]);
                        }
                    }
                    let inv = _mm256_set1_pd(1.0 / *l.get_unchecked(b * rows + b));
                    _mm256_storeu_pd(rb, _mm256_mul_pd(a[0], inv));
                    _mm256_storeu_pd(rb.add(4), _mm256_mul_pd(a[1], inv));
                    if wide {
                        _mm256_storeu_pd(rb.add(8), _mm256_mul_pd(a[2], inv));
                        _mm256_storeu_pd(rb.add(12), _mm256_mul_pd(a[3], inv));
                    }
                }
            }
            j += if wide { 16 } else { 8 };
        }
    }

    /// Copies the lower triangle of the first `n` rows onto the upper one, by 4×4 blocks
    /// transposed in registers (the diagonal blocks element by element); blocks may reach into
    /// the padding.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn mirror_lower(p: &mut [f64], s: usize, n: usize) {
        assert!(s.is_multiple_of(8) && n <= s && s * s <= p.len());
        let pp = p.as_mut_ptr();
        let nb = n.div_ceil(4) * 4;
        let mut i = 0;
        while i < nb {
            // SAFETY: rows and columns below nb <= s.
            unsafe {
                for a in 0..4 {
                    for b in a + 1..4 {
                        *pp.add((i + a) * s + i + b) = *pp.add((i + b) * s + i + a);
                    }
                }
                let mut j = i + 4;
                while j < nb {
                    // Block (rows j..j+4, columns i..i+4) transposed into (rows i.., columns j..).
                    let r0 = _mm256_loadu_pd(pp.add(j * s + i));
                    let r1 = _mm256_loadu_pd(pp.add((j + 1) * s + i));
                    let r2 = _mm256_loadu_pd(pp.add((j + 2) * s + i));
                    let r3 = _mm256_loadu_pd(pp.add((j + 3) * s + i));
                    let t0 = _mm256_unpacklo_pd(r0, r1);
                    let t1 = _mm256_unpackhi_pd(r0, r1);
                    let t2 = _mm256_unpacklo_pd(r2, r3);
                    let t3 = _mm256_unpackhi_pd(r2, r3);
                    _mm256_storeu_pd(pp.add(i * s + j), _mm256_permute2f128_pd(t0, t2, 0x20));
                    _mm256_storeu_pd(
                        pp.add((i + 1) * s + j),
                        _mm256_permute2f128_pd(t1, t3, 0x20),
                    );
                    _mm256_storeu_pd(
                        pp.add((i + 2) * s + j),
                        _mm256_permute2f128_pd(t0, t2, 0x31),
                    );
                    _mm256_storeu_pd(
                        pp.add((i + 3) * s + j),
                        _mm256_permute2f128_pd(t1, t3, 0x31),
                    );
                    j += 4;
                }
            }
            i += 4;
        }
    }

    /// `P ← P − Yᵀ Y` on the lower triangle (in blocks of 4 rows × 8 columns, which may spill
    /// into the upper triangle and the padding), `Y` the first `rows` rows of `y`.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn subtract_gram_lower(
        p: &mut [f64],
        s: usize,
        n: usize,
        y: &[f64],
        rows: usize,
    ) {
        assert!(s.is_multiple_of(8) && n <= s && s * s <= p.len() && rows * s <= y.len());
        let pp = p.as_mut_ptr();
        let yp = y.as_ptr();
        let mut i0 = 0;
        while i0 < n {
            let jend = (i0 + 4).min(n);
            let mut j = 0;
            while j < jend {
                // SAFETY: rows i0..i0+4 <= s (s is a multiple of 4 and i0 < n <= s), columns
                // j..j+8 <= s, rows of y below `rows`.
                unsafe {
                    let mut acc = [[_mm256_setzero_pd(); 2]; 4];
                    for r in 0..4 {
                        acc[r][0] = _mm256_loadu_pd(pp.add((i0 + r) * s + j));
                        acc[r][1] = _mm256_loadu_pd(pp.add((i0 + r) * s + j + 4));
                    }
                    for b in 0..rows {
                        let yb = yp.add(b * s);
                        let y0 = _mm256_loadu_pd(yb.add(j));
                        let y1 = _mm256_loadu_pd(yb.add(j + 4));
                        for r in 0..4 {
                            let c = _mm256_broadcast_sd(&*yb.add(i0 + r));
                            acc[r][0] = _mm256_fnmadd_pd(c, y0, acc[r][0]);
                            acc[r][1] = _mm256_fnmadd_pd(c, y1, acc[r][1]);
                        }
                    }
                    for r in 0..4 {
                        _mm256_storeu_pd(pp.add((i0 + r) * s + j), acc[r][0]);
                        _mm256_storeu_pd(pp.add((i0 + r) * s + j + 4), acc[r][1]);
                    }
                }
                j += 8;
            }
            i0 += 4;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimation::UavPose;
    use crate::planning::PlannerParams;
    use crate::planning::marginal::MarginalSource;
    use crate::planning::naive::naive_pass;
    use crate::planning::predict::{MostLikely, in_reach, predict};
    use crate::planning::synthetic::{MapSpec, generate_map, random_candidates};

    /// Batched updates, drops, tracked instances and both compiled variants against the naive
    /// re-factorisation, on candidates long and busy enough to exercise each of them.
    #[test]
    fn batched_pass_with_drops_equals_naive_in_both_variants() {
        let params = PlannerParams::default();
        let spec = MapSpec {
            keyframes: 400,
            landmarks: 60,
            area_m: 160.0,
            ..MapSpec::default()
        };
        let map = generate_map(&spec, &params, 5).unwrap();
        let est = &map.estimate;
        let landmarks = map.map_landmarks(spec.landmarks, false);
        let start = *est.get::<UavPose>(map.current_pose).unwrap();
        let (mut big_batch, mut tracked, mut dropped_early) = (0, 0, 0);
        let (mut portable_scratch, mut fused_scratch) = (Scratch::default(), Scratch::default());
        for c in random_candidates(&start, 6, 30, params.step_length_m, 9) {
            let poses = c.expand(&start, params.step_length_m).unwrap();
            let reach = in_reach(&landmarks, &poses, params.camera.max_range_m);
            let pred = predict(&start, &poses, &landmarks, &reach, &params, &mut MostLikely);
            let mut keys = vec![map.current_pose];
            keys.extend_from_slice(&pred.old);
            let prior = map.information.joint_covariance(&keys).unwrap();
            let naive = naive_pass(&map.information, map.current_pose, &pred).unwrap();
            // One scratch each across all candidates: stale buffers must not leak into results.
            let portable =
                forward_pass_with::<false>(&pred, &prior, &mut portable_scratch).unwrap();
            let fused = forward_pass(&pred, &prior, &mut fused_scratch).unwrap();
            for (t, ((a, b), r)) in portable.iter().zip(&fused).zip(&naive).enumerate() {
                for x in [a, b] {
                    let rel = (x.trace().sqrt() - r.trace().sqrt()).abs() / r.trace().sqrt();
                    assert!(rel <= 1e-9, "{} step {t}: {rel:e}", c.name);
                }
            }
            big_batch += pred
                .steps
                .iter()
                .filter(|s| s.observations.len() >= 3)
                .count();
            let mut last = vec![0; pred.old.len()];
            let mut seen = vec![0; pred.n_instances];
            for (t, s) in pred.steps.iter().enumerate() {
                for o in &s.observations {
                    match o.target {
                        Target::Old(k) => last[k] = t,
                        Target::Instance(k) => seen[k] += 1,
                    }
                }
            }
            tracked += seen.iter().filter(|&&n| n > 1).count();
            dropped_early += last.iter().filter(|&&t| t + 5 < pred.steps.len()).count();
        }
        assert!(
            big_batch > 20 && tracked > 0 && dropped_early > 3,
            "batches {big_batch}, tracked instances {tracked}, early drops {dropped_early}"
        );
    }
}
