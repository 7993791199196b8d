//! `config_files`: every TOML file we load — world, planner, scenario, candidate library (the
//! daemon's reader and the generator's library format), candidate generator parameters, daemon
//! configuration — and the QGC WPL mission files the daemon loads beside them.
//!
//! Input: one byte picking the kind (index into [`KINDS`]), then the file's text. Invariants: no
//! panic; what is accepted passes its own validation again; an accepted daemon configuration
//! builds a session and a pipeline; errors that carry the file's name name it, and a mission
//! file's errors name a line that exists.

use std::path::Path;

use sightline::candidates::{GeneratorParams, Library};
use sightline::daemon::DaemonError;
use sightline::daemon::config::DaemonConfig;
use sightline::daemon::pipeline::Pipeline;
use sightline::daemon::qgc_wpl;
use sightline::daemon::session::Session;
use sightline::estimation::smoother::SmootherParams;
use sightline::planning::config::planner_params_from_toml_named;
use sightline::planning::{default_planner_params, parse_candidates_toml};
use sightline::scenario::ScenarioConfig;
use sightline::sitl::world::World;

/// The kinds of file, by the selector byte.
pub const KINDS: &[&str] = &[
    "world",
    "planner",
    "scenario",
    "candidates",
    "library",
    "generator",
    "daemon",
    "mission",
];

const FILE: &str = "fuzz.toml";

fn names_file(e: &dyn std::fmt::Display) {
    let text = e.to_string();
    assert!(
        text.contains(FILE),
        "an error that does not name the file: {text}"
    );
}

/// The target.
pub fn config_files(data: &[u8]) {
    let Some((&kind, rest)) = data.split_first() else {
        return;
    };
    let Ok(text) = std::str::from_utf8(rest) else {
        return;
    };
    match KINDS.get(usize::from(kind) % KINDS.len()).copied() {
        Some("world") => {
            if let Ok(w) = World::from_toml(text) {
                w.validate().expect("an accepted world validates");
            }
        }
        Some("planner") => match planner_params_from_toml_named(FILE, text) {
            Ok(p) => p.validate().expect("accepted planner parameters validate"),
            Err(e) => names_file(&e),
        },
        Some("scenario") => {
            if let Ok(s) = ScenarioConfig::from_toml(text) {
                s.validate().expect("an accepted scenario validates");
            }
        }
        Some("candidates") => {
            let _ = parse_candidates_toml(text);
        }
        Some("library") => {
            if let Ok(l) = Library::from_toml(text) {
                // What the generator's format holds, the daemon's reader must take back.
                if let Ok(t) = l.to_toml() {
                    parse_candidates_toml(&t).expect("a written library reads back");
                }
            }
        }
        Some("generator") => {
            // As `sightline candidates generate --config` reads it.
            if let Ok(p) = toml::from_str::<GeneratorParams>(text) {
                let _ = p.validate();
            }
        }
        Some("daemon") => match DaemonConfig::from_toml(FILE, text, Path::new("/nonexistent")) {
            Ok(cfg) => {
                cfg.validate(FILE)
                    .expect("an accepted configuration validates");
                let _session = Session::new(cfg.clone(), None);
                let _pipeline = Pipeline::new(
                    &cfg,
                    Vec::new(),
                    default_planner_params(),
                    SmootherParams::default(),
                );
            }
            Err(e) => names_file(&e),
        },
        Some("mission") => match qgc_wpl::parse(FILE, text) {
            Ok(_) => {}
            Err(DaemonError::Mission { line, .. }) => {
                let lines = text.lines().count();
                // An empty file's error (no header) is on line 1.
                assert!(
                    line <= lines.max(1),
                    "a mission error names line {line} of a {lines}-line file"
                );
            }
            Err(e) => names_file(&e),
        },
        _ => unreachable!("the selector is taken modulo the number of kinds"),
    }
}
