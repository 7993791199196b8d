//! Test helpers shared by every factor and manifold: central-difference Jacobian checks, manifold laws.
