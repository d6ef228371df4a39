//! "Latest value" services: the model (with its change event) and the status.

use std::fmt::Debug;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use shm_types::{service_names, ModelSnapshot};

use super::config::{ipc_err, IpcError, IpcNode};
use super::services;

/// Publishes values of which only the newest matters; late subscribers get it on connect.
pub struct LatestPublisher<T: ZeroCopySend + Debug + Copy + 'static> {
    service: String,
    publisher: Publisher<ipc::Service, T, ()>,
}

impl<T: ZeroCopySend + Debug + Copy + 'static> LatestPublisher<T> {
    /// Opens (or creates) `service` and a publisher on it.
    pub fn new(node: &IpcNode, service: &str) -> Result<Self, IpcError> {
        let publisher = services::latest::<T>(node, service)?
            .publisher_builder()
            .create()
            .map_err(ipc_err(format!("create publisher on {service}")))?;
        Ok(Self { service: service.into(), publisher })
    }

    /// Publishes `value`.
    pub fn publish(&self, value: &T) -> Result<(), IpcError> {
        let sample =
            self.publisher.loan_uninit().map_err(ipc_err(format!("loan sample on {}", self.service)))?;
        sample.write_payload(*value).send().map_err(ipc_err(format!("send on {}", self.service)))?;
        Ok(())
    }

    /// Connects subscribers that appeared since the last tick and delivers them the history.
    pub fn tick(&self) -> Result<(), IpcError> {
        self.publisher
            .update_connections()
            .map_err(ipc_err(format!("update connections on {}", self.service)))
    }
}

/// Reads the newest value of a [`LatestPublisher`]'s service.
pub struct LatestSubscriber<T: ZeroCopySend + Debug + Copy + 'static> {
    service: String,
    subscriber: Subscriber<ipc::Service, T, ()>,
}

impl<T: ZeroCopySend + Debug + Copy + 'static> LatestSubscriber<T> {
    /// Opens (or creates) `service` and a subscriber on it.
    pub fn new(node: &IpcNode, service: &str) -> Result<Self, IpcError> {
        let subscriber = services::latest::<T>(node, service)?
            .subscriber_builder()
            .create()
            .map_err(ipc_err(format!("create subscriber on {service}")))?;
        Ok(Self { service: service.into(), subscriber })
    }

    /// The newest value received since the last call, if any.
    pub fn latest(&self) -> Result<Option<T>, IpcError> {
        let mut newest = None;
        while let Some(sample) =
            self.subscriber.receive().map_err(ipc_err(format!("receive on {}", self.service)))?
        {
            newest = Some(*sample.payload());
        }
        Ok(newest)
    }
}

/// Publishes the active model and notifies the "model changed" event with it.
pub struct ModelPublisher {
    latest: LatestPublisher<ModelSnapshot>,
    notifier: Notifier<ipc::Service>,
}

impl ModelPublisher {
    /// Opens the model service and its change event.
    pub fn new(node: &IpcNode) -> Result<Self, IpcError> {
        let notifier = services::model_changed(node)?
            .notifier_builder()
            .create()
            .map_err(ipc_err(format!("create notifier on {}", service_names::MODEL_CHANGED)))?;
        Ok(Self { latest: LatestPublisher::new(node, service_names::MODEL)?, notifier })
    }

    /// Publishes `model`, then wakes controllers waiting for a change.
    pub fn publish(&self, model: &ModelSnapshot) -> Result<(), IpcError> {
        self.latest.publish(model)?;
        self.notifier.notify().map_err(ipc_err(format!("notify {}", service_names::MODEL_CHANGED)))?;
        Ok(())
    }

    /// See [`LatestPublisher::tick`].
    pub fn tick(&self) -> Result<(), IpcError> {
        self.latest.tick()?;
        self.notifier
            .update_connections()
            .map_err(ipc_err(format!("update connections on {}", service_names::MODEL_CHANGED)))
    }
}

/// A controller's view of the model: the newest snapshot, and a wait for the next one.
pub struct ModelWatcher {
    latest: LatestSubscriber<ModelSnapshot>,
    listener: Listener<ipc::Service>,
}

impl ModelWatcher {
    /// Opens the model service and its change event.
    pub fn new(node: &IpcNode) -> Result<Self, IpcError> {
        let listener = services::model_changed(node)?
            .listener_builder()
            .create()
            .map_err(ipc_err(format!("create listener on {}", service_names::MODEL_CHANGED)))?;
        Ok(Self { latest: LatestSubscriber::new(node, service_names::MODEL)?, listener })
    }

    /// The newest model received since the last call, if any.
    pub fn latest(&self) -> Result<Option<ModelSnapshot>, IpcError> {
        self.latest.latest()
    }

    /// Blocks until the daemon signals a new model (or `timeout`), then returns the newest
    /// model received, if any.
    pub fn wait_for_change(&self, timeout: Duration) -> Result<Option<ModelSnapshot>, IpcError> {
        self.listener
            .timed_wait(|_| {}, timeout)
            .map_err(ipc_err(format!("wait on {}", service_names::MODEL_CHANGED)))?;
        self.latest()
    }
}
