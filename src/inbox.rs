//! The epoch-keyed inbox: messages that arrived for epochs not yet processed, each used only in the
//! cycle of its epoch (`cmt sim`'s links and the testbed's consumers alike).

use ipc_types::{AcmCommand, CmtCommand, DetectTelemetry, PlantState, VectorSet};
use std::collections::BTreeMap;

/// A message that belongs to one epoch (its header's).
pub trait Epoched: Copy {
    fn epoch(&self) -> u64;
    /// Its publisher's sequence number.
    fn seq(&self) -> u64;
}

macro_rules! epoched {
    ($($t:ty),*) => {
        $(impl Epoched for $t {
            fn epoch(&self) -> u64 {
                self.header.epoch
            }
            fn seq(&self) -> u64 {
                self.header.seq
            }
        })*
    };
}

epoched!(
    AcmCommand,
    VectorSet,
    CmtCommand,
    DetectTelemetry,
    PlantState
);

/// Messages by epoch; a later message for the same epoch replaces the earlier one.
#[derive(Debug, Clone)]
pub struct EpochInbox<T> {
    by_epoch: BTreeMap<u64, T>,
}

impl<T> Default for EpochInbox<T> {
    fn default() -> Self {
        EpochInbox {
            by_epoch: BTreeMap::new(),
        }
    }
}

impl<T: Copy> EpochInbox<T> {
    /// Keep `m` for epoch `epoch`.
    pub fn put_at(&mut self, epoch: u64, m: T) {
        self.by_epoch.insert(epoch, m);
    }

    /// Take epoch `k`'s message, and forget every older one.
    pub fn take(&mut self, k: u64) -> Option<T> {
        let m = self.by_epoch.remove(&k);
        self.forget_through(k);
        m
    }

    pub fn get(&self, k: u64) -> Option<&T> {
        self.by_epoch.get(&k)
    }

    pub fn has(&self, k: u64) -> bool {
        self.by_epoch.contains_key(&k)
    }

    /// The oldest epoch held.
    pub fn first_epoch(&self) -> Option<u64> {
        self.by_epoch.keys().next().copied()
    }

    /// Forget the messages of epochs up to `k`.
    pub fn forget_through(&mut self, k: u64) {
        self.by_epoch.retain(|e, _| *e > k);
    }
}

impl<T: Epoched> EpochInbox<T> {
    /// Keep `m` under its own epoch.
    pub fn put(&mut self, m: T) {
        self.put_at(m.epoch(), m);
    }

    /// Keep `m` if its epoch is not before `k` (one for a cycle already run is of no use).
    pub fn put_from(&mut self, m: T, k: u64) {
        if m.epoch() >= k {
            self.put(m);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::Header;

    fn acm(k: u64, seq: u64) -> AcmCommand {
        AcmCommand {
            header: Header::new(k, seq),
            ..Default::default()
        }
    }

    #[test]
    fn take_returns_its_epoch_and_forgets_the_older_ones() {
        let mut b = EpochInbox::default();
        for k in [3, 1, 5, 4] {
            b.put(acm(k, k));
        }
        b.put_from(acm(0, 9), 2);
        assert_eq!(b.first_epoch(), Some(1));
        b.put(acm(4, 40));
        assert_eq!(b.take(4).map(|m| m.header.seq), Some(40));
        assert_eq!(b.first_epoch(), Some(5));
        assert!(b.take(4).is_none() && b.has(5) && !b.has(3));
    }
}
