//! One error type for the whole library. Every variant renders as a single line that names the
//! problem, so that the CLI can print it as is and exit non-zero.

use std::fmt;

/// Everything that can go wrong on user input, files or configuration.
#[derive(Debug, Clone, PartialEq)]
pub enum Error {
    /// A configuration field holds a value outside its valid range.
    Config {
        /// The field, as written in the config struct (e.g. `env.comm_range`).
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// The connected initial placement of docs/scenario.md §1.1 failed within its redraw bound.
    Placement(String),
    /// An environment call out of order (e.g. `step` after the episode ended).
    Episode(String),
    /// A trace file that cannot be read or parsed.
    Trace(String),
    /// A replayed trace that differs from the re-simulation.
    ReplayMismatch {
        /// The first step (1-based; 0 is the initial state) whose recorded values differ.
        step: usize,
        /// What differs.
        what: String,
    },
    /// A checkpoint file that is not valid.
    Checkpoint(String),
    /// An I/O failure, with the path involved.
    Io(String),
    /// A run directory or sweep that cannot do what was asked (a finished run to start over,
    /// no run to resume, runs that failed).
    Run(String),
    /// Another process holds the run directory (it is training there now).
    Busy(String),
    /// Training met a non-finite loss, gradient or parameter; the last checkpoint is intact.
    Diverged(String),
    /// A command-line argument that is invalid.
    Usage(String),
}

/// Shorthand for `Result<T, sbppo::Error>`.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// A config error naming `field`.
    pub fn config(field: &'static str, reason: impl Into<String>) -> Self {
        Error::Config {
            field,
            reason: reason.into(),
        }
    }

    /// An I/O error naming the path it concerns.
    pub fn io(path: &std::path::Path, err: std::io::Error) -> Self {
        Error::Io(format!("{}: {}", path.display(), err))
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Config { field, reason } => write!(f, "invalid config: {field}: {reason}"),
            Error::Placement(s) => write!(f, "initial placement failed: {s}"),
            Error::Episode(s) => write!(f, "episode: {s}"),
            Error::Trace(s) => write!(f, "invalid trace: {s}"),
            Error::ReplayMismatch { step, what } => {
                write!(f, "replay differs at step {step}: {what}")
            }
            Error::Checkpoint(s) => write!(f, "invalid checkpoint: {s}"),
            Error::Io(s) => write!(f, "i/o error: {s}"),
            Error::Run(s) => write!(f, "run: {s}"),
            Error::Busy(s) => write!(f, "busy: {s}"),
            Error::Diverged(s) => write!(f, "training diverged: {s}"),
            Error::Usage(s) => write!(f, "invalid argument: {s}"),
        }
    }
}

impl std::error::Error for Error {}

/// Checks for config fields; each error names its field.
pub(crate) mod check {
    use super::{Error, Result};

    /// A positive finite number.
    pub fn positive(field: &'static str, x: f64) -> Result<()> {
        if x.is_finite() && x > 0.0 {
            Ok(())
        } else {
            Err(Error::config(
                field,
                format!("must be a positive finite number, got {x}"),
            ))
        }
    }

    /// A finite number >= 0.
    pub fn non_negative(field: &'static str, x: f64) -> Result<()> {
        if x.is_finite() && x >= 0.0 {
            Ok(())
        } else {
            Err(Error::config(
                field,
                format!("must be a finite number >= 0, got {x}"),
            ))
        }
    }

    /// A number in [0, 1].
    pub fn unit_interval(field: &'static str, x: f64) -> Result<()> {
        if (0.0..=1.0).contains(&x) {
            Ok(())
        } else {
            Err(Error::config(field, format!("must be in [0, 1], got {x}")))
        }
    }

    /// A size a configuration implies (a product of fields, computed without overflow), at
    /// most `max`; `what` says what is counted and from which fields.
    pub fn implied(field: &'static str, what: &str, value: u128, max: u128) -> Result<()> {
        if value <= max {
            Ok(())
        } else {
            Err(Error::config(
                field,
                format!("implies {value} {what}, more than the {max} allowed"),
            ))
        }
    }

    /// A count in `lo..=hi`.
    pub fn count(field: &'static str, x: usize, lo: usize, hi: usize) -> Result<()> {
        if (lo..=hi).contains(&x) {
            Ok(())
        } else {
            Err(Error::config(
                field,
                format!("must be in {lo}..={hi}, got {x}"),
            ))
        }
    }
}
