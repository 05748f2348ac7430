//! A process's ports, opened from the topology's edges: publishers (with the link faults of their
//! link, if any), and the epoch-keyed inputs a task waits for.

use crate::bus::{Bus, TopicOpts};
use crate::bus::{BusError, Publisher, Subscriber};
use crate::faults::{FaultSpec, Faultable, LinkFaults};
use crate::inbox::{EpochInbox, Epoched};
use crate::topology::{Edge, Party, Role};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{ipc, ZeroCopySend};
use std::fmt::Debug;
use std::rc::Rc;

/// The ports a process may open: only the edges the topology gives it.
pub struct Ports<'a> {
    pub bus: &'a Bus,
    pub me: Party,
}

fn opts<T>(e: &Edge<T>) -> TopicOpts {
    TopicOpts {
        history: e.spec.history,
        buffer: e.spec.buffer,
    }
}

impl<'a> Ports<'a> {
    pub fn new(bus: &'a Bus, me: Party) -> Ports<'a> {
        Ports { bus, me }
    }

    /// Refuse a port the topology does not give this process.
    fn check(&self, parties: &[Party], what: &str, topic: &str) -> Result<(), BusError> {
        if parties.contains(&self.me) {
            return Ok(());
        }
        Err(BusError(format!(
            "{}: {what} {topic} is not in the topology (src/topology.rs)",
            self.me.name()
        )))
    }

    pub fn publisher<T: ZeroCopySend + Copy + Debug + 'static>(
        &self,
        e: &Edge<T>,
    ) -> Result<Publisher<T>, BusError> {
        self.check(e.spec.from, "publishing", e.spec.topic)?;
        self.bus.publisher(e.spec.topic, opts(e))
    }

    pub fn subscriber<T: ZeroCopySend + Copy + Debug + 'static>(
        &self,
        e: &Edge<T>,
    ) -> Result<Subscriber<T>, BusError> {
        self.check(e.spec.to, "subscribing to", e.spec.topic)?;
        self.bus.subscriber(e.spec.topic, opts(e))
    }

    /// The latest sample of `e`, waited for up to 300 ms (the supervisor's copy of the state a
    /// restarted service resumes from).
    pub fn latest<T: ZeroCopySend + Copy + Debug + 'static>(
        &self,
        e: &Edge<T>,
    ) -> Result<Option<T>, BusError> {
        let sub = self.subscriber(e)?;
        let until = super::clock::now_ns() + 300_000_000;
        let mut last = None;
        while last.is_none() && super::clock::now_ns() < until {
            while let Ok(Some(x)) = sub.recv() {
                last = Some(x);
            }
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
        Ok(last)
    }

    /// The publisher of a link, wrapped in the link's faults.
    pub fn link<T: Faultable + ZeroCopySend + Debug + 'static>(
        &self,
        e: &Edge<T>,
    ) -> Result<LinkPublisher<T>, BusError> {
        let link = e
            .spec
            .link
            .ok_or_else(|| BusError(format!("{}: no link faults act on it", e.spec.topic)))?;
        Ok(LinkPublisher {
            port: self.publisher(e)?,
            faults: LinkFaults::new(link),
        })
    }

    /// An input a task waits for, epoch by epoch, published by `producer`.
    pub fn input<T: Epoched + ZeroCopySend + Debug + 'static>(
        &self,
        e: &Edge<T>,
        producer: Role,
    ) -> Result<Input<T>, BusError> {
        Ok(Input {
            sub: Rc::new(self.subscriber(e)?),
            inbox: EpochInbox::default(),
            gaps: SeqGaps::default(),
            producer,
        })
    }
}

/// What a [`LinkPublisher::send`] sent.
pub struct Sent {
    /// Samples that went out (none: dropped or held).
    pub count: usize,
    /// When the sending began (CLOCK_MONOTONIC ns).
    pub at: i64,
}

/// A publisher whose link faults (drop, delay, duplicate, reorder, corrupt) act on what it sends, as
/// they act on the same link in `cmt sim`.
pub struct LinkPublisher<T: Faultable + ZeroCopySend + Debug + 'static> {
    port: Publisher<T>,
    faults: LinkFaults<T>,
}

impl<T: Faultable + ZeroCopySend + Debug + 'static> LinkPublisher<T> {
    /// Arm a fault if it concerns this link.
    pub fn arm(&mut self, f: &FaultSpec) -> bool {
        self.faults.arm(f)
    }

    /// Send epoch `k`'s message through the link's faults.
    pub fn send(&mut self, m: T, k: u64) -> Result<Sent, BusError> {
        let out = self.faults.outgoing(m, k);
        let at = super::clock::now_ns();
        for x in &out {
            self.port.send(*x)?;
        }
        Ok(Sent {
            count: out.len(),
            at,
        })
    }
}

impl<T: Faultable + ZeroCopySend + Debug + 'static> std::ops::Deref for LinkPublisher<T> {
    type Target = Publisher<T>;
    fn deref(&self) -> &Publisher<T> {
        &self.port
    }
}

/// Counts messages lost on a link from the publisher's sequence numbers.
#[derive(Default)]
pub struct SeqGaps {
    last: Option<u64>,
    lost: u64,
}

impl SeqGaps {
    fn see(&mut self, seq: u64) {
        if let Some(l) = self.last {
            if seq > l + 1 {
                self.lost += seq - l - 1;
            }
        }
        if self.last.is_none_or(|l| seq > l) {
            self.last = Some(seq);
        }
    }

    fn take(&mut self) -> u32 {
        let n = self.lost.min(u32::MAX as u64) as u32;
        self.lost = 0;
        n
    }
}

/// Something whose notifications wake a waiting task.
pub trait WakeSource {
    fn listener(&self) -> Result<&Listener<ipc::Service>, BusError>;
}

impl<T: ZeroCopySend + Copy + Debug + 'static> WakeSource for Subscriber<T> {
    fn listener(&self) -> Result<&Listener<ipc::Service>, BusError> {
        Subscriber::listener(self)
    }
}

/// An input a task consumes epoch by epoch: the samples that have come, by epoch, and the ones lost on
/// the way (sequence gaps).
pub struct Input<T: Epoched + ZeroCopySend + Debug + 'static> {
    sub: Rc<Subscriber<T>>,
    inbox: EpochInbox<T>,
    gaps: SeqGaps,
    producer: Role,
}

impl<T: Epoched + ZeroCopySend + Debug + 'static> Input<T> {
    /// Read what has come for epoch `k` or later (`clear`: drain the wake-ups too, unless the task
    /// busy-polls).
    pub fn drain(&mut self, k: u64, clear: bool) -> Result<(), BusError> {
        if clear {
            self.sub.clear_wakeups();
        }
        while let Some(m) = self.sub.recv()? {
            self.gaps.see(m.seq());
            self.inbox.put_from(m, k);
        }
        Ok(())
    }

    /// Is epoch `k`'s sample there, or known lost (`finished`: its producer has finished cycle `k`)?
    pub fn complete(&self, k: u64, finished: impl Fn(Role, u64) -> bool) -> bool {
        self.inbox.has(k) || finished(self.producer, k)
    }

    pub fn get(&self, k: u64) -> Option<&T> {
        self.inbox.get(k)
    }

    /// Epoch `k`'s sample, if it came; older ones are forgotten.
    pub fn take(&mut self, k: u64) -> Option<T> {
        self.inbox.take(k)
    }

    /// Samples lost since the last call.
    pub fn lost(&mut self) -> u32 {
        self.gaps.take()
    }

    pub fn wake_source(&self) -> Rc<dyn WakeSource> {
        self.sub.clone()
    }
}
