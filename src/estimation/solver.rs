//! Batch Gauss-Newton and Levenberg-Marquardt on the sparse normal equations.
