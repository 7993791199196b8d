//! The naive reference: after every look-ahead step, add the predicted factors so far to the
//! whole SLAM information matrix, re-factorise it (sparse Cholesky) and read the step pose's
//! marginal. Exact by construction, and as slow as the graph is large; it exists to check the
//! fast path and to measure what the fast path saves.

use faer::linalg::solvers::SolveCore;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{SparseColMat, Triplet};
use faer::{Conj, Mat, Side};
use nalgebra::{DMatrix, Matrix3};

use super::marginal::SparseInformation;
use super::predict::{Prediction, Target};
use crate::estimation::{EstimationError, Key};

fn add_block(
    t: &mut Vec<Triplet<usize, usize, f64>>,
    ja: &DMatrix<f64>,
    oa: usize,
    jb: &DMatrix<f64>,
    ob: usize,
) {
    let m = ja.transpose() * jb;
    for i in 0..m.nrows() {
        for j in 0..m.ncols() {
            let (r, c) = (oa + i, ob + j);
            if r >= c {
                t.push(Triplet {
                    row: r,
                    col: c,
                    val: m[(i, j)],
                });
            }
        }
    }
}

fn add_factor(t: &mut Vec<Triplet<usize, usize, f64>>, blocks: &[(DMatrix<f64>, usize)]) {
    for (ja, oa) in blocks {
        for (jb, ob) in blocks {
            add_block(t, ja, *oa, jb, *ob);
        }
    }
}

/// Position covariance of every step's pose by re-factorising the augmented information.
pub(crate) fn naive_pass(
    info: &SparseInformation,
    current: Key,
    pred: &Prediction,
) -> Result<Vec<Matrix3<f64>>, EstimationError> {
    let layout = info.layout();
    let n_map = layout.dim();
    let (x0, _) = layout.block(current)?;
    let old_off: Vec<usize> = pred
        .old
        .iter()
        .map(|&k| layout.block(k).map(|b| b.0))
        .collect::<Result<_, _>>()?;
    let base: Vec<Triplet<usize, usize, f64>> = info
        .lower_entries()
        .iter()
        .map(|&(r, c, v)| Triplet {
            row: r,
            col: c,
            val: v,
        })
        .collect();
    let mut out = Vec::with_capacity(pred.steps.len());
    for t in 1..=pred.steps.len() {
        // Layout for this step: map | poses 1..t | instances spawned up to t.
        let pose_off = |s: usize| if s == 0 { x0 } else { n_map + 4 * (s - 1) };
        let mut inst_off = vec![usize::MAX; pred.n_instances];
        let mut next = n_map + 4 * t;
        let mut trips = base.clone();
        for (s0, step) in pred.steps[..t].iter().enumerate() {
            let s = s0 + 1;
            let a = DMatrix::from_fn(4, 4, |i, j| step.odo_prev[(i, j)]);
            let b = DMatrix::from_fn(4, 4, |i, j| step.odo_next[(i, j)]);
            add_factor(&mut trips, &[(a, pose_off(s - 1)), (b, pose_off(s))]);
            for o in &step.observations {
                let v = match o.target {
                    Target::Old(k) => old_off[k],
                    Target::Instance(k) => {
                        if o.spawn {
                            inst_off[k] = next;
                            next += 3;
                        }
                        inst_off[k]
                    }
                };
                let hp = DMatrix::from_fn(3, 4, |i, j| o.h_pose[(i, j)]);
                let hl = DMatrix::from_fn(3, 3, |i, j| o.h_l[(i, j)]);
                add_factor(&mut trips, &[(hp, pose_off(s)), (hl, v)]);
            }
        }
        let dim = next;
        let a =
            SparseColMat::<usize, f64>::try_new_from_triplets(dim, dim, &trips).map_err(|e| {
                EstimationError::LinearAlgebra {
                    stage: "sparse pattern",
                    detail: Some(format!("{e:?}")),
                }
            })?;
        let sym = SymbolicLlt::try_new(a.symbolic(), Side::Lower).map_err(|e| {
            EstimationError::LinearAlgebra {
                stage: "symbolic factorisation",
                detail: Some(format!("{e:?}")),
            }
        })?;
        let llt = Llt::try_new_with_symbolic(sym, a.as_ref(), Side::Lower)
            .map_err(|_| EstimationError::NotPositiveDefinite { near: None })?;
        let o = pose_off(t);
        let mut rhs = Mat::<f64>::zeros(dim, 3);
        for c in 0..3 {
            rhs[(o + c, c)] = 1.0;
        }
        llt.solve_in_place_with_conj(Conj::No, rhs.as_mut());
        out.push(Matrix3::from_fn(|i, j| rhs[(o + i, j)]));
    }
    Ok(out)
}
