//! Opening (or creating) a service the eatr way: the QoS of [`crate::services`] and the schema
//! version as a service attribute, so a role of another build is refused at connect time with
//! both versions named, instead of misreading samples later.

use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use std::fmt;

use super::{ConnectError, ConnectErrorKind, Ipc};
use crate::services::Qos;
use crate::SCHEMA_VERSION;

/// Service attribute holding the schema version the service was created with.
pub const SCHEMA_VERSION_ATTRIBUTE: &str = "eatr.schema_version";

impl Ipc {
    pub(super) fn open<P>(
        &self,
        service: &str,
        qos: Qos,
    ) -> Result<PortFactory<ipc::Service, P, ()>, ConnectError>
    where
        P: fmt::Debug + ZeroCopySend + 'static,
    {
        let name = valid_service_name(service)?;
        with_qos(
            self.node.service_builder(&name).publish_subscribe::<P>(),
            qos,
        )
        .open_or_create_with_attributes(&schema_verifier())
        .map_err(|e| self.open_failed(service, &name, e))
    }

    /// The error of a failed open-or-create, with the found schema version on a mismatch.
    pub(super) fn open_failed(
        &self,
        service: &str,
        name: &ServiceName,
        error: PublishSubscribeOpenOrCreateError,
    ) -> ConnectError {
        let kind = match error {
            PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(open) => {
                open_error_kind(open, || self.schema_version_of(name))
            }
            other => ConnectErrorKind::Iceoryx2(format!("{other:?}")),
        };
        ConnectError {
            service: service.to_string(),
            kind,
        }
    }

    /// The schema version an existing service was created with.
    fn schema_version_of(&self, name: &ServiceName) -> Option<String> {
        let details = ipc::Service::details(name, &self.config, MessagingPattern::PublishSubscribe)
            .ok()??;
        let value = details
            .static_details
            .attributes()
            .key_value(&schema_key(), 0)?
            .to_string();
        Some(value)
    }
}

pub(crate) fn valid_service_name(service: &str) -> Result<ServiceName, ConnectError> {
    service.try_into().map_err(|_| ConnectError {
        service: service.to_string(),
        kind: ConnectErrorKind::InvalidName,
    })
}

/// Applies eatr's QoS to a publish-subscribe service builder.
pub(super) fn with_qos<P, H>(
    builder: iceoryx2::service::builder::publish_subscribe::Builder<P, H, ipc::Service>,
    qos: Qos,
) -> iceoryx2::service::builder::publish_subscribe::Builder<P, H, ipc::Service>
where
    P: fmt::Debug + iceoryx2::prelude::IceoryxSend + ?Sized,
    H: fmt::Debug + ZeroCopySend,
{
    builder
        .enable_safe_overflow(qos.safe_overflow)
        .history_size(qos.history_size)
        .subscriber_max_buffer_size(qos.subscriber_buffer)
        .max_publishers(qos.max_publishers)
        .max_subscribers(qos.max_subscribers)
        .max_nodes(qos.max_nodes)
}

/// The attribute verifier every eatr service is opened with (its schema version).
pub(crate) fn schema_verifier() -> AttributeVerifier {
    AttributeVerifier::new()
        .require(&schema_key(), &schema_value())
        .expect("one attribute fits")
}

fn schema_key() -> AttributeKey {
    SCHEMA_VERSION_ATTRIBUTE
        .try_into()
        .expect("attribute key is a valid fixed string")
}

fn schema_value() -> AttributeValue {
    SCHEMA_VERSION
        .to_string()
        .as_str()
        .try_into()
        .expect("a u32 fits an attribute value")
}

fn open_error_kind(
    error: PublishSubscribeOpenError,
    found_schema: impl FnOnce() -> Option<String>,
) -> ConnectErrorKind {
    use PublishSubscribeOpenError as E;
    match error {
        E::IncompatibleAttributes => ConnectErrorKind::SchemaMismatch {
            found: found_schema(),
        },
        E::IncompatibleTypes | E::IncompatibleMessagingPattern => {
            ConnectErrorKind::IncompatibleTypes
        }
        E::DoesNotSupportRequestedMinBufferSize
        | E::DoesNotSupportRequestedMinHistorySize
        | E::DoesNotSupportRequestedMinSubscriberBorrowedSamples
        | E::DoesNotSupportRequestedAmountOfPublishers
        | E::DoesNotSupportRequestedAmountOfSubscribers
        | E::DoesNotSupportRequestedAmountOfNodes
        | E::IncompatibleOverflowBehavior => {
            ConnectErrorKind::IncompatibleQos(format!("{error:?}"))
        }
        E::ExceedsMaxNumberOfNodes => ConnectErrorKind::Full(format!("{error:?}")),
        other => ConnectErrorKind::Iceoryx2(format!("{other:?}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ipc::{cleanup_domain, IpcOptions};
    use crate::services::{ExecutorStateTopic, Topic};
    use crate::ExecutorState;

    #[test]
    fn a_service_of_another_schema_version_is_refused_with_both_versions() {
        let options = IpcOptions::isolated_for_test("schema-mismatch");
        {
            let config = options.iceoryx2_config().unwrap();
            let node = NodeBuilder::new()
                .signal_handling_mode(SignalHandlingMode::Disabled)
                .config(&config)
                .create::<ipc::Service>()
                .unwrap();
            let name = ExecutorStateTopic::service_name(&options.service_prefix);
            let qos = ExecutorStateTopic::QOS;
            let _foreign = node
                .service_builder(&name.as_str().try_into().unwrap())
                .publish_subscribe::<ExecutorState>()
                .enable_safe_overflow(qos.safe_overflow)
                .history_size(qos.history_size)
                .subscriber_max_buffer_size(qos.subscriber_buffer)
                .max_publishers(qos.max_publishers)
                .max_subscribers(qos.max_subscribers)
                .max_nodes(qos.max_nodes)
                .create_with_attributes(
                    &AttributeSpecifier::new()
                        .define(&schema_key(), &"999".try_into().unwrap())
                        .unwrap(),
                )
                .unwrap();
            let ipc = Ipc::new(&options, crate::Role::Executor).unwrap();
            let err = match ipc.subscriber::<ExecutorStateTopic>() {
                Err(e) => e,
                Ok(_) => panic!("a foreign schema must be refused"),
            };
            assert_eq!(
                err.kind,
                ConnectErrorKind::SchemaMismatch {
                    found: Some("999".into())
                }
            );
            let message = err.to_string();
            assert!(message.contains("schema_version 999"), "{message}");
            assert!(
                message.contains(&format!("speaks {SCHEMA_VERSION}")),
                "{message}"
            );
        }
        cleanup_domain(&options).unwrap();
    }
}
