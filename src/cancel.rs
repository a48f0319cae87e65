//! Cancellation of long work: one token type that every phase checks at bounded intervals.
//!
//! A [`CancelToken`] is a shared flag (cheap to clone; clones see the same flag), optionally
//! with a deadline and a parent: a child is cancelled when it is cancelled itself, when its
//! deadline passes or when any ancestor is cancelled, so that one shutdown token can stop
//! every job while `DELETE` stops one. Cancellation is sticky: once [`CancelToken::is_cancelled`]
//! answers true it always does, so a phase may leave its loops early with partial results
//! and let one final [`CancelToken::check`] at its boundary turn them into
//! [`Cancelled`], never into output.
//!
//! This module depends on nothing in the crate, so that every layer may use it (the
//! pipeline checks tokens, the service and the HTTP layer make and cancel them).

use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};
use std::time::Instant;

/// Why work stopped: the typed error every cancellable phase returns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Cancelled {
    /// [`CancelToken::cancel`] was called on the token or an ancestor.
    #[error("cancelled")]
    Requested,
    /// The token's (or an ancestor's) deadline passed.
    #[error("cancelled: the time limit passed")]
    Deadline,
}

/// A cancellation token. The default token is never cancelled and costs no allocation or
/// atomic load to check.
#[derive(Debug, Clone, Default)]
pub struct CancelToken {
    node: Option<Arc<Node>>,
}

const LIVE: u8 = 0;
const REQUESTED: u8 = 1;
const DEADLINE: u8 = 2;

#[derive(Debug)]
struct Node {
    /// [`LIVE`], [`REQUESTED`] or [`DEADLINE`]: the first reason stays.
    state: AtomicU8,
    deadline: Option<Instant>,
    parent: Option<Arc<Node>>,
}

impl CancelToken {
    /// A fresh token, not cancelled.
    pub fn new() -> CancelToken {
        CancelToken::with(None, None)
    }

    /// The token that is never cancelled (for callers without a way to stop).
    pub fn never() -> CancelToken {
        CancelToken::default()
    }

    fn with(deadline: Option<Instant>, parent: Option<Arc<Node>>) -> CancelToken {
        CancelToken {
            node: Some(Arc::new(Node {
                state: AtomicU8::new(LIVE),
                deadline,
                parent,
            })),
        }
    }

    /// A new token cancelled with this one (and on its own by [`CancelToken::cancel`]),
    /// without cancelling this one.
    pub fn child(&self) -> CancelToken {
        CancelToken::with(None, self.node.clone())
    }

    /// A child ([`CancelToken::child`]) that is also cancelled once `deadline` passes.
    pub fn child_until(&self, deadline: Instant) -> CancelToken {
        CancelToken::with(Some(deadline), self.node.clone())
    }

    /// Cancels this token and its children (a no-op on [`CancelToken::never`]).
    pub fn cancel(&self) {
        if let Some(n) = &self.node {
            let _ = n
                .state
                .compare_exchange(LIVE, REQUESTED, Ordering::Relaxed, Ordering::Relaxed);
        }
    }

    /// Whether the work should stop, and why.
    pub fn state(&self) -> Result<(), Cancelled> {
        let mut node = self.node.as_deref();
        while let Some(n) = node {
            match n.state.load(Ordering::Relaxed) {
                LIVE => {}
                REQUESTED => return Err(Cancelled::Requested),
                _ => return Err(Cancelled::Deadline),
            }
            if n.deadline.is_some_and(|d| Instant::now() >= d) {
                // Sticky: later checks answer without reading the clock.
                let _ =
                    n.state
                        .compare_exchange(LIVE, DEADLINE, Ordering::Relaxed, Ordering::Relaxed);
                return Err(Cancelled::Deadline);
            }
            node = n.parent.as_deref();
        }
        Ok(())
    }

    /// Whether the work should stop (sticky: once true, always true).
    pub fn is_cancelled(&self) -> bool {
        self.state().is_err()
    }

    /// `Err(Cancelled)` once the work should stop.
    ///
    /// # Errors
    /// [`Cancelled`] when the token, an ancestor, or a deadline says stop.
    pub fn check(&self) -> Result<(), Cancelled> {
        self.state()
    }
}

/// Cancels its token when dropped ([`CancelToken::drop_guard`]): work tied to a request
/// future stops when the future is dropped (the client disconnected), on every path out.
#[derive(Debug)]
#[must_use = "the token is cancelled as soon as the guard is dropped"]
pub struct DropGuard(CancelToken);

impl DropGuard {
    /// A clone of the guarded token, for the work to check.
    pub fn token(&self) -> CancelToken {
        self.0.clone()
    }
}

impl Drop for DropGuard {
    fn drop(&mut self) {
        self.0.cancel();
    }
}

impl CancelToken {
    /// A guard that cancels this token when it is dropped.
    pub fn drop_guard(self) -> DropGuard {
        DropGuard(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_drop_guard_cancels_its_token_when_dropped_and_not_before() {
        let root = CancelToken::new();
        let guard = root.child().drop_guard();
        let work = guard.token();
        assert!(!work.is_cancelled());
        let unwound = std::panic::catch_unwind(move || {
            let _guard = guard;
            panic!("the request handler failed");
        });
        assert!(unwound.is_err());
        assert_eq!(work.check(), Err(Cancelled::Requested));
        assert!(!root.is_cancelled(), "the guard cancels its own token only");
    }

    #[test]
    fn never_is_never_cancelled() {
        let t = CancelToken::never();
        t.cancel();
        assert!(!t.is_cancelled());
        assert_eq!(t.check(), Ok(()));
    }

    #[test]
    fn clones_share_the_flag_and_children_follow_their_parent() {
        let root = CancelToken::new();
        let job = root.child();
        let other = root.child();
        let copy = job.clone();
        assert!(!job.is_cancelled());
        copy.cancel();
        assert_eq!(job.check(), Err(Cancelled::Requested));
        assert!(!root.is_cancelled(), "a child does not cancel its parent");
        assert!(!other.is_cancelled(), "nor its siblings");
        root.cancel();
        assert!(other.is_cancelled());
        let late = root.child();
        assert!(
            late.is_cancelled(),
            "a child of a cancelled token starts cancelled"
        );
    }

    #[test]
    fn a_deadline_cancels_and_stays_cancelled() {
        let root = CancelToken::new();
        let past = root.child_until(Instant::now() - Duration::from_millis(1));
        assert_eq!(past.check(), Err(Cancelled::Deadline));
        // Sticky, and the first reason stays.
        past.cancel();
        assert_eq!(past.check(), Err(Cancelled::Deadline));
        assert!(!root.is_cancelled());
        let future = root.child_until(Instant::now() + Duration::from_secs(3600));
        assert!(!future.is_cancelled());
        root.cancel();
        assert_eq!(future.check(), Err(Cancelled::Requested));
    }
}
