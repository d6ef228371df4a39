//! `ecoself bridge`: one robot's daemon on Zenoh (docs/fleet.md). It reads the daemon's
//! model and status over iceoryx2, as every other local client does, and puts them under
//! `ecoself/ROBOT/`: each new model as model JSON, the status at the configured rate, what
//! changed as numbered events; and answers queries for the latest model, the models it has
//! seen, and the status. It writes to the daemon only an approve or rollback asked on
//! `ecoself/ROBOT/command`, and only when its configuration allows it.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context, Result};
use clap::Args;
use drivers::ipc::{CommandClient, IpcNode, LatestSubscriber, ModelWatcher, PredictionClient};
use recording::json::{state_name, status_json};
use serde_json::{json, Value};
use shm_types::{service_names, CalibrationNeeds, CommandKind, DaemonStatus, ModelSnapshot};
use zenoh::bytes::Encoding;
use zenoh::query::Query;
use zenoh::Wait;

use super::config::BridgeConfig;
use super::keys::{RobotId, Topic};
use crate::stdout::outln;

/// How long the loop waits for a new model before it looks at the status again.
const POLL: Duration = Duration::from_millis(10);
/// How long a command from the fleet waits for the daemon's answer.
const COMMAND_TIMEOUT: Duration = Duration::from_secs(5);
/// Models the bridge keeps for `?version=N` queries (about 4.5 kB each): a bridge that runs
/// for years must not grow without bound, and an operator comparing models reaches back
/// over weeks of daily adaptations.
const HISTORY: usize = 100;
/// How long a prediction waits for the daemon's (it answers in microseconds).
const PREDICTION_TIMEOUT: Duration = Duration::from_secs(1);

#[derive(Args)]
pub struct BridgeArgs {
    /// The bridge's TOML configuration (docs/fleet.md).
    #[arg(long)]
    config: PathBuf,
}

/// What the queryables answer from, shared with their callbacks.
#[derive(Default)]
struct Held {
    /// Model JSON by version: the newest [`HISTORY`] models seen since the bridge started.
    models: BTreeMap<u64, String>,
    /// The last status message.
    status: Option<String>,
}

impl Held {
    /// Keeps model `version`, forgetting the oldest beyond [`HISTORY`].
    fn add_model(&mut self, version: u64, text: String) {
        self.models.insert(version, text);
        while self.models.len() > HISTORY {
            self.models.pop_first();
        }
    }
}

pub fn run(a: BridgeArgs) -> Result<()> {
    let config = BridgeConfig::load(&a.config)?;
    let stop = crate::stop::on_sigint_or_sigterm();
    let session = zenoh::open(config.session(&a.config)?)
        .wait()
        .map_err(|e| anyhow!("{}: opening the Zenoh session: {e}", a.config.display()))?;
    let node = IpcNode::new(&config.ipc, "ecoself-bridge").context("opening iceoryx2")?;
    let models = ModelWatcher::new(&node)?;
    let statuses = LatestSubscriber::<DaemonStatus>::new(&node, service_names::STATUS)?;
    let needs = LatestSubscriber::<CalibrationNeeds>::new(&node, service_names::NEEDS)?;
    let robot = config.robot.clone();
    let held = Arc::new(Mutex::new(Held::default()));
    let publisher = |topic| {
        session
            .declare_publisher(robot.key(topic))
            .encoding(Encoding::APPLICATION_JSON)
            .wait()
            .map_err(|e| anyhow!("declaring {}: {e}", robot.key(topic)))
    };
    let (model_pub, status_pub, events_pub) =
        (publisher(Topic::Model)?, publisher(Topic::Status)?, publisher(Topic::Events)?);
    let mut queryables = Vec::new();
    for topic in [Topic::Model, Topic::Models, Topic::Status] {
        let held = held.clone();
        let q = session
            .declare_queryable(robot.key(topic))
            .callback(move |query| answer(&query, topic, &held.lock().unwrap_or_else(|p| p.into_inner())))
            .wait()
            .map_err(|e| anyhow!("declaring the queryable {}: {e}", robot.key(topic)))?;
        queryables.push(q);
    }
    // Commands are answered on this thread, where the daemon's command client lives.
    let commands = session
        .declare_queryable(robot.key(Topic::Command))
        .wait()
        .map_err(|e| anyhow!("declaring the queryable {}: {e}", robot.key(Topic::Command)))?;
    let command_client = if config.commands_allowed { Some(CommandClient::new(&node)?) } else { None };
    // Predictions too: the daemon's prediction client lives on this thread.
    let predictions = session
        .declare_queryable(robot.key(Topic::Predict))
        .wait()
        .map_err(|e| anyhow!("declaring the queryable {}: {e}", robot.key(Topic::Predict)))?;
    let prediction_client = PredictionClient::new(&node)?;
    let mut prediction_id = 0;
    outln!("bridging robot {robot} (ecoself/{robot}/…); SIGINT or SIGTERM stops");
    let started_ms = unix_ms();
    let mut events = Numbered::new(&robot, started_ms);
    let mut statuses_sent = Numbered::new(&robot, started_ms);
    let period = Duration::from_secs_f64(1.0 / config.status_rate_hz);
    let mut next_status = Instant::now();
    let (mut model_version, mut model_created_ms, mut last_status, mut last_needs) =
        (0, None::<u64>, None::<DaemonStatus>, None);
    let put = |p: &zenoh::pubsub::Publisher, text: String| {
        p.put(text).wait().map_err(|e| anyhow!("put on {}: {e}", p.key_expr()))
    };
    let stopping = || stop.load(std::sync::atomic::Ordering::Relaxed);
    while !stopping() {
        let changed = match models.wait_for_change(POLL) {
            Ok(m) => m,
            // The signal that stops the bridge interrupts the wait.
            Err(_) if stopping() => break,
            Err(e) => return Err(e.into()),
        };
        if let Some(m) = changed.filter(|m| m.model_version != model_version) {
            // A model the snapshot does not carry whole is announced, not published in part.
            match crate::online::published_model_file(&m) {
                Ok(text) => {
                    held.lock().unwrap_or_else(|p| p.into_inner()).add_model(m.model_version, text.clone());
                    put(&model_pub, text)?;
                }
                Err(e) => eprintln!("ecoself: warning: model not bridged: {e}"),
            }
            put(&events_pub, events.message(model_event(&m)))?;
            model_version = m.model_version;
            model_created_ms = Some(m.created_realtime_ns / 1_000_000);
        }
        while let Ok(Some(query)) = commands.try_recv() {
            if let Some(event) = command(&query, command_client.as_ref(), &robot) {
                put(&events_pub, events.message(event))?;
            }
        }
        while let Ok(Some(query)) = predictions.try_recv() {
            prediction_id += 1;
            predict(&query, &prediction_client, prediction_id);
        }
        last_needs = needs.latest()?.or(last_needs);
        if let Some(s) = statuses.latest()? {
            for e in changes(last_status.as_ref(), &s) {
                put(&events_pub, events.message(e))?;
            }
            last_status = Some(s);
        }
        if let Some(s) = last_status.as_ref().filter(|_| Instant::now() >= next_status) {
            next_status += period;
            let text = statuses_sent.message(json!({
                "model_created_unix_ms": model_created_ms,
                "status": status_json(s, last_needs.as_ref()),
            }));
            held.lock().unwrap_or_else(|p| p.into_inner()).status = Some(text.clone());
            put(&status_pub, text)?;
        }
    }
    drop(queryables);
    session.close().wait().map_err(|e| anyhow!("closing the Zenoh session: {e}"))?;
    outln!("bridge stopped: {} status messages, {} events", statuses_sent.seq, events.seq);
    Ok(())
}

/// Messages of one kind, numbered from 1 in one run of the bridge: a gap in `seq` with the
/// same `bridge_started_unix_ms` is a message lost, a new `bridge_started_unix_ms` a restart.
struct Numbered {
    robot: String,
    started_ms: u64,
    seq: u64,
}

impl Numbered {
    fn new(robot: &RobotId, started_ms: u64) -> Self {
        Numbered { robot: robot.to_string(), started_ms, seq: 0 }
    }

    /// `body` (an object) with the robot, its number and the times.
    fn message(&mut self, body: Value) -> String {
        self.seq += 1;
        let mut m = json!({
            "robot": self.robot,
            "seq": self.seq,
            "bridge_started_unix_ms": self.started_ms,
            "time_unix_ms": unix_ms(),
        });
        if let (Some(m), Value::Object(b)) = (m.as_object_mut(), body) {
            m.extend(b);
        }
        m.to_string()
    }
}

fn model_event(m: &ModelSnapshot) -> Value {
    json!({ "event": "model", "version": m.model_version, "parent": m.parent_version })
}

/// Answers `?q=R1,R2,…` (one reading per joint, motor rad) on `ecoself/ROBOT/predict` with
/// the daemon's prediction (`ecoself predict --q`), as JSON.
fn predict(query: &Query, client: &PredictionClient, id: u64) {
    let readings: Result<Vec<f64>, String> = match query.parameters().get("q") {
        None => Err("q=R1,R2,… is required: one reading per joint (motor rad)".to_owned()),
        Some(text) => text
            .split(',')
            .map(|v| v.trim().parse::<f64>().map_err(|_| format!("q: `{v}` is not a number")))
            .collect(),
    };
    let result = readings
        .and_then(|q| {
            crate::online::request_prediction(client, id, &q, PREDICTION_TIMEOUT).map_err(|e| e.to_string())
        })
        .map(|r| {
            let cameras: Vec<Value> = r.cameras[..r.n_cameras as usize]
                .iter()
                .map(|c| {
                    json!({ "visible": c.visible == 1, "u": c.u, "v": c.v, "sigma_u": c.sigma_u, "sigma_v": c.sigma_v })
                })
                .collect();
            json!({
                "model_version": r.model_version,
                "xyz_mm": r.xyz_mm,
                "xyz_sigma_mm": r.xyz_sigma_mm(),
                "cameras": cameras,
            })
            .to_string()
        });
    reply(query, result, "prediction");
}

/// Answers `query` with `result`: JSON, or an error reply with the reason; a reply that
/// cannot be sent (the querier gone) is only logged.
fn reply(query: &Query, result: Result<String, String>, what: &str) {
    let sent = match result {
        Ok(text) => query.reply(query.key_expr().clone(), text).encoding(Encoding::APPLICATION_JSON).wait(),
        Err(why) => query.reply_err(why).wait(),
    };
    if let Err(e) = sent {
        eprintln!("ecoself: warning: answering a {what} on {}: {e}", query.key_expr());
    }
}

fn command_event(action: &str, version: u64, result: &str) -> Value {
    json!({ "event": "command", "action": action, "version": version, "result": result })
}

/// What changed from status `old` (none: the first one seen) to `new`, as events.
fn changes(old: Option<&DaemonStatus>, new: &DaemonStatus) -> Vec<Value> {
    let mut out = Vec::new();
    if old.is_none_or(|o| o.state != new.state) {
        out.push(json!({
            "event": "state",
            "from": old.map(|o| state_name(o.state)),
            "to": state_name(new.state),
        }));
    }
    if old.is_some_and(|o| new.alarms > o.alarms) {
        out.push(json!({
            "event": "alarm",
            "alarms": new.alarms,
            "delay_samples": new.last_alarm_delay_samples,
        }));
    }
    let candidate = new.candidate_model_version;
    if candidate != 0 && old.is_none_or(|o| o.candidate_model_version != candidate) {
        out.push(json!({ "event": "candidate", "version": candidate }));
    }
    out
}

/// Answers one query on `topic` from what the bridge holds.
fn answer(query: &Query, topic: Topic, held: &Held) {
    let result = match topic {
        Topic::Model => match query.parameters().get("version") {
            None => {
                held.models.last_key_value().map(|(_, m)| m.clone()).ok_or("no model seen yet".to_owned())
            }
            Some(v) => match v.parse::<u64>() {
                Ok(n) => held.models.get(&n).cloned().ok_or_else(|| {
                    let known: Vec<String> = held.models.keys().map(u64::to_string).collect();
                    format!("model {n} is not held by the bridge; it holds {}", known.join(", "))
                }),
                Err(_) => Err(format!("version=`{v}`: want a model version (a whole number)")),
            },
        },
        Topic::Models => Ok(json!({ "versions": held.models.keys().collect::<Vec<_>>() }).to_string()),
        Topic::Status => held.status.clone().ok_or("no status seen yet".to_owned()),
        Topic::Events | Topic::Command | Topic::Predict => {
            Err(format!("{} is not answered here", topic.name()))
        }
    };
    reply(query, result, "query");
}

/// Carries out an approve or rollback asked on `ecoself/ROBOT/command` (`?action=…;version=N`)
/// if `client` is there (the configuration allows commands), and answers it; the event to
/// put, for a command passed to the daemon.
fn command(query: &Query, client: Option<&CommandClient>, robot: &RobotId) -> Option<Value> {
    let p = query.parameters();
    let action = p.get("action").unwrap_or("");
    let kind = match action {
        "approve" => Some(CommandKind::Approve),
        "rollback" => Some(CommandKind::Rollback),
        _ => None,
    };
    let version = p.get("version").and_then(|v| v.parse::<u64>().ok()).filter(|&v| v > 0);
    let (result, event) = match (kind, version, client) {
        (None, _, _) => (Err(format!("action=`{action}`: want approve or rollback")), None),
        (_, None, _) => (
            Err("version=N is required: the candidate (approve) or the active model (rollback) the \
                 command is meant for, as `ecoself fleet list` shows it"
                .to_owned()),
            None,
        ),
        (_, _, None) => (
            Err(format!(
                "robot {robot}'s bridge does not pass commands from the fleet (its commands.allow is false)"
            )),
            None,
        ),
        (Some(kind), Some(version), Some(client)) => {
            let done = crate::online::send_command(client, kind, version, COMMAND_TIMEOUT)
                .map_err(|e| e.to_string());
            let result =
                done.as_ref().map_or_else(|e| e.clone(), |active| format!("model {active} is active"));
            let event = command_event(action, version, &result);
            let reply = done.map(|active| json!({ "action": action, "active_version": active }).to_string());
            (reply, Some(event))
        }
    };
    reply(query, result, "command");
    event
}

fn unix_ms() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::DaemonState;

    /// The event table of docs/fleet.md: each event's name and fields, in order.
    fn documented_events() -> Vec<(String, Vec<String>)> {
        let doc = include_str!("../../../docs/fleet.md");
        let table = doc.split("| event | fields | when |").nth(1).unwrap();
        table
            .lines()
            .skip(2)
            .take_while(|l| l.starts_with("| `"))
            .map(|l| {
                let cells: Vec<&str> = l.split('|').collect();
                let ticked = |c: &str| c.split('`').skip(1).step_by(2).map(str::to_owned).collect::<Vec<_>>();
                (ticked(cells[1]).remove(0), ticked(cells[2]))
            })
            .collect()
    }

    /// The fields of an event message besides the shared ones and `event`.
    fn fields(e: &Value) -> (String, Vec<String>) {
        let o = e.as_object().unwrap();
        (o["event"].as_str().unwrap().to_owned(), o.keys().filter(|k| *k != "event").cloned().collect())
    }

    #[test]
    fn every_event_carries_the_fields_docs_fleet_md_names() {
        let mut before = DaemonStatus::new(DaemonState::Monitoring, 1);
        before.alarms = 1;
        let mut after = before;
        after.state = DaemonState::Adapting as u32;
        after.alarms = 2;
        after.candidate_model_version = 5;
        let mut made: Vec<Value> = changes(Some(&before), &after);
        made.insert(0, model_event(&ModelSnapshot::empty(5)));
        made.push(command_event("approve", 5, "model 5 is active"));
        let mut made: Vec<(String, Vec<String>)> = made.iter().map(fields).collect();
        let mut documented = documented_events();
        for (_, f) in made.iter_mut().chain(documented.iter_mut()) {
            f.sort();
        }
        assert_eq!(made, documented);
        // The first status: a state event from nothing, and a waiting candidate.
        let first: Vec<_> = changes(None, &after).iter().map(|e| e["event"].clone()).collect();
        assert_eq!(first, ["state", "candidate"]);
        assert!(changes(Some(&after), &after).is_empty(), "nothing changed, no event");
    }

    #[test]
    fn the_bridge_keeps_the_newest_hundred_models() {
        let mut h = Held::default();
        for v in 1..=105 {
            h.add_model(v, format!("model {v}"));
        }
        assert_eq!(h.models.len(), HISTORY);
        assert_eq!((h.models.keys().next(), h.models.keys().last()), (Some(&6), Some(&105)));
    }

    #[test]
    fn a_message_is_numbered_and_carries_the_shared_keys() {
        let mut n = Numbered::new(&RobotId::parse("r1").unwrap(), 42);
        let a: Value = serde_json::from_str(&n.message(json!({"event": "x"}))).unwrap();
        let b: Value = serde_json::from_str(&n.message(json!({"event": "y"}))).unwrap();
        assert_eq!(
            (a["seq"].as_u64(), b["seq"].as_u64(), b["robot"].as_str()),
            (Some(1), Some(2), Some("r1"))
        );
        let mut keys: Vec<&String> = a.as_object().unwrap().keys().collect();
        keys.sort();
        assert_eq!(keys, ["bridge_started_unix_ms", "event", "robot", "seq", "time_unix_ms"]);
    }
}
