//! The engine's error type: every failure that bad input can cause, with enough context
//! (file, tensor or field, expected value) to fix it without reading the source.

use std::fmt;
use std::path::PathBuf;

/// Result alias used throughout the core.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// An error from the engine, a checkpoint, a dataset or a plugin.
#[derive(Debug)]
pub enum Error {
    /// An I/O failure on a named file.
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A file whose content is not what it should be: `what` names the field or tensor,
    /// `message` says what was expected and what was found.
    Invalid {
        path: PathBuf,
        what: String,
        message: String,
    },
    /// A request the engine cannot carry out (an unknown name, an unsupported device op, ...).
    Unsupported(String),
    /// A plugin failed to load or reported an error.
    Plugin { plugin: String, message: String },
}

impl Error {
    /// An [`Error::Invalid`] for `path`, naming the field or tensor `what`.
    pub fn invalid(
        path: impl Into<PathBuf>,
        what: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        Error::Invalid {
            path: path.into(),
            what: what.into(),
            message: message.into(),
        }
    }

    /// An [`Error::Io`] for `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Io { path, source } => write!(f, "{}: {source}", path.display()),
            Error::Invalid {
                path,
                what,
                message,
            } => write!(f, "{}: {what}: {message}", path.display()),
            Error::Unsupported(message) => write!(f, "{message}"),
            Error::Plugin { plugin, message } => write!(f, "plugin {plugin}: {message}"),
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}
