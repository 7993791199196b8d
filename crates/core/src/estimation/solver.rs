//! Batch Gauss-Newton and Levenberg-Marquardt on the sparse normal equations.
//!
//! Both follow GTSAM 4.3 (`GaussNewtonOptimizer`, `LevenbergMarquardtOptimizer`) closely enough
//! that iteration counts are comparable: the same convergence test (`checkConvergence` on the
//! error before and after an iteration), the same λ schedule (×/÷ `lambda_factor`, give up at
//! `lambda_upper_bound`), the same damping (λ·I by default, or λ·diag(H) clamped) and the same
//! step acceptance (model fidelity above `min_model_fidelity`). Errors here are chi2 (twice
//! GTSAM's `error()`); `absolute_error_tol` is applied to half the chi2 change, as GTSAM does.
//!
//! The variable ordering is computed once per solve (AMD on the variable graph by default), the
//! symbolic Cholesky analysis once per solve, and each iteration only re-linearises (in
//! parallel, collected in factor order), scatters and re-factors numerically.

use rayon::prelude::*;

use super::error::EstimationError;
use super::factor::{Graph, LinearFactor};
use super::key::Key;
use super::linear::{LinearSystem, NormalEquations, OrderingMethod, linearized_chi2};
use super::values::Values;

/// A source of time in seconds, injected so the core never reads a clock itself.
pub trait Clock {
    /// Seconds since an arbitrary epoch.
    fn now_s(&self) -> f64;
}

/// A clock that always reads 0 (reports then carry `time_s == 0`).
#[derive(Clone, Copy, Debug, Default)]
pub struct NoClock;

impl Clock for NoClock {
    fn now_s(&self) -> f64 {
        0.0
    }
}

/// Nonlinear least-squares method.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Method {
    /// Undamped Gauss-Newton steps; stops when an iteration no longer reduces the error.
    GaussNewton,
    /// Levenberg-Marquardt with GTSAM's trust-region λ schedule.
    #[default]
    LevenbergMarquardt,
}

/// How Levenberg-Marquardt damps the normal equations.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Damping {
    /// `H + λ·I` (GTSAM's default).
    #[default]
    Identity,
    /// `H + λ·diag(H)`, the diagonal clamped to `[min_diagonal, max_diagonal]` (GTSAM's
    /// `diagonalDamping`).
    Diagonal,
}

/// Parameters of [`solve`]. Defaults are GTSAM's `LevenbergMarquardtParams` defaults with the
/// tolerances GTSAM's reference runs used.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SolverParams {
    /// Gauss-Newton or Levenberg-Marquardt.
    pub method: Method,
    /// Maximum number of (accepted) iterations.
    pub max_iterations: usize,
    /// Stop when the relative error decrease of an iteration is at most this.
    pub relative_error_tol: f64,
    /// Stop when the absolute decrease of GTSAM's error (chi2 / 2) is at most this.
    pub absolute_error_tol: f64,
    /// Stop when GTSAM's error (chi2 / 2) is at most this.
    pub error_tol: f64,
    /// Initial λ.
    pub lambda_initial: f64,
    /// λ is multiplied by this after a failed step and divided by it after a successful one.
    pub lambda_factor: f64,
    /// Give up once λ reaches this.
    pub lambda_upper_bound: f64,
    /// λ never drops below this.
    pub lambda_lower_bound: f64,
    /// Accept a step when (actual decrease) / (predicted decrease) exceeds this.
    pub min_model_fidelity: f64,
    /// Damping matrix.
    pub damping: Damping,
    /// Lower clamp of `diag(H)` under [`Damping::Diagonal`].
    pub min_diagonal: f64,
    /// Upper clamp of `diag(H)` under [`Damping::Diagonal`].
    pub max_diagonal: f64,
    /// Fill-reducing ordering.
    pub ordering: OrderingMethod,
    /// Linearise factors on the rayon pool (results are collected in factor order, so the
    /// outcome is bit-identical either way).
    pub parallel_linearization: bool,
}

impl Default for SolverParams {
    fn default() -> Self {
        SolverParams {
            method: Method::LevenbergMarquardt,
            max_iterations: 100,
            relative_error_tol: 1e-10,
            absolute_error_tol: 1e-10,
            error_tol: 0.0,
            lambda_initial: 1e-5,
            lambda_factor: 10.0,
            lambda_upper_bound: 1e5,
            lambda_lower_bound: 0.0,
            min_model_fidelity: 1e-3,
            damping: Damping::Identity,
            min_diagonal: 1e-6,
            max_diagonal: 1e32,
            ordering: OrderingMethod::BlockAmd,
            parallel_linearization: true,
        }
    }
}

impl SolverParams {
    /// Default parameters with the given method.
    pub fn with_method(method: Method) -> Self {
        SolverParams {
            method,
            ..Self::default()
        }
    }

    /// Checks every field, naming the first bad one.
    pub fn validate(&self) -> Result<(), EstimationError> {
        let nonneg = [
            ("SolverParams.relative_error_tol", self.relative_error_tol),
            ("SolverParams.absolute_error_tol", self.absolute_error_tol),
            ("SolverParams.error_tol", self.error_tol),
            ("SolverParams.lambda_lower_bound", self.lambda_lower_bound),
            ("SolverParams.min_model_fidelity", self.min_model_fidelity),
        ];
        for (name, v) in nonneg {
            if !(v.is_finite() && v >= 0.0) {
                return Err(EstimationError::InvalidParameter {
                    name,
                    value: v,
                    requirement: "finite and >= 0",
                });
            }
        }
        let pos = [
            ("SolverParams.lambda_initial", self.lambda_initial),
            ("SolverParams.lambda_upper_bound", self.lambda_upper_bound),
            ("SolverParams.min_diagonal", self.min_diagonal),
            ("SolverParams.max_diagonal", self.max_diagonal),
        ];
        for (name, v) in pos {
            if !(v.is_finite() && v > 0.0) {
                return Err(EstimationError::InvalidParameter {
                    name,
                    value: v,
                    requirement: "finite and > 0",
                });
            }
        }
        if !(self.lambda_factor.is_finite() && self.lambda_factor > 1.0) {
            return Err(EstimationError::InvalidParameter {
                name: "SolverParams.lambda_factor",
                value: self.lambda_factor,
                requirement: "finite and > 1",
            });
        }
        if self.min_diagonal > self.max_diagonal {
            return Err(EstimationError::InvalidParameter {
                name: "SolverParams.min_diagonal",
                value: self.min_diagonal,
                requirement: "at most SolverParams.max_diagonal",
            });
        }
        Ok(())
    }
}

/// Why a solve stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Termination {
    /// The error decrease fell below the tolerances.
    Converged,
    /// The error fell below `error_tol`.
    ErrorBelowThreshold,
    /// `max_iterations` reached.
    MaxIterations,
    /// A Gauss-Newton step increased the error; the values before that step are returned.
    ErrorIncreased,
    /// Levenberg-Marquardt could not decrease the error even at `lambda_upper_bound`.
    LambdaUpperBound,
    /// The graph has no factors (nothing to optimise).
    EmptyGraph,
}

/// What a solve did.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SolveReport {
    /// Method used.
    pub method: Method,
    /// Accepted iterations (GTSAM's `optimizer.iterations()`).
    pub iterations: usize,
    /// Linearisations of the graph.
    pub linearizations: usize,
    /// Sparse Cholesky factorisations attempted (LM's inner iterations count here).
    pub factorizations: usize,
    /// chi2 at the initial values.
    pub chi2_initial: f64,
    /// chi2 at the returned values.
    pub chi2_final: f64,
    /// chi2 after each accepted iteration, starting with the initial chi2.
    pub chi2_history: Vec<f64>,
    /// Wall time by the injected clock, seconds.
    pub time_s: f64,
    /// Whether the tolerances (or `error_tol`) stopped the solve.
    pub converged: bool,
    /// Why the solve stopped.
    pub termination: Termination,
    /// Final λ (Levenberg-Marquardt only).
    pub lambda_final: Option<f64>,
    /// Variables optimised.
    pub variables: usize,
    /// Scalar dimension of the linear system.
    pub dim: usize,
    /// Stored entries of the Cholesky factor.
    pub factor_nnz: usize,
}

/// Optimises `graph` from `initial` without timing (`time_s` is 0). Keys in `initial` that no
/// factor touches are returned unchanged.
pub fn solve(
    graph: &Graph,
    initial: &Values,
    params: &SolverParams,
) -> Result<(Values, SolveReport), EstimationError> {
    solve_with_clock(graph, initial, params, &NoClock)
}

/// [`solve`] with an injected clock for `time_s`.
pub fn solve_with_clock(
    graph: &Graph,
    initial: &Values,
    params: &SolverParams,
    clock: &dyn Clock,
) -> Result<(Values, SolveReport), EstimationError> {
    let t0 = clock.now_s();
    params.validate()?;
    let chi2_initial = graph.chi2(initial)?;
    let mut report = SolveReport {
        method: params.method,
        iterations: 0,
        linearizations: 0,
        factorizations: 0,
        chi2_initial,
        chi2_final: chi2_initial,
        chi2_history: vec![chi2_initial],
        time_s: 0.0,
        converged: false,
        termination: Termination::MaxIterations,
        lambda_final: None,
        variables: 0,
        dim: 0,
        factor_nnz: 0,
    };
    if graph.is_empty() {
        report.converged = true;
        report.termination = Termination::EmptyGraph;
        report.time_s = clock.now_s() - t0;
        return Ok((initial.clone(), report));
    }
    let factor_keys: Vec<&[Key]> = graph.factors().iter().map(|f| f.keys()).collect();
    let mut system = LinearSystem::new(&factor_keys, initial, params.ordering, &[])?;
    report.variables = system.layout().n_blocks();
    report.dim = system.layout().dim();
    report.factor_nnz = system.cholesky.factor_nnz();
    let mut state = Optimizer {
        graph,
        params,
        system: &mut system,
        report: &mut report,
    };
    let values = match params.method {
        Method::GaussNewton => state.gauss_newton(initial.clone())?,
        Method::LevenbergMarquardt => state.levenberg_marquardt(initial.clone())?,
    };
    report.chi2_final = *report.chi2_history.last().unwrap_or(&chi2_initial);
    report.time_s = clock.now_s() - t0;
    Ok((values, report))
}

/// Linearises every factor of `graph` at `values`, in factor order.
pub fn linearize_graph(
    graph: &Graph,
    values: &Values,
    parallel: bool,
) -> Result<Vec<LinearFactor>, EstimationError> {
    if parallel {
        graph
            .factors()
            .par_iter()
            .map(|f| f.linearize(values))
            .collect()
    } else {
        graph
            .factors()
            .iter()
            .map(|f| f.linearize(values))
            .collect()
    }
}

struct Optimizer<'a> {
    graph: &'a Graph,
    params: &'a SolverParams,
    system: &'a mut LinearSystem,
    report: &'a mut SolveReport,
}

/// GTSAM's `checkConvergence` on chi2 values (its errors are chi2 / 2).
fn check_convergence(
    params: &SolverParams,
    chi2_before: f64,
    chi2_after: f64,
) -> Option<Termination> {
    let (before, after) = (0.5 * chi2_before, 0.5 * chi2_after);
    if after <= params.error_tol {
        return Some(Termination::ErrorBelowThreshold);
    }
    let absolute = before - after;
    let relative = absolute / before;
    if relative <= params.relative_error_tol || absolute <= params.absolute_error_tol {
        Some(Termination::Converged)
    } else {
        None
    }
}

impl Optimizer<'_> {
    fn linearize(
        &mut self,
        values: &Values,
    ) -> Result<(Vec<LinearFactor>, NormalEquations), EstimationError> {
        let linear = linearize_graph(self.graph, values, self.params.parallel_linearization)?;
        let ne = NormalEquations::assemble(&self.system.pattern, &linear)?;
        self.report.linearizations += 1;
        Ok((linear, ne))
    }

    fn solve_step(
        &mut self,
        ne: &NormalEquations,
        damping: Option<&[f64]>,
    ) -> Result<Vec<f64>, EstimationError> {
        self.report.factorizations += 1;
        self.system
            .cholesky
            .factorize(&self.system.pattern, &ne.h, damping)?;
        let mut delta = ne.rhs.clone();
        self.system.cholesky.solve_in_place(&mut delta)?;
        if delta.iter().any(|v| !v.is_finite()) {
            return Err(EstimationError::NonFinite {
                what: "linear solve",
                near: None,
            });
        }
        Ok(delta)
    }

    fn gauss_newton(&mut self, mut values: Values) -> Result<Values, EstimationError> {
        let params = self.params;
        let mut chi2 = self.report.chi2_initial;
        if 0.5 * chi2 <= params.error_tol {
            self.report.converged = true;
            self.report.termination = Termination::ErrorBelowThreshold;
            return Ok(values);
        }
        while self.report.iterations < params.max_iterations {
            let (_, ne) = self.linearize(&values)?;
            let delta = self.solve_step(&ne, None)?;
            let candidate = self.system.layout().retract(&values, &delta);
            let new_chi2 = self.graph.chi2(&candidate)?;
            if new_chi2 > chi2 {
                // GTSAM's checkConvergence stops on any increase too; we keep the better values
                // and only call it convergence when the increase is round-off sized.
                let rise = new_chi2 - chi2;
                let tiny = rise <= params.relative_error_tol * chi2
                    || 0.5 * rise <= params.absolute_error_tol;
                self.report.converged = tiny;
                self.report.termination = if tiny {
                    Termination::Converged
                } else {
                    Termination::ErrorIncreased
                };
                return Ok(values);
            }
            let before = chi2;
            values = candidate;
            chi2 = new_chi2;
            self.report.iterations += 1;
            self.report.chi2_history.push(chi2);
            if let Some(t) = check_convergence(params, before, chi2) {
                self.report.converged = true;
                self.report.termination = t;
                return Ok(values);
            }
        }
        self.report.termination = Termination::MaxIterations;
        Ok(values)
    }

    fn levenberg_marquardt(&mut self, mut values: Values) -> Result<Values, EstimationError> {
        let params = self.params;
        let mut chi2 = self.report.chi2_initial;
        let mut lambda = params.lambda_initial;
        self.report.lambda_final = Some(lambda);
        if 0.5 * chi2 <= params.error_tol {
            self.report.converged = true;
            self.report.termination = Termination::ErrorBelowThreshold;
            return Ok(values);
        }
        let n = self.system.layout().dim();
        let mut damping = vec![0.0; n];
        while self.report.iterations < params.max_iterations {
            let (linear, ne) = self.linearize(&values)?;
            let diag = match params.damping {
                Damping::Identity => None,
                Damping::Diagonal => Some(
                    ne.diagonal(&self.system.pattern)
                        .into_iter()
                        .map(|d| d.clamp(params.min_diagonal, params.max_diagonal))
                        .collect::<Vec<f64>>(),
                ),
            };
            let chi2_before = chi2;
            let mut gave_up = false;
            // GTSAM's tryLambda loop: increase λ until a step is accepted or it is not worth it.
            loop {
                match &diag {
                    None => damping.fill(lambda),
                    Some(d) => damping
                        .iter_mut()
                        .zip(d)
                        .for_each(|(x, di)| *x = lambda * di),
                }
                let mut accepted = None;
                let mut stop_searching = false;
                match self.solve_step(&ne, Some(&damping)) {
                    Ok(delta) => {
                        let new_linear = linearized_chi2(&self.system.pattern, &linear, &delta);
                        let linear_change = ne.b_squared - new_linear;
                        if linear_change >= 0.0 {
                            let candidate = self.system.layout().retract(&values, &delta);
                            // A trial point where a factor is not finite is a failed step.
                            let new_chi2 = self.graph.chi2(&candidate).unwrap_or(f64::INFINITY);
                            let cost_change = chi2 - new_chi2;
                            if linear_change > f64::EPSILON * ne.b_squared {
                                let fidelity = cost_change / linear_change;
                                if fidelity > params.min_model_fidelity {
                                    accepted = Some((candidate, new_chi2));
                                }
                            }
                            if cost_change.abs() < params.relative_error_tol * chi2 {
                                stop_searching = true;
                            }
                        }
                    }
                    Err(EstimationError::NotPositiveDefinite { .. })
                    | Err(EstimationError::NonFinite { .. }) => {}
                    Err(e) => return Err(e),
                }
                if let Some((candidate, new_chi2)) = accepted {
                    values = candidate;
                    chi2 = new_chi2;
                    lambda = (lambda / params.lambda_factor).max(params.lambda_lower_bound);
                    self.report.iterations += 1;
                    self.report.chi2_history.push(chi2);
                    break;
                } else if !stop_searching {
                    lambda *= params.lambda_factor;
                    if lambda >= params.lambda_upper_bound {
                        gave_up = true;
                        break;
                    }
                } else {
                    break;
                }
            }
            self.report.lambda_final = Some(lambda);
            if let Some(t) = check_convergence(params, chi2_before, chi2) {
                // An iteration that changed nothing because λ hit its bound is a stall, not
                // convergence.
                if gave_up && chi2 == chi2_before {
                    self.report.termination = Termination::LambdaUpperBound;
                } else {
                    self.report.converged = true;
                    self.report.termination = t;
                }
                return Ok(values);
            }
        }
        self.report.termination = Termination::MaxIterations;
        Ok(values)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimation::{NoiseModel, NoiseModelFactor, Point2, Point3, Residual, UavPose};
    use nalgebra::{DMatrix, DVector, Vector3};
    use std::cell::Cell;

    /// Prior on a point: `r = p − z`.
    #[derive(Debug, Clone)]
    struct PointPrior {
        keys: [Key; 1],
        z: Vec<f64>,
    }

    /// Between two points: `r = (q − p) − z`.
    #[derive(Debug, Clone)]
    struct PointBetween {
        keys: [Key; 2],
        z: Vec<f64>,
    }

    /// Range from a UAV pose's position to a Point3: `r = ‖l − p‖ − z` (nonlinear).
    #[derive(Debug, Clone)]
    struct Range {
        keys: [Key; 2],
        z: f64,
    }

    /// Prior on a UAV pose (position and yaw).
    #[derive(Debug, Clone)]
    struct UavPrior {
        keys: [Key; 1],
        z: UavPose,
    }

    /// `r = atan(p)` per component: Gauss-Newton overshoots from |p| > ~1.4.
    #[derive(Debug, Clone)]
    struct Atan {
        keys: [Key; 1],
    }

    impl Residual for Atan {
        fn keys(&self) -> &[Key] {
            &self.keys
        }
        fn dim(&self) -> usize {
            2
        }
        fn evaluate(
            &self,
            v: &Values,
            j: Option<&mut Vec<DMatrix<f64>>>,
        ) -> Result<DVector<f64>, EstimationError> {
            let p = v.get::<Point2>(self.keys[0])?.0;
            if let Some(j) = j {
                j.clear();
                j.push(DMatrix::from_diagonal(&DVector::from_column_slice(&[
                    1.0 / (1.0 + p.x * p.x),
                    1.0 / (1.0 + p.y * p.y),
                ])));
            }
            Ok(DVector::from_column_slice(&[p.x.atan(), p.y.atan()]))
        }
    }

    #[test]
    fn gauss_newton_that_increases_the_error_stops_with_a_report_and_lm_recovers() {
        let mut g = Graph::new();
        g.add(factor(
            Atan {
                keys: [Key::pose(0)],
            },
            &[1.0, 1.0],
        ));
        let mut v = Values::new();
        v.insert(Key::pose(0), Point2::new(2.0, -2.5));
        let (out, report) = solve(&g, &v, &SolverParams::with_method(Method::GaussNewton)).unwrap();
        assert_eq!(report.termination, Termination::ErrorIncreased);
        assert!(!report.converged);
        assert_eq!(out, v, "the values before the bad step are returned");
        assert_eq!(report.chi2_final, report.chi2_initial);
        let (out, report) = solve(&g, &v, &SolverParams::default()).unwrap();
        assert!(report.converged, "{report:?}");
        assert!(
            report.factorizations > report.iterations,
            "λ was raised at least once"
        );
        assert!(out.get::<Point2>(Key::pose(0)).unwrap().0.amax() < 1e-4);
    }

    /// A factor whose residual is NaN.
    #[derive(Debug, Clone)]
    struct Broken {
        keys: [Key; 1],
    }

    fn point_vec(values: &Values, k: Key) -> Result<DVector<f64>, EstimationError> {
        if let Ok(p) = values.get::<Point2>(k) {
            return Ok(DVector::from_column_slice(p.0.as_slice()));
        }
        Ok(DVector::from_column_slice(
            values.get::<Point3>(k)?.0.as_slice(),
        ))
    }

    impl Residual for PointPrior {
        fn keys(&self) -> &[Key] {
            &self.keys
        }
        fn dim(&self) -> usize {
            self.z.len()
        }
        fn evaluate(
            &self,
            v: &Values,
            j: Option<&mut Vec<DMatrix<f64>>>,
        ) -> Result<DVector<f64>, EstimationError> {
            let p = point_vec(v, self.keys[0])?;
            if let Some(j) = j {
                j.clear();
                j.push(DMatrix::identity(self.z.len(), self.z.len()));
            }
            Ok(p - DVector::from_column_slice(&self.z))
        }
    }

    impl Residual for PointBetween {
        fn keys(&self) -> &[Key] {
            &self.keys
        }
        fn dim(&self) -> usize {
            self.z.len()
        }
        fn evaluate(
            &self,
            v: &Values,
            j: Option<&mut Vec<DMatrix<f64>>>,
        ) -> Result<DVector<f64>, EstimationError> {
            let (p, q) = (point_vec(v, self.keys[0])?, point_vec(v, self.keys[1])?);
            let d = self.z.len();
            if let Some(j) = j {
                j.clear();
                j.push(-DMatrix::identity(d, d));
                j.push(DMatrix::identity(d, d));
            }
            Ok(q - p - DVector::from_column_slice(&self.z))
        }
    }

    impl Residual for Range {
        fn keys(&self) -> &[Key] {
            &self.keys
        }
        fn dim(&self) -> usize {
            1
        }
        fn evaluate(
            &self,
            v: &Values,
            j: Option<&mut Vec<DMatrix<f64>>>,
        ) -> Result<DVector<f64>, EstimationError> {
            let x = v.get::<UavPose>(self.keys[0])?;
            let l = v.get::<Point3>(self.keys[1])?;
            let d: Vector3<f64> = l.0 - x.p_world;
            let r = d.norm();
            if let Some(j) = j {
                j.clear();
                let u = d / r;
                j.push(DMatrix::from_row_slice(1, 4, &[-u.x, -u.y, -u.z, 0.0]));
                j.push(DMatrix::from_row_slice(1, 3, &[u.x, u.y, u.z]));
            }
            Ok(DVector::from_element(1, r - self.z))
        }
    }

    impl Residual for UavPrior {
        fn keys(&self) -> &[Key] {
            &self.keys
        }
        fn dim(&self) -> usize {
            4
        }
        fn evaluate(
            &self,
            v: &Values,
            j: Option<&mut Vec<DMatrix<f64>>>,
        ) -> Result<DVector<f64>, EstimationError> {
            use crate::estimation::Manifold;
            let x = v.get::<UavPose>(self.keys[0])?;
            if let Some(j) = j {
                j.clear();
                j.push(DMatrix::identity(4, 4));
            }
            Ok(self.z.local(x))
        }
    }

    impl Residual for Broken {
        fn keys(&self) -> &[Key] {
            &self.keys
        }
        fn dim(&self) -> usize {
            2
        }
        fn evaluate(
            &self,
            v: &Values,
            j: Option<&mut Vec<DMatrix<f64>>>,
        ) -> Result<DVector<f64>, EstimationError> {
            v.get::<Point2>(self.keys[0])?;
            if let Some(j) = j {
                j.clear();
                j.push(DMatrix::identity(2, 2));
            }
            Ok(DVector::from_element(2, f64::NAN))
        }
    }

    fn factor<R: Residual>(r: R, sigmas: &[f64]) -> NoiseModelFactor<R> {
        NoiseModelFactor::new(r, NoiseModel::diagonal(sigmas).unwrap()).unwrap()
    }

    /// A linear 2-D chain of points with a prior, odometry and a few loop closures; initial
    /// values far off.
    fn linear_problem() -> (Graph, Values) {
        let mut g = Graph::new();
        let mut v = Values::new();
        let n = 8u64;
        g.add(factor(
            PointPrior {
                keys: [Key::pose(0)],
                z: vec![1.0, -2.0],
            },
            &[0.1, 0.2],
        ));
        for i in 0..n - 1 {
            let z = vec![1.0 + 0.1 * i as f64, 0.3 * (i as f64).sin()];
            g.add(factor(
                PointBetween {
                    keys: [Key::pose(i), Key::pose(i + 1)],
                    z,
                },
                &[0.3, 0.5],
            ));
        }
        g.add(factor(
            PointBetween {
                keys: [Key::pose(0), Key::pose(n - 1)],
                z: vec![7.5, 0.2],
            },
            &[0.4, 0.4],
        ));
        g.add(factor(
            PointBetween {
                keys: [Key::pose(2), Key::pose(5)],
                z: vec![3.2, -0.1],
            },
            &[0.2, 0.7],
        ));
        for i in 0..n {
            v.insert(
                Key::pose(i),
                Point2::new(10.0 * (i as f64).cos(), -3.0 * i as f64),
            );
        }
        (g, v)
    }

    /// A nonlinear 3-D problem: UAV poses on a chain with range measurements to landmarks.
    fn nonlinear_problem() -> (Graph, Values, Values) {
        let mut g = Graph::new();
        let mut truth = Values::new();
        let mut init = Values::new();
        let landmarks = [
            Vector3::new(5.0, 5.0, 0.0),
            Vector3::new(-3.0, 8.0, 1.0),
            Vector3::new(2.0, -6.0, -1.0),
        ];
        let n = 8u64;
        for i in 0..n {
            // A rising circle, so that range-only landmarks are well determined.
            let a = i as f64 * 0.8;
            let p = Vector3::new(6.0 * a.cos(), 6.0 * a.sin(), 4.0 + 0.7 * i as f64);
            truth.insert(Key::pose(i), UavPose::new(p, 0.1 * i as f64));
            init.insert(
                Key::pose(i),
                UavPose::new(p + Vector3::new(0.3, -0.2, 0.25), 0.1 * i as f64 + 0.05),
            );
            // A loose prior per pose keeps the poses observable without a between factor.
            let z = UavPose::new(
                p + Vector3::new(0.01 * i as f64, -0.02, 0.0),
                0.1 * i as f64,
            );
            g.add(factor(
                UavPrior {
                    keys: [Key::pose(i)],
                    z,
                },
                &[1.0, 1.0, 1.0, 0.1],
            ));
        }
        for (j, l) in landmarks.iter().enumerate() {
            let lk = Key::landmark(j as u64);
            truth.insert(lk, Point3(*l));
            init.insert(lk, Point3(l + Vector3::new(-0.5, 0.4, 0.3)));
            for i in 0..n {
                let p = truth.get::<UavPose>(Key::pose(i)).unwrap().p_world;
                let z = (l - p).norm() + 0.01 * ((i + 3 * j as u64) as f64).sin();
                g.add(factor(
                    Range {
                        keys: [Key::pose(i), lk],
                        z,
                    },
                    &[0.05],
                ));
            }
        }
        (g, init, truth)
    }

    const METHODS: [Method; 2] = [Method::GaussNewton, Method::LevenbergMarquardt];

    fn max_local(a: &Values, b: &Values) -> f64 {
        a.iter()
            .map(|(k, x)| x.local(b.variable(k).unwrap()).unwrap().amax())
            .fold(0.0, f64::max)
    }

    #[test]
    fn linear_problem_is_solved_exactly_and_gauss_newton_needs_one_step() {
        let (g, v) = linear_problem();
        // Dense least squares on the stacked whitened system.
        let keys: Vec<Key> = v.keys().collect();
        let linear = linearize_graph(&g, &v, false).unwrap();
        let rows: usize = linear.iter().map(|f| f.b.len()).sum();
        let mut a = DMatrix::zeros(rows, 2 * keys.len());
        let mut b = DVector::zeros(rows);
        let mut r0 = 0;
        for f in &linear {
            for (k, j) in f.keys.iter().zip(&f.jacobians) {
                let c = 2 * keys.iter().position(|x| x == k).unwrap();
                a.view_mut((r0, c), (j.nrows(), 2)).copy_from(j);
            }
            b.rows_mut(r0, f.b.len()).copy_from(&f.b);
            r0 += f.b.len();
        }
        let delta = (a.transpose() * &a)
            .cholesky()
            .unwrap()
            .solve(&(-a.transpose() * &b));
        let exact_chi2 = (&b + &a * &delta).norm_squared();
        for method in METHODS {
            let (out, report) = solve(&g, &v, &SolverParams::with_method(method)).unwrap();
            for (i, k) in keys.iter().enumerate() {
                let p = out.get::<Point2>(*k).unwrap();
                let want = v.get::<Point2>(*k).unwrap().0 + delta.fixed_rows::<2>(2 * i);
                assert!((p.0 - want).amax() < 1e-9, "{method:?} {k}");
            }
            assert!(
                (report.chi2_final - exact_chi2).abs() < 1e-9 * exact_chi2.max(1.0),
                "{method:?}"
            );
            assert!(report.converged, "{method:?} {report:?}");
        }
        // One Gauss-Newton step lands on the exact answer.
        let one = SolverParams {
            max_iterations: 1,
            ..SolverParams::with_method(Method::GaussNewton)
        };
        let (out, report) = solve(&g, &v, &one).unwrap();
        assert_eq!(report.iterations, 1);
        for (i, k) in keys.iter().enumerate() {
            let want = v.get::<Point2>(*k).unwrap().0 + delta.fixed_rows::<2>(2 * i);
            assert!((out.get::<Point2>(*k).unwrap().0 - want).amax() < 1e-9);
        }
    }

    #[test]
    fn gauss_newton_and_levenberg_marquardt_reach_the_same_nonlinear_optimum() {
        let (g, init, truth) = nonlinear_problem();
        let mut results = Vec::new();
        for method in METHODS {
            let (out, report) = solve(&g, &init, &SolverParams::with_method(method)).unwrap();
            assert!(report.converged, "{method:?} {report:?}");
            assert!(report.chi2_final < report.chi2_initial * 1e-3, "{report:?}");
            assert!(max_local(&out, &truth) < 0.1, "{method:?} far from truth");
            results.push((out, report));
        }
        let (a, b) = (&results[0], &results[1]);
        assert!(max_local(&a.0, &b.0) < 1e-6);
        assert!((a.1.chi2_final - b.1.chi2_final).abs() < 1e-8 * a.1.chi2_final.max(1e-3));
        // The optimum is stationary: a further solve from it does not move.
        let (again, _) = solve(&g, &a.0, &SolverParams::default()).unwrap();
        let moved = max_local(&again, &a.0);
        assert!(moved < 1e-5, "moved {moved}");
    }

    #[test]
    fn every_ordering_reaches_the_same_optimum() {
        let (g, init, _) = nonlinear_problem();
        let base = solve(&g, &init, &SolverParams::default()).unwrap();
        for ordering in [OrderingMethod::ScalarAmd, OrderingMethod::Natural] {
            let params = SolverParams {
                ordering,
                ..SolverParams::default()
            };
            let (out, report) = solve(&g, &init, &params).unwrap();
            assert!(max_local(&out, &base.0) < 1e-7, "{ordering:?}");
            assert!((report.chi2_final - base.1.chi2_final).abs() < 1e-9);
        }
    }

    #[test]
    fn gauge_free_problem_is_not_positive_definite_for_gauss_newton_and_damped_by_lm() {
        let (mut g, v) = linear_problem();
        // Drop the prior: only relative measurements remain, so the system has a 2-D null space.
        let factors = std::mem::take(&mut g).into_factors();
        let mut free = Graph::new();
        for f in factors.into_iter().skip(1) {
            free.add_boxed(f);
        }
        let err = solve(&free, &v, &SolverParams::with_method(Method::GaussNewton)).unwrap_err();
        match err {
            EstimationError::NotPositiveDefinite { near: Some(k) } => assert!(v.contains(k)),
            e => panic!("expected NotPositiveDefinite with a key, got {e:?}"),
        }
        // Levenberg-Marquardt's λ·I makes the damped system definite (as in GTSAM): it still
        // reaches the relative optimum.
        let (_, report) = solve(&free, &v, &SolverParams::default()).unwrap();
        let (_, anchored) = solve(&g_with_prior(), &v, &SolverParams::default()).unwrap();
        assert!(
            report.chi2_final <= anchored.chi2_final + 1e-6,
            "{report:?}"
        );
    }

    fn g_with_prior() -> Graph {
        linear_problem().0
    }

    #[test]
    fn non_finite_factor_is_an_error_for_both_methods() {
        let (mut g, v) = linear_problem();
        g.add(factor(
            Broken {
                keys: [Key::pose(3)],
            },
            &[1.0, 1.0],
        ));
        for method in METHODS {
            let err = solve(&g, &v, &SolverParams::with_method(method)).unwrap_err();
            assert!(
                matches!(err, EstimationError::NonFinite { near: Some(k), .. } if k == Key::pose(3)),
                "{err:?}"
            );
        }
        // A missing value is named too.
        let (g, mut v) = linear_problem();
        v.remove(Key::pose(4));
        for method in METHODS {
            let err = solve(&g, &v, &SolverParams::with_method(method)).unwrap_err();
            assert_eq!(err, EstimationError::MissingKey(Key::pose(4)));
        }
    }

    #[test]
    fn solves_are_bit_identical_across_runs_and_linearisation_modes() {
        let (g, init, _) = nonlinear_problem();
        for method in METHODS {
            let p = SolverParams::with_method(method);
            let (a, ra) = solve(&g, &init, &p).unwrap();
            let (b, rb) = solve(&g, &init, &p).unwrap();
            let (c, _) = solve(
                &g,
                &init,
                &SolverParams {
                    parallel_linearization: false,
                    ..p.clone()
                },
            )
            .unwrap();
            assert_eq!(a, b);
            assert_eq!(a, c);
            assert_eq!(ra, rb);
        }
    }

    #[test]
    fn report_counts_time_from_the_injected_clock_and_keeps_untouched_keys() {
        struct Ticks(Cell<f64>);
        impl Clock for Ticks {
            fn now_s(&self) -> f64 {
                let t = self.0.get();
                self.0.set(t + 0.25);
                t
            }
        }
        let (g, mut v) = linear_problem();
        v.insert(Key::landmark(99), Point2::new(4.0, 4.0));
        let (out, report) =
            solve_with_clock(&g, &v, &SolverParams::default(), &Ticks(Cell::new(1.0))).unwrap();
        assert_eq!(report.time_s, 0.25);
        assert_eq!(
            out.get::<Point2>(Key::landmark(99)).unwrap(),
            &Point2::new(4.0, 4.0)
        );
        assert_eq!(report.variables, 8);
        assert_eq!(report.dim, 16);
        assert_eq!(report.chi2_history.len(), report.iterations + 1);
        let (_, r0) = solve(&g, &v, &SolverParams::default()).unwrap();
        assert_eq!(r0.time_s, 0.0);
    }

    #[test]
    fn iteration_limit_and_bad_params_are_reported() {
        let (g, init, _) = nonlinear_problem();
        for method in METHODS {
            let p = SolverParams {
                max_iterations: 1,
                ..SolverParams::with_method(method)
            };
            let (_, report) = solve(&g, &init, &p).unwrap();
            assert_eq!(report.iterations, 1);
            assert_eq!(report.termination, Termination::MaxIterations);
            assert!(!report.converged);
        }
        let bad = SolverParams {
            lambda_factor: 0.5,
            ..SolverParams::default()
        };
        let err = solve(&g, &init, &bad).unwrap_err();
        assert!(err.to_string().contains("lambda_factor"), "{err}");
        let (out, report) = solve(&Graph::new(), &init, &SolverParams::default()).unwrap();
        assert_eq!(out, init);
        assert_eq!(report.termination, Termination::EmptyGraph);
    }

    #[test]
    fn diagonal_damping_reaches_the_same_optimum() {
        let (g, init, _) = nonlinear_problem();
        let (a, _) = solve(&g, &init, &SolverParams::default()).unwrap();
        let p = SolverParams {
            damping: Damping::Diagonal,
            ..SolverParams::default()
        };
        let (b, report) = solve(&g, &init, &p).unwrap();
        assert!(report.converged);
        assert!(max_local(&a, &b) < 1e-6);
    }

    #[test]
    fn lm_recovers_from_a_bad_first_step_by_raising_lambda() {
        // atan residuals from far out: the Gauss-Newton step overshoots and increases chi2.
        let mut g = Graph::new();
        g.add(factor(
            Atan {
                keys: [Key::pose(0)],
            },
            &[1.0, 1.0],
        ));
        let mut far = Values::new();
        far.insert(Key::pose(0), Point2::new(2.0, -2.5));
        let (_, gn) = solve(&g, &far, &SolverParams::with_method(Method::GaussNewton)).unwrap();
        assert_eq!(gn.termination, Termination::ErrorIncreased, "{gn:?}");
        // LM starting with λ so small that its first trial is that Gauss-Newton step.
        let (out, report) = solve(
            &g,
            &far,
            &SolverParams {
                lambda_initial: 1e-9,
                ..SolverParams::default()
            },
        )
        .unwrap();
        assert!(
            report.chi2_history.windows(2).all(|w| w[1] <= w[0]),
            "{report:?}"
        );
        // λ was raised: trial steps were rejected and refactorised, and it ends above its start.
        assert!(report.factorizations > report.iterations, "{report:?}");
        assert!(report.lambda_final.unwrap() > 1e-9, "{report:?}");
        // And it recovers: converged, at the optimum (the origin).
        assert!(report.converged, "{report:?}");
        assert!(out.get::<Point2>(Key::pose(0)).unwrap().0.amax() < 1e-4);
    }
}
