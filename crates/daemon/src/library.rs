//! The candidate library (`config/candidates/*.toml`, map frame) and the planner's parameters as
//! the daemon runs them: the planner file, with the daemon's camera, noise and keyframe spacing,
//! so that prediction assumes the sensor and odometry the smoother does.

use std::path::Path;

use super::DaemonError;
use super::config::DaemonConfig;
use sightline_core::perception::IdentificationMode;
use sightline_core::planning::{
    Candidate, PlannerParams, load_planner_params, parse_candidates_toml,
};

/// Reads a candidate library: one TOML file, or every `*.toml` of a folder in name order.
/// Candidate names must be unique across the files.
pub fn load_library(path: &Path) -> Result<Vec<Candidate>, DaemonError> {
    let files = if path.is_dir() {
        let mut f: Vec<_> = std::fs::read_dir(path)
            .map_err(|e| DaemonError::Config {
                file: path.display().to_string(),
                message: format!("cannot read the candidate folder: {e}"),
            })?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .collect();
        f.sort();
        f
    } else {
        vec![path.to_path_buf()]
    };
    let mut out: Vec<Candidate> = Vec::new();
    for f in &files {
        let name = f.display().to_string();
        let text = std::fs::read_to_string(f).map_err(|e| DaemonError::Config {
            file: name.clone(),
            message: format!("cannot read: {e}"),
        })?;
        let cands = parse_candidates_toml(&text).map_err(|source| DaemonError::Library {
            file: name.clone(),
            source,
        })?;
        for c in cands {
            if out.iter().any(|o| o.name == c.name) {
                return Err(DaemonError::Config {
                    file: name,
                    message: format!("candidate name {:?} is used twice in the library", c.name),
                });
            }
            out.push(c);
        }
    }
    if out.is_empty() {
        return Err(DaemonError::Config {
            file: path.display().to_string(),
            message: "the candidate library is empty".into(),
        });
    }
    Ok(out)
}

/// The planner's parameters for the daemon: `config.planning.planner`'s file with `mode`, and
/// the camera, noise and step length of the daemon's own configuration.
pub fn planner_params(
    config: &DaemonConfig,
    mode: IdentificationMode,
) -> Result<PlannerParams, DaemonError> {
    let mut p = load_planner_params(&config.resolve(&config.planning.planner))?;
    apply_daemon_models(&mut p, config, mode);
    p.validate()?;
    Ok(p)
}

/// Overrides the sensor and motion models of `p` with the daemon's (see [`planner_params`]).
pub fn apply_daemon_models(p: &mut PlannerParams, config: &DaemonConfig, mode: IdentificationMode) {
    p.reid.mode = mode;
    let c = &config.camera;
    p.camera.half_fov_horizontal_deg = c.half_fov_horizontal_deg;
    p.camera.half_fov_vertical_deg = c.half_fov_vertical_deg.min(90.0);
    p.camera.max_range_m = c.max_range_m;
    p.camera.mount.t_body_cam_m = c.t_body_cam_m;
    p.camera.mount.tilt_down_rad = c.tilt_down_deg.to_radians();
    // The smoother's odometry noise is a random walk (sigma ∝ √d); the planner's is linear in
    // the distance (sigma ∝ d): equal at one keyframe spacing.
    let step = config.keyframes.distance_m;
    let n = &config.noise;
    p.step_length_m = step;
    p.odometry.sigma_per_m = n.odometry_sigma_m_per_sqrt_m / step.sqrt();
    p.odometry.yaw_sigma_rad_per_m = n.odometry_sigma_yaw_deg_per_sqrt_m.to_radians() / step.sqrt();
    p.observation.range_m = n.range_sigma_m;
    p.observation.azimuth_deg = n.azimuth_sigma_deg;
    p.observation.elevation_deg = n.elevation_sigma_deg;
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn root() -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
    }

    #[test]
    fn shipped_libraries_hold_t1_and_t2() {
        for w in ["one-landmark", "multi-landmark"] {
            let lib = load_library(&root().join(format!("config/candidates/{w}.toml"))).unwrap();
            let names: Vec<_> = lib.iter().map(|c| c.name.as_str()).collect();
            assert_eq!(names, ["T1", "T2"]);
        }
    }

    #[test]
    fn a_folder_with_duplicate_names_is_refused() {
        let e = load_library(&root().join("config/candidates"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("\"T1\" is used twice"), "{e}");
    }

    #[test]
    fn broken_libraries_name_the_file() {
        let dir = std::env::temp_dir().join(format!("sightline-lib-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("bad.toml");
        std::fs::write(
            &f,
            "[[candidate]]\nname = \"A\"\nwaypoints = [[1.0, 2.0]]\n",
        )
        .unwrap();
        let e = load_library(&f).unwrap_err().to_string();
        assert!(e.contains("bad.toml"), "{e}");
        let e = load_library(&dir.join("missing.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing.toml"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn planner_params_take_the_daemons_models() {
        let cfg = DaemonConfig::load(&root().join("config/sightline.toml")).unwrap();
        let p = planner_params(&cfg, IdentificationMode::Ideal).unwrap();
        assert_eq!(p.reid.mode, IdentificationMode::Ideal);
        assert_eq!(p.step_length_m, 2.0);
        assert!((p.odometry.sigma_per_m * 2.0 - 0.0707 * 2f64.sqrt()).abs() < 1e-12);
    }
}
