//! The manifold interface every variable type implements.

use nalgebra::DVector;

/// A smooth manifold with a retraction and its local inverse, as GTSAM's `traits<T>`.
///
/// Laws (tested for every type): `p.retract(&p.local(&q)) == q`, `p.local(&p) == 0`,
/// `p.retract(0) == p`. Tangent vectors are right perturbations, in the order documented on each
/// type (GTSAM's order where GTSAM has the type).
pub trait Manifold: Clone + std::fmt::Debug + PartialEq + Send + Sync + 'static {
    /// Tangent-space dimension.
    const DIM: usize;
    /// `self ⊕ delta`; `delta.len() == DIM`.
    fn retract(&self, delta: &[f64]) -> Self;
    /// `other ⊖ self`: the tangent vector `d` with `self.retract(d) == other`.
    fn local(&self, other: &Self) -> DVector<f64>;
}
