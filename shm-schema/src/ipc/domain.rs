//! The domain seen from outside a node: which nodes exist, what dead ones left behind, and the
//! `/dev/shm` entries of the prefix. Tools use it without joining the domain, so looking does
//! not change what is seen.

use iceoryx2::prelude::*;

use super::{IpcOptions, NodeCreateError};

/// An iceoryx2 node seen in the domain of an [`IpcOptions`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeInfo {
    /// Node name (`<prefix>.<role>` for eatr roles); empty when unreadable.
    pub name: String,
    /// Process id, when readable.
    pub pid: Option<i32>,
    /// `false`: the process died and left its resources behind.
    pub alive: bool,
}

/// Every node of the domain, without creating one (so dead nodes stay visible).
pub fn list_nodes(options: &IpcOptions) -> Result<Vec<NodeInfo>, NodeCreateError> {
    use iceoryx2::node::NodeView;
    let config = options.iceoryx2_config()?;
    let mut nodes = Vec::new();
    let listed = Node::<ipc::Service>::list(&config, |state| {
        let info = |details: &Option<iceoryx2::node::NodeDetails>, alive| NodeInfo {
            name: details
                .as_ref()
                .map(|d| d.name().to_string())
                .unwrap_or_default(),
            pid: details.as_ref().map(|d| d.process_id().value()),
            alive,
        };
        match &state {
            NodeState::Alive(view) => nodes.push(info(view.details(), true)),
            NodeState::Dead(view) => nodes.push(info(view.details(), false)),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
        }
        CallbackProgression::Continue
    });
    listed.map_err(|e| NodeCreateError::Iceoryx2 {
        name: "<list>".into(),
        reason: format!("{e:?}"),
    })?;
    Ok(nodes)
}

/// What [`cleanup_domain`] removed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CleanupReport {
    pub dead_nodes_removed: usize,
    pub dead_nodes_failed: usize,
    /// The per-prefix management segment iceoryx2 keeps in `/dev/shm`; removed only when no
    /// node of the domain is left.
    pub global_segment_removed: bool,
    /// `/dev/shm` entries of the domain that belonged to no node, removed once no node is
    /// left: what a failed segment creation leaves (iceoryx2 creates the object, then cannot
    /// size it on a full `/dev/shm`, and does not remove it).
    pub orphan_segments_removed: usize,
}

/// Removes the resources of dead nodes of the domain and, when no node is left at all, the
/// domain's last `/dev/shm` entries (its management segment and any orphan). Call it after
/// every eatr process of the domain has exited.
pub fn cleanup_domain(options: &IpcOptions) -> Result<CleanupReport, NodeCreateError> {
    let config = options.iceoryx2_config()?;
    let mut report = CleanupReport::default();
    let mut alive = 0usize;
    let listed = Node::<ipc::Service>::list(&config, |state| {
        match state {
            NodeState::Dead(view) => match view.try_remove_stale_resources() {
                Ok(()) => report.dead_nodes_removed += 1,
                Err(_) => report.dead_nodes_failed += 1,
            },
            NodeState::Alive(_) => alive += 1,
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => alive += 1,
        }
        CallbackProgression::Continue
    });
    listed.map_err(|e| NodeCreateError::Iceoryx2 {
        name: "<cleanup>".into(),
        reason: format!("{e:?}"),
    })?;
    if alive == 0 && report.dead_nodes_failed == 0 {
        // SAFETY: no node of this domain exists any more (listed above), so no process uses
        // the segment; a process starting right now recreates it.
        report.global_segment_removed =
            unsafe { iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(&config) }
                .unwrap_or(false);
        // Every name under the domain's own prefix is this domain's; no process of it runs.
        for name in shm_entries(options) {
            if std::fs::remove_file(std::path::Path::new("/dev/shm").join(&name)).is_ok() {
                report.orphan_segments_removed += 1;
            }
        }
    }
    Ok(report)
}

/// iceoryx2 creates the domain's global management segment readable and writable by every
/// user; eatr's roles all run as one user, so the owner narrows it to owner-only (every other
/// segment iceoryx2 creates is owner-only already). Best effort: a segment of another owner is
/// left alone (and cannot be changed).
pub(super) fn restrict_global_segment(options: &IpcOptions) {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    // SAFETY: geteuid has no preconditions.
    let uid = unsafe { libc::geteuid() };
    for name in shm_entries(options) {
        if !name.ends_with(".global_mgmt") {
            continue;
        }
        let path = std::path::Path::new("/dev/shm").join(&name);
        if let Ok(meta) = std::fs::metadata(&path) {
            if meta.uid() == uid && meta.mode() & 0o077 != 0 {
                let _ = std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600));
            }
        }
    }
}

/// Names of the entries of the domain in `/dev/shm` (those starting with its iceoryx2 prefix).
pub fn shm_entries(options: &IpcOptions) -> Vec<String> {
    let Ok(dir) = std::fs::read_dir("/dev/shm") else {
        return Vec::new();
    };
    let mut names: Vec<String> = dir
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&options.iceoryx2_prefix))
        .collect();
    names.sort();
    names
}
