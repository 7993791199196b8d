//! Simulated worlds: landmarks, start, goal, geodetic origin, camera, noise and drift, loaded from
//! TOML (`sitl/worlds/*.toml`) and validated, or generated from a seed.
//!
//! Frames: world ENU metres; camera x along the optical axis, y left, z up.

use std::path::Path;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;

use super::SitlError;
use super::appearance::{DEFAULT_BOX_M, FrontEndKind, ImageParams, LandmarkLook};
use super::geodetic::GeoOrigin;

/// A landmark of the world, in ENU metres.
#[derive(Clone, Debug, PartialEq)]
pub struct Landmark {
    /// Ground-truth identity (never sent to the planner; the camera issues track identities).
    pub id: u32,
    /// Position, world ENU (m).
    pub p_world: Vector3<f64>,
    /// Optional facet: unit normal (world) and the half-angle of the cone around it from which
    /// the landmark can be seen at all (a painted sign is not visible from behind).
    pub facet: Option<Facet>,
}

/// A visible facet of a landmark.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Facet {
    /// Unit outward normal, world ENU.
    pub normal_world: Vector3<f64>,
    /// The landmark is visible when the direction landmark → camera is within this angle (rad).
    pub half_angle_rad: f64,
}

/// The re-identification model of the simulated camera front end ("reality").
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ReidModel {
    /// Hard cone, split test: |Δλ_H| < r_IMP and |Δλ_V| < r_IMP against a preserved LOS.
    Split,
    /// Hard cone, 3-D: angle between the LOS unit vectors < r_IMP.
    Cone,
    /// Soft: p(identified) = logistic((r_IMP − d) / width), d the smallest 3-D angle to a
    /// preserved LOS, drawn from the seeded generator.
    Soft {
        /// Logistic width (rad); → 0 gives the hard cone.
        width_rad: f64,
    },
}

/// The camera with its range sensor, level-stabilised on the vehicle, pointing along its yaw.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraParams {
    /// Horizontal field of view, full angle (rad).
    pub hfov_rad: f64,
    /// Vertical field of view, full angle (rad).
    pub vfov_rad: f64,
    /// Optical axis elevation above the horizon (rad; negative looks down).
    pub tilt_rad: f64,
    /// Detection range (m).
    pub range_m: f64,
    /// Frame rate (Hz).
    pub rate_hz: f64,
    /// Range noise standard deviation (m).
    pub range_sigma_m: f64,
    /// Azimuth noise standard deviation (rad).
    pub azimuth_sigma_rad: f64,
    /// Elevation noise standard deviation (rad).
    pub elevation_sigma_rad: f64,
    /// Re-identification model.
    pub reid: ReidModel,
    /// Re-identification cone half-angle r_IMP (rad).
    pub r_imp_rad: f64,
    /// Who decides identities: the model above, or rendered images and SIFT.
    pub front_end: FrontEndKind,
}

/// Drift of the navigation estimate (dead reckoning from visual odometry): random walks whose
/// variance grows with the distance flown.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriftParams {
    /// Horizontal position noise per axis, standard deviation per √metre travelled.
    pub pos_sigma_m_per_sqrt_m: f64,
    /// Vertical position noise, standard deviation per √metre travelled (barometer-aided: small).
    pub z_sigma_m_per_sqrt_m: f64,
    /// Yaw noise, standard deviation (rad) per √metre travelled.
    pub yaw_sigma_rad_per_sqrt_m: f64,
}

/// A complete world.
#[derive(Clone, Debug, PartialEq)]
pub struct World {
    /// Name, for logs.
    pub name: String,
    /// Default seed (the command line may override it).
    pub seed: u64,
    /// Geodetic origin of the ENU frame.
    pub origin: GeoOrigin,
    /// Start point, world ENU (m). The vehicle rests on the ground below it unless `airborne`;
    /// its z is the altitude scripts take off to.
    pub start_world: Vector3<f64>,
    /// Initial heading, ENU yaw (rad, 0 = east, counter-clockwise).
    pub start_yaw_rad: f64,
    /// Start hovering armed in GUIDED at the start point instead of landed and disarmed.
    pub airborne: bool,
    /// Goal, world ENU (m).
    pub goal_world: Vector3<f64>,
    /// Ground height, world ENU z (m).
    pub ground_z_m: f64,
    /// Landmarks, in file order.
    pub landmarks: Vec<Landmark>,
    /// What each landmark looks like to the rendering camera, in the order of `landmarks`.
    pub looks: Vec<LandmarkLook>,
    /// Camera.
    pub camera: CameraParams,
    /// The rendering camera's image (`[camera]`'s pixel keys).
    pub image: ImageParams,
    /// The matcher's parameters (`[matcher]`), read by the SIFT front end.
    pub matcher: toml::Table,
    /// Navigation drift.
    pub drift: DriftParams,
    /// Whether the vehicle knows its global origin at boot (`[origin] at_boot`, default true).
    /// A GPS-denied ArduCopter does not: no GLOBAL_POSITION_INT and no AUTO until a
    /// SET_GPS_GLOBAL_ORIGIN.
    pub origin_at_boot: bool,
    /// Virtual time of an odometry reset (`[odometry] reset_at_s`): the reported estimate jumps
    /// and ODOMETRY's `reset_counter` increments, as after a VIO relocalisation.
    pub odometry_reset_at_s: Option<f64>,
    /// A tracking dropout (`[odometry] dropout_s = [start, end]`) during which ODOMETRY's
    /// `quality` falls.
    pub odometry_dropout_s: Option<(f64, f64)>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct WorldFile {
    name: Option<String>,
    seed: Option<u64>,
    origin: OriginFile,
    start: StartFile,
    goal: GoalFile,
    ground_z_m: Option<f64>,
    #[serde(default)]
    landmarks: Vec<LandmarkFile>,
    camera: Option<CameraFile>,
    matcher: Option<toml::Table>,
    drift: Option<DriftFile>,
    odometry: Option<OdometryFile>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct OdometryFile {
    reset_at_s: Option<f64>,
    dropout_s: Option<[f64; 2]>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct OriginFile {
    lat_deg: f64,
    lon_deg: f64,
    alt_m: f64,
    at_boot: Option<bool>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct StartFile {
    p_enu_m: [f64; 3],
    yaw_deg: Option<f64>,
    airborne: Option<bool>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct GoalFile {
    p_enu_m: [f64; 3],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct LandmarkFile {
    id: u32,
    p_enu_m: [f64; 3],
    normal_enu: Option<[f64; 3]>,
    visible_half_angle_deg: Option<f64>,
    size_m: Option<[f64; 3]>,
    yaw_deg: Option<f64>,
    texture: Option<String>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct CameraFile {
    hfov_deg: Option<f64>,
    vfov_deg: Option<f64>,
    tilt_deg: Option<f64>,
    range_m: Option<f64>,
    rate_hz: Option<f64>,
    range_sigma_m: Option<f64>,
    azimuth_sigma_deg: Option<f64>,
    elevation_sigma_deg: Option<f64>,
    reid: Option<String>,
    r_imp_deg: Option<f64>,
    soft_width_deg: Option<f64>,
    front_end: Option<String>,
    width_px: Option<u32>,
    height_px: Option<u32>,
    fx_px: Option<f64>,
    fy_px: Option<f64>,
    cx_px: Option<f64>,
    cy_px: Option<f64>,
    noise_sigma_dn: Option<f64>,
    texture_px: Option<u32>,
    min_visible_px: Option<u32>,
    box_size_m: Option<[f64; 3]>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct DriftFile {
    pos_sigma_m_per_sqrt_m: Option<f64>,
    z_sigma_m_per_sqrt_m: Option<f64>,
    yaw_sigma_deg_per_sqrt_m: Option<f64>,
}

impl Default for CameraParams {
    /// docs/design.md §5: forward camera ±45° horizontally, 60 m range, 0.5 m and 1° noise,
    /// r_IMP 35°.
    fn default() -> Self {
        CameraParams {
            hfov_rad: 90f64.to_radians(),
            vfov_rad: 90f64.to_radians(),
            tilt_rad: 0.0,
            range_m: 60.0,
            rate_hz: 10.0,
            range_sigma_m: 0.5,
            azimuth_sigma_rad: 1f64.to_radians(),
            elevation_sigma_rad: 1f64.to_radians(),
            reid: ReidModel::Split,
            r_imp_rad: 35f64.to_radians(),
            front_end: FrontEndKind::Model,
        }
    }
}

impl Default for DriftParams {
    /// 0.05 m per metre travelled per axis over 2 m keyframes ≈ 0.07 m/√m; yaw 0.1°/√m.
    fn default() -> Self {
        DriftParams {
            pos_sigma_m_per_sqrt_m: 0.05 * std::f64::consts::SQRT_2,
            z_sigma_m_per_sqrt_m: 0.005,
            yaw_sigma_rad_per_sqrt_m: 0.1f64.to_radians(),
        }
    }
}

fn field(field: &str, value: f64, ok: bool, why: &str) -> Result<(), SitlError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(SitlError::InvalidWorld {
            field: field.to_string(),
            message: format!("{value} {why}"),
        })
    }
}

fn vec3(field_name: &str, v: [f64; 3]) -> Result<Vector3<f64>, SitlError> {
    for (i, x) in v.iter().enumerate() {
        field(&format!("{field_name}[{i}]"), *x, true, "is not finite")?;
    }
    Ok(Vector3::new(v[0], v[1], v[2]))
}

impl World {
    /// Reads and validates a world file.
    pub fn load(path: &Path) -> Result<World, SitlError> {
        let text = std::fs::read_to_string(path).map_err(|source| SitlError::Io {
            path: path.to_path_buf(),
            op: "read",
            source,
        })?;
        let mut world = World::from_toml(&text).map_err(|e| match e {
            SitlError::InvalidWorld { field, message } => SitlError::InvalidWorld {
                field: format!("{}: {field}", path.display()),
                message,
            },
            SitlError::WorldToml { source, .. } => SitlError::WorldToml {
                file: path.display().to_string(),
                source,
            },
            other => other,
        })?;
        // A texture named in the file is relative to the file, as a user writing it expects.
        let dir = path.parent().unwrap_or(Path::new("."));
        for look in &mut world.looks {
            if let Some(t) = &look.texture
                && t.is_relative()
            {
                look.texture = Some(dir.join(t));
            }
        }
        Ok(world)
    }

    /// Parses and validates a world from TOML text.
    pub fn from_toml(text: &str) -> Result<World, SitlError> {
        let file: WorldFile = toml::from_str(text).map_err(|source| SitlError::WorldToml {
            file: "(text)".into(),
            source: Box::new(source),
        })?;
        let o = &file.origin;
        field(
            "origin.lat_deg",
            o.lat_deg,
            o.lat_deg.abs() <= 89.0,
            "must lie in [-89, 89]",
        )?;
        field(
            "origin.lon_deg",
            o.lon_deg,
            o.lon_deg.abs() <= 180.0,
            "must lie in [-180, 180]",
        )?;
        field(
            "origin.alt_m",
            o.alt_m,
            o.alt_m.abs() < 1.0e5,
            "must be a plausible altitude",
        )?;
        let c = file.camera.unwrap_or_default();
        let d0 = CameraParams::default();
        let deg = |v: Option<f64>, d: f64| v.map(f64::to_radians).unwrap_or(d);
        let reid_width = deg(c.soft_width_deg, 5f64.to_radians());
        let reid = match c.reid.as_deref().unwrap_or("split") {
            "split" => ReidModel::Split,
            "cone" => ReidModel::Cone,
            "soft" => ReidModel::Soft {
                width_rad: reid_width,
            },
            other => {
                return Err(SitlError::InvalidWorld {
                    field: "camera.reid".into(),
                    message: format!("{other:?} is not one of \"split\", \"cone\", \"soft\""),
                });
            }
        };
        let camera = CameraParams {
            hfov_rad: deg(c.hfov_deg, d0.hfov_rad),
            vfov_rad: deg(c.vfov_deg, d0.vfov_rad),
            tilt_rad: deg(c.tilt_deg, d0.tilt_rad),
            range_m: c.range_m.unwrap_or(d0.range_m),
            rate_hz: c.rate_hz.unwrap_or(d0.rate_hz),
            range_sigma_m: c.range_sigma_m.unwrap_or(d0.range_sigma_m),
            azimuth_sigma_rad: deg(c.azimuth_sigma_deg, d0.azimuth_sigma_rad),
            elevation_sigma_rad: deg(c.elevation_sigma_deg, d0.elevation_sigma_rad),
            reid,
            r_imp_rad: deg(c.r_imp_deg, d0.r_imp_rad),
            front_end: c.front_end.as_deref().unwrap_or("model").parse()?,
        };
        let mut image = ImageParams::for_camera(&camera);
        {
            let k = &mut image.intrinsics;
            let (w, h) = (
                c.width_px.unwrap_or(k.width_px),
                c.height_px.unwrap_or(k.height_px),
            );
            *k = sightline_render::Intrinsics::from_fov(camera.hfov_rad, w, h);
            k.fx_px = c.fx_px.unwrap_or(k.fx_px);
            k.fy_px = c.fy_px.unwrap_or(k.fy_px);
            k.cx_px = c.cx_px.unwrap_or(k.cx_px);
            k.cy_px = c.cy_px.unwrap_or(k.cy_px);
        }
        image.sensor.noise_sigma_dn = c.noise_sigma_dn.unwrap_or(image.sensor.noise_sigma_dn);
        image.texture_px = c.texture_px.unwrap_or(image.texture_px);
        image.min_visible_px = c.min_visible_px.unwrap_or(image.min_visible_px);
        let box_size_m = c.box_size_m.unwrap_or(DEFAULT_BOX_M);
        let mut looks = Vec::with_capacity(file.landmarks.len());
        let dr = file.drift.unwrap_or_default();
        let dd = DriftParams::default();
        let drift = DriftParams {
            pos_sigma_m_per_sqrt_m: dr
                .pos_sigma_m_per_sqrt_m
                .unwrap_or(dd.pos_sigma_m_per_sqrt_m),
            z_sigma_m_per_sqrt_m: dr.z_sigma_m_per_sqrt_m.unwrap_or(dd.z_sigma_m_per_sqrt_m),
            yaw_sigma_rad_per_sqrt_m: deg(dr.yaw_sigma_deg_per_sqrt_m, dd.yaw_sigma_rad_per_sqrt_m),
        };
        let mut landmarks = Vec::with_capacity(file.landmarks.len());
        for (i, l) in file.landmarks.iter().enumerate() {
            let name = format!("landmarks[{i}]");
            let p_world = vec3(&format!("{name}.p_enu_m"), l.p_enu_m)?;
            let facet = match l.normal_enu {
                None => None,
                Some(n) => {
                    let n = vec3(&format!("{name}.normal_enu"), n)?;
                    let norm = n.norm();
                    field(
                        &format!("{name}.normal_enu"),
                        norm,
                        norm > 1e-9,
                        "has zero length",
                    )?;
                    let half = l.visible_half_angle_deg.unwrap_or(90.0);
                    field(
                        &format!("{name}.visible_half_angle_deg"),
                        half,
                        half > 0.0 && half <= 180.0,
                        "must lie in (0, 180]",
                    )?;
                    Some(Facet {
                        normal_world: n / norm,
                        half_angle_rad: half.to_radians(),
                    })
                }
            };
            if landmarks.iter().any(|o: &Landmark| o.id == l.id) {
                return Err(SitlError::InvalidWorld {
                    field: format!("{name}.id"),
                    message: format!("{} is used twice", l.id),
                });
            }
            landmarks.push(Landmark {
                id: l.id,
                p_world,
                facet,
            });
            looks.push(LandmarkLook {
                size_m: l.size_m.unwrap_or(box_size_m),
                yaw_rad: l.yaw_deg.unwrap_or(0.0).to_radians(),
                texture: l.texture.as_ref().map(Into::into),
            });
        }
        let world = World {
            name: file.name.unwrap_or_else(|| "unnamed".into()),
            seed: file.seed.unwrap_or(1),
            origin: GeoOrigin {
                lat_deg: o.lat_deg,
                lon_deg: o.lon_deg,
                alt_m: o.alt_m,
            },
            start_world: vec3("start.p_enu_m", file.start.p_enu_m)?,
            start_yaw_rad: file.start.yaw_deg.unwrap_or(0.0).to_radians(),
            airborne: file.start.airborne.unwrap_or(false),
            goal_world: vec3("goal.p_enu_m", file.goal.p_enu_m)?,
            ground_z_m: file.ground_z_m.unwrap_or(0.0),
            landmarks,
            looks,
            camera,
            image,
            matcher: file.matcher.unwrap_or_default(),
            drift,
            origin_at_boot: o.at_boot.unwrap_or(true),
            odometry_reset_at_s: file.odometry.as_ref().and_then(|f| f.reset_at_s),
            odometry_dropout_s: file
                .odometry
                .as_ref()
                .and_then(|f| f.dropout_s)
                .map(|[a, b]| (a, b)),
        };
        world.validate()?;
        Ok(world)
    }

    /// Checks the ranges of every number (also for worlds built in code).
    pub fn validate(&self) -> Result<(), SitlError> {
        if let Some(t) = self.odometry_reset_at_s {
            field("odometry.reset_at_s", t, t >= 0.0, "must be non-negative")?;
        }
        if let Some((a, b)) = self.odometry_dropout_s {
            field("odometry.dropout_s[0]", a, a >= 0.0, "must be non-negative")?;
            field(
                "odometry.dropout_s[1]",
                b,
                b > a,
                "must follow dropout_s[0]",
            )?;
        }
        let c = &self.camera;
        let pi = std::f64::consts::PI;
        field(
            "camera.hfov_deg",
            c.hfov_rad.to_degrees(),
            c.hfov_rad > 0.0 && c.hfov_rad <= 2.0 * pi,
            "must lie in (0, 360]",
        )?;
        field(
            "camera.vfov_deg",
            c.vfov_rad.to_degrees(),
            c.vfov_rad > 0.0 && c.vfov_rad <= pi,
            "must lie in (0, 180]",
        )?;
        field(
            "camera.tilt_deg",
            c.tilt_rad.to_degrees(),
            c.tilt_rad.abs() <= pi / 2.0,
            "must lie in [-90, 90]",
        )?;
        field(
            "camera.range_m",
            c.range_m,
            c.range_m > 0.0,
            "must be positive",
        )?;
        field(
            "camera.rate_hz",
            c.rate_hz,
            c.rate_hz > 0.0 && c.rate_hz <= 1000.0,
            "must lie in (0, 1000]",
        )?;
        field(
            "camera.range_sigma_m",
            c.range_sigma_m,
            c.range_sigma_m >= 0.0,
            "must be non-negative",
        )?;
        field(
            "camera.azimuth_sigma_deg",
            c.azimuth_sigma_rad,
            c.azimuth_sigma_rad >= 0.0,
            "must be non-negative",
        )?;
        field(
            "camera.elevation_sigma_deg",
            c.elevation_sigma_rad,
            c.elevation_sigma_rad >= 0.0,
            "must be non-negative",
        )?;
        field(
            "camera.r_imp_deg",
            c.r_imp_rad.to_degrees(),
            c.r_imp_rad > 0.0 && c.r_imp_rad <= pi,
            "must lie in (0, 180]",
        )?;
        if let ReidModel::Soft { width_rad } = c.reid {
            field(
                "camera.soft_width_deg",
                width_rad.to_degrees(),
                width_rad > 0.0,
                "must be positive",
            )?;
        }
        let d = &self.drift;
        field(
            "drift.pos_sigma_m_per_sqrt_m",
            d.pos_sigma_m_per_sqrt_m,
            d.pos_sigma_m_per_sqrt_m >= 0.0,
            "must be non-negative",
        )?;
        field(
            "drift.z_sigma_m_per_sqrt_m",
            d.z_sigma_m_per_sqrt_m,
            d.z_sigma_m_per_sqrt_m >= 0.0,
            "must be non-negative",
        )?;
        field(
            "drift.yaw_sigma_deg_per_sqrt_m",
            d.yaw_sigma_rad_per_sqrt_m,
            d.yaw_sigma_rad_per_sqrt_m >= 0.0,
            "must be non-negative",
        )?;
        for (i, look) in self.looks.iter().enumerate() {
            for (k, v) in look.size_m.iter().enumerate() {
                field(
                    &format!("landmarks[{i}].size_m[{k}]"),
                    *v,
                    *v > 0.0,
                    "must be positive (metres)",
                )?;
            }
            field(
                &format!("landmarks[{i}].yaw_deg"),
                look.yaw_rad,
                true,
                "is not finite",
            )?;
        }
        if self.looks.len() != self.landmarks.len() {
            return Err(SitlError::InvalidWorld {
                field: "landmarks".into(),
                message: format!(
                    "{} looks for {} landmarks",
                    self.looks.len(),
                    self.landmarks.len()
                ),
            });
        }
        let k = &self.image.intrinsics;
        field(
            "camera.width_px",
            f64::from(k.width_px),
            k.width_px >= 16 && k.width_px <= 8192,
            "must lie in [16, 8192]",
        )?;
        field(
            "camera.height_px",
            f64::from(k.height_px),
            k.height_px >= 16 && k.height_px <= 8192,
            "must lie in [16, 8192]",
        )?;
        field("camera.fx_px", k.fx_px, k.fx_px > 0.0, "must be positive")?;
        field("camera.fy_px", k.fy_px, k.fy_px > 0.0, "must be positive")?;
        field(
            "camera.cx_px",
            k.cx_px,
            k.cx_px > 0.0 && k.cx_px < f64::from(k.width_px),
            "puts the principal point outside the image (0, width_px)",
        )?;
        field(
            "camera.cy_px",
            k.cy_px,
            k.cy_px > 0.0 && k.cy_px < f64::from(k.height_px),
            "puts the principal point outside the image (0, height_px)",
        )?;
        field(
            "camera.noise_sigma_dn",
            self.image.sensor.noise_sigma_dn,
            self.image.sensor.noise_sigma_dn >= 0.0,
            "must be non-negative",
        )?;
        field(
            "camera.texture_px",
            f64::from(self.image.texture_px),
            (16..=4096).contains(&self.image.texture_px),
            "must lie in [16, 4096]",
        )?;
        field("ground_z_m", self.ground_z_m, true, "is not finite")?;
        field("start.yaw_deg", self.start_yaw_rad, true, "is not finite")?;
        let above = self.start_world.z - self.ground_z_m;
        field(
            "start.p_enu_m[2]",
            self.start_world.z,
            above >= 0.0,
            "lies below the ground",
        )?;
        Ok(())
    }

    /// Where the vehicle rests before take-off (and its home): below the start point.
    pub fn home_world(&self) -> Vector3<f64> {
        Vector3::new(self.start_world.x, self.start_world.y, self.ground_z_m)
    }

    /// A seeded random world: `n_landmarks` on the ground in a 200 m × 120 m field, start west of
    /// it at 10 m, goal east of it; same seed, same world.
    pub fn random(seed: u64, n_landmarks: usize) -> World {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let landmarks = (0..n_landmarks)
            .map(|i| Landmark {
                id: i as u32 + 1,
                p_world: Vector3::new(
                    rng.random_range(0.0..200.0),
                    rng.random_range(-60.0..60.0),
                    0.0,
                ),
                facet: None,
            })
            .collect();
        World {
            name: format!("random-{seed}-{n_landmarks}"),
            seed,
            origin: GeoOrigin {
                lat_deg: 32.7767,
                lon_deg: 35.0231,
                alt_m: 200.0,
            },
            start_world: Vector3::new(-40.0, rng.random_range(-40.0..40.0), 10.0),
            start_yaw_rad: 0.0,
            airborne: false,
            goal_world: Vector3::new(240.0, rng.random_range(-40.0..40.0), 10.0),
            ground_z_m: 0.0,
            looks: vec![
                LandmarkLook {
                    size_m: DEFAULT_BOX_M,
                    yaw_rad: 0.0,
                    texture: None,
                };
                n_landmarks
            ],
            landmarks,
            camera: CameraParams::default(),
            image: ImageParams::for_camera(&CameraParams::default()),
            matcher: toml::Table::new(),
            drift: DriftParams::default(),
            origin_at_boot: true,
            odometry_reset_at_s: None,
            odometry_dropout_s: None,
        }
    }

    /// Parses a world specification: a TOML path, or `random:SEED:N` for a generated world.
    pub fn from_spec(spec: &str) -> Result<World, SitlError> {
        if let Some(rest) = spec.strip_prefix("random:") {
            let bad = || SitlError::InvalidWorld {
                field: "--world".into(),
                message: format!("{spec:?} is not random:SEED:N (e.g. random:7:12)"),
            };
            let number = |part: &'static str, value: Option<&str>| {
                let value = value.ok_or_else(bad)?;
                value.parse::<u64>().map_err(|source| SitlError::WorldSpec {
                    spec: spec.to_string(),
                    part,
                    value: value.to_string(),
                    source,
                })
            };
            let mut parts = rest.split(':');
            let seed = number("SEED", parts.next())?;
            let n = usize::try_from(number("N", parts.next())?).map_err(|_| bad())?;
            if parts.next().is_some() || n > 10_000 {
                return Err(bad());
            }
            return Ok(World::random(seed, n));
        }
        World::load(Path::new(spec))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
        [origin]
        lat_deg = 32.0
        lon_deg = 35.0
        alt_m = 100.0
        [start]
        p_enu_m = [0.0, -20.0, 10.0]
        [goal]
        p_enu_m = [50.0, 40.0, 10.0]
        [[landmarks]]
        id = 1
        p_enu_m = [50.0, 0.0, 0.0]
    "#;

    #[test]
    fn minimal_world_takes_design_defaults() {
        let w = World::from_toml(MINIMAL).unwrap();
        assert_eq!(w.landmarks.len(), 1);
        assert_eq!(w.camera.range_m, 60.0);
        assert!((w.camera.r_imp_rad.to_degrees() - 35.0).abs() < 1e-12);
        assert_eq!(w.home_world(), Vector3::new(0.0, -20.0, 0.0));
    }

    #[test]
    fn bad_values_name_the_field() {
        let text = MINIMAL.replace("[goal]", "[camera]\nrange_m = -3.0\n[goal]");
        let err = World::from_toml(&text).unwrap_err().to_string();
        assert!(
            err.contains("camera.range_m") && err.contains("-3"),
            "{err}"
        );
        let text = MINIMAL.replace("id = 1", "id = 1\nnormal_enu = [0.0, 0.0, 0.0]");
        let err = World::from_toml(&text).unwrap_err().to_string();
        assert!(err.contains("landmarks[0].normal_enu"), "{err}");
        let text = MINIMAL.replace("[goal]", "[camera]\nreid = \"magic\"\n[goal]");
        let err = World::from_toml(&text).unwrap_err().to_string();
        assert!(err.contains("camera.reid"), "{err}");
        // Schema errors keep the TOML error as their source, which names line and key.
        let err = World::from_toml("[origin]\nlat_deg = 1").unwrap_err();
        assert!(std::error::Error::source(&err).is_some());
        let err = err.to_string();
        assert!(err.contains("line 1") && err.contains("lon_deg"), "{err}");
        // A key we do not know, and a value of the wrong type, each named.
        let text = MINIMAL.replace("[goal]", "[camera]\nrange_metres = 30.0\n[goal]");
        let err = World::from_toml(&text).unwrap_err().to_string();
        assert!(err.contains("range_metres"), "{err}");
        let text = MINIMAL.replace("lat_deg = 32.0", "lat_deg = \"north\"");
        let err = World::from_toml(&text).unwrap_err().to_string();
        assert!(err.contains("lat_deg") || err.contains("north"), "{err}");
    }

    #[test]
    fn the_rendering_cameras_bad_values_name_the_key_and_value() {
        let text = MINIMAL.replace("id = 1", "id = 1\nsize_m = [6.0, 0.0, 8.0]");
        let err = World::from_toml(&text).unwrap_err().to_string();
        assert!(
            err.contains("landmarks[0].size_m[1]") && err.contains('0'),
            "{err}"
        );
        let text = MINIMAL.replace("id = 1", "id = 1\nsize_m = [6.0, -2.0, 8.0]");
        let err = World::from_toml(&text).unwrap_err().to_string();
        assert!(
            err.contains("landmarks[0].size_m[1]") && err.contains("-2"),
            "{err}"
        );
        let text = MINIMAL.replace("[goal]", "[camera]\ncx_px = 700.0\n[goal]");
        let err = World::from_toml(&text).unwrap_err().to_string();
        assert!(err.contains("camera.cx_px") && err.contains("700"), "{err}");
        let text = MINIMAL.replace("[goal]", "[camera]\nfront_end = \"eyes\"\n[goal]");
        let err = World::from_toml(&text).unwrap_err().to_string();
        assert!(
            err.contains("camera.front_end") && err.contains("eyes"),
            "{err}"
        );
        let w =
            World::from_toml(&MINIMAL.replace("[goal]", "[camera]\nfront_end = \"sift\"\n[goal]"))
                .unwrap();
        assert_eq!(w.camera.front_end, FrontEndKind::Sift);
    }

    #[test]
    fn a_texture_named_in_a_world_file_is_relative_to_the_file() {
        let dir = std::env::temp_dir().join(format!("sightline-world-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("w.toml");
        std::fs::write(
            &path,
            MINIMAL.replace("id = 1", "id = 1\ntexture = \"face.png\""),
        )
        .unwrap();
        let w = World::load(&path).unwrap();
        assert_eq!(
            w.looks[0].texture.as_deref(),
            Some(dir.join("face.png").as_path())
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn file_and_spec_errors_keep_their_source_and_name_where() {
        let missing = Path::new("/nonexistent/world.toml");
        let err = World::load(missing).unwrap_err();
        assert!(matches!(&err, SitlError::Io { op: "read", .. }), "{err:?}");
        assert!(std::error::Error::source(&err).is_some());
        assert!(err.to_string().contains("/nonexistent/world.toml"), "{err}");
        let err = World::from_spec("random:x:3").unwrap_err();
        assert!(std::error::Error::source(&err).is_some());
        let msg = err.to_string();
        assert!(msg.contains("SEED") && msg.contains("\"x\""), "{msg}");
        assert!(World::from_spec("random:1").is_err());
    }

    #[test]
    fn random_worlds_are_seeded() {
        assert_eq!(World::random(3, 10), World::random(3, 10));
        assert_ne!(World::random(3, 10), World::random(4, 10));
        let w = World::from_spec("random:3:10").unwrap();
        assert_eq!(w.landmarks.len(), 10);
        assert!(World::from_spec("random:x").is_err());
    }

    #[test]
    fn thesis_worlds_load() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../sitl/worlds");
        let one = World::load(&root.join("one-landmark.toml")).unwrap();
        assert_eq!(one.landmarks.len(), 1);
        assert_eq!(one.landmarks[0].p_world, Vector3::new(50.0, 0.0, 0.0));
        assert_eq!(one.start_world, Vector3::new(0.0, -20.0, 10.0));
        let multi = World::load(&root.join("multi-landmark.toml")).unwrap();
        let xs: Vec<f64> = multi.landmarks.iter().map(|l| l.p_world.x).collect();
        assert_eq!(xs, vec![20.0, 40.0, 60.0, 80.0]);
        assert_eq!(multi.start_world.x, -40.0);
    }
}
