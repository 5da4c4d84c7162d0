//! Wake-ups over iceoryx2 event services: a writer notifies after it publishes, a reader blocks
//! in [`Listener::wait`] instead of polling. Used where a thread must react to a sample at once
//! (the simulated CAN buses); latest-wins state readers poll on their own cycle instead.
//!
//! ```
//! use eatr_shm_schema::ipc::{Ipc, IpcOptions};
//! use std::time::Duration;
//!
//! let options = IpcOptions::isolated_for_test("doc-event");
//! let ipc = Ipc::with_node_name(&options, "doc.event").unwrap();
//! let listener = ipc.listener_on("doc/wake").unwrap();
//! let notifier = ipc.notifier_on("doc/wake").unwrap();
//! assert!(!listener.wait(Duration::from_millis(1)).unwrap());
//! notifier.notify().unwrap();
//! assert!(listener.wait(Duration::from_secs(1)).unwrap());
//! notifier.notify().unwrap();
//! assert!(listener.take().unwrap()); // without blocking
//! assert!(!listener.take().unwrap());
//! drop((listener, notifier, ipc));
//! eatr_shm_schema::ipc::cleanup_domain(&options).unwrap();
//! ```

use iceoryx2::port::listener::Listener as Iox2Listener;
use iceoryx2::port::notifier::Notifier as Iox2Notifier;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory;
use std::time::Duration;

use crate::ipc::{connect_error, valid_service_name, ConnectError, Ipc, ReceiveError, SendError};

/// Ports per event service: enough for every participant of one simulated bus.
const MAX_EVENT_PORTS: usize = 16;

/// Wakes every listener of one event service.
pub struct Notifier {
    port: Iox2Notifier<ipc::Service>,
    service: String,
    _factory: PortFactory<ipc::Service>,
}

/// Blocks until a notifier of its event service fires.
pub struct Listener {
    port: Iox2Listener<ipc::Service>,
    service: String,
    _factory: PortFactory<ipc::Service>,
}

impl Ipc {
    fn open_event(&self, service: &str) -> Result<PortFactory<ipc::Service>, ConnectError> {
        let name = valid_service_name(service)?;
        self.node()
            .service_builder(&name)
            .event()
            .max_notifiers(MAX_EVENT_PORTS)
            .max_listeners(MAX_EVENT_PORTS)
            .max_nodes(MAX_EVENT_PORTS)
            .open_or_create()
            .map_err(|e| connect_error(service, format!("{e:?}")))
    }

    /// A notifier on event service `service`.
    pub fn notifier_on(&self, service: &str) -> Result<Notifier, ConnectError> {
        let factory = self.open_event(service)?;
        let port = factory
            .notifier_builder()
            .create()
            .map_err(|e| connect_error(service, format!("{e:?}")))?;
        Ok(Notifier {
            port,
            service: service.to_string(),
            _factory: factory,
        })
    }

    /// A listener on event service `service`.
    pub fn listener_on(&self, service: &str) -> Result<Listener, ConnectError> {
        let factory = self.open_event(service)?;
        let port = factory
            .listener_builder()
            .create()
            .map_err(|e| connect_error(service, format!("{e:?}")))?;
        Ok(Listener {
            port,
            service: service.to_string(),
            _factory: factory,
        })
    }
}

impl Notifier {
    /// Wakes every listener; returns how many were woken.
    pub fn notify(&self) -> Result<usize, SendError> {
        self.port.notify().map_err(|e| SendError {
            service: self.service.clone(),
            reason: format!("{e:?}"),
        })
    }
}

impl Listener {
    /// Whether notifications arrived since the last call (all consumed), without blocking.
    pub fn take(&self) -> Result<bool, ReceiveError> {
        self.port
            .try_wait(|_| {})
            .map(|count| count > 0)
            .map_err(|e| ReceiveError {
                service: self.service.clone(),
                reason: format!("{e:?}"),
            })
    }

    /// Waits up to `timeout` for a notification; `true` when one (or several, all consumed)
    /// arrived. Notifications sent before the call are not lost: they end the wait at once.
    pub fn wait(&self, timeout: Duration) -> Result<bool, ReceiveError> {
        self.port
            .timed_wait(|_| {}, timeout)
            .map(|count| count > 0)
            .map_err(|e| ReceiveError {
                service: self.service.clone(),
                reason: format!("{e:?}"),
            })
    }
}
