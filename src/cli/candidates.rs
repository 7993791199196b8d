//! `sightline candidates generate|show`: offline candidate generation and a look at a library.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context as _, bail};
use nalgebra::Vector3;
use sightline::candidates::{
    Family, GeneratorParams, GeneratorRecord, Library, PlanningMap, Request, SensorModel, generate,
};
use sightline::planning::parse_candidates_toml;
use sightline::scenario::ScenarioConfig;
use sightline::scenario::svg::{Line, Markers, Plot, Shape};

/// `sightline candidates ...`
#[derive(clap::Subcommand, Debug)]
pub enum CandidatesCommand {
    /// Generate a library from a planning point to a goal (TOML the daemon's library reads).
    Generate(GenerateArgs),
    /// Print a library's candidates and draw them.
    Show(ShowArgs),
}

/// Arguments of `generate`.
#[derive(clap::Args, Debug)]
pub struct GenerateArgs {
    /// The world: a scenario (`one-landmark`, `multi-landmark`, a scenario file) or a SITL world
    /// file; gives the sensor the revisits are shaped for and default endpoints.
    #[arg(long, value_name = "FILE")]
    pub world: Option<String>,
    /// Planning point `X,Y,Z`, map frame metres (default: the map's planning pose, else the
    /// world's planning point or start).
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_point)]
    pub from: Option<Vector3<f64>>,
    /// Goal `X,Y,Z`, map frame metres (default: the world's goal).
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_point)]
    pub to: Option<Vector3<f64>>,
    /// Heading at the planning point, ENU degrees (default: the map's planning pose, if any).
    #[arg(long, value_name = "DEG", allow_negative_numbers = true)]
    pub heading_deg: Option<f64>,
    /// The map at the planning point (JSON; `sightline scenario ... --map-out` writes it).
    #[arg(long, value_name = "MAP.json")]
    pub map: Option<PathBuf>,
    /// How many candidates.
    #[arg(long, default_value_t = 12)]
    pub count: usize,
    /// Seed of the sampled family.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Families, in filling order.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "direct,revisit,detour,sampled"
    )]
    pub families: Vec<Family>,
    /// Generator settings and vehicle limits (TOML, every key optional; see
    /// `candidates::GeneratorParams`), applied before the flags above.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Where to write the library.
    #[arg(long, value_name = "FILE.toml")]
    pub out: PathBuf,
}

/// Arguments of `show`.
#[derive(clap::Args, Debug)]
pub struct ShowArgs {
    /// The library (TOML).
    pub file: PathBuf,
    /// A world to draw the true landmarks of (as for `generate`).
    #[arg(long, value_name = "FILE")]
    pub world: Option<String>,
    /// A map to draw the estimated landmarks and their preserved LOS of.
    #[arg(long, value_name = "MAP.json")]
    pub map: Option<PathBuf>,
    /// Write the figure (SVG) here.
    #[arg(long, value_name = "out.svg")]
    pub figure: Option<PathBuf>,
}

fn parse_point(s: &str) -> Result<Vector3<f64>, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("{s:?}: {e}; expected X,Y,Z in metres"))?;
    match v.as_slice() {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok(Vector3::new(*x, *y, *z)),
        _ => Err(format!("{s:?}: expected three finite numbers X,Y,Z")),
    }
}

/// What a world file tells the generator and the figure.
struct WorldInfo {
    landmarks: Vec<[f64; 3]>,
    sensor: SensorModel,
    from: Vector3<f64>,
    to: Vector3<f64>,
}

fn load_world(name: &str) -> anyhow::Result<WorldInfo> {
    let scenario = |cfg: ScenarioConfig| WorldInfo {
        landmarks: cfg.landmarks.iter().map(|l| l.p_world).collect(),
        sensor: SensorModel {
            range_m: cfg.camera.range_max_m,
            half_fov_vertical_deg: cfg.camera.fov_vertical_half_deg.min(90.0),
            r_imp_deg: cfg.identification.r_imp_deg,
        },
        from: cfg.planning_point(),
        to: cfg.goal_world(),
    };
    if let Some(cfg) = ScenarioConfig::builtin(name) {
        return Ok(scenario(cfg));
    }
    let text = std::fs::read_to_string(name).with_context(|| {
        format!("--world {name:?} is neither a built-in scenario nor a readable file")
    })?;
    if let Ok(cfg) = ScenarioConfig::from_toml(&text) {
        return Ok(scenario(cfg));
    }
    let w = sightline::sitl::world::World::from_toml(&text)
        .with_context(|| format!("--world {name}: neither a scenario nor a SITL world file"))?;
    Ok(WorldInfo {
        landmarks: w
            .landmarks
            .iter()
            .map(|l| [l.p_world.x, l.p_world.y, l.p_world.z])
            .collect(),
        sensor: SensorModel {
            range_m: w.camera.range_m,
            half_fov_vertical_deg: (0.5 * w.camera.vfov_rad.to_degrees()).min(90.0),
            r_imp_deg: w.camera.r_imp_rad.to_degrees(),
        },
        from: w.start_world,
        to: w.goal_world,
    })
}

fn load_map(path: &Path) -> anyhow::Result<PlanningMap> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    PlanningMap::from_json(&text).with_context(|| format!("loading the map {}", path.display()))
}

fn generate_cmd(args: GenerateArgs) -> anyhow::Result<ExitCode> {
    let world = args.world.as_deref().map(load_world).transpose()?;
    let map = args.map.as_deref().map(load_map).transpose()?;
    let mut params: GeneratorParams = match &args.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            toml::from_str(&text).with_context(|| format!("loading {}", p.display()))?
        }
        None => GeneratorParams::default(),
    };
    if let Some(w) = &world {
        params.sensor = w.sensor;
    }
    params.count = args.count;
    params.seed = args.seed;
    params.families = args.families.clone();
    let pose = map.as_ref().and_then(|m| m.planning_pose);
    let from = args
        .from
        .or(pose.map(|p| Vector3::from(p.p_map)))
        .or(world.as_ref().map(|w| w.from));
    let Some(from) = from else {
        bail!("no planning point: give --from X,Y,Z, a --map with a planning pose, or a --world");
    };
    let Some(to) = args.to.or(world.as_ref().map(|w| w.to)) else {
        bail!("no goal: give --to X,Y,Z or a --world");
    };
    let start_yaw_rad = args
        .heading_deg
        .map(f64::to_radians)
        .or(pose.map(|p| p.yaw_rad));
    let empty = PlanningMap::default();
    let req = Request {
        from,
        to,
        start_yaw_rad,
        map: map.as_ref().unwrap_or(&empty),
    };
    let generated = generate(&req, &params)?;
    let lib = Library {
        generator: GeneratorRecord {
            from: [from.x, from.y, from.z],
            to: [to.x, to.y, to.z],
            start_yaw_deg: start_yaw_rad.map(f64::to_degrees),
            map: args.map.as_ref().map(|p| p.display().to_string()),
            dropped: generated.dropped.clone(),
            settings: params,
        },
        candidate: generated.candidates,
    };
    std::fs::write(&args.out, lib.to_toml()?)
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!(
        "wrote {} candidates to {}",
        lib.candidate.len(),
        args.out.display()
    );
    print_library(&lib.candidate, Some(from));
    if map.is_none() {
        println!("(no --map: no revisits, the generator knows no landmarks)");
    }
    Ok(ExitCode::SUCCESS)
}

fn path_length(from: Option<Vector3<f64>>, w: &[[f64; 3]]) -> f64 {
    let mut prev = from.or(w.first().map(|p| Vector3::from(*p)));
    let mut s = 0.0;
    for p in w {
        let p = Vector3::from(*p);
        if let Some(q) = prev {
            s += (p - q).norm();
        }
        prev = Some(p);
    }
    s
}

fn print_library(cands: &[sightline::planning::Candidate], from: Option<Vector3<f64>>) {
    println!(
        "{:<20} {:<9} {:>9} {:>10}",
        "candidate", "family", "length", "waypoints"
    );
    for c in cands {
        println!(
            "{:<20} {:<9} {:>7.0} m {:>10}",
            c.name,
            c.family.as_deref().unwrap_or("-"),
            path_length(from, &c.waypoints),
            c.waypoints.len()
        );
    }
}

fn family_color(f: Option<&str>) -> &'static str {
    match f {
        Some("direct") => "#D55E00",
        Some("detour") => "#E69F00",
        Some("revisit") => "#0072B2",
        Some("sampled") => "#999999",
        _ => "#CC79A7",
    }
}

fn show_cmd(args: ShowArgs) -> anyhow::Result<ExitCode> {
    let text = std::fs::read_to_string(&args.file)
        .with_context(|| format!("reading {}", args.file.display()))?;
    let cands =
        parse_candidates_toml(&text).with_context(|| format!("loading {}", args.file.display()))?;
    let from = Library::from_toml(&text)
        .ok()
        .map(|l| Vector3::from(l.generator.from));
    print_library(&cands, from);
    let Some(out) = &args.figure else {
        return Ok(ExitCode::SUCCESS);
    };
    let world = args.world.as_deref().map(load_world).transpose()?;
    let map = args.map.as_deref().map(load_map).transpose()?;
    let mut p = Plot::new(
        format!("Candidate library {}", args.file.display()),
        "x (east) [m]",
        "y (north) [m]",
    );
    p.equal_aspect = true;
    p.height = 760.0;
    p.subtitle = Some("colour by family: direct, detour, revisit, sampled".into());
    let mut labelled = std::collections::BTreeSet::new();
    for c in &cands {
        let fam = c.family.as_deref();
        let pts: Vec<(f64, f64)> = from
            .map(|f| (f.x, f.y))
            .into_iter()
            .chain(c.waypoints.iter().map(|w| (w[0], w[1])))
            .collect();
        p.lines.push(Line {
            label: labelled
                .insert(fam.unwrap_or("-").to_string())
                .then(|| fam.unwrap_or("no family").to_string()),
            points: pts,
            color: family_color(fam).into(),
            width: if fam == Some("revisit") { 2.2 } else { 1.4 },
            dash: None,
        });
    }
    if let Some(m) = &map {
        for l in &m.landmarks {
            p.lines.extend(l.seen_from.iter().step_by(4).map(|s| Line {
                label: None,
                points: vec![(s[0], s[1]), (l.p_map[0], l.p_map[1])],
                color: "#B8D8EE".into(),
                width: 0.8,
                dash: None,
            }));
        }
        p.markers.push(Markers {
            label: Some("landmark (map estimate; thin lines: preserved LOS)".into()),
            points: m
                .landmarks
                .iter()
                .map(|l| (l.p_map[0], l.p_map[1]))
                .collect(),
            shape: Shape::Circle,
            color: "#0072B2".into(),
            size: 4.0,
        });
    }
    if let Some(w) = &world {
        p.markers.push(Markers {
            label: Some("landmark (true)".into()),
            points: w.landmarks.iter().map(|l| (l[0], l[1])).collect(),
            shape: Shape::Square,
            color: "#000000".into(),
            size: 5.0,
        });
    }
    if let Some(f) = from {
        p.markers.push(Markers {
            label: Some("planning point".into()),
            points: vec![(f.x, f.y)],
            shape: Shape::Diamond,
            color: "#7B3294".into(),
            size: 6.0,
        });
    }
    std::fs::write(out, p.render()).with_context(|| format!("writing {}", out.display()))?;
    eprintln!("wrote {}", out.display());
    Ok(ExitCode::SUCCESS)
}

/// Runs the subcommand.
pub fn run(cmd: CandidatesCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        CandidatesCommand::Generate(a) => generate_cmd(a),
        CandidatesCommand::Show(a) => show_cmd(a),
    }
}
