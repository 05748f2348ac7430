//! The testbed's transport: thin typed wrappers over iceoryx2 0.10 `ipc::Service` publish-subscribe,
//! each topic paired with an event service of the same name so a publish wakes the subscribers' WaitSet.
//! The testbed's topics are the edges of [`crate::topology`].
//!
//! Each run gets its own iceoryx2 prefix and root path derived from a run id, so runs (and tests) in
//! parallel never see each other's services (the run's identity, root path and cleanup: [`crate::runs`]).

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::*;
use std::fmt::Debug;
use std::time::Duration;

/// A transport failure, with what was being done.
#[derive(Debug)]
pub struct BusError(pub String);

impl std::fmt::Display for BusError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BusError {}

fn err<E: Debug>(what: &str) -> impl FnOnce(E) -> BusError + '_ {
    move |e| BusError(format!("{what}: {e:?}"))
}

/// One process's connection to a run.
pub struct Bus {
    node: Node<ipc::Service>,
}

/// How a topic is dimensioned.
#[derive(Debug, Clone, Copy)]
pub struct TopicOpts {
    /// Samples a late-joining subscriber receives.
    pub history: usize,
    /// Samples each subscriber can hold unread.
    pub buffer: usize,
}

impl Default for TopicOpts {
    fn default() -> Self {
        TopicOpts {
            history: 1,
            buffer: 64,
        }
    }
}

impl Bus {
    /// Join run `run_id` as node `name`.
    pub fn open(run_id: &str, name: &str) -> Result<Bus, BusError> {
        // iceoryx2's own warnings (no config file, races while cleaning a dead node's files) are noise
        // here: our processes report what matters as events
        set_log_level(LogLevel::Error);
        let mut config = Config::global_config().clone();
        let prefix = format!("cmt_{run_id}_");
        config.global.prefix = FileName::new(prefix.as_bytes()).map_err(err("run prefix"))?;
        // the root path is made (and owned) by the run's supervisor: a process joining a run that is
        // over must not make it again
        let root = crate::runs::run_root(run_id);
        if !std::path::Path::new(&root).is_dir() {
            return Err(BusError(format!(
                "run {run_id}: no root path {root} (the run is over)"
            )));
        }
        config
            .global
            .set_root_path(&Path::new(root.as_bytes()).map_err(err("root path"))?);
        let node = NodeBuilder::new()
            .name(&NodeName::new(name).map_err(err("node name"))?)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(err("node creation"))?;
        crate::runs::restrict_shm_files(run_id);
        Ok(Bus { node })
    }

    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    fn name(topic: &str) -> Result<ServiceName, BusError> {
        ServiceName::new(topic).map_err(err("service name"))
    }

    fn pubsub<T: ZeroCopySend + Debug + 'static>(
        &self,
        topic: &str,
        o: TopicOpts,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
        BusError,
    > {
        self.node
            .service_builder(&Self::name(topic)?)
            .publish_subscribe::<T>()
            .history_size(o.history)
            .subscriber_max_buffer_size(o.buffer)
            .max_publishers(8)
            .max_subscribers(16)
            .max_nodes(32)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(err(topic))
    }

    fn event(
        &self,
        topic: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, BusError> {
        self.node
            .service_builder(&Self::name(topic)?)
            .event()
            .max_notifiers(16)
            .max_listeners(16)
            .max_nodes(32)
            .open_or_create()
            .map_err(err(topic))
    }

    pub fn publisher<T: ZeroCopySend + Copy + Debug + 'static>(
        &self,
        topic: &str,
        o: TopicOpts,
    ) -> Result<Publisher<T>, BusError> {
        let p = self
            .pubsub::<T>(topic, o)?
            .publisher_builder()
            .create()
            .map_err(err(topic))?;
        let n = self
            .event(topic)?
            .notifier_builder()
            .create()
            .map_err(err(topic))?;
        Ok(Publisher {
            held: std::cell::RefCell::new(None),
            p,
            n,
        })
    }

    pub fn subscriber<T: ZeroCopySend + Copy + Debug + 'static>(
        &self,
        topic: &str,
        o: TopicOpts,
    ) -> Result<Subscriber<T>, BusError> {
        let s = self
            .pubsub::<T>(topic, o)?
            .subscriber_builder()
            .create()
            .map_err(err(topic))?;
        Ok(Subscriber {
            l: std::cell::OnceCell::new(),
            ev: self.event(topic)?,
            topic: topic.to_string(),
            s,
        })
    }

    /// Remove the resources of nodes whose processes died (iceoryx2 only notices dead processes when
    /// someone asks). Returns (cleaned, failed).
    pub fn cleanup_dead_nodes(&self) -> (u64, u64) {
        let s = self.node.try_cleanup_dead_nodes();
        (s.cleanups, s.failed_cleanups)
    }
}

/// A loaned sample not yet written.
type Loan<T> =
    iceoryx2::sample_mut_uninit::SampleMutUninit<ipc::Service, std::mem::MaybeUninit<T>, ()>;

/// Typed publisher that wakes the topic's listeners after each send.
pub struct Publisher<T: ZeroCopySend + Debug + 'static> {
    // dropped before the port it was loaned from
    held: std::cell::RefCell<Option<Loan<T>>>,
    p: IoxPublisher<ipc::Service, T, ()>,
    n: Notifier<ipc::Service>,
}

impl<T: ZeroCopySend + Copy + Debug + 'static> Publisher<T> {
    pub fn send(&self, v: T) -> Result<(), BusError> {
        self.put(v)?;
        self.n.notify().map_err(err("notify"))?;
        Ok(())
    }

    /// Publish without waking the listeners (busy-polling consumers).
    pub fn send_quiet(&self, v: T) -> Result<(), BusError> {
        self.put(v)
    }

    /// Wake the listeners without publishing (after [`Publisher::send_quiet`]s, at a moment that suits).
    pub fn notify(&self) -> Result<(), BusError> {
        self.n.notify().map(|_| ()).map_err(err("notify"))
    }

    /// Write `v` into the sample [`Publisher::prepare`] loaned, or a fresh loan, and deliver it.
    fn put(&self, v: T) -> Result<(), BusError> {
        match self.held.borrow_mut().take() {
            Some(loan) => loan
                .write_payload(v)
                .send()
                .map(|_| ())
                .map_err(err("send")),
            None => self.p.send_copy(v).map(|_| ()).map_err(err("send")),
        }
    }

    /// Loan the next send's sample now and write over its memory, so that the send (in a cycle's
    /// critical path) finds the shared-memory chunk in this CPU's cache and TLB instead of cold from
    /// the subscriber's CPU. Holds at most one loan; a failed loan is no error (the send loans then).
    pub fn prepare(&self) {
        let mut held = self.held.borrow_mut();
        if held.is_none() {
            if let Ok(mut loan) = self.p.loan_uninit() {
                let m = loan.payload_mut();
                // SAFETY: the pointer covers exactly the `MaybeUninit<T>` payload this loan owns
                // (size_of::<T>() bytes, aligned for T); any byte pattern is a valid MaybeUninit.
                unsafe { std::ptr::write_bytes(m.as_mut_ptr().cast::<u8>(), 0, size_of::<T>()) };
                *held = Some(loan);
            }
        }
    }

    /// Connect subscribers that joined since the last send and hand them the history, without waking
    /// them (cheap when nothing changed: for publishers that send rarely, called every cycle).
    pub fn connect(&self) {
        use iceoryx2::port::update_connections::UpdateConnections;
        let _ = self.p.update_connections();
    }

    /// Connect subscribers that joined since the last send, hand them the history, and wake them.
    pub fn update_connections(&self) {
        use iceoryx2::port::update_connections::UpdateConnections;
        let _ = self.p.update_connections();
        let _ = self.n.notify();
    }
}

/// Typed subscriber with the topic's listener (for a WaitSet). The listener is made on first use
/// ([`Subscriber::listener`], [`Subscriber::wait_notified`]): every listener of a topic costs each of
/// its publishers' sends a system call, so a subscriber that only polls (the recorder's plant states and
/// timing records, the supervisor's copies) has none.
pub struct Subscriber<T: ZeroCopySend + Debug + 'static> {
    l: std::cell::OnceCell<Listener<ipc::Service>>,
    ev: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
    topic: String,
    s: IoxSubscriber<ipc::Service, T, ()>,
}

impl<T: ZeroCopySend + Copy + Debug + 'static> Subscriber<T> {
    /// Next unread sample, copied out.
    pub fn recv(&self) -> Result<Option<T>, BusError> {
        Ok(self
            .s
            .receive()
            .map_err(err("receive"))?
            .map(|s| *s.payload()))
    }

    /// Drain pending wake-up notifications (call before reading, so a WaitSet does not fire again for
    /// data already consumed).
    pub fn clear_wakeups(&self) {
        if let Some(l) = self.l.get() {
            let _ = l.try_wait(|_| {});
        }
    }

    /// The topic's listener, made now if this subscriber has none yet (notifications sent before
    /// are not seen: read the topic after attaching it).
    pub fn listener(&self) -> Result<&Listener<ipc::Service>, BusError> {
        if let Some(l) = self.l.get() {
            return Ok(l);
        }
        let l = self
            .ev
            .listener_builder()
            .create()
            .map_err(err(&self.topic))?;
        Ok(self.l.get_or_init(|| l))
    }

    /// Block until the topic's publisher notifies or `timeout` passes (a signal also ends the wait);
    /// without a listener (it could not be made) just sleep for `timeout`.
    pub fn wait_notified(&self, timeout: Duration) {
        match self.listener() {
            Ok(l) => {
                let _ = l.timed_wait(|_| {}, timeout);
            }
            Err(_) => std::thread::sleep(timeout),
        }
    }
}

/// Outcome of waiting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// Something was published on an attached topic.
    Data,
    /// The timeout passed.
    Timeout,
    /// SIGTERM/SIGINT: stop.
    Terminate,
}

/// A WaitSet that honours SIGTERM/SIGINT as termination requests.
pub fn waitset() -> Result<WaitSet<ipc::Service>, BusError> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<ipc::Service>()
        .map_err(err("waitset"))
}

/// Wait until an attachment of `ws` fires or `timeout` passes. `Interrupt` (e.g. after SIGSTOP/SIGCONT)
/// is reported as a timeout so callers simply re-check their clock and keep looping.
pub fn wait(ws: &WaitSet<ipc::Service>, timeout: Duration) -> Result<Wake, BusError> {
    let mut got = false;
    let r = ws
        .wait_and_process_once_with_timeout(
            |_id| {
                got = true;
                CallbackProgression::Continue
            },
            timeout,
        )
        .map_err(err("waitset wait"))?;
    Ok(match r {
        WaitSetRunResult::TerminationRequest => Wake::Terminate,
        _ if got => Wake::Data,
        _ => Wake::Timeout,
    })
}

pub use iceoryx2::waitset::WaitSetRunResult;
