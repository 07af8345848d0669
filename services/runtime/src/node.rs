//! The iceoryx2 node of a process. Stale resources of dead nodes (a killed
//! predecessor) are removed before anything is opened.

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;

#[derive(Debug, thiserror::Error)]
#[error("cannot create the iceoryx2 node {name:?}: {detail}")]
pub struct NodeError {
    pub name: String,
    pub detail: String,
}

/// iceoryx2 warns on every start that no config file exists; keep its log
/// to errors unless `IOX2_LOG_LEVEL` asks for more.
pub fn quiet_iceoryx_log() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// Creates the node `name` (signals are handled by [`super::signals`], not by
/// iceoryx2) and cleans up dead nodes. Returns the node and the number of
/// dead nodes removed.
pub fn create(name: &str) -> Result<(Node<ipc::Service>, u64), NodeError> {
    quiet_iceoryx_log();
    let err = |d: String| NodeError {
        name: name.to_string(),
        detail: d,
    };
    let node_name: NodeName = name.try_into().map_err(|e| err(format!("{e:?}")))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| err(format!("{e:?}")))?;
    let removed = remove_dead_nodes(&node);
    Ok((node, removed))
}

/// Removes the stale resources of every dead node on this machine.
pub fn remove_dead_nodes(node: &Node<ipc::Service>) -> u64 {
    let mut removed = 0;
    let _ = Node::<ipc::Service>::list(node.config(), |state| {
        if let NodeState::Dead(view) = state {
            if view.try_remove_stale_resources().is_ok() {
                removed += 1;
            }
        }
        CallbackProgression::Continue
    });
    removed
}

/// Names of the live and dead nodes (for the supervisor's health check).
pub fn list_nodes() -> (Vec<String>, Vec<String>) {
    let mut alive = vec![];
    let mut dead = vec![];
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        match &state {
            NodeState::Alive(v) => {
                if let Some(d) = NodeView::details(v) {
                    alive.push(d.name().to_string());
                }
            }
            NodeState::Dead(v) => {
                if let Some(d) = NodeView::details(v) {
                    dead.push(d.name().to_string());
                }
            }
            _ => {}
        }
        CallbackProgression::Continue
    });
    (alive, dead)
}

/// Makes every descriptor ≥ 3 close on `cmd`'s exec. iceoryx2 opens its
/// listener sockets without CLOEXEC: a child started by a process with a
/// node would otherwise hold that process's listeners. Marks, does not
/// close: std's exec-error pipe stays. Call once, before spawning.
pub fn keep_descriptors_private(cmd: &mut std::process::Command) {
    use std::os::unix::process::CommandExt;
    // SAFETY: close_range is async-signal-safe; nothing else runs in the child.
    unsafe {
        cmd.pre_exec(|| {
            libc::syscall(
                libc::SYS_close_range,
                3u32,
                u32::MAX,
                libc::CLOSE_RANGE_CLOEXEC,
            );
            Ok(())
        });
    }
}
