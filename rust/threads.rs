//! The package's one thread setting and the rayon pool every parallel kernel runs on.
//!
//! The pool belongs to the package: other libraries in the process (and rayon's global pool,
//! which `RAYON_NUM_THREADS` sizes) are neither used nor changed. It is built on first use
//! and rebuilt when the setting changes; a kernel already running keeps the pool it started
//! on. Kernels choose for themselves whether a piece of work is worth splitting (see each
//! kernel); the setting only says how many threads they may use.

use crate::error::{Error, Result};
use faer::Par;
use rayon::{ThreadPool, ThreadPoolBuilder};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

/// The environment variable read by [`configure_from_env`] (at import in Python).
pub const ENV_VAR: &str = "EITTRACK_NUM_THREADS";

/// More threads than this is a mistake, not a setting (and rayon caps its pools below it).
pub const MAX_THREADS: usize = 1024;

/// The requested number of threads; 0 means the default, [`default_num_threads`].
static REQUESTED: AtomicUsize = AtomicUsize::new(0);
static POOL: Mutex<Option<Arc<ThreadPool>>> = Mutex::new(None);

/// The number of CPUs this process may run on (affinity and cgroup quota included).
pub fn default_num_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// The number of threads parallel kernels use.
pub fn num_threads() -> usize {
    match REQUESTED.load(Ordering::Relaxed) {
        0 => default_num_threads(),
        n => n,
    }
}

/// Sets the number of threads (`None`: back to the default). `n` must be 1..=MAX_THREADS.
pub fn set_num_threads(n: Option<usize>) -> Result<()> {
    let n = match n {
        None => 0,
        Some(n) => check("n", n)?,
    };
    REQUESTED.store(n, Ordering::Relaxed);
    Ok(())
}

/// Applies `EITTRACK_NUM_THREADS` if it is set (and not empty); an unparsable or
/// out-of-range value is an error naming the variable.
pub fn configure_from_env() -> Result<()> {
    match std::env::var(ENV_VAR) {
        Err(std::env::VarError::NotPresent) => Ok(()),
        Err(std::env::VarError::NotUnicode(v)) => Err(Error::arg(
            ENV_VAR,
            format!("expected a positive integer number of threads, got {v:?}"),
        )),
        Ok(v) if v.trim().is_empty() => Ok(()),
        Ok(v) => {
            let n = v.trim().parse::<usize>().map_err(|_| {
                Error::arg(
                    ENV_VAR,
                    format!("expected a positive integer number of threads, got {v:?}"),
                )
            })?;
            set_num_threads(Some(check(ENV_VAR, n)?))
        }
    }
}

fn check(arg: &str, n: usize) -> Result<usize> {
    if (1..=MAX_THREADS).contains(&n) {
        Ok(n)
    } else {
        Err(Error::arg(
            arg,
            format!("expected a number of threads from 1 to {MAX_THREADS}, got {n}"),
        ))
    }
}

/// The package pool at the current setting, built or rebuilt if needed.
fn pool() -> Result<Arc<ThreadPool>> {
    let n = num_threads();
    // A poisoned lock only means a thread panicked while holding it; the Option is intact.
    let mut slot = POOL.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(p) = slot.as_ref().filter(|p| p.current_num_threads() == n) {
        return Ok(p.clone());
    }
    let p = Arc::new(build(n)?);
    *slot = Some(p.clone());
    Ok(p)
}

fn build(n: usize) -> Result<ThreadPool> {
    ThreadPoolBuilder::new()
        .num_threads(n)
        .thread_name(|i| format!("eittrack-{i}"))
        .build()
        .map_err(|e| Error::arg("num_threads", format!("could not start {n} threads: {e}")))
}

/// The parallelism to give faer inside [`run`]: its matrix kernels split over the pool.
fn par_of(n: usize) -> Par {
    if n == 1 {
        Par::Seq
    } else {
        Par::rayon(n)
    }
}

/// Runs `f` on the package pool; `f` gets the parallelism for faer's dense kernels. rayon's
/// parallel iterators inside `f` use the same pool.
pub fn run<R: Send>(f: impl FnOnce(Par) -> Result<R> + Send) -> Result<R> {
    let p = pool()?;
    let par = par_of(p.current_num_threads());
    p.install(|| f(par))
}

/// Below this many multiply-adds (some milliseconds) faer's dense kernels run faster on one
/// thread: starting and synchronising the threads costs more than it saves.
pub const PARALLEL_WORK: usize = 100_000_000;

/// `par` for a dense kernel of `multiply_adds`, or `Par::Seq` when it is too small to split.
pub fn par_for_work(multiply_adds: usize, par: Par) -> Par {
    if multiply_adds < PARALLEL_WORK {
        Par::Seq
    } else {
        par
    }
}

/// [`run`] on `threads` threads: the package pool when `threads` is `None` or equals the
/// setting, else a pool of that size for this call only.
pub fn run_on<R: Send>(
    threads: Option<usize>,
    f: impl FnOnce(Par) -> Result<R> + Send,
) -> Result<R> {
    match threads {
        Some(n) if n != num_threads() => {
            let p = build(check("threads", n)?)?;
            p.install(|| f(par_of(n)))
        }
        _ => run(f),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One test touches the global setting, so that parallel tests do not race on it.
    #[test]
    fn setting_pool_and_errors() {
        assert!(set_num_threads(Some(0)).is_err());
        assert!(set_num_threads(Some(MAX_THREADS + 1)).is_err());
        set_num_threads(Some(3)).unwrap();
        assert_eq!(num_threads(), 3);
        let seen = run(|par| Ok((rayon::current_num_threads(), par))).unwrap();
        assert_eq!(seen, (3, Par::rayon(3)));
        set_num_threads(Some(1)).unwrap();
        let seen = run(|par| Ok((rayon::current_num_threads(), par))).unwrap();
        assert_eq!(seen, (1, Par::Seq));
        let seen = run_on(Some(2), |_| Ok(rayon::current_num_threads())).unwrap();
        assert_eq!(seen, 2);
        assert!(run_on(Some(0), |_| Ok(())).is_err());
        set_num_threads(None).unwrap();
        assert_eq!(num_threads(), default_num_threads());
    }
}
