//! `ecoself fleet`: the operator's view of every bridged robot (docs/fleet.md, "ecoself
//! fleet"): the list, a robot's model, the change between two of its models in σ, the
//! events as they happen; and approve or rollback through a bridge that allows commands.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use calib::formats::json::{self, ModelFile};
use clap::{Args, Subcommand};
use nalgebra::DMatrix;
use serde_json::{json, Value};
use zenoh::Wait;

use super::keys::{RobotId, Topic, ROOT};
use crate::html_report::parameters;
use crate::stdout::{out, outln};

#[derive(Args)]
pub struct FleetArgs {
    /// A Zenoh endpoint to connect to: the router, or a bridge (repeatable).
    #[arg(long = "connect", required = true)]
    connect: Vec<String>,
    /// How long to wait for the robots' replies (ms).
    #[arg(long, default_value_t = 2000)]
    timeout_ms: u64,
    #[command(subcommand)]
    what: FleetCommand,
}

#[derive(Subcommand)]
enum FleetCommand {
    /// Every robot that answers: state, model version and age, candidate, alarms, recent
    /// residual, age of its status.
    List {
        /// One JSON array, for scripts.
        #[arg(long)]
        json: bool,
    },
    /// A robot's model JSON: the latest, or --version N (one the bridge holds).
    Model {
        robot: String,
        #[arg(long)]
        version: Option<u64>,
        /// Write it here (atomically) instead of to stdout.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// How far each parameter moved from model A to model B of a robot, in σ of A; the
    /// largest first.
    Diff {
        robot: String,
        a: u64,
        b: u64,
        #[arg(long)]
        json: bool,
    },
    /// Promote the candidate robot ROBOT holds for approval (its bridge must allow commands).
    Approve {
        robot: String,
        /// The candidate's version, as `list` shows it: nothing changes if it is not.
        #[arg(long)]
        version: u64,
    },
    /// Return robot ROBOT to its previous model (its bridge must allow commands).
    Rollback {
        robot: String,
        /// The active model's version, as `list` shows it: nothing changes if it is not.
        #[arg(long)]
        version: u64,
    },
    /// Print the robots' events as they arrive, one JSON line each, until SIGINT/SIGTERM or
    /// --count events.
    Events {
        #[arg(long)]
        count: Option<usize>,
    },
}

pub fn run(a: FleetArgs) -> Result<()> {
    let session = open(&a.connect)?;
    let timeout = Duration::from_millis(a.timeout_ms);
    match a.what {
        FleetCommand::List { json } => list(&session, timeout, json),
        FleetCommand::Model { robot, version, out } => {
            let text = model(&session, &robot_id(&robot)?, version, timeout)?;
            match out {
                Some(path) => crate::files::write_model(&path, &text),
                None => {
                    out!("{text}");
                    Ok(())
                }
            }
        }
        FleetCommand::Diff { robot, a, b, json } => diff(&session, &robot_id(&robot)?, a, b, timeout, json),
        FleetCommand::Approve { robot, version } => {
            command(&session, &robot_id(&robot)?, "approve", version, timeout)
        }
        FleetCommand::Rollback { robot, version } => {
            command(&session, &robot_id(&robot)?, "rollback", version, timeout)
        }
        FleetCommand::Events { count } => events(&session, count, timeout),
    }
}

fn robot_id(id: &str) -> Result<RobotId> {
    RobotId::parse(id).map_err(|why| anyhow!("robot `{id}`: {why}"))
}

fn open(connect: &[String]) -> Result<zenoh::Session> {
    let mut c = zenoh::Config::default();
    let endpoints = serde_json::to_string(connect).expect("strings serialise");
    for (key, value) in [
        ("mode", "\"peer\"".to_owned()),
        ("connect/endpoints", endpoints),
        ("scouting/multicast/enabled", "false".into()),
    ] {
        c.insert_json5(key, &value).map_err(|e| anyhow!("--connect: {e}"))?;
    }
    zenoh::open(c).wait().map_err(|e| anyhow!("opening the Zenoh session: {e}"))
}

/// The replies to `selector`: (key, Ok(text) or Err(reason)).
fn get(
    session: &zenoh::Session,
    selector: &str,
    timeout: Duration,
) -> Result<Vec<(String, Result<String, String>)>> {
    // Every robot's queryable answers a wildcard, each with its own key.
    let replies = session
        .get(selector)
        .target(zenoh::query::QueryTarget::All)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(timeout)
        .wait()
        .map_err(|e| anyhow!("query {selector}: {e}"))?;
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv() {
        match reply.result() {
            Ok(s) => out.push((s.key_expr().to_string(), Ok(text(s.payload())?))),
            Err(e) => out.push((selector.to_owned(), Err(text(e.payload())?))),
        }
    }
    Ok(out)
}

fn text(payload: &zenoh::bytes::ZBytes) -> Result<String> {
    payload.try_to_string().map(|s| s.into_owned()).map_err(|e| anyhow!("a payload that is not UTF-8: {e}"))
}

/// Each robot's last status message, by robot id.
fn list(session: &zenoh::Session, timeout: Duration, as_json: bool) -> Result<()> {
    let now_ms =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis());
    let mut rows: Vec<Value> = Vec::new();
    for (key, reply) in get(session, &format!("{ROOT}/*/{}", Topic::Status.name()), timeout)? {
        let m: Value = match reply
            .map_err(|e| anyhow!(e))
            .and_then(|t| serde_json::from_str(&t).map_err(|e| anyhow!(e)))
        {
            Ok(m) => m,
            Err(e) => {
                eprintln!("ecoself: warning: {key}: {e}; left out");
                continue;
            }
        };
        let s = &m["status"];
        let age_s = |key: &str| m[key].as_u64().map(|t| (now_ms as f64 - t as f64) * 1e-3);
        rows.push(json!({
            "robot": m["robot"],
            "state": s["state"],
            "model_version": s["model_version"],
            "candidate_version": s["candidate_version"],
            "alarms": s["alarms"],
            "recent_residual_px": s["recent_residual_px"],
            "model_age_s": age_s("model_created_unix_ms"),
            "status_age_s": age_s("time_unix_ms"),
        }));
    }
    rows.sort_by(|a, b| a["robot"].as_str().cmp(&b["robot"].as_str()));
    if as_json {
        outln!("{}", Value::Array(rows));
        return Ok(());
    }
    outln!("robot  state  model  model_age_s  candidate  alarms  residual_px  status_age_s");
    for r in &rows {
        let num = |k: &str| r[k].as_f64().map_or("-".into(), |v| format!("{v:.2}"));
        outln!(
            "{} {} {} {} {} {} {} {}",
            r["robot"].as_str().unwrap_or("?"),
            r["state"].as_str().unwrap_or("?"),
            r["model_version"],
            num("model_age_s"),
            r["candidate_version"],
            r["alarms"],
            num("recent_residual_px"),
            num("status_age_s")
        );
    }
    Ok(())
}

/// Robot `robot`'s model JSON (the latest, or `version`).
fn model(
    session: &zenoh::Session,
    robot: &RobotId,
    version: Option<u64>,
    timeout: Duration,
) -> Result<String> {
    let key = robot.key(Topic::Model);
    let selector = version.map_or(key.clone(), |v| format!("{key}?version={v}"));
    let replies = get(session, &selector, timeout)?;
    let Some((_, reply)) = replies.into_iter().next() else {
        bail!(
            "no reply on {key} within {} ms: is robot {robot}'s bridge running and reachable?",
            timeout.as_millis()
        );
    };
    let text = reply.map_err(|why| anyhow!("robot {robot}: {why}"))?;
    json::parse_model(&text)
        .with_context(|| format!("robot {robot}: the bridge's model does not read as a model file"))?;
    Ok(text)
}

/// A model file with the published σ as a diagonal covariance (the bridge's models carry
/// σ, not a covariance), so that the report's rows measure changes in it.
fn with_sigmas(text: &str) -> Result<ModelFile> {
    let mut m = json::parse_model(text)?;
    let doc: Value = serde_json::from_str(text)?;
    let std: Vec<f64> =
        doc["std"].as_array().map_or(Vec::new(), |s| s.iter().map(|v| v.as_f64().unwrap_or(0.0)).collect());
    let dim = m.calibration.model.dim();
    if std.len() == dim && m.calibration.covariance.is_none() {
        m.calibration.covariance =
            Some(DMatrix::from_diagonal(&nalgebra::DVector::from_iterator(dim, std.iter().map(|s| s * s))));
    }
    Ok(m)
}

fn diff(
    session: &zenoh::Session,
    robot: &RobotId,
    a: u64,
    b: u64,
    timeout: Duration,
    as_json: bool,
) -> Result<()> {
    let (ma, mb) = (
        with_sigmas(&model(session, robot, Some(a), timeout)?)?,
        with_sigmas(&model(session, robot, Some(b), timeout)?)?,
    );
    if ma.calibration.model.parameter_names() != mb.calibration.model.parameter_names() {
        bail!("robot {robot}: models {a} and {b} have different parameters (another robot or camera layout)");
    }
    let mut rows: Vec<(String, f64, Option<f64>)> = parameters::rows(&mb, Some(&ma))
        .into_iter()
        .filter_map(|r| r.change.map(|c| (r.name, c.delta, c.in_sigmas())))
        .collect();
    rows.sort_by(|x, y| y.2.map(f64::abs).unwrap_or(-1.0).total_cmp(&x.2.map(f64::abs).unwrap_or(-1.0)));
    if as_json {
        let v: Vec<Value> =
            rows.iter().map(|(n, d, s)| json!({"parameter": n, "delta": d, "delta_sigmas": s})).collect();
        outln!("{}", json!({"robot": robot.to_string(), "from": a, "to": b, "changes": v}));
        return Ok(());
    }
    outln!("robot {robot}: model {a} → {b}, Δ in σ of model {a} (largest first)");
    for (name, delta, sigmas) in rows {
        outln!("{name:>16}  Δ {delta:+.6}  {}", sigmas.map_or("σ unknown".into(), |s| format!("{s:+.2} σ")));
    }
    Ok(())
}

/// Asks robot `robot`'s bridge to `action` (approve, rollback) for model `version`.
fn command(
    session: &zenoh::Session,
    robot: &RobotId,
    action: &str,
    version: u64,
    timeout: Duration,
) -> Result<()> {
    let key = robot.key(Topic::Command);
    let replies = get(session, &format!("{key}?action={action};version={version}"), timeout)?;
    let Some((_, reply)) = replies.into_iter().next() else {
        bail!(
            "no reply on {key} within {} ms: is robot {robot}'s bridge running and reachable?",
            timeout.as_millis()
        );
    };
    let text = reply.map_err(|why| anyhow!("robot {robot}: {why}"))?;
    let v: Value =
        serde_json::from_str(&text).with_context(|| format!("robot {robot}: the reply `{text}`"))?;
    outln!("robot {robot}: model {} is active", v["active_version"]);
    Ok(())
}

/// Prints every robot's events as they arrive. Messages are checked (an object naming the
/// robot of its key, numbered); one that is not is named on stderr and skipped. No model
/// version is left out: when a robot's events skip numbers, its bridge restarted, or its
/// status shows a model newer than the last model event (messages lost while the network
/// was down), the models in between are fetched from its bridge and printed as model events
/// with `"recovered": true`.
fn events(session: &zenoh::Session, count: Option<usize>, timeout: Duration) -> Result<()> {
    let stop = crate::stop::on_sigint_or_sigterm();
    let subscribe = |topic: Topic| {
        let key = format!("{ROOT}/*/{}", topic.name());
        session.declare_subscriber(&key).wait().map_err(|e| anyhow!("subscribing to {key}: {e}"))
    };
    let (events, statuses) = (subscribe(Topic::Events)?, subscribe(Topic::Status)?);
    let mut robots: std::collections::BTreeMap<String, Seen> = Default::default();
    let mut printed = 0;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) && count.is_none_or(|n| printed < n) {
        while let Ok(Some(sample)) = statuses.try_recv() {
            let Some((robot, m)) = checked(&sample) else { continue };
            let newest = m["status"]["model_version"].as_u64().unwrap_or(0);
            let seen = robots.entry(robot.clone()).or_default();
            if seen.model.is_some_and(|v| newest > v) {
                printed += recover(session, &robot, seen, newest, timeout);
            }
        }
        let sample = match events.recv_timeout(Duration::from_millis(100)) {
            Ok(Some(sample)) => sample,
            Ok(None) => continue,
            Err(e) => bail!("receiving events: {e}"),
        };
        let Some((robot, m)) = checked(&sample) else { continue };
        let (started, seq) = (m["bridge_started_unix_ms"].as_u64(), m["seq"].as_u64());
        let seen = robots.entry(robot.clone()).or_default();
        let model = (m["event"] == "model").then(|| m["version"].as_u64()).flatten();
        let lost = seen.started.is_some() && (seen.started != started || seq != seen.seq.map(|s| s + 1));
        if lost {
            printed += recover(session, &robot, seen, model.map_or(u64::MAX, |v| v - 1), timeout);
        }
        (seen.started, seen.seq) = (started, seq);
        if model.is_none() || model > seen.model {
            outln!("{m}");
            printed += 1;
            seen.model = model.or(seen.model);
        }
    }
    Ok(())
}

/// What `events` has seen of one robot.
#[derive(Default)]
struct Seen {
    started: Option<u64>,
    seq: Option<u64>,
    /// The newest model version printed.
    model: Option<u64>,
}

/// The message of `sample`, if it is one: a JSON object numbered by a bridge, naming the
/// robot its key is under. Otherwise named on stderr.
fn checked(sample: &zenoh::sample::Sample) -> Option<(String, Value)> {
    let key = sample.key_expr().as_str();
    let robot = key.split('/').nth(1).unwrap_or("");
    let why = match text(sample.payload())
        .and_then(|t| serde_json::from_str::<Value>(&t).map_err(|e| anyhow!(e)))
    {
        Err(e) => format!("not JSON: {e}"),
        Ok(m) if m["robot"] != robot => format!("names robot {} under robot {robot}'s key", m["robot"]),
        Ok(m) if m["seq"].as_u64().is_none() || m["bridge_started_unix_ms"].as_u64().is_none() => {
            "no seq or bridge_started_unix_ms: not a bridge's message".into()
        }
        Ok(m) => return Some((robot.to_owned(), m)),
    };
    eprintln!("ecoself: warning: {key}: {why}; skipped");
    None
}

/// Prints the models of `robot` after the last one printed, up to `until`, that its bridge
/// holds, as recovered model events; returns how many.
fn recover(session: &zenoh::Session, robot: &str, seen: &mut Seen, until: u64, timeout: Duration) -> usize {
    let Some(after) = seen.model else { return 0 };
    let models = format!("{ROOT}/{robot}/{}", Topic::Models.name());
    let versions: Vec<u64> = match get(session, &models, timeout).ok().and_then(|r| r.into_iter().next()) {
        Some((_, Ok(t))) => serde_json::from_str::<Value>(&t)
            .ok()
            .and_then(|v| v["versions"].as_array().map(|a| a.iter().filter_map(Value::as_u64).collect()))
            .unwrap_or_default(),
        _ => {
            eprintln!("ecoself: warning: {models}: no answer; models after {after} may be missing");
            return 0;
        }
    };
    let mut n = 0;
    for v in versions.into_iter().filter(|&v| v > after && v <= until) {
        let key = format!("{ROOT}/{robot}/{}?version={v}", Topic::Model.name());
        let parent = get(session, &key, timeout)
            .ok()
            .and_then(|r| r.into_iter().next())
            .and_then(|(_, r)| r.ok())
            .and_then(|t| serde_json::from_str::<Value>(&t).ok())
            .map(|m| m["parent_version"].clone());
        outln!(
            "{}",
            json!({ "robot": robot, "event": "model", "version": v, "parent": parent, "recovered": true })
        );
        seen.model = Some(v);
        n += 1;
    }
    n
}
