//! Why a scenario or a request to the world is refused.

use thiserror::Error;

/// A refused scenario or world request. Display is `<file>: <field>: <reason>`.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum WorldError {
    /// A field has a value the world cannot use (or the file cannot be parsed there).
    #[error("{file}: {field}: {reason}")]
    Invalid {
        /// The scenario file (or `default`, or the caller's name for the input).
        file: String,
        /// Dotted path of the field, e.g. `events[0].from_s`.
        field: String,
        reason: String,
    },
    /// The scenario file cannot be read.
    #[error("{file}: cannot read: {reason}")]
    Io { file: String, reason: String },
}

impl WorldError {
    pub(crate) fn invalid(file: &str, field: impl Into<String>, reason: impl Into<String>) -> Self {
        WorldError::Invalid {
            file: file.to_string(),
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// The field named by the error, if it names one.
    pub fn field(&self) -> Option<&str> {
        match self {
            WorldError::Invalid { field, .. } => Some(field),
            WorldError::Io { .. } => None,
        }
    }
}
