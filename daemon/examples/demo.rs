//! The README's demo: the daemon loop with the simulated robot in real time (in-process
//! mock drivers: ODrive CAN frames at 1 kHz through the real decoder, stereo detections at
//! 60 Hz through the real validator; no CAN or root needed). It calibrates from scratch on
//! the CPA arcs it finds in the stream, grips a 100 mm tool, detects the drift, adapts and
//! promotes, printing progress live; then a table of errors beside the oracle and the paper,
//! and an SVG plot of the residuals over time.
//!
//!     cargo run --release -p daemon --example demo -- [SEED] [OUT_DIR]

use std::fmt::Write as _;
use std::time::Instant;

use calib::pipeline::{self, CameraPrior, Options};
use calib::samples::Sample;
use daemon::config::Config;
use daemon::simulate::{mock_loop, Pace, Player};
use daemon::supervisor::Event;
use daemon::versioned::Versioned;
use drivers::clock::monotonic_ns;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::experiments::{oracle_full_prior, Errors};
use sim::publish::RobotScenario;
use sim::robots::tool_offset;
use sim::sampling::{Noise, Rig};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let seed: u64 = args.next().map_or(Ok(1), |s| s.parse())?;
    let out = std::path::PathBuf::from(args.next().unwrap_or_else(|| "target/demo".into()));
    let state = out.join("state");
    let _ = std::fs::remove_dir_all(&state);
    std::fs::create_dir_all(&out)?;

    let rig = Rig::nico_stereo(Noise::realistic());
    let start = monotonic_ns() + 100_000_000;
    let (scenario, grip) = RobotScenario::grip_protocol(&rig, seed, 15, 100, 60, tool_offset(100.0), start);
    let cameras =
        sim::cameras::chessboard_calibration(&rig.cameras, &mut ChaCha8Rng::seed_from_u64(seed + 1)).cameras;
    let joints: String =
        (1..=4).map(|n| format!("[[can.joints]]\nprotocol = \"odrive\"\nnode_id = {n}\n")).collect();
    let text = format!("state_dir = {state:?}\ncameras_file = \"cameras.json\"\n[calibration]\narc_samples = 10\n[can]\ninterface = \"sim\"\n{joints}");
    let config = Config::parse(&text, std::path::Path::new("demo.toml"))?;
    let mut l = mock_loop(&config, cameras.clone())?;
    let mut player = Player::new(&config, start, Pace::RealTime)?;

    println!(
        "ecoselfd demo (seed {seed}): {} poses, tool gripped at pose {grip}, {:.0} s",
        grip + 60,
        (scenario.end_ns() - start) as f64 * 1e-9
    );
    let t0 = Instant::now();
    let mut last_print = Instant::now();
    let mut series: Vec<(u64, f64)> = Vec::new();
    // Models 1 and 2 as activated, with the samples each was fitted on.
    let mut fitted: Vec<(Versioned, Vec<Sample>)> = Vec::new();
    let mut alarm_at = None;
    let mut on_tick = |l: &daemon::simulate::MockLoop, events: &[Event]| {
        let s = l.supervisor();
        for e in events {
            match e {
                Event::Transition { to, reason, .. } => {
                    println!("[{:5.1} s] {to:?}: {reason}", t0.elapsed().as_secs_f64())
                }
                Event::Alarm { .. } if alarm_at.is_none() => alarm_at = Some(s.samples_total()),
                Event::Activated { .. } if fitted.len() < 2 => {
                    let active = s.active().expect("activated").clone();
                    let f = active.fitted;
                    let used: Vec<Sample> = f.map_or(Vec::new(), |f| {
                        s.buffer()
                            .entries()
                            .iter()
                            .filter(|e| (f.first_seq..=f.last_seq).contains(&e.seq))
                            .map(|e| e.sample.clone())
                            .collect()
                    });
                    fitted.push((active, used));
                }
                _ => {}
            }
        }
        if series.last().is_none_or(|&(n, _)| n != s.samples_total()) {
            series.push((s.samples_total(), s.recent_rms_px()));
        }
        if last_print.elapsed().as_secs_f64() >= 2.0 {
            last_print = Instant::now();
            let a = l.align_counters();
            println!(
                "[{:5.1} s] {:?}: {} samples ({} buffered), model {}, recent residual {:.2} px; refused {} moving, {} gaps",
                t0.elapsed().as_secs_f64(),
                s.state(),
                s.samples_total(),
                s.buffer().len(),
                s.active().map_or(0, |m| m.version),
                s.recent_rms_px(),
                a.too_fast,
                a.encoder_gap
            );
        }
    };
    player.play(&mut l, &scenario, start, scenario.arrival_ns(grip), None, &mut on_tick);
    let grip_sample = l.supervisor().samples_total();
    println!("[{:5.1} s] the robot grips a 100 mm tool (sample {grip_sample})", t0.elapsed().as_secs_f64());
    player.play(&mut l, &scenario, scenario.arrival_ns(grip), scenario.end_ns(), None, &mut on_tick);
    l.drain(std::time::Duration::from_secs(30))?;

    // The table.
    let s = l.supervisor();
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 2);
    let test = rig.random(&mut rng, 100);
    let tooled = Rig { robot: rig.robot.with_tool(tool_offset(100.0)), ..rig.clone() };
    let tool_test = tooled.random(&mut rng, 100);
    let err = |m: &calib::model::Model, d: &sim::sampling::Dataset| {
        let mut e = Errors::default();
        e.add(m, d);
        (e.px().mean, e.mm().mean)
    };
    let mut table = String::from("| | daemon | oracle | paper |\n| --- | --- | --- | --- |\n");
    if let Some((v1, fitted_v1)) = fitted.first() {
        let opts = Options { camera_prior: Some(CameraPrior::Chessboard), ..Options::default() };
        let oracle = oracle_full_prior(&rig.robot, &cameras, fitted_v1, &opts);
        let (d, o) = (err(&v1.calibration.model, &test), err(&oracle, &test));
        writeln!(
            table,
            "| from scratch, {} samples: 100 new poses | {:.2} px, {:.2} mm | {:.2} px, {:.2} mm | 2.93 px |",
            fitted_v1.len(),
            d.0,
            d.1,
            o.0,
            o.1
        )?;
        writeln!(
            table,
            "| model 1 with the tool: 100 tool poses | {:.1} px | | |",
            err(&v1.calibration.model, &tool_test).0
        )?;
        if let Some((v2, fitted_v2)) = fitted.get(1) {
            let truth =
                calib::model::Model { chain: tooled.robot.chain.clone(), cameras: rig.cameras.clone() };
            let oracle =
                pipeline::adapt(&truth, v1.calibration.covariance.as_ref(), fitted_v2, &Options::default())?;
            let (d, o) = (err(&v2.calibration.model, &tool_test), err(&oracle.model, &tool_test));
            writeln!(table, "| model {}, adapted on {} tool samples: 100 tool poses | {:.2} px, {:.2} mm | {:.2} px, {:.2} mm | 52 samples, 4.69 px |", v2.version, fitted_v2.len(), d.0, d.1, o.0, o.1)?;
        }
        if let Some(now) = s.active().filter(|a| a.version > 2) {
            let d = err(&now.calibration.model, &tool_test);
            writeln!(
                table,
                "| final model {} (adapted again): 100 tool poses | {:.2} px, {:.2} mm | | |",
                now.version, d.0, d.1
            )?;
        }
    }
    let promoted =
        player.events.iter().find(|(_, e)| matches!(e, Event::Activated { version: 2 })).map(|(n, _)| *n);
    if let (Some(a), Some(p)) = (alarm_at, promoted) {
        writeln!(
            table,
            "| samples from grip to alarm / to promotion | {} / {} | | |",
            a - grip_sample,
            p - grip_sample
        )?;
    }
    println!("\n{table}");
    let svg = plot(&series, grip_sample, alarm_at, promoted);
    std::fs::write(out.join("residuals.svg"), svg)?;
    std::fs::write(out.join("results.md"), table)?;
    println!("residual plot: {}", out.join("residuals.svg").display());
    Ok(())
}

/// Recent RMS residual (px, log scale) over the sample number, with the grip, the alarm and
/// the promotion marked (on `svg_plot`'s axes, as the replay plot and the CLI's report).
fn plot(series: &[(u64, f64)], grip: u64, alarm: Option<u64>, promoted: Option<u64>) -> String {
    let n = series.last().map_or(1, |s| s.0).max(1) as f64;
    let axes = svg_plot::Axes::log_y(820.0, 260.0, (0.0, n), (0.1, 100.0));
    let mut s = String::new();
    axes.open(&mut s, "plot", "recent RMS pixel residual against the active model");
    s.push_str("<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n");
    axes.draw(&mut s, "sample", "recent RMS residual (px)");
    axes.open_data(&mut s);
    let pts: Vec<String> = series
        .iter()
        .filter(|p| p.1.is_finite())
        .map(|&(k, v)| format!("{:.1},{:.1}", axes.x(k as f64), axes.y(v.clamp(0.1, 100.0))))
        .collect();
    let _ = writeln!(
        s,
        "<polyline fill='none' stroke='steelblue' stroke-width='1.5' points='{}'/>",
        pts.join(" ")
    );
    let markers: Vec<svg_plot::Marker> = [
        (Some(grip), "tool gripped", "black"),
        (alarm, "drift alarm", "red"),
        (promoted, "promoted", "green"),
    ]
    .into_iter()
    .filter_map(|(k, label, colour)| k.map(|k| svg_plot::Marker { x: k as f64, label, colour }))
    .collect();
    axes.markers(&mut s, &markers);
    s.push_str("</svg>\n</svg>\n");
    s
}
