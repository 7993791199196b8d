//! A graph file turned into variables and factors, as GTSAM's `readG2o`/`load2D` build them.

use std::path::Path;

use nalgebra::DMatrix;

use super::error::IoError;
use super::reader::read_graph_file;
use super::records::{Edge, GraphFile, Measurement, Se2, Se3, VertexValue, predict_along};
use crate::estimation::factors;
use crate::estimation::{
    Factor, Graph, Key, NoiseModel, NoiseModelFactor, Point2, Point3, Pose2, Pose3, Values,
    Variable,
};

/// A dataset: the file's records, its initial values and its factors (without a gauge prior).
#[derive(Debug)]
pub struct Dataset {
    /// What the file says, line by line (kept for writing and for incremental grouping).
    pub file: GraphFile,
    /// Initial values of every variable, in key order.
    pub values: Values,
    /// One factor per edge, in file order (no prior: add [`Dataset::gauge_prior`] for the gauge).
    pub graph: Graph,
    /// Pose keys, in order.
    pub poses: Vec<Key>,
    /// Landmark keys, in order.
    pub landmarks: Vec<Key>,
}

impl Dataset {
    /// Reads a graph file (g2o or GTSAM's plain formats) and builds its variables and factors.
    pub fn load(path: &Path) -> Result<Self, IoError> {
        Self::from_graph_file(read_graph_file(path)?)
    }

    /// Builds variables and factors from parsed records.
    pub fn from_graph_file(file: GraphFile) -> Result<Self, IoError> {
        let mut values = Values::new();
        for v in file.vertices.values() {
            values.insert_variable(v.key, to_variable(&v.value));
        }
        let mut graph = Graph::new();
        for edge in &file.edges {
            graph.add_boxed(edge_factor(&file.name, edge)?);
        }
        let poses = file.poses();
        let landmarks = file.landmarks();
        Ok(Dataset {
            file,
            values,
            graph,
            poses,
            landmarks,
        })
    }

    /// The first pose (smallest pose key), where the gauge prior goes.
    pub fn first_pose(&self) -> Option<Key> {
        self.poses.first().copied()
    }

    /// The last pose (largest pose key), whose marginal the references report.
    pub fn last_pose(&self) -> Option<Key> {
        self.poses.last().copied()
    }

    /// GTSAM's gauge prior as its reference runs used it: `sigma` on every tangent component of
    /// the first pose, at that pose's value in `at` (the file's initial value for a normal run).
    pub fn gauge_prior(&self, sigma: f64, at: &Values) -> Result<Box<dyn Factor>, IoError> {
        let key = self.first_pose().ok_or_else(|| IoError::Semantic {
            file: self.file.name.clone(),
            line: 0,
            message: "the file has no pose to put the gauge prior on".to_string(),
        })?;
        let estimation = |source| IoError::Estimation {
            context: format!("gauge prior on {key}"),
            source,
        };
        let value = at.variable(key).cloned().ok_or(IoError::Semantic {
            file: self.file.name.clone(),
            line: 0,
            message: format!("no value for {key}"),
        })?;
        let noise = NoiseModel::isotropic(value.dim(), sigma).map_err(estimation)?;
        let factor: Box<dyn Factor> = match value {
            Variable::Pose2(p) => Box::new(factors::prior(key, p, noise).map_err(estimation)?),
            Variable::Pose3(p) => Box::new(factors::prior(key, p, noise).map_err(estimation)?),
            Variable::UavPose(p) => Box::new(factors::prior(key, p, noise).map_err(estimation)?),
            Variable::Point2(p) => Box::new(factors::prior(key, p, noise).map_err(estimation)?),
            Variable::Point3(p) => Box::new(factors::prior(key, p, noise).map_err(estimation)?),
        };
        Ok(factor)
    }

    /// The factors again, freshly built (a [`Graph`] owns boxed factors and cannot be cloned).
    pub fn factors(&self) -> Result<Vec<Box<dyn Factor>>, IoError> {
        self.file
            .edges
            .iter()
            .map(|e| edge_factor(&self.file.name, e))
            .collect()
    }

    /// The graph with the gauge prior added first when `prior_sigma` is given (at the file's
    /// initial values).
    pub fn graph_with_prior(&self, prior_sigma: Option<f64>) -> Result<Graph, IoError> {
        let mut graph = Graph::new();
        if let Some(sigma) = prior_sigma {
            graph.add_boxed(self.gauge_prior(sigma, &self.values)?);
        }
        for f in self.factors()? {
            graph.add_boxed(f);
        }
        Ok(graph)
    }
}

/// The factor for one edge, with the noise model GTSAM builds for it.
pub fn edge_factor(file: &str, edge: &Edge) -> Result<Box<dyn Factor>, IoError> {
    let estimation = |source| IoError::Estimation {
        context: format!("{file}:{}: {} → {}", edge.line, edge.from, edge.to),
        source,
    };
    let (from, to) = (edge.from, edge.to);
    let factor: Box<dyn Factor> = match &edge.measurement {
        Measurement::Pose2Between {
            measured,
            information,
        } => {
            let noise = NoiseModel::from_information(DMatrix::from_column_slice(
                3,
                3,
                information.as_slice(),
            ))
            .map_err(estimation)?;
            Box::new(
                factors::between_pose2(from, to, se2_to_pose2(measured), noise)
                    .map_err(estimation)?,
            )
        }
        Measurement::Pose3Between {
            measured,
            information,
        } => {
            let noise = NoiseModel::from_information(DMatrix::from_column_slice(
                6,
                6,
                information.as_slice(),
            ))
            .map_err(estimation)?;
            Box::new(
                factors::between_pose3(from, to, se3_to_pose3(measured), noise)
                    .map_err(estimation)?,
            )
        }
        Measurement::BearingRange2 {
            bearing_rad,
            range_m,
            sigma_bearing_rad,
            sigma_range_m,
        } => {
            let noise =
                NoiseModel::diagonal(&[*sigma_bearing_rad, *sigma_range_m]).map_err(estimation)?;
            Box::new(
                factors::bearing_range_2d(from, to, *bearing_rad, *range_m, noise)
                    .map_err(estimation)?,
            )
        }
        Measurement::PointInBody3 {
            p_body,
            information,
        } => {
            // GTSAM's reading of EDGE_SE3_TRACKXYZ: a BearingRangeFactor3D whose Gaussian on
            // (bearing tangent, range) is the point's covariance propagated to first order.
            let noise = factors::bearing_range_noise_from_point_information(p_body, information)
                .map_err(estimation)?;
            let residual =
                factors::BearingRange3D::from_point(from, to, p_body).map_err(estimation)?;
            Box::new(NoiseModelFactor::new(residual, noise).map_err(estimation)?)
        }
    };
    Ok(factor)
}

/// A file value as a variable.
pub fn to_variable(value: &VertexValue) -> Variable {
    match value {
        VertexValue::Pose2(p) => Variable::Pose2(se2_to_pose2(p)),
        VertexValue::Pose3(p) => Variable::Pose3(se3_to_pose3(p)),
        VertexValue::Point2(p) => Variable::Point2(Point2(*p)),
        VertexValue::Point3(p) => Variable::Point3(Point3(*p)),
    }
}

/// A variable as a file value (`None` for the UAV pose, which no graph file holds).
pub fn to_vertex_value(value: &Variable) -> Option<VertexValue> {
    Some(match value {
        Variable::Pose2(p) => VertexValue::Pose2(Se2 {
            x: p.x,
            y: p.y,
            theta: p.theta,
        }),
        Variable::Pose3(p) => VertexValue::Pose3(Se3::from_parts(
            p.translation.into(),
            crate::estimation::geometry::so3::quaternion_of(&p.rotation),
        )),
        Variable::Point2(p) => VertexValue::Point2(p.0),
        Variable::Point3(p) => VertexValue::Point3(p.0),
        Variable::UavPose(_) => return None,
    })
}

fn se2_to_pose2(p: &Se2) -> Pose2 {
    Pose2::new(p.x, p.y, p.theta)
}

fn se3_to_pose3(p: &Se3) -> Pose3 {
    Pose3 {
        rotation: p.rotation.to_rotation_matrix(),
        translation: p.translation.vector,
    }
}

/// Predicts the value of `edge.to` from the current value of `edge.from` through the
/// measurement (odometry composed, a landmark placed at its sighting). Used to warm-start
/// variables that appear during incremental or staged solving.
pub fn predict_to(edge: &Edge, from_value: &Variable) -> Option<Variable> {
    let base = to_vertex_value(from_value)?;
    let predicted = predict_along(base, &edge.measurement)?;
    Some(to_variable(&predicted))
}

/// Predicts the value of `edge.from` from the current value of `edge.to` through the inverse
/// of a between measurement (`None` for landmark measurements).
pub fn predict_from(edge: &Edge, to_value: &Variable) -> Option<Variable> {
    let base = to_vertex_value(to_value)?;
    let predicted = match (base, &edge.measurement) {
        (VertexValue::Pose2(p), Measurement::Pose2Between { measured, .. }) => {
            let (s, c) = measured.theta.sin_cos();
            // z⁻¹ = (−Rᵀt, −θ)
            let inv = Se2::new(
                -(c * measured.x + s * measured.y),
                -(-s * measured.x + c * measured.y),
                -measured.theta,
            );
            VertexValue::Pose2(p.compose(&inv))
        }
        (VertexValue::Pose3(p), Measurement::Pose3Between { measured, .. }) => {
            VertexValue::Pose3(p * measured.inverse())
        }
        _ => return None,
    };
    Some(to_variable(&predicted))
}
