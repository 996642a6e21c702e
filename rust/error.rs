//! The crate's one error type. Every fallible public function returns [`Result`]; the
//! Python bindings map every variant to `EitError`, a `ValueError` subclass (`SingularSystemError`,
//! a subclass of it, for [`Error::Singular`]).

use std::fmt;

#[derive(Debug, Clone, PartialEq)]
pub enum Error {
    /// An argument is malformed: `arg` names it, `msg` says what was expected and got.
    InvalidArgument { arg: String, msg: String },
    /// A linear system could not be factorised (singular or not positive definite).
    Singular(String),
    /// Valid input for which no answer exists (e.g. every state sequence has probability 0).
    Infeasible { arg: String, msg: String },
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub fn arg(arg: &str, msg: impl Into<String>) -> Self {
        Error::InvalidArgument {
            arg: arg.to_string(),
            msg: msg.into(),
        }
    }

    pub fn infeasible(arg: &str, msg: impl Into<String>) -> Self {
        Error::Infeasible {
            arg: arg.to_string(),
            msg: msg.into(),
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::InvalidArgument { arg, msg } | Error::Infeasible { arg, msg } => {
                write!(f, "{arg}: {msg}")
            }
            Error::Singular(msg) => write!(f, "singular system: {msg}"),
        }
    }
}

impl std::error::Error for Error {}

/// Checks that every value is finite; names the argument and the first offending index.
pub fn ensure_finite(arg: &str, values: &[f64]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(Error::arg(
            arg,
            format!(
                "expected finite values, got {} at flat index {i}",
                values[i]
            ),
        )),
        None => Ok(()),
    }
}
