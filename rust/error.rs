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

/// Checks that `value` is positive and finite; the error names the argument and calls the
/// value `what` (a variance, a step, ...).
pub fn ensure_positive(arg: &str, value: f64, what: &str) -> Result<()> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(Error::arg(
            arg,
            format!("expected a positive finite {what}, got {value}"),
        ))
    }
}

/// The bytes of `count` values of `elem_bytes` each, if the allocator would grant them now:
/// refuses, naming `arg`, a size whose product overflows or that cannot be allocated, before
/// anything is built from it. For buffers another library allocates (faer's matrices) or
/// that grow later (a window of frames), where an allocation failure would abort the process.
/// The answer is the allocator's: on Linux with the default overcommit heuristic, a request
/// beyond RAM + swap is refused.
pub fn ensure_fits(arg: &str, count: usize, elem_bytes: usize) -> Result<usize> {
    let bytes = count
        .checked_mul(elem_bytes)
        .filter(|&b| b <= isize::MAX as usize);
    match bytes {
        Some(b) if Vec::<u8>::new().try_reserve_exact(b).is_ok() => Ok(b),
        _ => Err(too_large(arg, count, elem_bytes)),
    }
}

/// `count` copies of `value`, or an error naming `arg` when they cannot be allocated (where
/// `vec![value; count]` would abort the process).
pub fn try_filled<T: Clone>(arg: &str, count: usize, value: T) -> Result<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(count)
        .map_err(|_| too_large(arg, count, std::mem::size_of::<T>()))?;
    v.resize(count, value);
    Ok(v)
}

/// The product of sizes, or an error naming `arg` when it overflows.
pub fn checked_count(arg: &str, dims: &[usize]) -> Result<usize> {
    dims.iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or_else(|| Error::arg(arg, format!("the size {dims:?} overflows")))
}

fn too_large(arg: &str, count: usize, elem_bytes: usize) -> Error {
    let gb = count as f64 * elem_bytes as f64 / 1e9;
    Error::arg(
        arg,
        format!(
            "needs {count} values of {elem_bytes} bytes ({gb:.3e} GB), which cannot be allocated"
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_that_cannot_fit_are_refused() {
        assert_eq!(ensure_fits("x", 1000, 8), Ok(8000));
        assert!(ensure_fits("lag", usize::MAX / 2, 24).is_err());
        assert!(ensure_fits("lag", 1 << 50, 8).is_err());
        assert!(try_filled("out", 1usize << 55, 0.0f64).is_err());
        assert_eq!(try_filled("out", 3, 1u8), Ok(vec![1, 1, 1]));
        assert!(checked_count("paths", &[usize::MAX, 2]).is_err());
    }
}
