//! `ecoself`: the command line of the ecoself calibration system (offline pipeline, and
//! `status`/`model`/`predict --q`/`approve`/`rollback` against the running daemon).

mod camera_io;
mod commands;
mod files;
#[cfg(feature = "fleet")]
mod fleet;
mod html_report;
mod online;
mod record;
mod replay;
mod report;
mod stdout;
mod stereo_calibrate;
mod stop;
mod urdf;

use std::path::PathBuf;

use clap::{CommandFactory, Parser, Subcommand};
use stdout::out;

#[derive(Parser)]
#[command(
    name = "ecoself",
    version,
    about = "Learn a robot's arm kinematics and stereo calibration from watching its end-effector"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Calibrate from no prior model: CPA, offset/gear, 3D and full-model refinement.
    Calibrate(commands::CalibrateArgs),
    /// Predict end-effector position and pixels: for the joint readings of a samples file
    /// under a model file, or (`--q`) asking the running daemon.
    Predict(commands::PredictArgs),
    /// Prediction errors of a model on held-out samples (3D where x,y,z are given; pixels).
    Evaluate(commands::EvaluateArgs),
    /// Retrain an initialised model on new samples (tool use).
    Adapt(commands::AdaptArgs),
    /// Write sample and camera files from the simulated robot.
    Simulate(commands::SimulateArgs),
    /// Calibrate the cameras from chessboard corner detections (Zhang + bundle adjustment).
    StereoCalibrate(stereo_calibrate::Args),
    /// Write a corners CSV of chessboard views from the simulated rig.
    SimulateBoard(stereo_calibrate::SimulateBoardArgs),
    /// Cameras JSON from OpenCV or ROS camera files.
    ImportCameras(camera_io::ImportArgs),
    /// OpenCV or ROS camera files from a cameras JSON.
    ExportCameras(camera_io::ExportArgs),
    /// URDF (with ros2_control transmissions and camera frames) from a model JSON.
    ExportUrdf(urdf::ExportArgs),
    /// Nominal model JSON from a URDF's serial chain between two links.
    ImportUrdf(urdf::ImportArgs),
    /// The running daemon's state, input counters and what a first calibration still needs.
    Status(online::StatusArgs),
    /// The running daemon's active model.
    Model(online::ModelArgs),
    /// Promote the candidate the running daemon holds for approval.
    Approve(online::CommandArgs),
    /// Return the running daemon to its previous model.
    Rollback(online::CommandArgs),
    /// Tell the running daemon the mass of the tool the robot now holds.
    Tool(online::ToolArgs),
    /// Record what a running daemon sees (CAN, detections) and says (status, needs, models)
    /// into an MCAP file (docs/recording.md); or import a `candump -l` log and a detections
    /// CSV into one.
    Record(record::RecordArgs),
    /// Replay a recording through the daemon's loop (runs `ecoselfd replay`).
    Replay(replay::ReplayArgs),
    /// Put this robot's daemon on Zenoh: its models, status and events under
    /// `ecoself/ROBOT/`, and queries for them (docs/fleet.md; cargo feature `fleet`).
    #[cfg(feature = "fleet")]
    Bridge(fleet::BridgeArgs),
    /// Every bridged robot over Zenoh: list, model, diff, events (docs/fleet.md; cargo
    /// feature `fleet`).
    #[cfg(feature = "fleet")]
    Fleet(fleet::FleetArgs),
    /// A calibration report as one self-contained HTML file: residuals over each image and
    /// against each joint's reading, the fit stages, the parameters with σ (and with
    /// `--previous`, each one's change in σ).
    Report(html_report::Args),
    /// Print the completion script for SHELL (e.g. `ecoself completions bash >
    /// ~/.local/share/bash-completion/completions/ecoself`).
    Completions {
        /// bash, zsh, fish, elvish or powershell.
        shell: clap_complete::Shell,
    },
    /// Write the man pages (ecoself.1 and one per subcommand) into DIR (the package build
    /// installs these; not hidden, as clap_complete's bash script would offer it anyway).
    Man {
        /// An existing directory.
        dir: PathBuf,
    },
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Calibrate(a) => commands::calibrate(a),
        Command::Predict(a) => commands::predict(a),
        Command::Evaluate(a) => commands::evaluate(a),
        Command::Adapt(a) => commands::adapt(a),
        Command::Simulate(a) => commands::simulate(a),
        Command::StereoCalibrate(a) => stereo_calibrate::run(a),
        Command::SimulateBoard(a) => stereo_calibrate::run_simulate_board(a),
        Command::ImportCameras(a) => camera_io::import(a),
        Command::ExportCameras(a) => camera_io::export(a),
        Command::ExportUrdf(a) => urdf::export(a),
        Command::ImportUrdf(a) => urdf::import(a),
        Command::Status(a) => online::status(a),
        Command::Model(a) => online::model(a),
        Command::Approve(a) => online::command(shm_types::CommandKind::Approve, a),
        Command::Rollback(a) => online::command(shm_types::CommandKind::Rollback, a),
        Command::Tool(a) => online::tool(a),
        Command::Record(a) => record::run(a),
        Command::Replay(a) => replay::run(a),
        #[cfg(feature = "fleet")]
        Command::Bridge(a) => fleet::bridge(a),
        #[cfg(feature = "fleet")]
        Command::Fleet(a) => fleet::fleet(a),
        Command::Report(a) => html_report::run(a),
        Command::Completions { shell } => {
            // Into memory first, then through `out!`: the generator panics on a closed pipe.
            let mut script = Vec::new();
            clap_complete::generate(shell, &mut Cli::command(), "ecoself", &mut script);
            out!("{}", String::from_utf8_lossy(&script));
            Ok(())
        }
        Command::Man { dir } => clap_mangen::generate_to(Cli::command(), &dir)
            .map_err(|e| anyhow::anyhow!("{}: {e}", dir.display())),
    };
    if let Err(e) = result {
        eprintln!("ecoself: error: {e:#}");
        std::process::exit(1);
    }
    if let Some(e) = stdout::failure() {
        eprintln!("ecoself: error: standard output: {e} (output files, if any, were written)");
        std::process::exit(stdout::EXIT_STDOUT);
    }
}
