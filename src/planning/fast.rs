//! The exact fast path (DESIGN §4): given the joint marginal covariance of the old variables a
//! candidate involves (current pose first, then the map landmarks it re-identifies), run the
//! candidate's predicted factors forward in covariance form over a small state
//! `[current pose | those landmarks | new instances]`.
//!
//! Why this is exact: the predicted factors touch only the involved old variables and new ones,
//! so the old map enters only through that joint marginal. Each step's odometry factor
//! `‖A δx_{t−1} + B δx_t + e‖²` determines the new pose as `δx_t = −B⁻¹(A δx_{t−1} + e)`; the
//! previous pose is never touched again, so overwriting its slot marginalises it exactly. An
//! observation `‖H_x δx_t + H_l δl + e‖²` of a known variable is a Kalman update; the first
//! observation of a new instance (no prior) initialises it as `δl = −H_l⁻¹(H_x δx_t + e)`. For a
//! linear-Gaussian model these give the same posterior as re-factorising the whole augmented
//! information matrix, after every step, which the naive reference checks. The cost per
//! observation is O(n²) in the small state's size n, independent of the SLAM graph.

// Index loops mirror the block formulas and keep the inner loops vectorisable.
#![allow(clippy::needless_range_loop)]

use nalgebra::{DMatrix, Matrix3, Matrix4};

use super::predict::{Prediction, Target};

/// Per step: predicted position covariance of that step's pose, given all factors up to it.
pub(crate) fn forward_pass(
    pred: &Prediction,
    prior: &DMatrix<f64>,
) -> Result<Vec<Matrix3<f64>>, usize> {
    let m = pred.old.len();
    let n0 = 4 + 3 * m;
    debug_assert_eq!(prior.nrows(), n0);
    let s = n0 + 3 * pred.n_instances;
    let mut p = vec![0.0; s * s];
    for i in 0..n0 {
        for j in 0..n0 {
            p[i * s + j] = prior[(i, j)];
        }
    }
    let mut n = n0;
    let mut next_instance = n0;
    let mut inst_offset = vec![usize::MAX; pred.n_instances];
    let mut w = [vec![0.0; s], vec![0.0; s], vec![0.0; s]];
    let mut out = Vec::with_capacity(pred.steps.len());
    let mut row = [[0.0; 4]; 4];
    for (t, step) in pred.steps.iter().enumerate() {
        // Odometry: x_t = G x_{t-1} + noise, in the pose slot.
        let b_inv = step.odo_next.try_inverse().ok_or(t + 1)?;
        let g: Matrix4<f64> = -b_inv * step.odo_prev;
        let q = b_inv * b_inv.transpose();
        for j in 4..n {
            for (i, r) in row.iter_mut().enumerate() {
                r[0] = (0..4).map(|k| g[(i, k)] * p[k * s + j]).sum();
            }
            for (i, r) in row.iter().enumerate() {
                p[i * s + j] = r[0];
                p[j * s + i] = r[0];
            }
        }
        let ppp = Matrix4::from_fn(|i, j| p[i * s + j]);
        let new_pp = g * ppp * g.transpose() + q;
        for i in 0..4 {
            for j in 0..4 {
                p[i * s + j] = new_pp[(i, j)];
            }
        }
        for o in &step.observations {
            let v = match o.target {
                Target::Old(k) => 4 + 3 * k,
                Target::Instance(k) => {
                    if o.spawn {
                        inst_offset[k] = next_instance;
                        next_instance += 3;
                    }
                    inst_offset[k]
                }
            };
            if o.spawn {
                // Initialise the instance from this observation: l = G_v x + noise.
                let hl_inv = o.h_l.try_inverse().ok_or(t + 1)?;
                let gv = -hl_inv * o.h_pose;
                let rv = hl_inv * hl_inv.transpose();
                for j in 0..n {
                    for c in 0..3 {
                        let val: f64 = (0..4).map(|k| gv[(c, k)] * p[k * s + j]).sum();
                        p[(v + c) * s + j] = val;
                        p[j * s + v + c] = val;
                    }
                }
                let ppp = Matrix4::from_fn(|i, j| p[i * s + j]);
                let pvv = gv * ppp * gv.transpose() + rv;
                for a in 0..3 {
                    for b in 0..3 {
                        p[(v + a) * s + v + b] = pvv[(a, b)];
                    }
                }
                n += 3;
                continue;
            }
            // Kalman update with the whitened (unit-noise) factor H = [H_x | H_l].
            for i in 0..n {
                let r = &p[i * s..i * s + n];
                for c in 0..3 {
                    let mut acc = 0.0;
                    for k in 0..4 {
                        acc += r[k] * o.h_pose[(c, k)];
                    }
                    for k in 0..3 {
                        acc += r[v + k] * o.h_l[(c, k)];
                    }
                    w[c][i] = acc;
                }
            }
            let mut sm = Matrix3::<f64>::identity();
            for a in 0..3 {
                for b in 0..3 {
                    let mut acc = 0.0;
                    for k in 0..4 {
                        acc += o.h_pose[(a, k)] * w[b][k];
                    }
                    for k in 0..3 {
                        acc += o.h_l[(a, k)] * w[b][v + k];
                    }
                    sm[(a, b)] += acc;
                }
            }
            let c = sm.cholesky().ok_or(t + 1)?.l();
            // W ← PHᵀ C⁻ᵀ, row by row (forward substitution with C).
            for i in 0..n {
                let y0 = w[0][i] / c[(0, 0)];
                let y1 = (w[1][i] - c[(1, 0)] * y0) / c[(1, 1)];
                let y2 = (w[2][i] - c[(2, 0)] * y0 - c[(2, 1)] * y1) / c[(2, 2)];
                w[0][i] = y0;
                w[1][i] = y1;
                w[2][i] = y2;
            }
            let (w0, w1, w2) = (&w[0][..n], &w[1][..n], &w[2][..n]);
            for i in 0..n {
                let (a0, a1, a2) = (w0[i], w1[i], w2[i]);
                let r = &mut p[i * s..i * s + n];
                for j in 0..n {
                    r[j] -= a0 * w0[j] + a1 * w1[j] + a2 * w2[j];
                }
            }
        }
        let cov = Matrix3::from_fn(|i, j| p[i * s + j]);
        if !(cov.trace() > 0.0 && cov.iter().all(|x| x.is_finite())) {
            return Err(t + 1);
        }
        out.push(cov);
    }
    Ok(out)
}
