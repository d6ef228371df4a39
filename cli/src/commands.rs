//! The subcommands.

use crate::stdout::{out, outln};
use crate::{files, report};
use anyhow::{bail, Context, Result};
use calib::formats::{json, samples_csv};
use calib::lm::Loss;
use calib::pipeline::{self, CalibError, Options, PriorScale};
use calib::samples::approach_from_order;
use clap::{Args, ValueEnum};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::imperfections::{Backlash, Imperfections};
use sim::sampling::{Noise, Rig, Visibility};
use status_line::StatusLine;
use std::fmt::Write;
use std::path::{Path, PathBuf};

/// Estimation settings shared by `calibrate` and `adapt`.
#[derive(Args)]
pub struct FitArgs {
    /// Pin parameters or groups (repeatable): a name such as `joint2.gear` or `camera1.fx`,
    /// a prefix (`joint2`, `camera1`, `tool`, `base`) or a group (`kinematics`, `cameras`,
    /// `intrinsics`, `distortion`, `extrinsics`, `offsets`, `gears`).
    #[arg(long = "pin", value_name = "SPEC")]
    pins: Vec<String>,
    /// Huber threshold for 3D residuals (mm); 0 for plain least squares.
    #[arg(long, default_value_t = 3.0)]
    huber_mm: f64,
    /// Huber threshold for pixel residuals (px); 0 for plain least squares.
    #[arg(long, default_value_t = 2.0)]
    huber_px: f64,
    /// Stop after the 3D refinement (no full-model refinement against pixels).
    #[arg(long)]
    no_full_model: bool,
    /// Let the pixels move the cameras freely (the paper's method). By default the
    /// full-model refinement holds them to the given calibration by a chessboard-grade
    /// prior (or `--camera-report`'s covariance), which keeps the weakly observed depth
    /// scale from drifting, its σ scaled per parameter group to what the pixels show
    /// (loosened where the calibration is worse than stated, tightened down to half where
    /// it is better).
    #[arg(long)]
    no_camera_prior: bool,
    /// Hold the cameras to the prior at its stated σ even where the pixels disagree with it
    /// (by default each group's σ is scaled until prior and pixels agree).
    #[arg(long, conflicts_with = "no_camera_prior")]
    stated_camera_prior: bool,
}

impl FitArgs {
    fn options(&self) -> Options {
        let huber = |c: f64| if c > 0.0 { Loss::Huber(c) } else { Loss::Squared };
        Options {
            pins: self.pins.clone(),
            loss_3d: huber(self.huber_mm),
            loss_2d: huber(self.huber_px),
            full_model: !self.no_full_model,
            camera_prior: (!self.no_camera_prior).then_some(pipeline::CameraPrior::Chessboard),
            prior_scale: if self.stated_camera_prior { PriorScale::Stated } else { PriorScale::Estimated },
            ..Options::default()
        }
    }
}

/// calib's hook showing each stage on `line`, or the silent one without a line.
fn progress(line: &Option<StatusLine>) -> calib::progress::Progress {
    line.as_ref().map(|l| calib::progress::Progress::new(l.setter())).unwrap_or_default()
}

/// Maps a calibration error about a sample index to the file line it came from.
fn explain(e: CalibError, path: &Path, lines: &[usize]) -> anyhow::Error {
    let at = |k: usize| lines.get(k).copied().unwrap_or(0);
    let msg = match &e {
        CalibError::WrongJointCount { sample, .. }
        | CalibError::WrongCameraCount { sample, .. }
        | CalibError::NonFinite { sample, .. } => format!("{}: line {}: {e}", path.display(), at(*sample)),
        CalibError::Cpa(calib::cpa::CpaError::ArcMovesOtherJoint { sample, .. }) => {
            format!("{}: line {}: {e}", path.display(), at(*sample))
        }
        _ => format!("{}: {e}", path.display()),
    };
    anyhow::anyhow!(msg)
}

#[derive(Args)]
pub struct CalibrateArgs {
    /// Samples CSV (home/arcJ rows for CPA, random rows for refinement).
    #[arg(long)]
    samples: PathBuf,
    /// Cameras JSON; needed when the samples carry pixels instead of x,y,z.
    #[arg(long)]
    cameras: Option<PathBuf>,
    /// The report `stereo-calibrate --report` wrote for these cameras: its standard
    /// deviations become the cameras' prior in the full-model refinement (instead of the
    /// chessboard-grade default).
    #[arg(long, requires = "cameras")]
    camera_report: Option<PathBuf>,
    /// Output model JSON.
    #[arg(long)]
    out: PathBuf,
    /// Print the fit report as one JSON object (docs/formats.md, "Machine-readable output").
    #[arg(long)]
    json: bool,
    /// Also learn each joint's backlash deadband, from the direction each joint moved in
    /// before each row (the approach columns, else the rows taken in the order the arm
    /// visited them). A joint that never reverses has its backlash held at 0 and named in
    /// the report.
    #[arg(long)]
    backlash: bool,
    /// Also learn each joint's compliance under gravity, given the mass (kg) of the link
    /// each joint moves, one per joint (a URDF's inertial masses), and `--down`. A joint
    /// gravity barely loads has its compliance held at 0 and named in the report.
    #[arg(long, value_delimiter = ',', value_name = "KG,...", requires = "down")]
    link_masses: Option<Vec<f64>>,
    /// With --link-masses: the mass at the tool point (kg; default 0).
    #[arg(long, value_name = "KG", requires = "link_masses")]
    tool_mass: Option<f64>,
    /// With --link-masses: which way gravity pulls, in the world frame (camera 1's when the
    /// samples carry pixels); any length.
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "X,Y,Z",
        allow_negative_numbers = true,
        requires = "link_masses"
    )]
    down: Option<Vec<f64>>,
    #[command(flatten)]
    fit: FitArgs,
}

/// The masses `--link-masses`, `--tool-mass` and `--down` give, if any.
fn loads(a: &CalibrateArgs) -> Result<Option<calib::kinematics::Loads>> {
    let (Some(link_masses), Some(down)) = (&a.link_masses, &a.down) else { return Ok(None) };
    let down = match down[..] {
        [x, y, z] => nalgebra::Vector3::new(x, y, z),
        _ => bail!("--down needs three components X,Y,Z, got {}", down.len()),
    };
    if !(down.iter().all(|v| v.is_finite()) && down.norm() > 0.0) {
        bail!("--down must be a finite, non-zero direction");
    }
    Ok(Some(calib::kinematics::Loads {
        link_masses: link_masses.clone(),
        tool_mass: a.tool_mass.unwrap_or(0.0),
        down: down.normalize(),
    }))
}

pub fn calibrate(a: CalibrateArgs) -> Result<()> {
    let line = StatusLine::start("reading the samples");
    let file = files::samples(&a.samples)?;
    let cameras = a.cameras.as_deref().map(files::cameras).transpose()?;
    if let Some(c) = &cameras {
        if file.cameras > c.len() {
            bail!(
                "{}: pixel columns for {} cameras, {} has {}",
                a.samples.display(),
                file.cameras,
                a.cameras.unwrap().display(),
                c.len()
            );
        }
    }
    let mut opts = Options { backlash: a.backlash, compliance: loads(&a)?, ..a.fit.options() };
    opts.progress = progress(&line);
    if let (Some(path), Some(cams)) = (&a.camera_report, &cameras) {
        let report = calib::stereo::Report::from_json(&files::read(path)?)
            .with_context(|| format!("{}: not a stereo-calibrate report", path.display()))?;
        if report.cameras.len() != cams.len() {
            bail!(
                "{}: a report for {} cameras, the cameras file has {}",
                path.display(),
                report.cameras.len(),
                cams.len()
            );
        }
        let prior = pipeline::CameraPrior::from_stereo(&report, cams)
            .with_context(|| format!("{}: the calibration reported no covariance", path.display()))?;
        if !a.fit.no_camera_prior {
            opts.camera_prior = Some(prior);
        }
    }
    status_line::note(
        &line,
        &format!("calibrating {} joints from {} samples…", file.joints, file.samples.len()),
    );
    let cal = pipeline::calibrate(&file.samples, file.joints, cameras.as_deref(), &opts)
        .map_err(|e| explain(e, &a.samples, &file.lines))?;
    drop(line);
    files::write_model(&a.out, &json::write_model(&cal, 0, 0))?;
    eprintln!("wrote {}", a.out.display());
    for w in cal.warnings() {
        eprintln!("warning: {w}");
    }
    print_report(&cal, a.json);
    Ok(())
}

/// The fit report on stdout, as text or (`json`) one JSON object on one line.
fn print_report(cal: &pipeline::Calibration, json: bool) {
    if json {
        outln!("{}", report::json(cal));
    } else {
        out!("{}", report::render(cal));
    }
}

#[derive(Args)]
pub struct PredictArgs {
    /// Model JSON.
    #[arg(long, required_unless_present = "q", requires_all = ["samples", "out"])]
    model: Option<PathBuf>,
    /// Samples CSV (only the q columns are used).
    #[arg(long, requires = "model")]
    samples: Option<PathBuf>,
    /// Output CSV: x,y,z,u1,v1,… per input row (pixels empty when out of view).
    #[arg(long, requires = "model")]
    out: Option<PathBuf>,
    /// Ask the running daemon instead: motor readings (rad), one per joint, comma separated.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true, conflicts_with = "model")]
    q: Option<Vec<f64>>,
    #[command(flatten)]
    at: crate::online::Placement,
}

/// A model and samples for it, refused when their joint counts differ.
fn model_and_samples(
    model: &Path,
    samples: &Path,
) -> Result<(calib::model::Model, samples_csv::SamplesFile)> {
    let model = files::model(model)?.calibration.model;
    let file = files::samples(samples)?;
    if file.joints != model.chain.joint_count() {
        bail!(
            "{}: {} joint columns, the model has {} joints",
            samples.display(),
            file.joints,
            model.chain.joint_count()
        );
    }
    Ok((model, file))
}

pub fn predict(a: PredictArgs) -> Result<()> {
    let (Some(model), Some(samples), Some(out_path)) = (&a.model, &a.samples, &a.out) else {
        return crate::online::query(&a.q.unwrap_or_default(), &a.at);
    };
    let (model, file) = model_and_samples(model, samples)?;
    let mut out = String::from("x,y,z");
    (1..=model.cameras.len()).for_each(|c| write!(out, ",u{c},v{c}").unwrap());
    out.push('\n');
    // A model with backlash predicts each row as reached from the rows before it.
    let approach = approach_from_order(&file.samples);
    for (s, approach) in file.samples.iter().zip(&approach) {
        let x = model.predict_point_approached(&s.q, approach);
        write!(out, "{:.9},{:.9},{:.9}", x.x, x.y, x.z).unwrap();
        for p in model.predict_pixels_approached(&s.q, approach) {
            match p {
                Some(p) => write!(out, ",{:.6},{:.6}", p.x, p.y).unwrap(),
                None => out.push_str(",,"),
            }
        }
        out.push('\n');
    }
    files::write_atomic(out_path, &out)?;
    eprintln!("wrote {} predictions to {}", file.samples.len(), out_path.display());
    Ok(())
}

#[derive(Args)]
pub struct EvaluateArgs {
    /// Model JSON.
    #[arg(long)]
    model: PathBuf,
    /// Held-out samples with measurements (x,y,z and/or pixels).
    #[arg(long)]
    samples: PathBuf,
    /// Print the errors as one JSON object (docs/formats.md, "Machine-readable output").
    #[arg(long)]
    json: bool,
}

/// Mean, SD and max of a list, or `None` when empty.
fn summary(v: &[f64]) -> Option<(f64, f64, f64)> {
    if v.is_empty() {
        return None;
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
    Some((mean, sd, v.iter().cloned().fold(0.0, f64::max)))
}

pub fn evaluate(a: EvaluateArgs) -> Result<()> {
    let (model, file) = model_and_samples(&a.model, &a.samples)?;
    let mut mm = Vec::new();
    let mut px = vec![Vec::new(); model.cameras.len()];
    let approach = approach_from_order(&file.samples);
    for (s, approach) in file.samples.iter().zip(&approach) {
        if let Some(x) = s.point {
            mm.push((model.predict_point_approached(&s.q, approach) - x).norm());
        }
        let predicted = model.predict_pixels_approached(&s.q, approach);
        for (c, (pred, seen)) in predicted.iter().zip(&s.pixels).enumerate() {
            if let (Some(p), Some(o)) = (pred, seen) {
                px[c].push((p - o).norm());
            }
        }
    }
    let all: Vec<f64> = px.concat();
    if a.json {
        let stats = |v: &[f64]| {
            summary(v).map(
                |(mean, sd, max)| serde_json::json!({"mean": mean, "sd": sd, "max": max, "count": v.len()}),
            )
        };
        let pixels = (!model.cameras.is_empty()).then(|| stats(&all)).flatten();
        let doc = serde_json::json!({
            "point_mm": stats(&mm),
            "cameras_px": px.iter().map(|v| stats(v)).collect::<Vec<_>>(),
            "pixels_px": pixels,
        });
        outln!("{doc}");
        return Ok(());
    }
    let line = |name: &str, unit: &str, v: &[f64]| match summary(v) {
        Some((m, sd, max)) => {
            outln!("{name:<10} {m:>9.3} {unit} mean  (SD {sd:.3}, max {max:.3}, {} samples)", v.len())
        }
        None => outln!("{name:<10} no measurements"),
    };
    line("3D", "mm", &mm);
    for (c, v) in px.iter().enumerate() {
        line(&format!("camera {}", c + 1), "px", v);
    }
    if !model.cameras.is_empty() {
        line("2D (all)", "px", &all);
    }
    Ok(())
}

#[derive(Args)]
pub struct AdaptArgs {
    /// Model JSON to start from.
    #[arg(long)]
    model: PathBuf,
    /// New samples (random rows; x,y,z and/or pixels).
    #[arg(long)]
    samples: PathBuf,
    /// Output model JSON.
    #[arg(long)]
    out: PathBuf,
    /// Print the fit report as one JSON object (docs/formats.md, "Machine-readable output").
    #[arg(long)]
    json: bool,
    /// The mass now at the tool point (kg), for a model with compliance: the gripped tool's
    /// weight bends the arm by the compliances the model learnt.
    #[arg(long, value_name = "KG")]
    tool_mass: Option<f64>,
    #[command(flatten)]
    fit: FitArgs,
}

pub fn adapt(a: AdaptArgs) -> Result<()> {
    let line = StatusLine::start("reading the samples");
    let previous = files::model(&a.model)?;
    let file = files::samples(&a.samples)?;
    status_line::note(
        &line,
        &format!("adapting model version {} to {} samples…", previous.version, file.samples.len()),
    );
    let opts = Options { progress: progress(&line), tool_mass: a.tool_mass, ..a.fit.options() };
    let cal = pipeline::adapt(
        &previous.calibration.model,
        previous.calibration.covariance.as_ref(),
        &file.samples,
        &opts,
    )
    .map_err(|e| explain(e, &a.samples, &file.lines))?;
    drop(line);
    files::write_model(&a.out, &json::write_model(&cal, previous.version + 1, previous.version))?;
    eprintln!("wrote {}", a.out.display());
    print_report(&cal, a.json);
    Ok(())
}

#[derive(Clone, Copy, ValueEnum)]
pub enum RobotKind {
    /// The paper's 4-DOF Nico arm.
    Nico,
    /// A random chain (see --joints).
    Random,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum Sensor {
    /// A Vicon-like 3D tracker: x,y,z columns.
    Tracker,
    /// The stereo pair: u1,v1,u2,v2 columns, poses out of view discarded.
    Stereo,
}

#[derive(Args)]
pub struct SimulateArgs {
    #[arg(long, value_enum, default_value = "nico")]
    robot: RobotKind,
    /// Joints of a random robot (3 to 7 exercised in the tests).
    #[arg(long, default_value_t = 5)]
    joints: usize,
    #[arg(long, value_enum, default_value = "stereo")]
    sensor: Sensor,
    /// CPA poses per joint (plus the home pose).
    #[arg(long, default_value_t = 15)]
    cpa_per_joint: usize,
    /// Random training poses.
    #[arg(long, default_value_t = 100)]
    random: usize,
    /// Random test poses.
    #[arg(long, default_value_t = 100)]
    test: usize,
    /// Also simulate a gripped tool of this length (mm) and write tool-train/tool-test files.
    #[arg(long)]
    tool_mm: Option<f64>,
    /// Training samples with the tool.
    #[arg(long, default_value_t = 52)]
    tool_samples: usize,
    /// Noise-free data.
    #[arg(long)]
    exact: bool,
    /// Give every joint this backlash (degrees at the link; docs/simulator.md gives 0.33 as
    /// a servo's): the training and test poses are then visited in file order by one arm,
    /// each link lagging its encoder by half the deadband against the way it last moved.
    #[arg(long, value_name = "DEG")]
    backlash_deg: Option<f64>,
    /// Let the joints sag under gravity as docs/simulator.md sizes them for the robot
    /// (servo-class stiffness, links of a servo plus 1 kg/m); the masses and the direction
    /// of gravity are printed as the `calibrate` flags that give them.
    #[arg(long)]
    compliance: bool,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output directory (created).
    #[arg(long)]
    out_dir: PathBuf,
}

pub fn simulate(a: SimulateArgs) -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(a.seed);
    let robot = match a.robot {
        RobotKind::Nico => sim::robots::nico_arm(),
        RobotKind::Random => {
            if !(2..=16).contains(&a.joints) {
                bail!("--joints must be 2 to 16, got {}", a.joints);
            }
            let relations: Vec<_> = (0..a.joints - 1)
                .map(|k| {
                    [
                        sim::robots::AxisRelation::General,
                        sim::robots::AxisRelation::Parallel,
                        sim::robots::AxisRelation::Intersecting,
                    ][k % 3]
                })
                .collect();
            sim::robots::random_robot(&mut rng, &relations)
        }
    };
    let truth_cameras = sim::cameras::stereo_rig();
    let visibility = match a.sensor {
        Sensor::Tracker => Visibility::Tracker,
        Sensor::Stereo => Visibility::AllCameras,
    };
    let noise = if a.exact { Noise::none() } else { Noise::realistic() };
    let rig = Rig { robot: robot.clone(), cameras: truth_cameras.clone(), noise, visibility };
    let n = robot.chain.joint_count();
    let backlash = match a.backlash_deg {
        Some(deg) if !(deg.is_finite() && (0.0..=10.0).contains(&deg)) => {
            bail!("--backlash-deg must be 0 to 10 degrees, got {deg}")
        }
        deg => deg.map(|deg| Backlash { deadband: vec![deg.to_radians(); n] }),
    };
    let compliance = a.compliance.then(|| match a.robot {
        RobotKind::Nico => Imperfections::realistic().compliance.expect("realistic compliance"),
        RobotKind::Random => Imperfections::realistic_for(&robot).compliance.expect("realistic compliance"),
    });
    if let Some(c) = &compliance {
        let l = c.loads(&robot.chain);
        let masses: Vec<String> = l.link_masses.iter().map(|m| format!("{m}")).collect();
        eprintln!(
            "simulated masses: --link-masses {} --tool-mass {} --down {},{},{}",
            masses.join(","),
            l.tool_mass,
            l.down.x,
            l.down.y,
            l.down.z
        );
    }
    let imperfections = Imperfections { backlash, compliance, ..Imperfections::none() };
    let mut arm = rig.sampler(&imperfections);
    let mut train = arm.cpa(&mut rng, a.cpa_per_joint, false);
    train.extend(arm.random(&mut rng, a.random));
    let test = arm.random(&mut rng, a.test);
    std::fs::create_dir_all(&a.out_dir).with_context(|| format!("cannot create {}", a.out_dir.display()))?;
    let cams = if visibility == Visibility::AllCameras { 2 } else { 0 };
    let put = |name: &str, text: &str| files::write_atomic(&a.out_dir.join(name), text);
    put("train.csv", &samples_csv::write(&train.samples, n, cams))?;
    put("test.csv", &samples_csv::write(&test.samples, n, cams))?;
    put("cameras-true.json", &json::write_cameras(&truth_cameras))?;
    // The robot starts, as the paper's did, from a chessboard calibration of its cameras.
    if a.exact {
        put("cameras.json", &json::write_cameras(&truth_cameras))?;
    } else {
        let calibration = sim::cameras::chessboard_calibration(&truth_cameras, &mut rng);
        put("cameras.json", &json::write_cameras(&calibration.cameras))?;
        put("camera-report.json", &calibration.report.to_json())?;
    }
    let mut written = vec!["train.csv", "test.csv", "cameras.json", "cameras-true.json"];
    if !a.exact {
        written.push("camera-report.json");
    }
    if let Some(len) = a.tool_mm {
        let tooled = Rig { robot: robot.with_tool(sim::robots::tool_offset(len)), ..rig };
        let mut arm = tooled.sampler(&imperfections);
        put("tool-train.csv", &samples_csv::write(&arm.random(&mut rng, a.tool_samples).samples, n, cams))?;
        put("tool-test.csv", &samples_csv::write(&arm.random(&mut rng, a.test).samples, n, cams))?;
        written.extend(["tool-train.csv", "tool-test.csv"]);
    }
    eprintln!(
        "{}: {} training, {} test samples; wrote {} in {}",
        robot.name,
        train.len(),
        test.len(),
        written.join(", "),
        a.out_dir.display()
    );
    Ok(())
}
