//! One controlling page at a time. A second page is refused (HTTP 409) unless it asks to take
//! over explicitly (the page's "Take over" button, with the token like every request): a phone
//! whose tab died may still hold a half-open socket, and the operator must be able to get the
//! controls back from a new tab.

/// A page connection's id.
pub type SessionId = u64;

/// The control lock.
#[derive(Debug, Clone, Default)]
pub struct ControlLock {
    holder: Option<SessionId>,
}

/// The lock is held by another page.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Busy {
    /// The page that holds it.
    pub holder: SessionId,
}

impl ControlLock {
    /// Who holds the controls.
    pub fn holder(&self) -> Option<SessionId> {
        self.holder
    }

    /// `id` asks for the controls. Free (or already its own): granted, `Ok(None)`. Held by
    /// another: with `take_over`, granted and `Ok(Some(previous))` (the caller tells that page
    /// and closes it); without, `Err(Busy)`.
    pub fn acquire(&mut self, id: SessionId, take_over: bool) -> Result<Option<SessionId>, Busy> {
        match self.holder {
            None => {
                self.holder = Some(id);
                Ok(None)
            }
            Some(h) if h == id => Ok(None),
            Some(h) if take_over => {
                self.holder = Some(id);
                Ok(Some(h))
            }
            Some(h) => Err(Busy { holder: h }),
        }
    }

    /// `id` gives the controls back (a no-op unless it holds them); returns whether it did.
    pub fn release(&mut self, id: SessionId) -> bool {
        if self.holder == Some(id) {
            self.holder = None;
            true
        } else {
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_holder_and_explicit_take_over() {
        let mut l = ControlLock::default();
        assert_eq!(l.acquire(1, false), Ok(None));
        assert_eq!(l.acquire(1, false), Ok(None));
        assert_eq!(l.acquire(2, false), Err(Busy { holder: 1 }));
        assert_eq!(l.acquire(2, true), Ok(Some(1)));
        assert_eq!(l.holder(), Some(2));
        assert!(
            !l.release(1),
            "the kicked page cannot release the new holder"
        );
        assert!(l.release(2));
        assert_eq!(l.acquire(3, false), Ok(None));
    }
}
