//! `ecoself bridge --config FILE`: the bridge's TOML (docs/fleet.md, "Configuration"), in
//! the daemon's style: unknown keys refused, every error one line naming the file and key.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use drivers::ipc::IpcConfig;
use serde::Deserialize;

use super::keys::RobotId;

/// The bridge's configuration, checked.
#[derive(Debug)]
pub struct BridgeConfig {
    pub robot: RobotId,
    /// The daemon's placement (its `[ipc]` section).
    pub ipc: IpcConfig,
    pub zenoh: ZenohConfig,
    /// Status puts per second.
    pub status_rate_hz: f64,
    /// Whether approve and rollback from the fleet are passed to the daemon.
    pub commands_allowed: bool,
}

/// How the bridge joins Zenoh.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohConfig {
    /// `peer` (default) or `client` (through a router).
    #[serde(default = "peer")]
    pub mode: String,
    /// Endpoints to connect to (`tcp/10.0.0.1:7447`, `tls/router:7447`).
    #[serde(default)]
    pub connect: Vec<String>,
    /// Endpoints to listen on.
    #[serde(default)]
    pub listen: Vec<String>,
    /// Multicast scouting: off, so a bridge talks only to the endpoints it is given.
    #[serde(default)]
    pub multicast_scouting: bool,
    /// A Zenoh configuration file (JSON5) to start from: TLS certificates, access control;
    /// the keys above are applied over it.
    pub config_file: Option<PathBuf>,
}

fn peer() -> String {
    "peer".into()
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    robot_id: String,
    #[serde(default)]
    ipc: IpcConfig,
    zenoh: ZenohConfig,
    #[serde(default)]
    status: Status,
    #[serde(default)]
    commands: Commands,
}

#[derive(Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct Commands {
    /// Off by default: whoever can reach the Zenoh network could otherwise change the
    /// robot's model.
    #[serde(default)]
    allow: bool,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Status {
    #[serde(default = "one_hz")]
    rate_hz: f64,
}

impl Default for Status {
    fn default() -> Self {
        Status { rate_hz: one_hz() }
    }
}

fn one_hz() -> f64 {
    1.0
}

impl BridgeConfig {
    pub fn load(path: &Path) -> Result<BridgeConfig> {
        let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
        Self::parse(&text, path)
    }

    pub fn parse(text: &str, path: &Path) -> Result<BridgeConfig> {
        let at = path.display();
        let f: File = toml::from_str(text).map_err(|e| {
            let line = e.span().map(|s| text[..s.start].lines().count().max(1));
            let reason = e.message().lines().collect::<Vec<_>>().join(" ");
            match line {
                Some(n) => anyhow::anyhow!("{at}: {reason} (line {n})"),
                None => anyhow::anyhow!("{at}: {reason}"),
            }
        })?;
        let robot = RobotId::parse(&f.robot_id).map_err(|why| anyhow::anyhow!("{at}: robot_id: {why}"))?;
        let z = &f.zenoh;
        if !matches!(z.mode.as_str(), "peer" | "client") {
            bail!("{at}: zenoh.mode: `peer` or `client`, got `{}`", z.mode);
        }
        if z.connect.is_empty() && z.listen.is_empty() {
            bail!(
                "{at}: zenoh: give `connect` or `listen` endpoints (multicast scouting is not a substitute)"
            );
        }
        if z.mode == "client" && z.connect.is_empty() {
            bail!("{at}: zenoh.connect: a client needs a router to connect to");
        }
        let rate = f.status.rate_hz;
        if !(rate.is_finite() && rate > 0.0 && rate <= 100.0) {
            bail!("{at}: status.rate_hz: must be > 0 and ≤ 100, got {rate}");
        }
        Ok(BridgeConfig {
            robot,
            ipc: f.ipc,
            zenoh: f.zenoh,
            status_rate_hz: rate,
            commands_allowed: f.commands.allow,
        })
    }

    /// The Zenoh session's configuration: the file's, with the explicit keys over it.
    pub fn session(&self, path: &Path) -> Result<zenoh::Config> {
        let at = path.display();
        let z = &self.zenoh;
        let mut c = match &z.config_file {
            Some(file) => zenoh::Config::from_file(file)
                .map_err(|e| anyhow::anyhow!("{at}: zenoh.config_file: {}: {e}", file.display()))?,
            None => zenoh::Config::default(),
        };
        let list = |v: &[String]| serde_json::to_string(v).expect("strings serialise");
        for (key, value, name) in [
            ("mode", serde_json::to_string(&z.mode).expect("a string serialises"), "zenoh.mode"),
            ("connect/endpoints", list(&z.connect), "zenoh.connect"),
            ("listen/endpoints", list(&z.listen), "zenoh.listen"),
            ("scouting/multicast/enabled", z.multicast_scouting.to_string(), "zenoh.multicast_scouting"),
        ] {
            c.insert_json5(key, &value).map_err(|e| anyhow::anyhow!("{at}: {name}: {e}"))?;
        }
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<BridgeConfig> {
        BridgeConfig::parse(text, Path::new("bridge.toml"))
    }

    #[test]
    fn a_good_file_and_each_bad_key_named_on_one_line() {
        let good = "robot_id = \"arm-1\"\n[zenoh]\nlisten = [\"tcp/127.0.0.1:7447\"]\n";
        let c = parse(good).unwrap();
        assert_eq!(
            (c.robot.to_string(), c.status_rate_hz, c.zenoh.mode.as_str()),
            ("arm-1".into(), 1.0, "peer")
        );
        assert!(!c.commands_allowed, "commands from the fleet are off unless enabled");
        c.session(Path::new("bridge.toml")).unwrap();
        for (text, needle) in [
            (
                "robot_id = \"a/b\"\n[zenoh]\nlisten = [\"tcp/127.0.0.1:7447\"]",
                "bridge.toml: robot_id: `a/b`",
            ),
            ("robot_id = \"**\"\n[zenoh]\nlisten = [\"tcp/127.0.0.1:7447\"]", "bridge.toml: robot_id:"),
            (
                "robot_id = \"a\"\n[zenoh]\nlisten = [\"tcp/127.0.0.1:7447\"]\nmod = \"peer\"",
                "unknown field `mod`",
            ),
            ("robot_id = \"a\"\n[zenoh]\n", "give `connect` or `listen` endpoints"),
            (
                "robot_id = \"a\"\n[zenoh]\nmode = \"client\"\nlisten = [\"tcp/127.0.0.1:1\"]",
                "zenoh.connect: a client",
            ),
            ("robot_id = \"a\"\n[zenoh]\nmode = \"router\"\nlisten = [\"tcp/127.0.0.1:1\"]", "zenoh.mode"),
            ("robot_id = \"a\"\n[zenoh]\nlisten = [\"tcp/1:1\"]\n[status]\nrate_hz = nan", "status.rate_hz"),
        ] {
            let e = parse(text).unwrap_err().to_string();
            assert!(e.contains(needle) && !e.contains('\n'), "{text:?}: {e}");
        }
        let e =
            parse("robot_id = \"a\"\n[zenoh]\nlisten = [\"nonsense\"]").unwrap().session(Path::new("b.toml"));
        assert!(e.unwrap_err().to_string().starts_with("b.toml: zenoh.listen: "));
    }
}
