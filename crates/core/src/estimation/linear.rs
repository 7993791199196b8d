//! Sparse linear algebra for the smoother: block-sparse normal equations, orderings, faer Cholesky.
//!
//! The pieces, in the order a solver uses them:
//! - [`BlockLayout`]: which variable sits at which scalar column (an explicit, deterministic
//!   ordering; by default the elimination ordering itself, from AMD on the *variable* graph).
//! - [`BlockPattern`]: the lower-triangular CSC sparsity of `H = Σ AᵀA` for that layout and a
//!   list of factor key sets, with the CSC slot of every (factor, key pair) precomputed, so each
//!   iteration only scatters.
//! - [`NormalEquations`]: the numeric `H` and `rhs = −Σ Aᵀb` assembled from [`LinearFactor`]s.
//! - [`SparseCholesky`]: faer's symbolic analysis done once per pattern and a numeric `LLᵀ` per
//!   iteration; a non-positive pivot becomes [`EstimationError::NotPositiveDefinite`] naming the
//!   variable whose column failed.

use std::collections::BTreeMap;

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt::factor::{LltError, LltRegularization};
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LltRef, SymbolicCholesky, SymbolicCholeskyRaw, SymmetricOrdering,
    factorize_symbolic_cholesky, supernodal::SupernodalLltRef,
};
use faer::sparse::linalg::{SupernodalThreshold, amd};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Par, Side};
use nalgebra::DMatrix;

use super::error::EstimationError;
use super::factor::LinearFactor;
use super::key::Key;
use super::values::Values;

/// Which variable occupies which scalar columns of the linear system.
///
/// Blocks are stored in column order; a key's tangent components occupy
/// `offset(b)..offset(b) + dim(b)` in its type's tangent order.
#[derive(Clone, Debug, PartialEq)]
pub struct BlockLayout {
    keys: Vec<Key>,
    offsets: Vec<usize>,
    index: BTreeMap<Key, usize>,
}

impl BlockLayout {
    /// A layout placing `keys` in the given order with the given dimensions.
    pub fn from_dims(keys: &[Key], dims: &[usize]) -> Result<Self, EstimationError> {
        let mut offsets = Vec::with_capacity(keys.len() + 1);
        let mut index = BTreeMap::new();
        let mut off = 0;
        for (b, (&k, &d)) in keys.iter().zip(dims).enumerate() {
            if index.insert(k, b).is_some() {
                return Err(EstimationError::DuplicateKey {
                    key: k,
                    context: "a variable ordering",
                });
            }
            offsets.push(off);
            off += d;
        }
        offsets.push(off);
        Ok(BlockLayout {
            keys: keys.to_vec(),
            offsets,
            index,
        })
    }

    /// A layout placing `keys` in the given order, with dimensions taken from `values`.
    pub fn new(keys: &[Key], values: &Values) -> Result<Self, EstimationError> {
        let mut offsets = Vec::with_capacity(keys.len() + 1);
        let mut index = BTreeMap::new();
        let mut off = 0;
        for (b, &k) in keys.iter().enumerate() {
            let v = values.variable(k).ok_or(EstimationError::MissingKey(k))?;
            if index.insert(k, b).is_some() {
                return Err(EstimationError::DuplicateKey {
                    key: k,
                    context: "a variable ordering",
                });
            }
            offsets.push(off);
            off += v.dim();
        }
        offsets.push(off);
        Ok(BlockLayout {
            keys: keys.to_vec(),
            offsets,
            index,
        })
    }

    /// Number of variables (blocks).
    pub fn n_blocks(&self) -> usize {
        self.keys.len()
    }

    /// Total scalar dimension.
    pub fn dim(&self) -> usize {
        *self.offsets.last().unwrap_or(&0)
    }

    /// Keys in column order.
    pub fn keys(&self) -> &[Key] {
        &self.keys
    }

    /// Block position of `key`.
    pub fn block_of(&self, key: Key) -> Option<usize> {
        self.index.get(&key).copied()
    }

    /// First scalar column of block `b`.
    pub fn offset(&self, b: usize) -> usize {
        self.offsets[b]
    }

    /// Tangent dimension of block `b`.
    pub fn block_dim(&self, b: usize) -> usize {
        self.offsets[b + 1] - self.offsets[b]
    }

    /// The key whose block contains scalar column `col`.
    pub fn key_at_scalar(&self, col: usize) -> Option<Key> {
        if col >= self.dim() {
            return None;
        }
        // offsets is sorted; the block is the last offset <= col.
        let b = self.offsets.partition_point(|&o| o <= col) - 1;
        self.keys.get(b).copied()
    }

    /// `values` with every variable retracted by its slice of `delta`.
    pub fn retract(&self, values: &Values, delta: &[f64]) -> Values {
        let mut out = values.clone();
        for (b, &k) in self.keys.iter().enumerate() {
            if let Some(v) = out.variable_mut(k) {
                *v = v.retract(&delta[self.offsets[b]..self.offsets[b + 1]]);
            }
        }
        out
    }
}

/// How variables are ordered for elimination.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum OrderingMethod {
    /// AMD on the variable (block) graph, expanded to scalars: a cheaper ordering, natural
    /// supernodes, and the layout *is* the elimination order (faer gets the identity).
    #[default]
    BlockAmd,
    /// Variables in key order; faer's AMD on the scalar pattern.
    ScalarAmd,
    /// Variables in key order, no reordering (for tests and tiny problems).
    Natural,
}

/// The distinct keys touched by `factor_keys`, in first-seen order of key (sorted).
pub fn graph_keys<'a>(factor_keys: impl IntoIterator<Item = &'a [Key]>) -> Vec<Key> {
    let mut set = std::collections::BTreeSet::new();
    for ks in factor_keys {
        set.extend(ks.iter().copied());
    }
    set.into_iter().collect()
}

/// Elimination order of `keys` by AMD on the variable graph induced by `factor_keys`, with the
/// keys in `last` (in that order) placed at the end. Deterministic: the input is built in key
/// order and AMD has no randomness.
pub fn block_amd_order<'a>(
    keys: &[Key],
    factor_keys: impl IntoIterator<Item = &'a [Key]>,
    last: &[Key],
) -> Result<Vec<Key>, EstimationError> {
    let pos: BTreeMap<Key, usize> = keys.iter().enumerate().map(|(i, &k)| (k, i)).collect();
    let mut is_last = vec![false; keys.len()];
    for k in last {
        let &i = pos.get(k).ok_or(EstimationError::MissingKey(*k))?;
        if is_last[i] {
            return Err(EstimationError::DuplicateKey {
                key: *k,
                context: "the keys ordered last",
            });
        }
        is_last[i] = true;
    }
    // Compress the free blocks to 0..m.
    let mut free_index = vec![usize::MAX; keys.len()];
    let mut free: Vec<usize> = Vec::new();
    for i in 0..keys.len() {
        if !is_last[i] {
            free_index[i] = free.len();
            free.push(i);
        }
    }
    let m = free.len();
    let mut blocks = Vec::new();
    let mut start = vec![0];
    for ks in factor_keys {
        for k in ks {
            let &i = pos.get(k).ok_or(EstimationError::MissingKey(*k))?;
            if !is_last[i] {
                blocks.push(free_index[i] as u32);
            }
        }
        start.push(blocks.len());
    }
    let perm = amd_block_order(m, &blocks, &start)?;
    let mut order: Vec<Key> = perm.iter().map(|&p| keys[free[p]]).collect();
    order.extend_from_slice(last);
    Ok(order)
}

/// AMD on the graph of `m` blocks whose cliques are the factors' block lists (flat, factor `f`
/// at `start[f]..start[f + 1]`): the elimination order, position → block. Deterministic.
pub fn amd_block_order(
    m: usize,
    blocks: &[u32],
    start: &[usize],
) -> Result<Vec<usize>, EstimationError> {
    let mut adj: Vec<Vec<usize>> = vec![Vec::new(); m];
    for w in start.windows(2) {
        let fb = &blocks[w[0]..w[1]];
        for &a in fb {
            for &b in fb {
                if a != b {
                    adj[a as usize].push(b as usize);
                }
            }
        }
    }
    let mut col_ptr = Vec::with_capacity(m + 1);
    let mut row_idx = Vec::new();
    col_ptr.push(0usize);
    for list in &mut adj {
        list.sort_unstable();
        list.dedup();
        row_idx.extend_from_slice(list);
        col_ptr.push(row_idx.len());
    }
    let mut perm = vec![0usize; m];
    let mut perm_inv = vec![0usize; m];
    if m > 0 {
        let sym = SymbolicSparseColMatRef::new_checked(m, m, &col_ptr, None, &row_idx);
        let mut mem =
            MemBuffer::try_new(amd::order_scratch::<usize>(m, row_idx.len())).map_err(|_| {
                EstimationError::LinearAlgebra {
                    stage: "allocating the ordering's workspace",
                    detail: None,
                }
            })?;
        amd::order(
            &mut perm,
            &mut perm_inv,
            sym,
            amd::Control::default(),
            MemStack::new(&mut mem),
        )
        .map_err(|e| EstimationError::LinearAlgebra {
            stage: "AMD ordering",
            detail: Some(format!("{e:?}")),
        })?;
    }
    Ok(perm)
}

/// Where an off-diagonal or diagonal block of one factor lands in the CSC values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct PairSlot {
    /// Position of the row key in the factor's key list.
    a: u32,
    /// Position of the column key in the factor's key list.
    b: u32,
    /// Offset of the row block within each column of the column block, after the diagonal
    /// part; `u32::MAX` for a diagonal block.
    base: u32,
}

const DIAGONAL: u32 = u32::MAX;

/// Lower-triangular CSC sparsity of the normal equations for a [`BlockLayout`] and a fixed
/// list of factor key sets, with each factor's scatter slots precomputed.
#[derive(Clone, Debug)]
pub struct BlockPattern {
    layout: BlockLayout,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    /// Block of each key position of each factor (`factor_block_start[f]..[f + 1]`).
    factor_blocks: Vec<u32>,
    factor_block_start: Vec<usize>,
    /// Per factor: its range in `slots`.
    factor_slot_range: Vec<(u32, u32)>,
    slots: Vec<PairSlot>,
}

impl BlockPattern {
    /// The pattern of `Σ AᵀA` for factors touching `factor_keys`, in `layout`'s column order.
    pub fn new<'a>(
        layout: BlockLayout,
        factor_keys: impl IntoIterator<Item = &'a [Key]>,
    ) -> Result<Self, EstimationError> {
        let mut blocks = Vec::new();
        let mut start = vec![0];
        for ks in factor_keys {
            for k in ks {
                let b = layout.block_of(*k).ok_or(EstimationError::MissingKey(*k))?;
                blocks.push(b as u32);
            }
            start.push(blocks.len());
        }
        Ok(Self::from_blocks(layout, blocks, start))
    }

    /// The same from each factor's blocks in `layout` given directly (flat, factor `f` at
    /// `start[f]..start[f + 1]`; every block index below `layout.n_blocks()`), for callers that
    /// index their variables densely and need no key lookups.
    pub fn from_blocks(layout: BlockLayout, blocks: Vec<u32>, start: Vec<usize>) -> Self {
        let nb = layout.n_blocks();
        let mut below: Vec<Vec<u32>> = vec![Vec::new(); nb];
        for w in start.windows(2) {
            let fb = &blocks[w[0]..w[1]];
            for &i in fb {
                for &j in fb {
                    if i > j {
                        below[j as usize].push(i);
                    }
                }
            }
        }
        // Per block column: sorted distinct row blocks below the diagonal, with their offset
        // inside each scalar column (after the lower part of the diagonal block).
        let mut col_blocks: Vec<Vec<(u32, u32)>> = Vec::with_capacity(nb);
        for list in &mut below {
            list.sort_unstable();
            list.dedup();
            let mut acc = 0u32;
            let mut v = Vec::with_capacity(list.len());
            for &i in list.iter() {
                v.push((i, acc));
                acc += layout.block_dim(i as usize) as u32;
            }
            col_blocks.push(v);
        }
        let n = layout.dim();
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::new();
        col_ptr.push(0);
        for (j, cb) in col_blocks.iter().enumerate() {
            let (oj, dj) = (layout.offset(j), layout.block_dim(j));
            for c in 0..dj {
                row_idx.extend(oj + c..oj + dj);
                for &(i, _) in cb {
                    let oi = layout.offset(i as usize);
                    row_idx.extend(oi..oi + layout.block_dim(i as usize));
                }
                col_ptr.push(row_idx.len());
            }
        }
        let mut slots = Vec::new();
        let mut factor_slot_range = Vec::with_capacity(start.len().saturating_sub(1));
        for w in start.windows(2) {
            let fb = &blocks[w[0]..w[1]];
            let first = slots.len() as u32;
            for (a, &i) in fb.iter().enumerate() {
                for (b, &j) in fb.iter().enumerate() {
                    let base = if i == j {
                        DIAGONAL
                    } else if i > j {
                        let list = &col_blocks[j as usize];
                        let p = list.partition_point(|&(r, _)| r < i);
                        list[p].1
                    } else {
                        continue;
                    };
                    slots.push(PairSlot {
                        a: a as u32,
                        b: b as u32,
                        base,
                    });
                }
            }
            factor_slot_range.push((first, slots.len() as u32));
        }
        BlockPattern {
            layout,
            col_ptr,
            row_idx,
            factor_blocks: blocks,
            factor_block_start: start,
            factor_slot_range,
            slots,
        }
    }

    fn blocks_of(&self, f: usize) -> &[u32] {
        &self.factor_blocks[self.factor_block_start[f]..self.factor_block_start[f + 1]]
    }

    /// The layout the pattern was built for.
    pub fn layout(&self) -> &BlockLayout {
        &self.layout
    }

    /// Scalar dimension.
    pub fn dim(&self) -> usize {
        self.layout.dim()
    }

    /// Stored entries (lower triangle).
    pub fn nnz(&self) -> usize {
        self.row_idx.len()
    }

    /// Number of factors the pattern was built for.
    pub fn n_factors(&self) -> usize {
        self.factor_block_start.len().saturating_sub(1)
    }

    /// The CSC column pointers.
    pub fn col_ptr(&self) -> &[usize] {
        &self.col_ptr
    }

    /// The CSC row indices (sorted within each column, diagonal first).
    pub fn row_idx(&self) -> &[usize] {
        &self.row_idx
    }

    /// A faer view of the symbolic structure.
    pub fn symbolic(&self) -> SymbolicSparseColMatRef<'_, usize> {
        let n = self.dim();
        // Built sorted and in range above; the checked constructor re-verifies cheaply.
        SymbolicSparseColMatRef::new_checked(n, n, &self.col_ptr, None, &self.row_idx)
    }

    /// Index of the diagonal entry of scalar column `c` in the values array.
    pub fn diagonal_slot(&self, c: usize) -> usize {
        self.col_ptr[c]
    }

    /// Whether `other` has the identical layout and sparsity (symbolic analyses are shareable).
    pub fn same_structure(&self, other: &BlockPattern) -> bool {
        self.layout.keys == other.layout.keys
            && self.layout.offsets == other.layout.offsets
            && self.col_ptr == other.col_ptr
            && self.row_idx == other.row_idx
    }
}

/// Numeric normal equations `H δ = rhs` with `H = Σ AᵀA` (lower triangle, CSC values in a
/// [`BlockPattern`]'s order) and `rhs = −Σ Aᵀb`, plus `Σ‖b‖²`.
#[derive(Clone, Debug)]
pub struct NormalEquations {
    /// CSC values of the lower triangle of `H`.
    pub h: Vec<f64>,
    /// Right-hand side `−Aᵀb`.
    pub rhs: Vec<f64>,
    /// `Σ‖b‖²`, the linearised chi2 at δ = 0.
    pub b_squared: f64,
}

impl NormalEquations {
    /// Assembles from linear factors given in the pattern's factor order.
    pub fn assemble(
        pattern: &BlockPattern,
        factors: &[LinearFactor],
    ) -> Result<Self, EstimationError> {
        let mut out = Self::empty();
        out.reassemble(pattern, factors)?;
        Ok(out)
    }

    /// No equations yet (fill with [`Self::reassemble_from`]).
    pub fn empty() -> Self {
        NormalEquations {
            h: Vec::new(),
            rhs: Vec::new(),
            b_squared: 0.0,
        }
    }

    /// Re-assembles in place (no allocation when the pattern is unchanged).
    pub fn reassemble(
        &mut self,
        pattern: &BlockPattern,
        factors: &[LinearFactor],
    ) -> Result<(), EstimationError> {
        self.reassemble_from(pattern, factors.len(), |f, jacobians| {
            jacobians.extend(factors[f].jacobians.iter());
            factors[f].b.as_slice()
        })
    }

    /// Re-assembles in place from `n_factors` factors given by `factor(f, jacobians)`, which
    /// pushes factor `f`'s Jacobian blocks (the pattern's keys, in order) and returns its
    /// whitened residual. Lets a caller assemble from data it holds in its own layout without
    /// building [`LinearFactor`]s.
    pub fn reassemble_from<'s>(
        &mut self,
        pattern: &BlockPattern,
        n_factors: usize,
        factor: impl FnMut(usize, &mut Vec<&'s DMatrix<f64>>) -> &'s [f64],
    ) -> Result<(), EstimationError> {
        self.assemble_from(pattern, n_factors, factor, true)
    }

    /// [`Self::reassemble_from`], or with `with_h` false only `rhs` and `Σ‖b‖²`.
    fn assemble_from<'s>(
        &mut self,
        pattern: &BlockPattern,
        n_factors: usize,
        mut factor: impl FnMut(usize, &mut Vec<&'s DMatrix<f64>>) -> &'s [f64],
        with_h: bool,
    ) -> Result<(), EstimationError> {
        if n_factors != pattern.n_factors() {
            return Err(EstimationError::DimensionMismatch {
                what: "linear factors against the pattern's",
                expected: pattern.n_factors(),
                found: n_factors,
            });
        }
        if with_h {
            self.h.clear();
            self.h.resize(pattern.nnz(), 0.0);
        }
        self.rhs.clear();
        self.rhs.resize(pattern.dim(), 0.0);
        self.b_squared = 0.0;
        let layout = &pattern.layout;
        let mut jacobians: Vec<&'s DMatrix<f64>> = Vec::with_capacity(8);
        for f in 0..n_factors {
            jacobians.clear();
            let b = factor(f, &mut jacobians);
            let blocks = pattern.blocks_of(f);
            if jacobians.len() != blocks.len() {
                return Err(EstimationError::DimensionMismatch {
                    what: "a linear factor's Jacobian blocks against its keys",
                    expected: blocks.len(),
                    found: jacobians.len(),
                });
            }
            let m = b.len();
            for (jac, &blk) in jacobians.iter().zip(blocks) {
                let d = layout.block_dim(blk as usize);
                if jac.nrows() != m {
                    return Err(EstimationError::DimensionMismatch {
                        what: "a Jacobian block's rows against its factor's residual",
                        expected: m,
                        found: jac.nrows(),
                    });
                }
                if jac.ncols() != d {
                    return Err(EstimationError::DimensionMismatch {
                        what: "a Jacobian block's columns against its variable",
                        expected: d,
                        found: jac.ncols(),
                    });
                }
            }
            self.b_squared += b.iter().map(|v| v * v).sum::<f64>();
            for (jac, &blk) in jacobians.iter().zip(blocks) {
                let o = layout.offset(blk as usize);
                let a = jac.as_slice();
                for c in 0..jac.ncols() {
                    self.rhs[o + c] -= dot(&a[c * m..(c + 1) * m], b);
                }
            }
            if m == 0 || !with_h {
                // A factor without rows adds nothing to H (and `chunks_exact` needs rows).
                continue;
            }
            let (s0, s1) = pattern.factor_slot_range[f];
            for slot in &pattern.slots[s0 as usize..s1 as usize] {
                let ja = jacobians[slot.a as usize];
                let jb = jacobians[slot.b as usize];
                let (aa, ab) = (ja.as_slice(), jb.as_slice());
                let bj = blocks[slot.b as usize] as usize;
                let (oj, dj) = (layout.offset(bj), layout.block_dim(bj));
                for (c, colb) in ab.chunks_exact(m).enumerate().take(dj) {
                    let start = pattern.col_ptr[oj + c];
                    if slot.base == DIAGONAL {
                        let out = &mut self.h[start..start + dj - c];
                        for (h, cola) in out.iter_mut().zip(aa.chunks_exact(m).skip(c)) {
                            *h += dot(cola, colb);
                        }
                    } else {
                        let s = start + (dj - c) + slot.base as usize;
                        let out = &mut self.h[s..s + ja.ncols()];
                        for (h, cola) in out.iter_mut().zip(aa.chunks_exact(m)) {
                            *h += dot(cola, colb);
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// Recomputes only `rhs` and `Σ‖b‖²` from the same factors as [`Self::reassemble_from`],
    /// keeping `H`: exact when the Jacobians have not changed since `H` was assembled (a
    /// Gauss-Newton step that relinearised nothing moves only the residuals).
    pub fn reassemble_rhs_from<'s>(
        &mut self,
        pattern: &BlockPattern,
        n_factors: usize,
        factor: impl FnMut(usize, &mut Vec<&'s DMatrix<f64>>) -> &'s [f64],
    ) -> Result<(), EstimationError> {
        if self.h.len() != pattern.nnz() {
            return Err(EstimationError::Misuse(
                "right-hand side for equations assembled on another pattern",
            ));
        }
        self.assemble_from(pattern, n_factors, factor, false)
    }

    /// Adds a quadratic on one block, `½δᵀHδ + gᵀδ` in chi2 terms (`h` to `H`'s diagonal block,
    /// `−g` to the right-hand side): a summary of factors that touch only that block. With `h`
    /// `None`, only the right-hand side (as [`Self::reassemble_rhs_from`]).
    pub fn add_block_quadratic(
        &mut self,
        pattern: &BlockPattern,
        block: usize,
        h: Option<&DMatrix<f64>>,
        g: &[f64],
    ) {
        let layout = &pattern.layout;
        let (o, d) = (layout.offset(block), layout.block_dim(block));
        for (r, gi) in self.rhs[o..o + d].iter_mut().zip(g) {
            *r -= gi;
        }
        if let Some(h) = h {
            // Column `o + c` starts with the diagonal block's rows `o + c..o + d`.
            for c in 0..d {
                let start = pattern.col_ptr[o + c];
                for r in c..d {
                    self.h[start + r - c] += h[(r, c)];
                }
            }
        }
    }

    /// The diagonal of `H` (for diagonal damping).
    pub fn diagonal(&self, pattern: &BlockPattern) -> Vec<f64> {
        (0..pattern.dim())
            .map(|c| self.h[pattern.diagonal_slot(c)])
            .collect()
    }
}

fn dot(x: &[f64], y: &[f64]) -> f64 {
    // Residuals are 1 to 6 rows long; fixed lengths unroll. Same order of additions as the
    // general case, so the same bits.
    fn fixed<const N: usize>(x: &[f64], y: &[f64]) -> f64 {
        let (x, y): (&[f64; N], &[f64; N]) = (x.try_into().unwrap(), y.try_into().unwrap());
        let mut sum = 0.0;
        for i in 0..N {
            sum += x[i] * y[i];
        }
        sum
    }
    if x.len() == y.len() {
        match x.len() {
            1 => return fixed::<1>(x, y),
            2 => return fixed::<2>(x, y),
            3 => return fixed::<3>(x, y),
            4 => return fixed::<4>(x, y),
            5 => return fixed::<5>(x, y),
            6 => return fixed::<6>(x, y),
            _ => {}
        }
    }
    x.iter().zip(y).map(|(a, b)| a * b).sum()
}

/// `Σ_f ‖b_f + Σ_k A_k δ_k‖²`: the linearised chi2 after a step, evaluated factor by factor
/// (exact, no cancellation against `Σ‖b‖²`).
pub fn linearized_chi2(pattern: &BlockPattern, factors: &[LinearFactor], delta: &[f64]) -> f64 {
    let layout = &pattern.layout;
    let mut total = 0.0;
    let mut r = Vec::new();
    for (f, lf) in factors.iter().enumerate() {
        r.clear();
        r.extend_from_slice(lf.b.as_slice());
        let m = r.len();
        for (jac, &blk) in lf.jacobians.iter().zip(pattern.blocks_of(f)) {
            let o = layout.offset(blk as usize);
            let a = jac.as_slice();
            for c in 0..jac.ncols() {
                let dc = delta[o + c];
                for (ri, ai) in r.iter_mut().zip(&a[c * m..(c + 1) * m]) {
                    *ri += ai * dc;
                }
            }
        }
        total += r.iter().map(|v| v * v).sum::<f64>();
    }
    total
}

/// Scalar ordering handed to faer's symbolic analysis.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScalarOrdering {
    /// The layout is already the elimination order.
    Identity,
    /// faer's AMD on the scalar pattern.
    Amd,
}

/// Simplicial or supernodal Cholesky.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FactorVariant {
    /// faer decides from the flop / nnz ratio.
    #[default]
    Auto,
    /// Column by column (very sparse factors).
    Simplicial,
    /// Dense blocks per supernode (BLAS-3).
    Supernodal,
    /// One dense `L` (small systems: no symbolic analysis, no sparse bookkeeping; identity
    /// ordering only).
    Dense,
}

/// A sparse `LLᵀ` of the normal equations: faer's symbolic analysis (done once per pattern) and
/// caller-owned numeric buffers reused by every factorisation.
pub struct SparseCholesky {
    /// `None`: [`FactorVariant::Dense`], with `l_values` the column-major `n × n` factor.
    symbolic: Option<SymbolicCholesky<usize>>,
    l_values: Vec<f64>,
    mem: MemBuffer,
    par: Par,
    factored: bool,
    n: usize,
    identity_ordered: bool,
}

impl std::fmt::Debug for SparseCholesky {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SparseCholesky")
            .field("n", &self.n)
            .field("factor_nnz", &self.l_values.len())
            .field("supernodal", &self.is_supernodal())
            .field("factored", &self.factored)
            .finish()
    }
}

impl SparseCholesky {
    /// Symbolic analysis of `pattern`, letting faer choose simplicial or supernodal.
    pub fn analyze(
        pattern: &BlockPattern,
        ordering: ScalarOrdering,
    ) -> Result<Self, EstimationError> {
        Self::analyze_with(pattern, ordering, FactorVariant::Auto)
    }

    /// Symbolic analysis of `pattern` with the factorisation variant chosen by the caller.
    pub fn analyze_with(
        pattern: &BlockPattern,
        ordering: ScalarOrdering,
        variant: FactorVariant,
    ) -> Result<Self, EstimationError> {
        let n = pattern.dim();
        if variant == FactorVariant::Dense {
            if ordering != ScalarOrdering::Identity {
                return Err(EstimationError::Misuse(
                    "a dense Cholesky keeps the layout's order",
                ));
            }
            return Ok(SparseCholesky {
                symbolic: None,
                l_values: vec![0.0; n * n],
                mem: MemBuffer::new(StackReq::EMPTY),
                par: Par::Seq,
                factored: false,
                n,
                identity_ordered: true,
            });
        }
        // faer's `Identity` ordering skips the lower → upper conversion the symbolic analysis
        // expects, so the identity is passed as a custom permutation instead.
        let identity: Vec<usize> = (0..n).collect();
        let perm = faer::perm::PermRef::new_checked(&identity, &identity, n);
        let ord = match ordering {
            ScalarOrdering::Identity => SymmetricOrdering::Custom(perm),
            ScalarOrdering::Amd => SymmetricOrdering::Amd,
        };
        let params = CholeskySymbolicParams {
            supernodal_flop_ratio_threshold: match variant {
                FactorVariant::Auto => SupernodalThreshold::AUTO,
                FactorVariant::Simplicial => SupernodalThreshold::FORCE_SIMPLICIAL,
                FactorVariant::Supernodal | FactorVariant::Dense => {
                    SupernodalThreshold::FORCE_SUPERNODAL
                }
            },
            ..Default::default()
        };
        let symbolic = factorize_symbolic_cholesky(pattern.symbolic(), Side::Lower, ord, params)
            .map_err(|e| EstimationError::LinearAlgebra {
                stage: "symbolic Cholesky",
                detail: Some(format!("{e:?}")),
            })?;
        let identity_ordered = ordering == ScalarOrdering::Identity;
        let par = Par::Seq;
        let req = StackReq::any_of(&[
            symbolic.factorize_numeric_llt_scratch::<f64>(par, Default::default()),
            symbolic.solve_in_place_scratch::<f64>(1, par),
        ]);
        let mem = MemBuffer::try_new(req).map_err(|_| EstimationError::LinearAlgebra {
            stage: "allocating the Cholesky workspace",
            detail: None,
        })?;
        let l_values = vec![0.0; symbolic.len_val()];
        Ok(SparseCholesky {
            symbolic: Some(symbolic),
            l_values,
            mem,
            par,
            factored: false,
            n,
            identity_ordered,
        })
    }

    /// Whether the analysis chose the supernodal (BLAS-3) variant.
    pub fn is_supernodal(&self) -> bool {
        matches!(
            self.symbolic.as_ref().map(|s| s.raw()),
            Some(SymbolicCholeskyRaw::Supernodal(_))
        )
    }

    /// Whether this is the dense variant ([`FactorVariant::Dense`]).
    pub fn is_dense(&self) -> bool {
        self.symbolic.is_none()
    }

    /// Number of stored entries of `L`.
    pub fn factor_nnz(&self) -> usize {
        match &self.symbolic {
            Some(s) => s.len_val(),
            None => self.n * (self.n + 1) / 2,
        }
    }

    /// Numeric factorisation of `h` (values in `pattern`'s CSC order) plus `damping` added to
    /// the diagonal (`damping[c]` on column `c`, if given). A non-positive pivot is
    /// [`EstimationError::NotPositiveDefinite`] naming the variable whose column failed.
    pub fn factorize(
        &mut self,
        pattern: &BlockPattern,
        h: &[f64],
        damping: Option<&[f64]>,
    ) -> Result<(), EstimationError> {
        self.factored = false;
        let n = pattern.dim();
        if n != self.n || h.len() != pattern.nnz() {
            return Err(EstimationError::Misuse(
                "matrix does not match the analysed pattern",
            ));
        }
        if h.iter().any(|v| !v.is_finite()) {
            return Err(EstimationError::NonFinite {
                what: "normal equations",
                near: None,
            });
        }
        let damped;
        let values: &[f64] = match damping {
            Some(d) => {
                let mut v = h.to_vec();
                for (c, dc) in d.iter().enumerate() {
                    v[pattern.diagonal_slot(c)] += dc;
                }
                damped = v;
                &damped
            }
            None => h,
        };
        let Some(symbolic) = &self.symbolic else {
            return match dense_llt(pattern, values, &mut self.l_values) {
                Ok(()) => {
                    self.factored = true;
                    Ok(())
                }
                Err(col) => Err(EstimationError::NotPositiveDefinite {
                    near: pattern.layout().key_at_scalar(col),
                }),
            };
        };
        let a = SparseColMatRef::new(pattern.symbolic(), values);
        let result = symbolic.factorize_numeric_llt(
            &mut self.l_values,
            a,
            Side::Lower,
            LltRegularization::default(),
            self.par,
            MemStack::new(&mut self.mem),
            Default::default(),
        );
        match result {
            Ok(_) => {
                self.factored = true;
                Ok(())
            }
            Err(LltError::NonPositivePivot { index }) => {
                // The simplicial kernel reports the failing column one-based, the supernodal
                // (dense) kernel zero-based.
                let col = match symbolic.raw() {
                    SymbolicCholeskyRaw::Simplicial(_) => index.saturating_sub(1),
                    SymbolicCholeskyRaw::Supernodal(_) => index,
                }
                .min(n.saturating_sub(1));
                // Map the permuted column back to the layout's column.
                let original = match symbolic.perm() {
                    Some(p) => p.arrays().0[col],
                    None => col,
                };
                Err(EstimationError::NotPositiveDefinite {
                    near: pattern.layout().key_at_scalar(original),
                })
            }
        }
    }

    /// Solves `H x = rhs` in place with the last successful factorisation.
    pub fn solve_in_place(&mut self, rhs: &mut [f64]) -> Result<(), EstimationError> {
        if !self.factored {
            return Err(EstimationError::Misuse(
                "solve before a successful factorisation",
            ));
        }
        let n = rhs.len();
        let Some(symbolic) = &self.symbolic else {
            dense_solve(&self.l_values, self.n, rhs);
            return Ok(());
        };
        let llt = LltRef::new(symbolic, &self.l_values);
        let mat = MatMut::from_column_major_slice_mut(rhs, n, 1);
        llt.solve_in_place_with_conj(Conj::No, mat, self.par, MemStack::new(&mut self.mem));
        Ok(())
    }

    /// The trailing `k × k` block of `L` (lower triangular), for an identity-ordered analysis.
    /// With the last variables ordered last, `L_bb · L_bbᵀ` is their marginal information.
    pub fn trailing_factor(&self, k: usize) -> Result<DMatrix<f64>, EstimationError> {
        if !self.factored {
            return Err(EstimationError::Misuse(
                "trailing factor before a successful factorisation",
            ));
        }
        if !self.identity_ordered {
            return Err(EstimationError::Misuse(
                "trailing block needs an identity-ordered analysis",
            ));
        }
        let n = self.n;
        let k = k.min(n);
        let first = n - k;
        let mut out = DMatrix::zeros(k, k);
        let Some(symbolic) = &self.symbolic else {
            for c in first..n {
                for r in c..n {
                    out[(r - first, c - first)] = self.l_values[c * n + r];
                }
            }
            return Ok(out);
        };
        match symbolic.raw() {
            SymbolicCholeskyRaw::Simplicial(s) => {
                let l = s.factor();
                let (cp, ri) = (l.col_ptr(), l.row_idx());
                for c in first..n {
                    let range = cp[c]..cp[c + 1];
                    for (&r, &x) in ri[range.clone()].iter().zip(&self.l_values[range]) {
                        if r >= first {
                            out[(r - first, c - first)] = x;
                        }
                    }
                }
            }
            SymbolicCholeskyRaw::Supernodal(s) => {
                let lref = SupernodalLltRef::new(s, &self.l_values);
                let (begin, end) = (s.supernode_begin(), s.supernode_end());
                for sn in 0..s.n_supernodes() {
                    let (s0, s1) = (begin[sn], end[sn]);
                    if s1 <= first {
                        continue;
                    }
                    let node = lref.supernode(sn);
                    let val = node.val();
                    let width = s1 - s0;
                    for j in 0..width {
                        let c = s0 + j;
                        if c < first {
                            continue;
                        }
                        for i in j..width {
                            out[(s0 + i - first, c - first)] = val[(i, j)];
                        }
                        for (p, &r) in node.pattern().iter().enumerate() {
                            if r >= first {
                                out[(r - first, c - first)] = val[(width + p, j)];
                            }
                        }
                    }
                }
            }
        }
        Ok(out)
    }
}

/// `L Lᵀ = H` into `l` (column-major `n × n`, lower triangle) from `h`'s lower CSC values in
/// `pattern`; a non-positive pivot returns its column. Right-looking, so every inner loop runs
/// down a contiguous column.
fn dense_llt(pattern: &BlockPattern, h: &[f64], l: &mut [f64]) -> Result<(), usize> {
    let n = pattern.dim();
    l.fill(0.0);
    let (cp, ri) = (pattern.col_ptr(), pattern.row_idx());
    for c in 0..n {
        for p in cp[c]..cp[c + 1] {
            l[c * n + ri[p]] = h[p];
        }
    }
    for j in 0..n {
        let d = l[j * n + j];
        // Also catches NaN.
        if d.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return Err(j);
        }
        let d = d.sqrt();
        let (done, rest) = l.split_at_mut((j + 1) * n);
        let col = &mut done[j * n..];
        col[j] = d;
        for x in &mut col[j + 1..] {
            *x /= d;
        }
        for k in j + 1..n {
            let f = col[k];
            if f != 0.0 {
                let target = &mut rest[(k - j - 1) * n..(k - j) * n];
                for (t, x) in target[k..].iter_mut().zip(&col[k..]) {
                    *t -= f * x;
                }
            }
        }
    }
    Ok(())
}

/// Solves `L Lᵀ x = b` in place for the dense factor of [`dense_llt`].
fn dense_solve(l: &[f64], n: usize, b: &mut [f64]) {
    for j in 0..n {
        let col = &l[j * n..(j + 1) * n];
        b[j] /= col[j];
        let bj = b[j];
        for (x, a) in b[j + 1..].iter_mut().zip(&col[j + 1..]) {
            *x -= a * bj;
        }
    }
    for j in (0..n).rev() {
        let col = &l[j * n..(j + 1) * n];
        let s: f64 = b[j + 1..]
            .iter()
            .zip(&col[j + 1..])
            .map(|(x, a)| x * a)
            .sum();
        b[j] = (b[j] - s) / col[j];
    }
}

/// [`LinearSystem::from_blocks`] factorises systems smaller than this simplicially. Their
/// supernodes are too small for BLAS-3 to pay, and the first supernodal factorisation in a
/// process costs ~0.5 ms more (faer's GEMM probes the cache sizes from sysfs), which lands on
/// the first incremental update. Measured with `solve --incremental`: the p99 update on
/// known_landmark_localization_20 goes from 0.61–0.83 to 0.24–0.34 ms and the median on w100
/// from 0.033 to 0.017 ms; M3500, sphere2500 and w10000 are unchanged within the noise, and
/// their whole-graph settles stay supernodal (simplicial everywhere: sphere2500 settle 0.74 s
/// instead of 0.16–0.24 s).
pub const SIMPLICIAL_BELOW_DIM: usize = 256;

/// [`LinearSystem::from_blocks`] factorises systems smaller than this densely: no symbolic
/// analysis, which on a region of a few dozen scalars costs as much as the factorisation.
/// Measured with `solve --incremental` (median / p99 update): known_landmark_localization_20
/// 0.14 / 0.25–0.62 → 0.11 / 0.23–0.30 ms, example 0.12–0.18 / 0.41–0.59 → 0.11–0.13 /
/// 0.30–0.43 ms; a bound of 160 gains nothing more.
pub const DENSE_BELOW_DIM: usize = 96;

/// The factorisation variant for an ordering: a block (variable) ordering gives natural
/// supernodes at least one variable wide, where the supernodal kernel wins even when faer's
/// flop heuristic would pick simplicial (measured: w10000 numeric factorisation 31 ms vs 129 ms,
/// M3500 3.0 ms vs 5.1 ms).
pub fn variant_for(ordering: ScalarOrdering) -> FactorVariant {
    match ordering {
        ScalarOrdering::Identity => FactorVariant::Supernodal,
        ScalarOrdering::Amd => FactorVariant::Auto,
    }
}

/// The linear system of one graph at one layout: pattern, symbolic analysis and numeric buffers.
/// Build once per sparsity pattern and reuse across iterations (and across updates, while
/// [`BlockPattern::same_structure`] holds).
#[derive(Debug)]
pub struct LinearSystem {
    /// Sparsity and scatter slots.
    pub pattern: BlockPattern,
    /// Cached symbolic analysis and numeric factor.
    pub cholesky: SparseCholesky,
}

impl LinearSystem {
    /// Orders the variables touched by `factor_keys` with `method` (keys in `last` at the end,
    /// in that order; only honoured by [`OrderingMethod::BlockAmd`] and `Natural`), builds the
    /// pattern and runs the symbolic analysis.
    pub fn new(
        factor_keys: &[&[Key]],
        values: &Values,
        method: OrderingMethod,
        last: &[Key],
    ) -> Result<Self, EstimationError> {
        let (pattern, scalar) = Self::pattern_for(factor_keys, values, method, last)?;
        let cholesky = SparseCholesky::analyze_with(&pattern, scalar, variant_for(scalar))?;
        Ok(LinearSystem { pattern, cholesky })
    }

    /// Orders `keys` (block `i` is `keys[i]`, of dimension `dims[i]`) by AMD on the factors'
    /// block lists (flat, factor `f` at `start[f]..start[f + 1]`), builds the pattern with no key
    /// lookups and runs the symbolic analysis (dense below [`DENSE_BELOW_DIM`], simplicial below
    /// [`SIMPLICIAL_BELOW_DIM`]).
    /// Returns the system and the order (layout block → input block).
    pub fn from_blocks(
        keys: &[Key],
        dims: &[usize],
        blocks: &[u32],
        start: Vec<usize>,
    ) -> Result<(Self, Vec<usize>), EstimationError> {
        let order = amd_block_order(keys.len(), blocks, &start)?;
        let mut position = vec![0u32; keys.len()];
        for (p, &b) in order.iter().enumerate() {
            position[b] = p as u32;
        }
        let ordered_keys: Vec<Key> = order.iter().map(|&b| keys[b]).collect();
        let ordered_dims: Vec<usize> = order.iter().map(|&b| dims[b]).collect();
        let layout = BlockLayout::from_dims(&ordered_keys, &ordered_dims)?;
        let mapped: Vec<u32> = blocks.iter().map(|&b| position[b as usize]).collect();
        let pattern = BlockPattern::from_blocks(layout, mapped, start);
        let scalar = ScalarOrdering::Identity;
        let dim = pattern.layout().dim();
        let variant = if dim < DENSE_BELOW_DIM {
            FactorVariant::Dense
        } else if dim < SIMPLICIAL_BELOW_DIM {
            FactorVariant::Simplicial
        } else {
            variant_for(scalar)
        };
        let cholesky = SparseCholesky::analyze_with(&pattern, scalar, variant)?;
        Ok((LinearSystem { pattern, cholesky }, order))
    }

    /// Re-targets the system at a (possibly changed) factor list. The symbolic analysis is kept
    /// when the new layout and sparsity equal the old ones; returns whether it was redone.
    pub fn update(
        &mut self,
        factor_keys: &[&[Key]],
        values: &Values,
        method: OrderingMethod,
        last: &[Key],
    ) -> Result<bool, EstimationError> {
        let (pattern, scalar) = Self::pattern_for(factor_keys, values, method, last)?;
        let reanalyse = !pattern.same_structure(&self.pattern);
        if reanalyse {
            self.cholesky = SparseCholesky::analyze_with(&pattern, scalar, variant_for(scalar))?;
        }
        // The scatter slots follow the new factor list even when the structure is unchanged.
        self.pattern = pattern;
        Ok(reanalyse)
    }

    fn pattern_for(
        factor_keys: &[&[Key]],
        values: &Values,
        method: OrderingMethod,
        last: &[Key],
    ) -> Result<(BlockPattern, ScalarOrdering), EstimationError> {
        let keys = graph_keys(factor_keys.iter().copied());
        let (order, scalar) = match method {
            OrderingMethod::BlockAmd => (
                block_amd_order(&keys, factor_keys.iter().copied(), last)?,
                ScalarOrdering::Identity,
            ),
            OrderingMethod::ScalarAmd => (keys, ScalarOrdering::Amd),
            OrderingMethod::Natural => {
                let mut order: Vec<Key> = keys.into_iter().filter(|k| !last.contains(k)).collect();
                order.extend_from_slice(last);
                (order, ScalarOrdering::Identity)
            }
        };
        let layout = BlockLayout::new(&order, values)?;
        let pattern = BlockPattern::new(layout, factor_keys.iter().copied())?;
        Ok((pattern, scalar))
    }

    /// The layout (variable → columns).
    pub fn layout(&self) -> &BlockLayout {
        self.pattern.layout()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimation::Point2;
    use nalgebra::DVector;

    fn values(n: u64) -> Values {
        let mut v = Values::new();
        for i in 0..n {
            v.insert(Key::pose(i), Point2::new(i as f64, 0.0));
        }
        v
    }

    fn lf(keys: &[Key], rows: usize, seed: u64) -> LinearFactor {
        // Deterministic pseudo-random entries.
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let mut next = move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        LinearFactor {
            keys: keys.to_vec(),
            b: DVector::from_fn(rows, |_, _| next()),
            jacobians: keys
                .iter()
                .map(|_| DMatrix::from_fn(rows, 2, |_, _| next()))
                .collect(),
        }
    }

    /// Dense `AᵀA` and `−Aᵀb` in the layout's column order.
    fn dense(layout: &BlockLayout, factors: &[LinearFactor]) -> (DMatrix<f64>, DVector<f64>) {
        let n = layout.dim();
        let mut h = DMatrix::zeros(n, n);
        let mut g = DVector::zeros(n);
        for f in factors {
            let mut a = DMatrix::zeros(f.b.len(), n);
            for (k, j) in f.keys.iter().zip(&f.jacobians) {
                let o = layout.offset(layout.block_of(*k).unwrap());
                let mut view = a.view_mut((0, o), (j.nrows(), j.ncols()));
                view += j;
            }
            h += a.transpose() * &a;
            g -= a.transpose() * &f.b;
        }
        (h, g)
    }

    fn to_dense_lower(p: &BlockPattern, vals: &[f64]) -> DMatrix<f64> {
        let n = p.dim();
        let mut m = DMatrix::zeros(n, n);
        for c in 0..n {
            let range = p.col_ptr()[c]..p.col_ptr()[c + 1];
            for (&r, &x) in p.row_idx()[range.clone()].iter().zip(&vals[range]) {
                m[(r, c)] = x;
                m[(c, r)] = x;
            }
        }
        m
    }

    /// Small block systems factorise densely, medium ones simplicially, large ones
    /// supernodally, and all solve.
    #[test]
    fn from_blocks_picks_the_variant_by_size_and_solves_either_way() {
        for n in [10u64, 60, 200] {
            let k: Vec<Key> = (0..n).map(Key::pose).collect();
            // A chain with a prior on the first block and a chord every seventh.
            let mut factors = vec![lf(&[k[0]], 2, 1)];
            for i in 1..n as usize {
                factors.push(lf(&[k[i - 1], k[i]], 2, 10 + i as u64));
                if i >= 7 && i % 7 == 0 {
                    factors.push(lf(&[k[i - 7], k[i]], 2, 1000 + i as u64));
                }
            }
            let index = |key: &Key| k.iter().position(|x| x == key).unwrap() as u32;
            let mut blocks = Vec::new();
            let mut start = vec![0];
            for f in &factors {
                blocks.extend(f.keys.iter().map(index));
                start.push(blocks.len());
            }
            let dims = vec![2; n as usize];
            let (mut system, order) = LinearSystem::from_blocks(&k, &dims, &blocks, start).unwrap();
            assert_eq!(
                system.cholesky.is_supernodal(),
                2 * n as usize >= SIMPLICIAL_BELOW_DIM,
                "{n} blocks"
            );
            assert_eq!(
                system.cholesky.is_dense(),
                (2 * n as usize) < DENSE_BELOW_DIM,
                "{n} blocks"
            );
            // The pattern's factors are the input factors, in input order.
            let ne = NormalEquations::assemble(&system.pattern, &factors).unwrap();
            system
                .cholesky
                .factorize(&system.pattern, &ne.h, None)
                .unwrap();
            let mut x = ne.rhs.clone();
            system.cholesky.solve_in_place(&mut x).unwrap();
            let (h, g) = dense(system.pattern.layout(), &factors);
            let want = h.clone().cholesky().unwrap().solve(&g);
            let err = (DVector::from_vec(x) - &want).amax();
            assert!(err < 1e-9 * want.amax().max(1.0), "{n} blocks: {err}");
            assert_eq!(order.len(), n as usize);
            // The marginal information of the last block: its trailing factor.
            let lb = system.cholesky.trailing_factor(2).unwrap();
            let want_info = {
                let cov = h.clone().try_inverse().unwrap();
                let m = 2 * n as usize;
                cov.view((m - 2, m - 2), (2, 2))
                    .into_owned()
                    .try_inverse()
                    .unwrap()
            };
            assert!((&lb * lb.transpose() - &want_info).amax() < 1e-8 * want_info.amax());
        }
    }

    /// The dense variant names the variable whose pivot failed.
    #[test]
    fn dense_cholesky_names_the_variable_of_a_failed_pivot() {
        let k: Vec<Key> = (0..3).map(Key::pose).collect();
        // Block 1 is constrained by nothing: its diagonal stays zero.
        let factors = [
            lf(&[k[0]], 2, 1),
            lf(&[k[0], k[2]], 2, 2),
            lf(&[k[2]], 2, 3),
        ];
        let mut blocks = Vec::new();
        let mut start = vec![0];
        for f in &factors {
            blocks.extend(
                f.keys
                    .iter()
                    .map(|key| k.iter().position(|x| x == key).unwrap() as u32),
            );
            start.push(blocks.len());
        }
        let (mut system, _) = LinearSystem::from_blocks(&k, &[2, 2, 2], &blocks, start).unwrap();
        assert!(system.cholesky.is_dense());
        let ne = NormalEquations::assemble(&system.pattern, &factors).unwrap();
        let err = system
            .cholesky
            .factorize(&system.pattern, &ne.h, None)
            .unwrap_err();
        assert!(
            matches!(err, EstimationError::NotPositiveDefinite { near: Some(key) } if key == k[1]),
            "{err:?}"
        );
        let mut x = vec![0.0; 6];
        assert!(system.cholesky.solve_in_place(&mut x).is_err());
    }

    #[test]
    fn assembly_matches_dense_normal_equations_including_repeated_keys() {
        let v = values(5);
        let k: Vec<Key> = (0..5).map(Key::pose).collect();
        let factors = vec![
            lf(&[k[0]], 2, 1),
            lf(&[k[0], k[1]], 3, 2),
            lf(&[k[3], k[1]], 2, 3),
            lf(&[k[4], k[2], k[0]], 4, 4),
            lf(&[k[2], k[2]], 2, 5), // the same key twice
            lf(&[k[3]], 2, 6),
        ];
        let keys: Vec<&[Key]> = factors.iter().map(|f| f.keys.as_slice()).collect();
        for order in [vec![k[4], k[1], k[0], k[3], k[2]], k.clone()] {
            let layout = BlockLayout::new(&order, &v).unwrap();
            let pattern = BlockPattern::new(layout.clone(), keys.iter().copied()).unwrap();
            let ne = NormalEquations::assemble(&pattern, &factors).unwrap();
            let (h, g) = dense(&layout, &factors);
            let hs = to_dense_lower(&pattern, &ne.h);
            assert!((hs - &h).abs().max() < 1e-12);
            assert!((DVector::from_vec(ne.rhs.clone()) - &g).abs().max() < 1e-12);
            let b2: f64 = factors.iter().map(|f| f.b.norm_squared()).sum();
            assert!((ne.b_squared - b2).abs() < 1e-12);
            // New residuals, same Jacobians: the right-hand side alone follows them, H stays.
            let mut moved = factors.clone();
            for (i, f) in moved.iter_mut().enumerate() {
                f.b = lf(&f.keys, f.b.len(), 100 + i as u64).b;
            }
            let mut rhs_only = ne.clone();
            rhs_only
                .reassemble_rhs_from(&pattern, moved.len(), |f, jacobians| {
                    jacobians.extend(moved[f].jacobians.iter());
                    moved[f].b.as_slice()
                })
                .unwrap();
            let full = NormalEquations::assemble(&pattern, &moved).unwrap();
            assert_eq!(rhs_only.h, ne.h);
            assert!((&h - to_dense_lower(&pattern, &full.h)).abs().max() < 1e-12);
            let drift = rhs_only
                .rhs
                .iter()
                .zip(&full.rhs)
                .map(|(a, b)| (a - b).abs());
            assert!(drift.fold(0.0, f64::max) < 1e-12);
            assert!((rhs_only.b_squared - full.b_squared).abs() < 1e-12);
        }
    }

    #[test]
    fn cholesky_solves_like_dense_for_every_ordering_method() {
        let v = values(6);
        let k: Vec<Key> = (0..6).map(Key::pose).collect();
        let mut factors = vec![lf(&[k[0]], 2, 10)];
        for i in 0..5 {
            factors.push(lf(&[k[i], k[i + 1]], 2, 20 + i as u64));
        }
        factors.push(lf(&[k[5], k[0]], 2, 40));
        factors.push(lf(&[k[2], k[4]], 3, 41));
        let keys: Vec<&[Key]> = factors.iter().map(|f| f.keys.as_slice()).collect();
        for method in [
            OrderingMethod::BlockAmd,
            OrderingMethod::ScalarAmd,
            OrderingMethod::Natural,
        ] {
            let mut sys = LinearSystem::new(&keys, &v, method, &[]).unwrap();
            let ne = NormalEquations::assemble(&sys.pattern, &factors).unwrap();
            sys.cholesky.factorize(&sys.pattern, &ne.h, None).unwrap();
            let mut x = ne.rhs.clone();
            sys.cholesky.solve_in_place(&mut x).unwrap();
            let (h, g) = dense(sys.layout(), &factors);
            let xd = h.clone().cholesky().unwrap().solve(&g);
            assert!(
                (DVector::from_vec(x.clone()) - &xd).abs().max() < 1e-9,
                "{method:?}"
            );
            // The linearised chi2 at the solution equals Σ‖b‖² − gᵀH⁻¹g.
            let lin = linearized_chi2(&sys.pattern, &factors, &x);
            assert!((lin - (ne.b_squared - g.dot(&xd))).abs() < 1e-9);
        }
    }

    #[test]
    fn symbolic_analysis_is_reused_while_the_pattern_holds() {
        let v = values(4);
        let k: Vec<Key> = (0..4).map(Key::pose).collect();
        let a = [
            vec![k[0]],
            vec![k[0], k[1]],
            vec![k[1], k[2]],
            vec![k[2], k[3]],
        ];
        let keys: Vec<&[Key]> = a.iter().map(|x| x.as_slice()).collect();
        let mut sys = LinearSystem::new(&keys, &v, OrderingMethod::BlockAmd, &[]).unwrap();
        // The same factors again, and a duplicate of an existing factor: same structure.
        assert!(
            !sys.update(&keys, &v, OrderingMethod::BlockAmd, &[])
                .unwrap()
        );
        let mut more = keys.clone();
        more.push(&a[1]);
        assert!(
            !sys.update(&more, &v, OrderingMethod::BlockAmd, &[])
                .unwrap()
        );
        assert_eq!(sys.pattern.n_factors(), 5);
        // A loop closure changes the pattern.
        let closure = [k[3], k[0]];
        more.push(&closure);
        assert!(
            sys.update(&more, &v, OrderingMethod::BlockAmd, &[])
                .unwrap()
        );
        let factors: Vec<LinearFactor> = more
            .iter()
            .enumerate()
            .map(|(i, ks)| lf(ks, 2, i as u64))
            .collect();
        let ne = NormalEquations::assemble(&sys.pattern, &factors).unwrap();
        sys.cholesky.factorize(&sys.pattern, &ne.h, None).unwrap();
    }

    #[test]
    fn singular_system_names_the_unconstrained_variable() {
        let v = values(3);
        let k: Vec<Key> = (0..3).map(Key::pose).collect();
        // x0 and x1 are fully constrained; x2 appears only in a factor with zero Jacobian.
        let mut f2 = lf(&[k[2]], 2, 3);
        f2.jacobians[0].fill(0.0);
        let factors = vec![lf(&[k[0]], 2, 1), lf(&[k[0], k[1]], 2, 2), f2];
        let keys: Vec<&[Key]> = factors.iter().map(|f| f.keys.as_slice()).collect();
        for method in [
            OrderingMethod::BlockAmd,
            OrderingMethod::ScalarAmd,
            OrderingMethod::Natural,
        ] {
            // Put x2 last so that it is the column that fails whatever AMD does with the rest.
            let last = if method == OrderingMethod::ScalarAmd {
                vec![]
            } else {
                vec![k[2]]
            };
            let mut sys = LinearSystem::new(&keys, &v, method, &last).unwrap();
            let ne = NormalEquations::assemble(&sys.pattern, &factors).unwrap();
            let err = sys
                .cholesky
                .factorize(&sys.pattern, &ne.h, None)
                .unwrap_err();
            assert_eq!(
                err,
                EstimationError::NotPositiveDefinite { near: Some(k[2]) },
                "{method:?}"
            );
            let mut x = ne.rhs.clone();
            assert!(sys.cholesky.solve_in_place(&mut x).is_err());
        }
    }

    #[test]
    fn block_amd_puts_requested_keys_last_and_is_deterministic() {
        let k: Vec<Key> = (0..8).map(Key::pose).collect();
        let fk: Vec<Vec<Key>> = (0..7)
            .map(|i| vec![k[i], k[i + 1]])
            .chain([vec![k[0], k[7]]])
            .collect();
        let a = block_amd_order(&k, fk.iter().map(|v| v.as_slice()), &[k[3], k[5]]).unwrap();
        let b = block_amd_order(&k, fk.iter().map(|v| v.as_slice()), &[k[3], k[5]]).unwrap();
        assert_eq!(a, b);
        assert_eq!(&a[6..], &[k[3], k[5]]);
        let mut sorted = a.clone();
        sorted.sort();
        assert_eq!(sorted, k);
    }

    #[test]
    fn layout_maps_scalar_columns_back_to_keys() {
        let mut v = values(2);
        v.insert(
            Key::landmark(0),
            crate::estimation::Point3::new(0.0, 0.0, 0.0),
        );
        let layout = BlockLayout::new(&[Key::landmark(0), Key::pose(1), Key::pose(0)], &v).unwrap();
        assert_eq!(layout.dim(), 7);
        let got: Vec<Key> = (0..7).map(|c| layout.key_at_scalar(c).unwrap()).collect();
        assert_eq!(got[0..3], [Key::landmark(0); 3]);
        assert_eq!(got[3..5], [Key::pose(1); 2]);
        assert_eq!(got[5..7], [Key::pose(0); 2]);
        assert_eq!(layout.key_at_scalar(7), None);
        assert!(BlockLayout::new(&[Key::pose(0), Key::pose(0)], &v).is_err());
        assert!(BlockLayout::new(&[Key::pose(9)], &v).is_err());
    }
}
