//! TraCI errors, split into recoverable and fatal.
//!
//! A [`TraciError::Command`] means SUMO understood the request and refused it
//! (unknown vehicle, bad parameter): the connection stays usable. Everything
//! else is fatal: the socket broke, SUMO went away, or the bytes made no sense,
//! and the connection must not be used again.

use super::codec::{DecodeError, EncodeError};

#[derive(Debug, thiserror::Error)]
pub enum TraciError {
    /// SUMO answered the command with an error status. Recoverable.
    #[error("TraCI {command} (variable 0x{var:02x}) on '{object}' failed: {message}")]
    Command {
        command: &'static str,
        var: u8,
        object: String,
        message: String,
    },
    /// The connection is unusable.
    #[error(transparent)]
    Fatal(#[from] FatalError),
}

impl TraciError {
    /// True when the connection must be abandoned.
    pub fn is_fatal(&self) -> bool {
        matches!(self, TraciError::Fatal(_))
    }
}

#[derive(Debug, thiserror::Error)]
pub enum FatalError {
    #[error("could not connect to SUMO at {addr} after {attempts} attempts: {source}")]
    Connect {
        addr: String,
        attempts: u32,
        source: std::io::Error,
    },
    #[error("SUMO closed the connection ({context})")]
    Closed { context: String },
    #[error("no answer from SUMO within {timeout_s} s ({context})")]
    Timeout { timeout_s: f64, context: String },
    #[error("socket error ({context}): {source}")]
    Io {
        context: String,
        source: std::io::Error,
    },
    #[error("malformed answer from SUMO ({context}): {source}")]
    Decode {
        context: String,
        source: DecodeError,
    },
    #[error("could not encode request: {0}")]
    Encode(#[from] EncodeError),
    #[error("protocol error: {0}")]
    Protocol(String),
    #[error("SUMO speaks TraCI API {found} ({version}); this client speaks {expected} (SUMO 1.28). Install SUMO 1.28.0 (`make setup`) or pass --sumo to a 1.28 binary")]
    Version {
        found: i32,
        expected: i32,
        version: String,
    },
    #[error("the connection was already closed")]
    AlreadyClosed,
    /// The in-process backend failed: a C++ exception other than
    /// `libsumo::TraCIException`, or the simulation is gone.
    #[error("libsumo failed: {0}")]
    Libsumo(String),
}

impl From<EncodeError> for TraciError {
    fn from(e: EncodeError) -> Self {
        TraciError::Fatal(FatalError::Encode(e))
    }
}

pub type Result<T, E = TraciError> = std::result::Result<T, E>;
