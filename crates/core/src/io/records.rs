//! What a graph file says, before it becomes variables and factors: vertices with their initial
//! values and edges with their measurements and noise, each tagged with its line.
//!
//! Noise is stored the way GTSAM ends up using it, so building factors is a plain copy: Pose2
//! information in tangent order `[x, y, θ]`, Pose3 information rotation first
//! (`[rx, ry, rz, tx, ty, tz]`, g2o's translation-first order already permuted), bearing–range
//! sigmas, and a body-frame point with its 3×3 information for `EDGE_SE3_TRACKXYZ`.

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Matrix3, Matrix6, Point3 as NPoint3, Vector2, Vector3};

use crate::estimation::Key;

/// A planar pose as the file states it (GTSAM's `Pose2(x, y, θ)`, θ wrapped to (−π, π]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Se2 {
    /// x, metres.
    pub x: f64,
    /// y, metres.
    pub y: f64,
    /// heading, radians, in (−π, π].
    pub theta: f64,
}

impl Se2 {
    /// A pose with the heading wrapped as GTSAM's `Rot2` stores it (through cos and sin).
    pub fn new(x: f64, y: f64, theta: f64) -> Self {
        Se2 {
            x,
            y,
            theta: theta.sin().atan2(theta.cos()),
        }
    }

    /// `self · other` (GTSAM's `Pose2::compose`).
    pub fn compose(&self, other: &Se2) -> Se2 {
        let (s, c) = self.theta.sin_cos();
        let (s2, c2) = other.theta.sin_cos();
        // Compose the rotations through cos/sin like Rot2 does, so the heading rounds the same.
        let cc = c * c2 - s * s2;
        let ss = s * c2 + c * s2;
        Se2 {
            x: self.x + c * other.x - s * other.y,
            y: self.y + s * other.x + c * other.y,
            theta: ss.atan2(cc),
        }
    }

    /// A body-frame point expressed in the world frame (GTSAM's `Pose2::transformFrom`).
    pub fn transform_from(&self, p_body: Vector2<f64>) -> Vector2<f64> {
        let (s, c) = self.theta.sin_cos();
        Vector2::new(
            self.x + c * p_body.x - s * p_body.y,
            self.y + s * p_body.x + c * p_body.y,
        )
    }
}

/// A 3-D pose as the file states it: translation and unit quaternion (normalised on read, as
/// GTSAM's reader does).
pub type Se3 = Isometry3<f64>;

/// The initial value of a vertex.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum VertexValue {
    /// SE(2) pose.
    Pose2(Se2),
    /// SE(3) pose.
    Pose3(Se3),
    /// 2-D landmark.
    Point2(Vector2<f64>),
    /// 3-D landmark.
    Point3(Vector3<f64>),
}

impl VertexValue {
    /// Name of the variable type ("Pose2", ...), for messages.
    pub fn type_name(&self) -> &'static str {
        match self {
            VertexValue::Pose2(_) => "Pose2",
            VertexValue::Pose3(_) => "Pose3",
            VertexValue::Point2(_) => "Point2",
            VertexValue::Point3(_) => "Point3",
        }
    }
}

/// Where a vertex's initial value came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VertexSource {
    /// A `VERTEX*` line of the file.
    File,
    /// Derived while reading edges, as GTSAM's `load2D` does: a pose by composing the edge's
    /// measurement onto the first pose (identity if that is unknown too), a landmark from its
    /// first sighting.
    Derived,
}

/// One vertex: key, initial value, and the line that defined it (or first referenced it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Vertex {
    /// The variable's key: poses `x<id>`, landmarks `l<id>` (GTSAM's `L(id)`).
    pub key: Key,
    /// Initial value.
    pub value: VertexValue,
    /// Where the value came from.
    pub source: VertexSource,
    /// 1-based line number.
    pub line: usize,
}

/// A measurement, with its noise in the form GTSAM builds.
#[allow(
    clippy::large_enum_variant,
    reason = "records are stored once per line; boxing buys nothing"
)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Measurement {
    /// `BetweenFactor<Pose2>`: the pose of `to` in the frame of `from`; information in `[x, y, θ]`.
    Pose2Between {
        /// Relative pose.
        measured: Se2,
        /// Information matrix, tangent order `[x, y, θ]`.
        information: Matrix3<f64>,
    },
    /// `BetweenFactor<Pose3>`: the pose of `to` in the frame of `from`; information rotation first.
    Pose3Between {
        /// Relative pose.
        measured: Se3,
        /// Information matrix, GTSAM order `[rx, ry, rz, tx, ty, tz]`.
        information: Matrix6<f64>,
    },
    /// `BearingRangeFactor<Pose2, Point2>` from pose `from` to landmark `to`.
    BearingRange2 {
        /// Bearing in the pose frame, radians (counter-clockwise from the x axis).
        bearing_rad: f64,
        /// Range, metres.
        range_m: f64,
        /// Standard deviation of the bearing, radians.
        sigma_bearing_rad: f64,
        /// Standard deviation of the range, metres.
        sigma_range_m: f64,
    },
    /// g2o's `EDGE_SE3_TRACKXYZ`: the landmark `to` measured as a point in the body frame of
    /// pose `from` (the file's sensor offset already applied), with its 3×3 information. GTSAM
    /// turns it into a `BearingRangeFactor3D`.
    PointInBody3 {
        /// The measured point in the body frame, metres.
        p_body: Vector3<f64>,
        /// Information of the point, body frame.
        information: Matrix3<f64>,
    },
}

impl Measurement {
    /// The variable types the measurement connects (`from`, `to`).
    pub fn endpoint_types(&self) -> (&'static str, &'static str) {
        match self {
            Measurement::Pose2Between { .. } => ("Pose2", "Pose2"),
            Measurement::Pose3Between { .. } => ("Pose3", "Pose3"),
            Measurement::BearingRange2 { .. } => ("Pose2", "Point2"),
            Measurement::PointInBody3 { .. } => ("Pose3", "Point3"),
        }
    }
}

/// One edge: a measurement between two keys, and its line.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Edge {
    /// The first key (a pose).
    pub from: Key,
    /// The second key (a pose, or a landmark for bearing–range and point measurements).
    pub to: Key,
    /// What was measured, and how well.
    pub measurement: Measurement,
    /// 1-based line number.
    pub line: usize,
}

/// A parsed graph file: vertices in key order with initial values for every referenced key, and
/// edges in file order.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct GraphFile {
    /// The file's name as given (used in messages).
    pub name: String,
    /// Every variable with an initial value, in key order.
    pub vertices: BTreeMap<Key, Vertex>,
    /// Every measurement, in file order.
    pub edges: Vec<Edge>,
}

impl GraphFile {
    /// Pose keys, in order.
    pub fn poses(&self) -> Vec<Key> {
        self.vertices.keys().copied().filter(Key::is_pose).collect()
    }

    /// Landmark keys, in order.
    pub fn landmarks(&self) -> Vec<Key> {
        self.vertices
            .keys()
            .copied()
            .filter(|k| !k.is_pose())
            .collect()
    }

    /// Number of poses whose initial value was derived by composing odometry rather than read
    /// from a vertex line (all of them for `victoria_park.txt`).
    pub fn derived_pose_count(&self) -> usize {
        self.vertices
            .values()
            .filter(|v| v.key.is_pose() && v.source == VertexSource::Derived)
            .count()
    }

    /// Whether the file describes a 3-D problem (any Pose3 vertex).
    pub fn is_3d(&self) -> bool {
        self.vertices
            .values()
            .any(|v| matches!(v.value, VertexValue::Pose3(_)))
    }
}

/// A body-frame point expressed in the world frame.
pub(crate) fn se3_transform_from(pose: &Se3, p_body: &Vector3<f64>) -> Vector3<f64> {
    (pose * NPoint3::from(*p_body)).coords
}

/// The value of an edge's `to` vertex predicted from its `from` vertex through the measurement
/// (odometry composed, a landmark placed at its sighting); `None` when the types do not fit.
pub(crate) fn predict_along(base: VertexValue, m: &Measurement) -> Option<VertexValue> {
    Some(match (base, m) {
        (VertexValue::Pose2(p), Measurement::Pose2Between { measured, .. }) => {
            VertexValue::Pose2(p.compose(measured))
        }
        (VertexValue::Pose3(p), Measurement::Pose3Between { measured, .. }) => {
            VertexValue::Pose3(p * measured)
        }
        (
            VertexValue::Pose2(p),
            Measurement::BearingRange2 {
                bearing_rad,
                range_m,
                ..
            },
        ) => {
            let local = Vector2::new(bearing_rad.cos() * range_m, bearing_rad.sin() * range_m);
            VertexValue::Point2(p.transform_from(local))
        }
        (VertexValue::Pose3(p), Measurement::PointInBody3 { p_body, .. }) => {
            VertexValue::Point3(se3_transform_from(&p, p_body))
        }
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn se2_wraps_heading_and_composes_like_gtsam_pose2() {
        let a = Se2::new(1.0, 2.0, 3.0 * PI / 2.0);
        assert!((a.theta + PI / 2.0).abs() < 1e-15);
        let b = Se2::new(1.0, 0.0, PI / 2.0);
        let ab = a.compose(&b);
        // Heading −π/2 maps the body x axis onto world −y.
        assert!((ab.x - 1.0).abs() < 1e-15 && (ab.y - 1.0).abs() < 1e-15 && ab.theta.abs() < 1e-15);
        let p = a.transform_from(Vector2::new(2.0, 0.0));
        assert!((p - Vector2::new(1.0, 0.0)).norm() < 1e-15);
    }
}
