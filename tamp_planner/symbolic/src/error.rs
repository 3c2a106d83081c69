//! Error types of the crate.

use std::path::PathBuf;

use crate::sexpr::Location;

/// A syntax or semantic error in a PDDL, problem or stream file, with the place it was found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{location}: {message}")]
pub struct ParseError {
    /// File, line and column of the offending text.
    pub location: Location,
    /// What is wrong, in words.
    pub message: String,
}

impl ParseError {
    /// Builds an error at `location`.
    pub fn new(location: Location, message: impl Into<String>) -> Self {
        Self {
            location,
            message: message.into(),
        }
    }
}

/// Loading a task description from disk failed.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The file was read but does not parse or does not fit its domain.
    #[error(transparent)]
    Parse(#[from] ParseError),
}

/// Why a planning request produced no plan.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// The time budget ran out before a plan was found.
    #[error("no plan within the time budget of {budget_s} s ({iterations} iterations, complexity bound reached {complexity})")]
    Timeout {
        /// The budget, in seconds.
        budget_s: f64,
        /// Search/sampling iterations done.
        iterations: usize,
        /// The complexity bound when time ran out.
        complexity: u32,
    },
    /// The complexity bound reached its maximum without a plan.
    #[error("no plan up to complexity {max_complexity} ({iterations} iterations)")]
    ComplexityExhausted {
        /// The configured maximum complexity.
        max_complexity: u32,
        /// Search/sampling iterations done.
        iterations: usize,
    },
    /// The problem refers to something the domain does not define, or is otherwise inconsistent.
    #[error("invalid problem: {0}")]
    Invalid(String),
}
