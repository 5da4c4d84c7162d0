//! The typed publisher: it owns the header of every sample it sends (sequence, time, schema
//! version), builds the payload in shared memory and counts failed sends for health.

use iceoryx2::port::publisher::Publisher as Iox2Publisher;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use std::fmt;

use super::{connect_error, ConnectError, HasHeader, Ipc, SendError};
use crate::services::{Qos, Topic};
use crate::{SampleHeader, ZeroValid};

impl Ipc {
    /// A publisher of topic `T`.
    pub fn publisher<T: Topic>(&self) -> Result<Publisher<T::Payload>, ConnectError> {
        self.publisher_on(&T::service_name(&self.options.service_prefix), T::QOS)
    }

    /// A publisher on an explicitly named service (health services are named per role).
    pub fn publisher_on<P>(&self, service: &str, qos: Qos) -> Result<Publisher<P>, ConnectError>
    where
        P: fmt::Debug + ZeroCopySend + ZeroValid + 'static,
    {
        let factory = self.open::<P>(service, qos)?;
        let port = factory
            .publisher_builder()
            .create()
            .map_err(|e| connect_error(service, format!("{e:?}")))?;
        Ok(Publisher {
            port,
            service: service.to_string(),
            next_seq: 1,
            send_failures: 0,
            _factory: factory,
        })
    }
}

/// A typed publisher that stamps every sample's [`SampleHeader`] and counts failed sends.
pub struct Publisher<P: fmt::Debug + ZeroCopySend + 'static> {
    // The subscriber tests write foreign samples through it.
    pub(super) port: Iox2Publisher<ipc::Service, P, ()>,
    service: String,
    next_seq: u64,
    send_failures: u64,
    // Keeps the service open as long as the port lives.
    _factory: PortFactory<ipc::Service, P, ()>,
}

impl<P> Publisher<P>
where
    P: fmt::Debug + ZeroCopySend + ZeroValid + HasHeader + 'static,
{
    /// Loans a sample, zeroes it in place, stamps the header (`seq`, `t_ns`, schema version),
    /// lets `fill` write the payload and sends it. Returns the sequence number sent.
    ///
    /// The sample is built in shared memory: nothing of the payload's size touches the stack.
    pub fn send_with(&mut self, t_ns: u64, fill: impl FnOnce(&mut P)) -> Result<u64, SendError> {
        match self.send_if(t_ns, |p| {
            fill(p);
            Ok::<(), std::convert::Infallible>(())
        }) {
            Ok(Ok(seq)) => Ok(seq),
            Ok(Err(never)) => match never {},
            Err(e) => Err(e),
        }
    }

    /// Like [`Publisher::send_with`], but `fill` may refuse (bad input data): then nothing is
    /// sent, the loan goes back to the pool and its error is returned as `Ok(Err(_))`.
    pub fn send_if<E>(
        &mut self,
        t_ns: u64,
        fill: impl FnOnce(&mut P) -> Result<(), E>,
    ) -> Result<Result<u64, E>, SendError> {
        let seq = self.next_seq;
        let mut refused = None;
        let result = (|| {
            let mut sample = self
                .port
                .loan_uninit()
                .map_err(|e| format!("loan: {e:?}"))?;
            let payload = P::zero_in_place(sample.payload_mut());
            *payload.header_mut() = SampleHeader::new(seq, t_ns);
            if let Err(e) = fill(payload) {
                refused = Some(e);
                return Ok(0);
            }
            // The header is the writer's: `fill` may not fake another schema or sequence.
            *payload.header_mut() = SampleHeader::new(seq, payload.header().t_ns);
            // SAFETY: zero_in_place initialised every byte of the payload.
            let sample = unsafe { sample.assume_init() };
            sample.send().map_err(|e| format!("send: {e:?}"))
        })();
        match (result, refused) {
            (Ok(_), Some(e)) => Ok(Err(e)),
            (Ok(_), None) => {
                self.next_seq += 1;
                Ok(Ok(seq))
            }
            (Err(reason), _) => {
                self.send_failures += 1;
                Err(SendError {
                    service: self.service.clone(),
                    reason,
                })
            }
        }
    }

    /// Connects subscribers that appeared since the last send and hands them the history
    /// (the last sample). iceoryx2 does this only inside `send`, so a publisher that sends
    /// rarely (instructions) must call this every cycle or late joiners — a restarted policy,
    /// a recorder — see nothing until the next send. Cheap when nothing changed.
    pub fn update_connections(&self) -> Result<(), SendError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.port.update_connections().map_err(|e| SendError {
            service: self.service.clone(),
            reason: format!("update connections: {e:?}"),
        })
    }

    /// Sequence number of the next sample.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// Sends that failed since the publisher was created.
    pub fn send_failures(&self) -> u64 {
        self.send_failures
    }

    pub fn service(&self) -> &str {
        &self.service
    }
}
