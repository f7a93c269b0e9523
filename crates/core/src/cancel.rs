//! Calling off long work from outside: a server cancels an edit, export or render whose client
//! has gone, and the loops doing it stop at their next checkpoint instead of running to the
//! end for nobody. The command line never cancels ([`Cancel::never`]).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// A flag long work checks at its checkpoints; clones share it.
#[derive(Debug, Clone, Default)]
pub struct Cancel(Option<Arc<AtomicBool>>);

/// What a checkpoint returns once the work was called off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("canceled: the work was called off (its client went away)")]
pub struct Canceled;

impl Cancel {
    /// Work nobody can call off.
    pub const fn never() -> Cancel {
        Cancel(None)
    }

    /// A flag that [`Cancel::cancel`] (on this or any clone) raises.
    pub fn new() -> Cancel {
        Cancel(Some(Arc::new(AtomicBool::new(false))))
    }

    pub fn cancel(&self) {
        if let Some(flag) = &self.0 {
            flag.store(true, Ordering::SeqCst);
        }
    }

    pub fn is_canceled(&self) -> bool {
        self.0.as_ref().is_some_and(|f| f.load(Ordering::SeqCst))
    }

    /// A checkpoint: `Err(Canceled)` once the work was called off.
    pub fn check(&self) -> Result<(), Canceled> {
        if self.is_canceled() {
            Err(Canceled)
        } else {
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clones_share_the_flag_and_never_stays_down() {
        let c = Cancel::new();
        let seen_by_work = c.clone();
        assert_eq!(seen_by_work.check(), Ok(()));
        c.cancel();
        assert_eq!(seen_by_work.check(), Err(Canceled));
        let n = Cancel::never();
        n.cancel();
        assert!(!n.is_canceled());
    }
}
