//! Marginal covariances from the factorisation (never the dense inverse of the whole system).
