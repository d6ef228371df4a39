//! `ecoself`: the command line of the ecoself calibration system (offline pipeline, and
//! `status`/`model`/`query` against the running daemon).

mod commands;
mod files;
mod online;
mod report;

use clap::{Parser, Subcommand};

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
    /// Predict end-effector position and pixels for the joint readings of a samples file.
    Predict(commands::PredictArgs),
    /// Prediction errors of a model on held-out samples (3D where x,y,z are given; pixels).
    Evaluate(commands::EvaluateArgs),
    /// Retrain an initialised model on new samples (tool use).
    Adapt(commands::AdaptArgs),
    /// Write sample and camera files from the simulated robot.
    Simulate(commands::SimulateArgs),
    /// The running daemon's state and input counters.
    Status(online::StatusArgs),
    /// The running daemon's active model.
    Model(online::ModelArgs),
    /// Ask the running daemon where the end-effector is at the given readings.
    Query(online::QueryArgs),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Calibrate(a) => commands::calibrate(a),
        Command::Predict(a) => commands::predict(a),
        Command::Evaluate(a) => commands::evaluate(a),
        Command::Adapt(a) => commands::adapt(a),
        Command::Simulate(a) => commands::simulate(a),
        Command::Status(a) => online::status(a),
        Command::Model(a) => online::model(a),
        Command::Query(a) => online::query(a),
    };
    if let Err(e) = result {
        eprintln!("ecoself: error: {e:#}");
        std::process::exit(1);
    }
}
