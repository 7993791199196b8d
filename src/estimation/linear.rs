//! Sparse linear algebra for the smoother: block-sparse normal equations, orderings, faer Cholesky.
