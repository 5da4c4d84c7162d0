//! Sharing the test machine between the systems of one test binary.
//!
//! The multi-process tests are one binary, and libtest runs its tests on as many threads as
//! the machine has cores. Most systems share the machine well; a few need it to themselves
//! because what they check depends on the roles keeping their rates (the MuJoCo world renders
//! and steps physics on the same two cores; a 30 s recording is checked frame by frame for
//! fresh views). Those start with [`crate::TestSystem::alone`], which waits until no other
//! system of this binary runs and keeps others from starting until it is dropped.
//!
//! A test that already holds a slot (several systems in one test, a replay beside its
//! recording) gets nested slots: a thread never waits on the lock it holds.

use std::cell::Cell;
use std::sync::{RwLock, RwLockReadGuard, RwLockWriteGuard};

static MACHINE: RwLock<()> = RwLock::new(());

thread_local! {
    /// Slots this thread holds (systems alive in the running test).
    static HELD: Cell<usize> = const { Cell::new(0) };
}

/// One system's claim on the machine, released when dropped.
pub(crate) struct Slot {
    _guard: Guard,
}

enum Guard {
    Shared {
        _read: RwLockReadGuard<'static, ()>,
    },
    Alone {
        _write: RwLockWriteGuard<'static, ()>,
    },
    /// Inside a test that holds a slot already.
    Nested,
}

impl Slot {
    /// A slot beside other shared systems.
    pub(crate) fn shared() -> Slot {
        Self::claim(|| {
            // A test that panicked while holding the lock poisons it; the machine is still
            // free to use.
            Guard::Shared {
                _read: MACHINE.read().unwrap_or_else(|e| e.into_inner()),
            }
        })
    }

    /// The machine to this system alone.
    pub(crate) fn alone() -> Slot {
        Self::claim(|| Guard::Alone {
            _write: MACHINE.write().unwrap_or_else(|e| e.into_inner()),
        })
    }

    fn claim(take: impl FnOnce() -> Guard) -> Slot {
        let held = HELD.with(Cell::get);
        let guard = if held > 0 { Guard::Nested } else { take() };
        HELD.with(|h| h.set(held + 1));
        Slot { _guard: guard }
    }
}

impl Drop for Slot {
    fn drop(&mut self) {
        HELD.with(|h| h.set(h.get().saturating_sub(1)));
    }
}
