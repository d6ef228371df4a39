//! `ecoselfd`: reads the configuration and runs the service (see `docs/daemon.md`).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::Parser;
use daemon::service::{run, Startup};

/// The ecoself online calibration daemon.
#[derive(Parser)]
#[command(name = "ecoselfd", version)]
struct Args {
    /// Configuration file (TOML).
    #[arg(long, default_value = "/etc/ecoself/ecoselfd.toml")]
    config: PathBuf,
    /// Validate the configuration and the files it names, then exit.
    #[arg(long)]
    check_config: bool,
}

static STOP: AtomicBool = AtomicBool::new(false);
/// The signals that drain and stop the daemon.
const STOP_SIGNALS: [libc::c_int; 4] = [libc::SIGTERM, libc::SIGINT, libc::SIGHUP, libc::SIGQUIT];

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

fn main() -> ExitCode {
    let args = Args::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        // Colour only on a terminal: under systemd stderr is the journal, where escape codes
        // are noise in every line.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let startup = match Startup::load(&args.config) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("ecoselfd: {e}");
            return ExitCode::from(2);
        }
    };
    if args.check_config {
        let c = &startup.config;
        println!(
            "{}: ok ({} joints on {}, {} cameras, state in {}, {})",
            args.config.display(),
            c.can.joints.len(),
            c.can.interface,
            startup.cameras.len(),
            c.state_dir.display(),
            if startup.nominal.is_some() {
                "starting from the nominal model"
            } else {
                "calibrating from scratch"
            },
        );
        return ExitCode::SUCCESS;
    }
    // Every signal that ends a process by default and that an operator or a terminal sends
    // stops the loop the same way: the estimator drained, the buffer persisted, exit 0.
    // SIGHUP too: there is no configuration reload (restart the service for that), and an
    // operator expects a hang-up not to lose data (docs/daemon.md).
    for sig in STOP_SIGNALS {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe { libc::signal(sig, on_signal as *const () as libc::sighandler_t) };
    }
    match run(startup, &STOP) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!(error = %e, "ecoselfd stopped");
            ExitCode::FAILURE
        }
    }
}
