//! Writing graphs as g2o text and trajectories in TUM format.
//!
//! g2o output uses g2o's own records (`VERTEX_SE2`, `VERTEX_XY`, `VERTEX_SE3:QUAT`,
//! `VERTEX_TRACKXYZ`, `EDGE_SE2`, `EDGE_SE3:QUAT` with translation-first information,
//! `EDGE_SE3_TRACKXYZ` against one identity `PARAMS_SE3OFFSET 0`). A planar bearing–range
//! measurement has no g2o record, so it is written as GTSAM's `BR` line, which [`super::reader`]
//! reads back. Numbers are printed in Rust's shortest round-trip form, so write → read
//! reproduces every value exactly (quaternions up to renormalisation).

use std::io::Write;

use nalgebra::{Matrix3, Matrix6, UnitQuaternion};

use super::error::IoError;
use super::reader::gtsam_to_g2o_information;
use super::records::{GraphFile, Measurement, Se3, VertexValue};
use crate::estimation::{Values, Variable};

/// Writes `graph` as g2o text. Vertices are written in key order (poses, then landmarks), then a
/// sensor offset if any point measurement needs it, then the edges in file order.
pub fn write_g2o(out: &mut impl Write, graph: &GraphFile) -> std::io::Result<()> {
    for v in graph.vertices.values() {
        let id = v.key.index;
        match &v.value {
            VertexValue::Pose2(p) => writeln!(out, "VERTEX_SE2 {id} {} {} {}", p.x, p.y, p.theta)?,
            VertexValue::Point2(p) => writeln!(out, "VERTEX_XY {id} {} {}", p.x, p.y)?,
            VertexValue::Pose3(p) => writeln!(out, "VERTEX_SE3:QUAT {id} {}", se3_fields(p))?,
            VertexValue::Point3(p) => {
                writeln!(out, "VERTEX_TRACKXYZ {id} {} {} {}", p.x, p.y, p.z)?
            }
        }
    }
    if graph
        .edges
        .iter()
        .any(|e| matches!(e.measurement, Measurement::PointInBody3 { .. }))
    {
        // Point measurements are stored in the body frame, so one identity offset serves them all.
        writeln!(out, "PARAMS_SE3OFFSET 0 0 0 0 0 0 0 1")?;
    }
    for e in &graph.edges {
        let (i, j) = (e.from.index, e.to.index);
        match &e.measurement {
            Measurement::Pose2Between {
                measured,
                information,
            } => writeln!(
                out,
                "EDGE_SE2 {i} {j} {} {} {} {}",
                measured.x,
                measured.y,
                measured.theta,
                upper3(information)
            )?,
            Measurement::Pose3Between {
                measured,
                information,
            } => writeln!(
                out,
                "EDGE_SE3:QUAT {i} {j} {} {}",
                se3_fields(measured),
                upper6(&gtsam_to_g2o_information(information))
            )?,
            Measurement::PointInBody3 {
                p_body,
                information,
            } => writeln!(
                out,
                "EDGE_SE3_TRACKXYZ {i} {j} 0 {} {} {} {}",
                p_body.x,
                p_body.y,
                p_body.z,
                upper3(information)
            )?,
            Measurement::BearingRange2 {
                bearing_rad,
                range_m,
                sigma_bearing_rad,
                sigma_range_m,
            } => writeln!(
                out,
                "BR {i} {j} {bearing_rad} {range_m} {sigma_bearing_rad} {sigma_range_m}"
            )?,
        }
    }
    Ok(())
}

/// Writes a trajectory in TUM format, one pose per line in key order: `t x y z qx qy qz qw`, with
/// `t` the pose index (graph files carry no time stamps). Pose2 is written at z = 0 with its
/// heading as a rotation about z; landmarks are skipped.
pub fn write_tum(out: &mut impl Write, values: &Values) -> std::io::Result<()> {
    for (key, value) in values.iter().filter(|(k, _)| k.is_pose()) {
        let (t, q) = match value {
            Variable::Pose2(p) => (
                nalgebra::Vector3::new(p.x, p.y, 0.0),
                UnitQuaternion::from_axis_angle(&nalgebra::Vector3::z_axis(), p.theta),
            ),
            Variable::Pose3(p) => (
                p.translation,
                crate::estimation::geometry::so3::quaternion_of(&p.rotation),
            ),
            Variable::UavPose(p) => (
                p.p_world,
                crate::estimation::geometry::so3::quaternion_of(&p.r_world_body()),
            ),
            Variable::Point2(_) | Variable::Point3(_) => continue,
        };
        writeln!(
            out,
            "{} {} {} {} {} {} {} {}",
            key.index, t.x, t.y, t.z, q.i, q.j, q.k, q.w
        )?;
    }
    Ok(())
}

/// Replaces the vertices' values by `values` (e.g. a solver's estimate), keeping every other
/// record, so that [`write_g2o`] writes the optimised graph.
pub fn with_values(graph: &GraphFile, values: &Values) -> Result<GraphFile, IoError> {
    let mut out = graph.clone();
    for vertex in out.vertices.values_mut() {
        let Some(v) = values.variable(vertex.key) else {
            continue;
        };
        vertex.value = match v {
            Variable::Pose2(p) => VertexValue::Pose2(super::records::Se2 {
                x: p.x,
                y: p.y,
                theta: p.theta,
            }),
            Variable::Point2(p) => VertexValue::Point2(p.0),
            Variable::Pose3(p) => VertexValue::Pose3(Se3::from_parts(
                p.translation.into(),
                crate::estimation::geometry::so3::quaternion_of(&p.rotation),
            )),
            Variable::Point3(p) => VertexValue::Point3(p.0),
            Variable::UavPose(_) => {
                return Err(IoError::Unsupported {
                    key: vertex.key,
                    type_name: "UavPose",
                    format: "g2o",
                });
            }
        };
    }
    Ok(out)
}

fn se3_fields(p: &Se3) -> String {
    let t = p.translation.vector;
    let q = p.rotation;
    format!("{} {} {} {} {} {} {}", t.x, t.y, t.z, q.i, q.j, q.k, q.w)
}

fn upper3(m: &Matrix3<f64>) -> String {
    let mut parts = Vec::with_capacity(6);
    for r in 0..3 {
        for c in r..3 {
            parts.push(m[(r, c)].to_string());
        }
    }
    parts.join(" ")
}

fn upper6(m: &Matrix6<f64>) -> String {
    let mut parts = Vec::with_capacity(21);
    for r in 0..6 {
        for c in r..6 {
            parts.push(m[(r, c)].to_string());
        }
    }
    parts.join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::reader::parse_graph;

    #[test]
    fn g2o_text_round_trips_every_record_type() {
        let text = "VERTEX_SE2 0 0.1 0.2 0.3\nVERTEX_SE2 1 1.1 0.2 -0.3\nEDGE_SE2 0 1 1 0 -0.6 4 1 0 5 0 6\n\
                    BR 1 7 0.5 3.25 0.03 0.1\n\
                    VERTEX_SE3:QUAT 10 1 2 3 0.1 0.2 0.3 0.9\n\
                    EDGE_SE3:QUAT 10 11 1 2 3 0 0 0.6 0.8 1 0.1 0 0 0 0 2 0 0 0 0 3 0 0 0 10 0 0 20 0 30\n\
                    PARAMS_SE3OFFSET 0 0 0 0 0 0 0 1\nEDGE_SE3_TRACKXYZ 10 9 0 1 2 3 5 1 0 6 0 7\n";
        let a = parse_graph(text, "a.g2o").unwrap();
        let mut buf = Vec::new();
        write_g2o(&mut buf, &a).unwrap();
        let b = parse_graph(std::str::from_utf8(&buf).unwrap(), "b.g2o").unwrap();
        assert_eq!(a.vertices.len(), b.vertices.len());
        for (va, vb) in a.vertices.values().zip(b.vertices.values()) {
            assert_eq!(va.key, vb.key);
            match (va.value, vb.value) {
                (VertexValue::Pose3(p), VertexValue::Pose3(q)) => {
                    assert!((p.translation.vector - q.translation.vector).norm() == 0.0);
                    assert!(p.rotation.angle_to(&q.rotation) < 1e-15);
                }
                (x, y) => assert_eq!(x, y),
            }
        }
        assert_eq!(a.edges.len(), b.edges.len());
        for (ea, eb) in a.edges.iter().zip(&b.edges) {
            assert_eq!((ea.from, ea.to), (eb.from, eb.to));
            match (ea.measurement, eb.measurement) {
                (
                    Measurement::Pose3Between {
                        measured: m1,
                        information: i1,
                    },
                    Measurement::Pose3Between {
                        measured: m2,
                        information: i2,
                    },
                ) => {
                    assert_eq!(i1, i2);
                    assert!(m1.rotation.angle_to(&m2.rotation) < 1e-15);
                }
                (x, y) => assert_eq!(x, y),
            }
        }
    }

    #[test]
    fn tum_lines_hold_index_position_and_quaternion() {
        use crate::estimation::{Key, Point3, Pose2, Pose3};
        let mut values = Values::new();
        values.insert(Key::landmark(3), Point3::new(1.0, 2.0, 3.0));
        values.insert(
            Key::pose(4),
            Pose3 {
                rotation: nalgebra::Rotation3::identity(),
                translation: nalgebra::Vector3::new(1.0, 2.0, 3.0),
            },
        );
        values.insert(
            Key::pose(5),
            Pose2 {
                x: 1.0,
                y: -1.0,
                theta: std::f64::consts::PI,
            },
        );
        let mut buf = Vec::new();
        write_tum(&mut buf, &values).unwrap();
        let text = String::from_utf8(buf).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "4 1 2 3 0 0 0 1");
        let f: Vec<f64> = lines[1].split(' ').map(|x| x.parse().unwrap()).collect();
        assert_eq!(lines.len(), 2);
        assert_eq!(&f[..4], &[5.0, 1.0, -1.0, 0.0]);
        // A half turn about z: q = (0, 0, ±1, 0).
        assert!((f[6].abs() - 1.0).abs() < 1e-15 && f[7].abs() < 1e-15);
    }
}
