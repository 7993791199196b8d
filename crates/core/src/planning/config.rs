//! Loading the planner's configuration (`config/planner.toml`): every key optional, unknown keys
//! refused, values validated; errors name the file, the key and the value.

use std::path::Path;

use super::error::PlanError;
use super::params::PlannerParams;

/// The planner defaults shipped in `config/planner.toml`.
pub const PLANNER_TOML: &str = include_str!("../../../../config/planner.toml");

/// Parses planner parameters from TOML text (every key optional), validated. `source` names the
/// text in errors (a file path, or "config/planner.toml (built in)").
pub fn planner_params_from_toml_named(
    source: &str,
    text: &str,
) -> Result<PlannerParams, PlanError> {
    let p: PlannerParams = toml::from_str(text).map_err(|e| PlanError::Config {
        source_name: source.to_string(),
        message: e.to_string().trim_end().to_string(),
    })?;
    p.validate().map_err(|e| PlanError::Config {
        source_name: source.to_string(),
        message: e.to_string(),
    })?;
    Ok(p)
}

/// Parses planner parameters from TOML text (every key optional), validated.
pub fn planner_params_from_toml(text: &str) -> Result<PlannerParams, PlanError> {
    planner_params_from_toml_named("planner parameters", text)
}

/// Reads and parses a planner file.
pub fn load_planner_params(path: &Path) -> Result<PlannerParams, PlanError> {
    let text = std::fs::read_to_string(path).map_err(|e| PlanError::Config {
        source_name: path.display().to_string(),
        message: format!("cannot read: {e}"),
    })?;
    planner_params_from_toml_named(&path.display().to_string(), &text)
}

/// The planner defaults of `config/planner.toml` as built into the binary. The shipped file is
/// parsed by a test, so this cannot fail on a released build.
pub fn default_planner_params() -> PlannerParams {
    planner_params_from_toml_named("config/planner.toml (built in)", PLANNER_TOML)
        .expect("the shipped config/planner.toml parses (tested)")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_file_parses() {
        let p = planner_params_from_toml(PLANNER_TOML).unwrap();
        assert_eq!(p, default_planner_params());
    }

    #[test]
    fn errors_name_the_file_key_and_value() {
        let bad = PLANNER_TOML.replace("r_imp_deg = 35.0", "r_imp_deg = \"wide\"");
        let e = planner_params_from_toml_named("my.toml", &bad)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("my.toml") && e.contains("r_imp_deg") && e.contains("wide"),
            "{e}"
        );
        let bad = PLANNER_TOML.replace("step_length_m = 2.0", "step_length_m = -2.0");
        let e = planner_params_from_toml_named("my.toml", &bad)
            .unwrap_err()
            .to_string();
        assert!(e.contains("step_length_m") && e.contains("-2"), "{e}");
        let bad = format!("{PLANNER_TOML}\nstep_lenght_m = 2.0\n");
        let e = planner_params_from_toml_named("my.toml", &bad)
            .unwrap_err()
            .to_string();
        assert!(e.contains("step_lenght_m"), "{e}");
    }

    #[test]
    fn missing_file_is_an_error_naming_it() {
        let e = load_planner_params(Path::new("/nonexistent/planner.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/planner.toml"), "{e}");
    }
}
