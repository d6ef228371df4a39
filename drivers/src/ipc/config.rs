//! Where iceoryx2 keeps its files, and the node every port hangs off.

use std::fmt::Display;
use std::path::PathBuf;

use iceoryx2::prelude::*;
use serde::Deserialize;

/// iceoryx2 placement for one deployment. Tests use a unique `prefix` and `root_path` each,
/// so they never see each other's (or a running daemon's) services.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IpcConfig {
    /// Directory of iceoryx2's service and node records. Default `/run/ecoself/iceoryx2`:
    /// under `/run` no tmp cleaner removes the records of a long-running daemon.
    #[serde(default = "default_root_path")]
    pub root_path: PathBuf,
    /// Prefix of every file iceoryx2 creates (also of the shared memory in `/dev/shm`).
    #[serde(default = "default_prefix")]
    pub prefix: String,
}

fn default_root_path() -> PathBuf {
    PathBuf::from("/run/ecoself/iceoryx2")
}

fn default_prefix() -> String {
    "ecoself_".into()
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self { root_path: default_root_path(), prefix: default_prefix() }
    }
}

/// An iceoryx2 failure, with what was being done.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("iceoryx2: {what}: {detail}")]
pub struct IpcError {
    /// The operation, e.g. `open service ecoself/model`.
    pub what: String,
    /// iceoryx2's error.
    pub detail: String,
}

/// Wraps an iceoryx2 error with context.
pub(crate) fn ipc_err<E: Display>(what: impl Into<String>) -> impl FnOnce(E) -> IpcError {
    let what = what.into();
    move |e| IpcError { what, detail: e.to_string() }
}

impl IpcConfig {
    /// The iceoryx2 configuration for this placement.
    pub fn iceoryx2(&self) -> Result<Config, IpcError> {
        let mut config = Config::default();
        let mut root = self.root_path.to_string_lossy().into_owned();
        if !root.ends_with('/') {
            root.push('/');
        }
        let path = Path::new(root.as_bytes()).map_err(ipc_err(format!("root_path {root:?}")))?;
        config.global.set_root_path(&path);
        config.global.prefix =
            FileName::new(self.prefix.as_bytes()).map_err(ipc_err(format!("prefix {:?}", self.prefix)))?;
        Ok(config)
    }
}

/// An iceoryx2 node configured by an [`IpcConfig`]; ports are created from it.
pub struct IpcNode {
    pub(crate) node: Node<ipc::Service>,
}

impl IpcNode {
    /// Creates a node named `name` (e.g. `ecoselfd`).
    pub fn new(config: &IpcConfig, name: &str) -> Result<Self, IpcError> {
        let node_name = NodeName::new(name).map_err(ipc_err(format!("node name {name:?}")))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config.iceoryx2()?)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(ipc_err(format!("create node {name}")))?;
        Ok(Self { node })
    }

    /// Removes what crashed processes of this placement left behind (their ports in every
    /// service, their shared memory); returns how many dead nodes were removed. A camera
    /// pipeline that dies by SIGKILL keeps its publisher slot on the detection service until
    /// someone does this, so a camera restarting often would run out of slots.
    pub fn cleanup_dead_nodes(&self) -> u64 {
        self.node.try_cleanup_dead_nodes().cleanups
    }
}
