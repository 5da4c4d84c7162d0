//! One role's node: the handle every publisher, subscriber and port of a role is made from.
//! Its name (`<prefix>.<role>`) is how tools tell roles apart in the domain.

use iceoryx2::config::Config as Iox2Config;
use iceoryx2::prelude::*;
use std::fmt;

use super::domain::restrict_global_segment;
use super::{IpcOptions, NodeCreateError};
use crate::services::node_name;
use crate::Role;

/// One role's connection to shared memory: an iceoryx2 node named `<prefix>.<role>`.
pub struct Ipc {
    // Seen by the sibling files that open services on this node.
    pub(super) node: Node<ipc::Service>,
    pub(super) options: IpcOptions,
    pub(super) config: Iox2Config,
}

impl fmt::Debug for Ipc {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Ipc")
            .field("node", &self.node.name())
            .field("options", &self.options)
            .finish()
    }
}

impl Ipc {
    /// Creates the node of `role`. Signal handling stays with the caller (iceoryx2 installs no
    /// handler), so roles decide themselves what SIGINT and SIGTERM do.
    pub fn new(options: &IpcOptions, role: Role) -> Result<Self, NodeCreateError> {
        Self::with_node_name(options, &node_name(&options.service_prefix, role))
    }

    /// Creates a node with an explicit name (tools, benchmarks).
    pub fn with_node_name(options: &IpcOptions, name: &str) -> Result<Self, NodeCreateError> {
        Self::create(options, name, options.iceoryx2_config()?)
    }

    /// A node for observing tools (`eatrctl status`): it never removes the resources of dead
    /// nodes, so looking at a system does not change it.
    pub fn observer(options: &IpcOptions, name: &str) -> Result<Self, NodeCreateError> {
        let mut config = options.iceoryx2_config()?;
        config.global.node.cleanup_dead_nodes_on_creation = false;
        config.global.node.cleanup_dead_nodes_on_destruction = false;
        config.global.service.cleanup_dead_nodes_on_open = false;
        Self::create(options, name, config)
    }

    fn create(
        options: &IpcOptions,
        name: &str,
        config: Iox2Config,
    ) -> Result<Self, NodeCreateError> {
        let node_name: NodeName = name
            .try_into()
            .map_err(|_| NodeCreateError::InvalidName(format!("node name {name:?}")))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .config(&config)
            .create::<ipc::Service>()
            .map_err(|e| NodeCreateError::Iceoryx2 {
                name: name.to_string(),
                reason: format!("{e:?}"),
            })?;
        restrict_global_segment(options);
        Ok(Self {
            node,
            options: options.clone(),
            config,
        })
    }

    pub fn options(&self) -> &IpcOptions {
        &self.options
    }

    /// The iceoryx2 configuration the node uses.
    pub fn iceoryx2_config(&self) -> &Iox2Config {
        &self.config
    }

    /// The underlying node, for request-response and discovery.
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }
}
