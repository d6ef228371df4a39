//! The Zenoh key space (docs/fleet.md): everything about robot `ID` lives under
//! `ecoself/ID/`, so one robot's bridge can be allowed to write only there (Zenoh access
//! control) and a fleet client finds every robot with `ecoself/*/…`.

use std::fmt;

/// The first chunk of every key.
pub const ROOT: &str = "ecoself";

/// A robot's id: one chunk of a key expression, so it cannot reach into another robot's keys
/// (`a/b`), match several (`*`, `**`) or be read as a selector (`?`, `$`, `#`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RobotId(String);

impl RobotId {
    /// Longest id accepted.
    pub const MAX_LEN: usize = 64;

    /// `id`, if it is 1–64 characters of `A-Z a-z 0-9 _ -`; otherwise why not.
    pub fn parse(id: &str) -> Result<RobotId, String> {
        let allowed = |c: char| c.is_ascii_alphanumeric() || c == '_' || c == '-';
        if id.is_empty() || id.len() > Self::MAX_LEN {
            return Err(format!("must be 1–{} characters, got {}", Self::MAX_LEN, id.len()));
        }
        if let Some(c) = id.chars().find(|&c| !allowed(c)) {
            return Err(format!(
                "`{id}`: `{c}` is not allowed; use A-Z a-z 0-9 _ - (one chunk of a Zenoh key: \
                 no `/`, wildcards or selector characters)"
            ));
        }
        Ok(RobotId(id.to_owned()))
    }

    /// `ecoself/ID/topic`.
    pub fn key(&self, topic: Topic) -> String {
        format!("{ROOT}/{}/{}", self.0, topic.name())
    }
}

impl fmt::Display for RobotId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// What a robot's keys carry.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Topic {
    /// Put: the model JSON of each new active model. Queryable: the latest, or
    /// `?version=N` from the bridge's history.
    Model,
    /// Queryable: the versions the bridge holds.
    Models,
    /// Put at the configured rate, and queryable: the daemon's status.
    Status,
    /// Put: what changed (a model, the state, an alarm, a candidate, a command), numbered.
    Events,
    /// Queryable: approve or roll back, when the bridge accepts commands.
    Command,
    /// Queryable: the daemon's prediction at given joint readings.
    Predict,
}

impl Topic {
    #[cfg(test)]
    pub const ALL: [Topic; 6] =
        [Topic::Model, Topic::Models, Topic::Status, Topic::Events, Topic::Predict, Topic::Command];

    pub fn name(self) -> &'static str {
        match self {
            Topic::Model => "model",
            Topic::Models => "models",
            Topic::Status => "status",
            Topic::Events => "events",
            Topic::Command => "command",
            Topic::Predict => "predict",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_id_is_one_plain_chunk_of_a_key() {
        assert_eq!(RobotId::parse("arm-1_b").unwrap().key(Topic::Model), "ecoself/arm-1_b/model");
        for bad in ["", "a/b", "*", "**", "a*", "r?x", "$r", "a#", "a.b", "a b", "é", &"x".repeat(65)] {
            assert!(RobotId::parse(bad).is_err(), "{bad:?} accepted");
        }
        assert!(RobotId::parse("a/b").unwrap_err().contains("`/` is not allowed"));
    }

    /// The keys docs/fleet.md's key-space table lists are exactly the topics.
    #[test]
    fn the_key_space_is_the_one_documented() {
        let doc = include_str!("../../../docs/fleet.md");
        let table = doc.split("## Key space").nth(1).unwrap().split("\n## ").next().unwrap();
        let documented: Vec<&str> = table
            .lines()
            .filter_map(|l| l.strip_prefix("| `ecoself/ROBOT/"))
            .map(|l| l.split('`').next().unwrap())
            .collect();
        let topics: Vec<&str> = Topic::ALL.iter().map(|t| t.name()).collect();
        assert_eq!(documented, topics);
    }
}
