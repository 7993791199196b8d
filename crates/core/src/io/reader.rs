//! Reading g2o files and GTSAM's plain 2-D formats into a [`GraphFile`], with GTSAM's
//! conventions (`gtsam.readG2o` for g2o files, `gtsam.load2D` for `.graph`/`.txt`).
//!
//! Records (one per line; `#` starts a comment line; blank lines are skipped):
//!
//! | tag | fields after the tag | becomes |
//! |---|---|---|
//! | `VERTEX_SE2`, `VERTEX2`, `VERTEX` | `id x y θ` | Pose2 `x<id>` |
//! | `VERTEX_XY` | `id x y` | Point2 `l<id>` |
//! | `VERTEX_SE3:QUAT` | `id x y z qx qy qz qw` | Pose3 `x<id>` (quaternion normalised) |
//! | `VERTEX_TRACKXYZ` | `id x y z` | Point3 `l<id>` |
//! | `EDGE_SE2` | `i j dx dy dθ I11 I12 I13 I22 I23 I33` | Pose2 between, g2o information |
//! | `EDGE2`, `EDGE`, `ODOMETRY` | `i j dx dy dθ v1 … v6` | Pose2 between, noise layout detected as GTSAM does |
//! | `EDGE_SE3:QUAT` | `i j x y z qx qy qz qw` + 21 upper-triangular information entries | Pose3 between, information permuted to rotation first |
//! | `EDGE_SE3_TRACKXYZ` | `i j offset x y z I11 I12 I13 I22 I23 I33` | point `l<j>` measured in the body of `x<i>` |
//! | `PARAMS_SE3OFFSET` | `id x y z qx qy qz qw` | a sensor offset for `EDGE_SE3_TRACKXYZ` |
//! | `BR` | `i j bearing range σ_bearing σ_range` | bearing–range `x<i>` → `l<j>` |
//! | `LANDMARK` | `i j lx ly v1 v2 v3` | bearing–range (GTSAM: σ_b = √(v1/10), σ_r = √v1 when v1 ≈ v3) |
//! | `EQUIV`, `FIX` | anything | ignored (GTSAM ignores them; use `--prior-sigma` for the gauge) |
//!
//! `EDGE2`/`ODOMETRY` noise, as GTSAM's `NoiseFormatAUTO`: `v1 0 v3 v4 0 0` is a covariance in
//! TORO order (`[v1 v2 v5; v2 v3 v6; v5 v6 v4]`, as in `w100.graph`), `v1 0 0 v4 0 v6` a covariance
//! in row order (`[v1 v2 v3; v2 v4 v5; v3 v5 v6]`, as in `victoria_park.txt`); anything else is an
//! error. Variables referenced by an edge but without a vertex line get an initial value as
//! `load2D` gives them: a pose by composing the measurement onto the first pose (identity when
//! that is unknown too), a landmark from its first sighting.
//!
//! GTSAM rejects `EDGE_SE3_TRACKXYZ` with a non-identity `PARAMS_SE3OFFSET`; here the offset is
//! applied exactly instead: the point and its information are moved into the body frame
//! (`p_body = R p + t`, `Λ_body = R Λ Rᵀ`), which is what GTSAM does for the identity offset.

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{Matrix3, Matrix6, Quaternion, Translation3, UnitQuaternion, Vector2, Vector3};

use super::error::IoError;
use super::records::{
    Edge, GraphFile, Measurement, Se2, Se3, Vertex, VertexSource, VertexValue, predict_along,
    se3_transform_from,
};
use crate::estimation::Key;

/// Reads and parses a graph file; errors name the file and the line.
pub fn read_graph_file(path: &Path) -> Result<GraphFile, IoError> {
    let text = std::fs::read_to_string(path).map_err(|source| IoError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse_graph(&text, &path.display().to_string())
}

/// Parses the text of a graph file; `file` names it in errors.
pub fn parse_graph(text: &str, file: &str) -> Result<GraphFile, IoError> {
    let mut vertices: BTreeMap<Key, Vertex> = BTreeMap::new();
    let mut raw_edges: Vec<RawEdge> = Vec::new();
    let mut offsets: BTreeMap<u64, (Se3, usize)> = BTreeMap::new();

    for (index, line_text) in text.lines().enumerate() {
        let line = index + 1;
        let mut tokens = line_text.split_whitespace();
        let Some(tag) = tokens.next() else { continue };
        if tag.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = tokens.collect();
        let ctx = LineCtx {
            file,
            line,
            record: tag,
        };
        match tag {
            "VERTEX_SE2" | "VERTEX2" | "VERTEX" => {
                let f = ctx.fields(&fields, &["id", "x", "y", "theta"])?;
                let id = ctx.id(&fields, 0)?;
                let value = VertexValue::Pose2(Se2::new(f[1], f[2], f[3]));
                ctx.insert_vertex(&mut vertices, Key::pose(id), value)?;
            }
            "VERTEX_XY" => {
                let f = ctx.fields(&fields, &["id", "x", "y"])?;
                let id = ctx.id(&fields, 0)?;
                ctx.insert_vertex(
                    &mut vertices,
                    Key::landmark(id),
                    VertexValue::Point2(Vector2::new(f[1], f[2])),
                )?;
            }
            "VERTEX_SE3:QUAT" => {
                let f = ctx.fields(&fields, &["id", "x", "y", "z", "qx", "qy", "qz", "qw"])?;
                let id = ctx.id(&fields, 0)?;
                let pose = ctx.se3(&f[1..8])?;
                ctx.insert_vertex(&mut vertices, Key::pose(id), VertexValue::Pose3(pose))?;
            }
            "VERTEX_TRACKXYZ" => {
                let f = ctx.fields(&fields, &["id", "x", "y", "z"])?;
                let id = ctx.id(&fields, 0)?;
                let p = Vector3::new(f[1], f[2], f[3]);
                ctx.insert_vertex(&mut vertices, Key::landmark(id), VertexValue::Point3(p))?;
            }
            "EDGE_SE2" => {
                let f = ctx.fields(
                    &fields,
                    &[
                        "id1", "id2", "dx", "dy", "dtheta", "I11", "I12", "I13", "I22", "I23",
                        "I33",
                    ],
                )?;
                let (i, j) = (ctx.id(&fields, 0)?, ctx.id(&fields, 1)?);
                let information = symmetric3(&f[5..11]);
                ctx.positive_definite3(&information, "a positive definite information matrix")?;
                raw_edges.push(RawEdge::ready(
                    line,
                    Key::pose(i),
                    Key::pose(j),
                    Measurement::Pose2Between {
                        measured: Se2::new(f[2], f[3], f[4]),
                        information,
                    },
                ));
            }
            "EDGE2" | "EDGE" | "ODOMETRY" => {
                let f = ctx.fields(
                    &fields,
                    &[
                        "id1", "id2", "dx", "dy", "dtheta", "v1", "v2", "v3", "v4", "v5", "v6",
                    ],
                )?;
                let (i, j) = (ctx.id(&fields, 0)?, ctx.id(&fields, 1)?);
                let covariance = ctx.auto_covariance(&f[5..11])?;
                let information = Matrix3::from_diagonal(&covariance.diagonal().map(|v| 1.0 / v));
                raw_edges.push(RawEdge::ready(
                    line,
                    Key::pose(i),
                    Key::pose(j),
                    Measurement::Pose2Between {
                        measured: Se2::new(f[2], f[3], f[4]),
                        information,
                    },
                ));
            }
            "EDGE_SE3:QUAT" => {
                let mut names: Vec<String> = ["id1", "id2", "x", "y", "z", "qx", "qy", "qz", "qw"]
                    .iter()
                    .map(|s| s.to_string())
                    .collect();
                for r in 0..6 {
                    for c in r..6 {
                        names.push(format!("I{}{}", r + 1, c + 1));
                    }
                }
                let name_refs: Vec<&str> = names.iter().map(String::as_str).collect();
                let f = ctx.fields(&fields, &name_refs)?;
                let (i, j) = (ctx.id(&fields, 0)?, ctx.id(&fields, 1)?);
                let measured = ctx.se3(&f[2..9])?;
                let g2o_information = symmetric6(&f[9..30]);
                let information = g2o_to_gtsam_information(&g2o_information);
                if information.cholesky().is_none() {
                    return Err(
                        ctx.error("a positive definite information matrix", "one that is not")
                    );
                }
                raw_edges.push(RawEdge::ready(
                    line,
                    Key::pose(i),
                    Key::pose(j),
                    Measurement::Pose3Between {
                        measured,
                        information,
                    },
                ));
            }
            "EDGE_SE3_TRACKXYZ" => {
                let f = ctx.fields(
                    &fields,
                    &[
                        "id_pose",
                        "id_point",
                        "id_offset",
                        "x",
                        "y",
                        "z",
                        "I11",
                        "I12",
                        "I13",
                        "I22",
                        "I23",
                        "I33",
                    ],
                )?;
                let (i, j, offset) = (
                    ctx.id(&fields, 0)?,
                    ctx.id(&fields, 1)?,
                    ctx.id(&fields, 2)?,
                );
                let information = symmetric3(&f[6..12]);
                ctx.positive_definite3(&information, "a positive definite information matrix")?;
                raw_edges.push(RawEdge {
                    line,
                    from: Key::pose(i),
                    to: Key::landmark(j),
                    measurement: Measurement::PointInBody3 {
                        p_body: Vector3::new(f[3], f[4], f[5]),
                        information,
                    },
                    offset: Some(offset),
                });
            }
            "PARAMS_SE3OFFSET" => {
                let f = ctx.fields(&fields, &["id", "x", "y", "z", "qx", "qy", "qz", "qw"])?;
                let id = ctx.id(&fields, 0)?;
                let pose = ctx.se3(&f[1..8])?;
                if let Some((_, first)) = offsets.insert(id, (pose, line)) {
                    return Err(ctx.error(
                        "a PARAMS_SE3OFFSET id not defined before",
                        &format!("id {id} again (first on line {first})"),
                    ));
                }
            }
            "BR" => {
                let f = ctx.fields(
                    &fields,
                    &[
                        "id_pose",
                        "id_landmark",
                        "bearing",
                        "range",
                        "sigma_bearing",
                        "sigma_range",
                    ],
                )?;
                let (i, j) = (ctx.id(&fields, 0)?, ctx.id(&fields, 1)?);
                for (k, name) in [(4, "sigma_bearing"), (5, "sigma_range")] {
                    if f[k] <= 0.0 {
                        return Err(ctx.error(&format!("{name} > 0"), fields[k]));
                    }
                }
                raw_edges.push(RawEdge::ready(
                    line,
                    Key::pose(i),
                    Key::landmark(j),
                    Measurement::BearingRange2 {
                        bearing_rad: f[2],
                        range_m: f[3],
                        sigma_bearing_rad: f[4],
                        sigma_range_m: f[5],
                    },
                ));
            }
            "LANDMARK" => {
                let f = ctx.fields(
                    &fields,
                    &["id_pose", "id_landmark", "lx", "ly", "v1", "v2", "v3"],
                )?;
                let (i, j) = (ctx.id(&fields, 0)?, ctx.id(&fields, 1)?);
                let (lx, ly, v1, v3) = (f[2], f[3], f[4], f[6]);
                // GTSAM's load2D: the x-y covariance is taken to describe the uncertainty at 10 m;
                // a non-uniform one is ignored (unit sigmas), exactly as GTSAM does.
                let (sigma_bearing_rad, sigma_range_m) = if (v1 - v3).abs() < 1e-4 {
                    ((v1 / 10.0).sqrt(), v1.sqrt())
                } else {
                    (1.0, 1.0)
                };
                if !(sigma_bearing_rad > 0.0 && sigma_range_m > 0.0) {
                    return Err(ctx.error("v1 > 0 (the landmark's variance)", fields[4]));
                }
                raw_edges.push(RawEdge::ready(
                    line,
                    Key::pose(i),
                    Key::landmark(j),
                    Measurement::BearingRange2 {
                        bearing_rad: ly.atan2(lx),
                        range_m: (lx * lx + ly * ly).sqrt(),
                        sigma_bearing_rad,
                        sigma_range_m,
                    },
                ));
            }
            "EQUIV" | "FIX" => {}
            _ => {
                return Err(IoError::Parse {
                    file: file.to_string(),
                    line,
                    record: "line".to_string(),
                    expected: "a record tag (VERTEX_SE2, VERTEX_XY, VERTEX_SE3:QUAT, VERTEX_TRACKXYZ, EDGE_SE2, \
                               EDGE_SE3:QUAT, EDGE_SE3_TRACKXYZ, PARAMS_SE3OFFSET, VERTEX2, EDGE2, BR, ODOMETRY, \
                               LANDMARK, EQUIV, FIX)"
                        .to_string(),
                    found: format!("{tag:?}"),
                });
            }
        }
    }

    // Second pass, in file order, as load2D does after reading every vertex: resolve sensor
    // offsets, check endpoint types, and derive initial values for variables without a vertex.
    let mut edges = Vec::with_capacity(raw_edges.len());
    for raw in raw_edges {
        let semantic = |message: String| IoError::Semantic {
            file: file.to_string(),
            line: raw.line,
            message,
        };
        let mut measurement = raw.measurement;
        if let (
            Some(offset_id),
            Measurement::PointInBody3 {
                p_body,
                information,
            },
        ) = (raw.offset, &mut measurement)
        {
            let Some((offset, _)) = offsets.get(&offset_id) else {
                return Err(semantic(format!(
                    "EDGE_SE3_TRACKXYZ names PARAMS_SE3OFFSET {offset_id}, which the file does not define"
                )));
            };
            let r = offset.rotation.to_rotation_matrix();
            *p_body = se3_transform_from(offset, p_body);
            *information = r.matrix() * *information * r.matrix().transpose();
        }
        let (from_type, to_type) = measurement.endpoint_types();
        for (key, wanted) in [(raw.from, from_type), (raw.to, to_type)] {
            if let Some(v) = vertices.get(&key)
                && v.value.type_name() != wanted
            {
                return Err(semantic(format!(
                    "the edge needs {key} to be a {wanted}, but line {} made it a {}",
                    v.line,
                    v.value.type_name()
                )));
            }
        }
        derive_initial_values(&mut vertices, raw.from, raw.to, &measurement, raw.line);
        edges.push(Edge {
            from: raw.from,
            to: raw.to,
            measurement,
            line: raw.line,
        });
    }

    Ok(GraphFile {
        name: file.to_string(),
        vertices,
        edges,
    })
}

/// An edge as read, before its sensor offset (if any) is resolved.
struct RawEdge {
    line: usize,
    from: Key,
    to: Key,
    measurement: Measurement,
    offset: Option<u64>,
}

impl RawEdge {
    fn ready(line: usize, from: Key, to: Key, measurement: Measurement) -> Self {
        RawEdge {
            line,
            from,
            to,
            measurement,
            offset: None,
        }
    }
}

/// GTSAM's `load2D` rule, extended to 3-D: an unknown first pose starts at the identity, an
/// unknown second pose is the first composed with the measurement, an unknown landmark is placed
/// at its first sighting.
fn derive_initial_values(
    vertices: &mut BTreeMap<Key, Vertex>,
    from: Key,
    to: Key,
    m: &Measurement,
    line: usize,
) {
    let derived = |key, value| Vertex {
        key,
        value,
        source: VertexSource::Derived,
        line,
    };
    vertices.entry(from).or_insert_with(|| {
        let identity = match m {
            Measurement::Pose2Between { .. } | Measurement::BearingRange2 { .. } => {
                VertexValue::Pose2(Se2 {
                    x: 0.0,
                    y: 0.0,
                    theta: 0.0,
                })
            }
            Measurement::Pose3Between { .. } | Measurement::PointInBody3 { .. } => {
                VertexValue::Pose3(Se3::identity())
            }
        };
        derived(from, identity)
    });
    if vertices.contains_key(&to) {
        return;
    }
    let base = vertices[&from].value;
    // Endpoint types were checked before; nothing sensible to derive otherwise.
    let Some(value) = predict_along(base, m) else {
        return;
    };
    vertices.insert(to, derived(to, value));
}

/// Where a line is, for error messages.
struct LineCtx<'a> {
    file: &'a str,
    line: usize,
    record: &'a str,
}

impl LineCtx<'_> {
    fn error(&self, expected: &str, found: &str) -> IoError {
        IoError::Parse {
            file: self.file.to_string(),
            line: self.line,
            record: self.record.to_string(),
            expected: expected.to_string(),
            found: found.to_string(),
        }
    }

    /// Checks the field count and parses every field as a finite number.
    fn fields(&self, fields: &[&str], names: &[&str]) -> Result<Vec<f64>, IoError> {
        if fields.len() != names.len() {
            return Err(self.error(
                &format!("{} fields after the tag ({})", names.len(), names.join(" ")),
                &format!("{} fields", fields.len()),
            ));
        }
        fields
            .iter()
            .zip(names)
            .map(|(text, name)| match text.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => Err(self.error(&format!("a finite number for {name}"), &format!("{text:?}"))),
            })
            .collect()
    }

    /// Field `k` as a vertex id (a non-negative integer).
    fn id(&self, fields: &[&str], k: usize) -> Result<u64, IoError> {
        fields[k].parse::<u64>().map_err(|_| {
            self.error(
                &format!("a non-negative integer id in field {}", k + 1),
                &format!("{:?}", fields[k]),
            )
        })
    }

    /// `x y z qx qy qz qw` as a pose, the quaternion normalised (GTSAM's reader does the same).
    fn se3(&self, f: &[f64]) -> Result<Se3, IoError> {
        let q = Quaternion::new(f[6], f[3], f[4], f[5]);
        let norm = q.norm();
        if norm <= 1e-12 {
            return Err(self.error("a non-zero quaternion (qx qy qz qw)", "all zeros"));
        }
        Ok(Se3::from_parts(
            Translation3::new(f[0], f[1], f[2]),
            UnitQuaternion::new_unchecked(q / norm),
        ))
    }

    fn insert_vertex(
        &self,
        vertices: &mut BTreeMap<Key, Vertex>,
        key: Key,
        value: VertexValue,
    ) -> Result<(), IoError> {
        if let Some(first) = vertices.get(&key) {
            return Err(self.error(
                "a vertex id not defined before",
                &format!("{key} again (first on line {})", first.line),
            ));
        }
        vertices.insert(
            key,
            Vertex {
                key,
                value,
                source: VertexSource::File,
                line: self.line,
            },
        );
        Ok(())
    }

    fn positive_definite3(&self, m: &Matrix3<f64>, expected: &str) -> Result<(), IoError> {
        if m.cholesky().is_none() {
            return Err(self.error(expected, "one that is not"));
        }
        Ok(())
    }

    /// GTSAM's `NoiseFormatAUTO` for `EDGE2`/`ODOMETRY`: a covariance in TORO order or in row order.
    fn auto_covariance(&self, v: &[f64]) -> Result<Matrix3<f64>, IoError> {
        let nz = |x: f64| x != 0.0;
        let m = if nz(v[0]) && !nz(v[1]) && nz(v[2]) && nz(v[3]) && !nz(v[4]) && !nz(v[5]) {
            // TORO order: [v1 v2 v5; v2 v3 v6; v5 v6 v4], a covariance ("GRAPH" format).
            Matrix3::new(v[0], v[1], v[4], v[1], v[2], v[5], v[4], v[5], v[3])
        } else if nz(v[0]) && !nz(v[1]) && !nz(v[2]) && nz(v[3]) && !nz(v[4]) && nz(v[5]) {
            // Row order: [v1 v2 v3; v2 v4 v5; v3 v5 v6], a covariance.
            Matrix3::new(v[0], v[1], v[2], v[1], v[3], v[4], v[2], v[4], v[5])
        } else {
            return Err(self.error(
                "a diagonal covariance as GTSAM detects it: `v1 0 v3 v4 0 0` (TORO order) or `v1 0 0 v4 0 v6`",
                &v.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(" "),
            ));
        };
        if m.diagonal().iter().any(|d| *d <= 0.0) {
            return Err(self.error(
                "positive variances",
                &format!("{:?}", m.diagonal().as_slice()),
            ));
        }
        Ok(m)
    }
}

/// `[a b c d e f]` → `[a b c; b d e; c e f]` (an upper triangle, row by row).
fn symmetric3(v: &[f64]) -> Matrix3<f64> {
    Matrix3::new(v[0], v[1], v[2], v[1], v[3], v[4], v[2], v[4], v[5])
}

/// 21 upper-triangular entries, row by row, → a symmetric 6×6 matrix.
fn symmetric6(v: &[f64]) -> Matrix6<f64> {
    let mut m = Matrix6::zeros();
    let mut k = 0;
    for r in 0..6 {
        for c in r..6 {
            m[(r, c)] = v[k];
            m[(c, r)] = v[k];
            k += 1;
        }
    }
    m
}

/// g2o orders a Pose3 information matrix translation first, GTSAM rotation first: swap the blocks.
pub(crate) fn g2o_to_gtsam_information(m: &Matrix6<f64>) -> Matrix6<f64> {
    swap_blocks(m)
}

/// The inverse of [`g2o_to_gtsam_information`] (the permutation is its own inverse).
pub(crate) fn gtsam_to_g2o_information(m: &Matrix6<f64>) -> Matrix6<f64> {
    swap_blocks(m)
}

fn swap_blocks(m: &Matrix6<f64>) -> Matrix6<f64> {
    let mut out = Matrix6::zeros();
    for r in 0..6 {
        for c in 0..6 {
            out[((r + 3) % 6, (c + 3) % 6)] = m[(r, c)];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<GraphFile, IoError> {
        parse_graph(text, "t.g2o")
    }

    fn message(text: &str) -> String {
        parse(text).unwrap_err().to_string()
    }

    #[test]
    fn edge2_noise_layouts_are_detected_as_gtsam_does() {
        let g = parse("EDGE2 1 0 1 0 0 1 0 4 9 0 0\nODOMETRY 1 2 1 0 0 0.0001 0 0 4e-06 0 4e-06\n")
            .unwrap();
        // TORO order: v1=1, v3=4 (y), v4=9 (θ).
        let Measurement::Pose2Between { information, .. } = g.edges[0].measurement else {
            panic!()
        };
        assert_eq!(information.diagonal(), Vector3::new(1.0, 0.25, 1.0 / 9.0));
        let Measurement::Pose2Between { information, .. } = g.edges[1].measurement else {
            panic!()
        };
        assert!((information.diagonal() - Vector3::new(1e4, 2.5e5, 2.5e5)).norm() < 1e-6);
        let err = message("EDGE2 1 0 1 0 0 1 0.5 1 1 0 0\n");
        assert!(
            err.starts_with("t.g2o:1: EDGE2: expected a diagonal covariance"),
            "{err}"
        );
    }

    #[test]
    fn pose3_information_is_permuted_to_rotation_first() {
        // Translation information 1, 2, 3 and rotation information 10, 20, 30 in g2o order.
        let line = "EDGE_SE3:QUAT 0 1 1 2 3 0 0 0 2 1 0 0 0 0 0 2 0 0 0 0 3 0 0 0 10 0 0 20 0 30\n";
        let g = parse(&format!("VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\n{line}")).unwrap();
        let Measurement::Pose3Between {
            measured,
            information,
        } = g.edges[0].measurement
        else {
            panic!()
        };
        assert_eq!(
            information.diagonal().as_slice(),
            &[10.0, 20.0, 30.0, 1.0, 2.0, 3.0]
        );
        // The quaternion (0 0 0 2) is normalised to the identity.
        assert!((measured.rotation.w - 1.0).abs() < 1e-15);
        // The missing pose 1 is composed from pose 0.
        let VertexValue::Pose3(p1) = g.vertices[&Key::pose(1)].value else {
            panic!()
        };
        assert_eq!(p1.translation.vector, Vector3::new(1.0, 2.0, 3.0));
        assert_eq!(g.vertices[&Key::pose(1)].source, VertexSource::Derived);
    }

    #[test]
    fn landmark_lines_become_bearing_range_with_gtsam_sigmas_and_first_sighting() {
        let g = parse("ODOMETRY 0 1 1 0 0 0.0001 0 0 4e-06 0 4e-06\nLANDMARK 1 5 3 4 0.4 0 0.4\nLANDMARK 0 5 9 9 0.4 0 0.4\n")
            .unwrap();
        let Measurement::BearingRange2 {
            bearing_rad,
            range_m,
            sigma_bearing_rad,
            sigma_range_m,
        } = g.edges[1].measurement
        else {
            panic!()
        };
        assert!((bearing_rad - 4f64.atan2(3.0)).abs() < 1e-15 && range_m == 5.0);
        assert!(
            (sigma_bearing_rad - 0.2).abs() < 1e-15
                && (sigma_range_m - 0.4f64.sqrt()).abs() < 1e-15
        );
        // First sighting from pose 1 at (1, 0): the landmark at (4, 4); the second sighting is ignored.
        let VertexValue::Point2(l) = g.vertices[&Key::landmark(5)].value else {
            panic!()
        };
        assert!((l - Vector2::new(4.0, 4.0)).norm() < 1e-14);
        assert_eq!(g.derived_pose_count(), 2);
    }

    #[test]
    fn trackxyz_applies_the_sensor_offset_defined_anywhere_in_the_file() {
        let text = "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\n\
                    EDGE_SE3_TRACKXYZ 0 3 1 1 0 0 1 0 0 2 0 3\n\
                    PARAMS_SE3OFFSET 1 0.5 0 0 0 0 0.7071067811865476 0.7071067811865476\n";
        let g = parse(text).unwrap();
        let Measurement::PointInBody3 {
            p_body,
            information,
        } = g.edges[0].measurement
        else {
            panic!()
        };
        // Rotated 90° about z, then shifted by 0.5 m along x.
        assert!(
            (p_body - Vector3::new(0.5, 1.0, 0.0)).norm() < 1e-12,
            "{p_body}"
        );
        assert!((information.diagonal() - Vector3::new(2.0, 1.0, 3.0)).norm() < 1e-12);
        let VertexValue::Point3(l) = g.vertices[&Key::landmark(3)].value else {
            panic!()
        };
        assert!((l - Vector3::new(0.5, 1.0, 0.0)).norm() < 1e-12);
        let err =
            message("VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nEDGE_SE3_TRACKXYZ 0 3 7 1 0 0 1 0 0 2 0 3\n");
        assert_eq!(
            err,
            "t.g2o:2: EDGE_SE3_TRACKXYZ names PARAMS_SE3OFFSET 7, which the file does not define"
        );
    }

    #[test]
    fn malformed_lines_name_file_line_and_what_was_expected() {
        assert_eq!(
            message("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 0\n"),
            "t.g2o:2: VERTEX_SE2: expected 4 fields after the tag (id x y theta), found 3 fields"
        );
        assert_eq!(
            message("\n# comment\nVERTEX_SE2 0 0 abc 0\n"),
            "t.g2o:3: VERTEX_SE2: expected a finite number for y, found \"abc\""
        );
        assert_eq!(
            message("VERTEX_SE2 -1 0 0 0\n"),
            "t.g2o:1: VERTEX_SE2: expected a non-negative integer id in field 1, found \"-1\""
        );
        assert_eq!(
            message("VERTEX_SE2 0 nan 0 0\n"),
            "t.g2o:1: VERTEX_SE2: expected a finite number for x, found \"nan\""
        );
        assert!(
            message("EDGE_SE2 0 1 1 0 0 1 0 0 -1 0 1\n")
                .contains("t.g2o:1: EDGE_SE2: expected a positive definite")
        );
        assert!(
            message("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 0 0 0 0\n")
                .contains("x0 again (first on line 1)")
        );
        assert!(
            message("VERTEX_SE3:QUAT 0 0 0 0 0 0 0 0\n").contains("expected a non-zero quaternion")
        );
        assert!(
            message("VERTEX_SE2 0 0 0 0\nBOGUS 1 2\n")
                .starts_with("t.g2o:2: line: expected a record tag")
        );
        assert!(message("BR 0 1 0 1 0 0.1\n").contains("expected sigma_bearing > 0"));
        let err = message("VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n");
        assert_eq!(
            err,
            "t.g2o:2: the edge needs x0 to be a Pose2, but line 1 made it a Pose3"
        );
    }
}
