//! The crate's one error type.

use std::path::PathBuf;

/// Everything that can go wrong in `suffice`.
///
/// Errors name the place they come from: the file, row and column of bad data, the
/// parameter that failed validation, the step and quantity that became non-finite.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An error raised by candle while building or evaluating tensors.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),

    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file that was being read or written.
        path: PathBuf,
        /// The underlying I/O error.
        source: std::io::Error,
    },

    /// A value in a data set is missing, malformed or not finite.
    #[error("{origin}, row {row}, column `{column}`: {reason}")]
    Data {
        /// Where the data came from: a file path, or `<memory>`.
        origin: String,
        /// Row number: 1-based (a CSV header is row 1) unless `origin` says the rows are
        /// counted from 0 (arrays, Parquet files, transitions).
        row: usize,
        /// Column name.
        column: String,
        /// What is wrong with the value.
        reason: String,
    },

    /// A parameter is outside its valid range.
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParameter {
        /// Name of the parameter, e.g. `constraints[1].epsilon`.
        name: String,
        /// What was expected.
        reason: String,
    },

    /// Tensors handed to the library do not have the shapes it needs.
    #[error("shape mismatch in {context}: {reason}")]
    Shape {
        /// What was being computed.
        context: String,
        /// The shapes that did not fit.
        reason: String,
    },

    /// An experiment spec is malformed or invalid.
    #[error("{}:{line}:{column}: `{field}`: {message}", file.display())]
    Spec {
        /// The spec file.
        file: PathBuf,
        /// 1-based line of the offending value (or of the table that lacks it).
        line: usize,
        /// 1-based column.
        column: usize,
        /// The field, as a path: `problem.constraints[0].epsilon`.
        field: String,
        /// What is wrong and what was expected.
        message: String,
    },

    /// A checkpoint is damaged, foreign, or belongs to another run.
    #[error("checkpoint {}: {reason}", path.display())]
    Checkpoint {
        /// The checkpoint file.
        path: PathBuf,
        /// What is wrong with it, or what differs from the run that reads it.
        reason: String,
    },

    /// A collective operation across ranks failed: a rank died, hangs, or MPI refused.
    #[error("{operation} across ranks failed: {reason}")]
    Collective {
        /// What was being done: `the sum of the gradients`, `MPI_Init`, …
        operation: String,
        /// What went wrong.
        reason: String,
    },

    /// Training produced a NaN or an infinity.
    #[error("non-finite {quantity} at step {step}")]
    NonFinite {
        /// The solver step at which it happened (1-based).
        step: u64,
        /// Which quantity: `objective`, `constraint 'name'`, `lambda 'name'`, ...
        quantity: String,
    },
}

/// `Result` with the crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// Shorthand for [`Error::InvalidParameter`].
    pub fn invalid(name: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::InvalidParameter {
            name: name.into(),
            reason: reason.into(),
        }
    }

    /// Shorthand for [`Error::Io`].
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}
