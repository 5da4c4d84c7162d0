//! The typed subscriber: it reads samples in place and drops those of another schema version,
//! counting them, so a stray writer of another build shows in health instead of in the data.

use iceoryx2::port::subscriber::Subscriber as Iox2Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use std::fmt;

use super::{connect_error, ConnectError, HasHeader, Ipc, ReceiveError};
use crate::services::{Qos, Topic};

impl Ipc {
    /// A subscriber of topic `T`.
    pub fn subscriber<T: Topic>(&self) -> Result<Subscriber<T::Payload>, ConnectError> {
        self.subscriber_on(&T::service_name(&self.options.service_prefix), T::QOS)
    }

    /// A subscriber on an explicitly named service.
    pub fn subscriber_on<P>(&self, service: &str, qos: Qos) -> Result<Subscriber<P>, ConnectError>
    where
        P: fmt::Debug + ZeroCopySend + 'static,
    {
        let factory = self.open::<P>(service, qos)?;
        let port = factory
            .subscriber_builder()
            .create()
            .map_err(|e| connect_error(service, format!("{e:?}")))?;
        Ok(Subscriber {
            port,
            service: service.to_string(),
            foreign_schema: 0,
            _factory: factory,
        })
    }
}

/// A typed subscriber that drops (and counts) samples of another schema version.
pub struct Subscriber<P: fmt::Debug + ZeroCopySend + 'static> {
    port: Iox2Subscriber<ipc::Service, P, ()>,
    service: String,
    foreign_schema: u64,
    _factory: PortFactory<ipc::Service, P, ()>,
}

impl<P> Subscriber<P>
where
    P: fmt::Debug + ZeroCopySend + HasHeader + 'static,
{
    /// Calls `visit` for every waiting sample, oldest first, without copying it out of shared
    /// memory. Returns how many were visited.
    pub fn for_each(&mut self, mut visit: impl FnMut(&P)) -> Result<usize, ReceiveError> {
        let mut visited = 0;
        loop {
            let sample = self.port.receive().map_err(|e| ReceiveError {
                service: self.service.clone(),
                reason: format!("{e:?}"),
            })?;
            let Some(sample) = sample else {
                return Ok(visited);
            };
            if !sample.payload().header().is_current() {
                self.foreign_schema += 1;
                continue;
            }
            visit(sample.payload());
            visited += 1;
        }
    }

    /// Calls `visit` with the newest waiting sample in place (no copy), consuming older ones.
    pub fn with_latest<R>(
        &mut self,
        visit: impl FnOnce(&P) -> R,
    ) -> Result<Option<R>, ReceiveError> {
        let mut newest = None;
        loop {
            let sample = self.port.receive().map_err(|e| ReceiveError {
                service: self.service.clone(),
                reason: format!("{e:?}"),
            })?;
            match sample {
                Some(sample) if sample.payload().header().is_current() => newest = Some(sample),
                Some(_) => self.foreign_schema += 1,
                None => break,
            }
        }
        Ok(newest.map(|sample| visit(sample.payload())))
    }

    /// Samples dropped because their writer spoke another schema version.
    pub fn foreign_schema_samples(&self) -> u64 {
        self.foreign_schema
    }

    pub fn service(&self) -> &str {
        &self.service
    }
}

impl<P> Subscriber<P>
where
    P: fmt::Debug + ZeroCopySend + HasHeader + Copy + 'static,
{
    /// The newest waiting sample, copied out (older waiting samples are consumed too).
    /// For small payloads; large ones are read in place with [`Self::with_latest`].
    pub fn latest(&mut self) -> Result<Option<P>, ReceiveError> {
        self.with_latest(|p| *p)
    }
}

#[cfg(test)]
mod tests {
    use crate::ipc::{cleanup_domain, Ipc, IpcOptions};
    use crate::services::ExecutorStateTopic;
    use crate::{ExecutorState, ZeroValid, SCHEMA_VERSION};

    #[test]
    fn samples_of_a_foreign_schema_are_dropped_and_counted() {
        let options = IpcOptions::isolated_for_test("foreign-sample");
        {
            let ipc = Ipc::new(&options, crate::Role::Executor).unwrap();
            let mut publisher = ipc.publisher::<ExecutorStateTopic>().unwrap();
            let mut subscriber = ipc.subscriber::<ExecutorStateTopic>().unwrap();
            // A writer that bypasses the header stamping, as a foreign build would.
            let mut sample = publisher.port.loan_uninit().unwrap();
            let payload = ExecutorState::zero_in_place(sample.payload_mut());
            payload.header.schema_version = SCHEMA_VERSION + 1;
            unsafe { sample.assume_init() }.send().unwrap();
            publisher.send_with(5, |s| s.tick = 7).unwrap();
            let latest = subscriber.latest().unwrap().unwrap();
            assert_eq!(latest.tick, 7);
            assert_eq!(subscriber.foreign_schema_samples(), 1);
        }
        cleanup_domain(&options).unwrap();
    }
}
