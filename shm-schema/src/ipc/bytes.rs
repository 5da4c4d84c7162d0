//! Byte messages of variable length (encoded images, recordings, benchmarks): the payload is a
//! slice, so the [`SampleHeader`] travels in iceoryx2's user header instead.

use iceoryx2::port::publisher::Publisher as Iox2Publisher;
use iceoryx2::port::subscriber::Subscriber as Iox2Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use super::open::with_qos;
use super::{
    connect_error, schema_verifier, valid_service_name, ConnectError, Ipc, ReceiveError, SendError,
};
use crate::services::Qos;
use crate::SampleHeader;

impl Ipc {
    /// A publisher of byte messages of up to `max_len` bytes, each with a [`SampleHeader`]
    /// (for encoded images, recordings and benchmarks).
    pub fn bytes_publisher(
        &self,
        service: &str,
        max_len: usize,
        qos: Qos,
    ) -> Result<BytesPublisher, ConnectError> {
        let factory = self.open_bytes(service, qos)?;
        let port = factory
            .publisher_builder()
            .initial_max_slice_len(max_len)
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| connect_error(service, format!("{e:?}")))?;
        Ok(BytesPublisher {
            port,
            service: service.to_string(),
            max_len,
            next_seq: 1,
            _factory: factory,
        })
    }

    /// A subscriber of byte messages.
    pub fn bytes_subscriber(
        &self,
        service: &str,
        qos: Qos,
    ) -> Result<BytesSubscriber, ConnectError> {
        let factory = self.open_bytes(service, qos)?;
        let port = factory
            .subscriber_builder()
            .create()
            .map_err(|e| connect_error(service, format!("{e:?}")))?;
        Ok(BytesSubscriber {
            port,
            service: service.to_string(),
            _factory: factory,
        })
    }

    fn open_bytes(
        &self,
        service: &str,
        qos: Qos,
    ) -> Result<PortFactory<ipc::Service, [u8], SampleHeader>, ConnectError> {
        let name = valid_service_name(service)?;
        let builder = self
            .node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<SampleHeader>();
        with_qos(builder, qos)
            .open_or_create_with_attributes(&schema_verifier())
            .map_err(|e| self.open_failed(service, &name, e))
    }
}

/// Publishes byte messages with a [`SampleHeader`] in iceoryx2's user header.
pub struct BytesPublisher {
    port: Iox2Publisher<ipc::Service, [u8], SampleHeader>,
    service: String,
    max_len: usize,
    next_seq: u64,
    _factory: PortFactory<ipc::Service, [u8], SampleHeader>,
}

impl BytesPublisher {
    /// Loans `len` bytes, lets `produce` write them in shared memory (zero-copy: nothing is
    /// copied afterwards), stamps the header with `t_ns()` and sends.
    pub fn send_produced(
        &mut self,
        len: usize,
        produce: impl FnOnce(&mut [u8]),
        t_ns: impl FnOnce() -> u64,
    ) -> Result<u64, SendError> {
        let error = |reason: String| SendError {
            service: self.service.clone(),
            reason,
        };
        if len > self.max_len {
            return Err(error(format!(
                "{len} bytes exceed the publisher's maximum of {}",
                self.max_len
            )));
        }
        let seq = self.next_seq;
        let mut sample = self
            .port
            .loan_slice_uninit(len)
            .map_err(|e| error(format!("loan: {e:?}")))?;
        // SAFETY: the loaned slice is valid for `len` bytes; zeroing initialises every byte.
        let mut sample = unsafe {
            std::ptr::write_bytes(sample.payload_mut().as_mut_ptr(), 0, len);
            sample.assume_init()
        };
        produce(sample.payload_mut());
        *sample.user_header_mut() = SampleHeader::new(seq, t_ns());
        sample.send().map_err(|e| error(format!("send: {e:?}")))?;
        self.next_seq += 1;
        Ok(seq)
    }
}

/// Receives byte messages.
pub struct BytesSubscriber {
    port: Iox2Subscriber<ipc::Service, [u8], SampleHeader>,
    service: String,
    _factory: PortFactory<ipc::Service, [u8], SampleHeader>,
}

impl BytesSubscriber {
    /// Calls `visit(header, bytes)` for the next waiting message in place; `Ok(false)` when
    /// none waits. Messages of another schema version are skipped.
    pub fn receive_with(
        &mut self,
        visit: impl FnOnce(&SampleHeader, &[u8]),
    ) -> Result<bool, ReceiveError> {
        loop {
            let sample = self.port.receive().map_err(|e| ReceiveError {
                service: self.service.clone(),
                reason: format!("{e:?}"),
            })?;
            match sample {
                None => return Ok(false),
                Some(sample) if sample.user_header().is_current() => {
                    visit(sample.user_header(), sample.payload());
                    return Ok(true);
                }
                Some(_) => continue,
            }
        }
    }
}
