//! A driver's own error inside the HAL's errors: kept whole (its type and its
//! sources), so that a controller matches on the HAL's variant and a person reads
//! the driver's chain, as embedded-hal keeps a driver's error behind its kind.

use std::error::Error;
use std::fmt;
use std::sync::Arc;

/// The error of the backend behind a HAL trait (the FCI client, the simulator link).
#[derive(Clone)]
pub struct BackendError(Arc<dyn Error + Send + Sync>);

impl BackendError {
    pub fn new<E: Error + Send + Sync + 'static>(e: E) -> Self {
        Self(Arc::new(e))
    }

    /// A backend's reason that has no error type of its own.
    pub fn msg(why: impl Into<String>) -> Self {
        let e: Box<dyn Error + Send + Sync> = why.into().into();
        Self(Arc::from(e))
    }

    /// The backend's own error, if it is an `E`.
    pub fn downcast_ref<E: Error + 'static>(&self) -> Option<&E> {
        self.0.downcast_ref()
    }
}

impl fmt::Display for BackendError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.fmt(f)
    }
}

impl fmt::Debug for BackendError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.fmt(f)
    }
}

impl Error for BackendError {
    fn source(&self) -> Option<&(dyn Error + 'static)> {
        self.0.source()
    }
}

/// Two backend errors are equal when they say the same (errors are compared in tests,
/// never on a hot path).
impl PartialEq for BackendError {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.0, &other.0) || self.to_string() == other.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_the_backends_type_and_its_words() {
        let io = std::io::Error::new(std::io::ErrorKind::ConnectionReset, "reset by peer");
        let e = BackendError::new(io);
        assert_eq!(e.to_string(), "reset by peer");
        assert_eq!(e.downcast_ref::<std::io::Error>().map(|e| e.kind()), Some(std::io::ErrorKind::ConnectionReset));
        assert_eq!(BackendError::msg("reset by peer"), e);
        assert!(BackendError::msg("x").downcast_ref::<std::io::Error>().is_none());
    }
}
