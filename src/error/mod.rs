//! gridnav's one error type, by what a caller does about it: fix the input,
//! fix or replace a file, look at the device, accept an interruption, or
//! report a bug. Every library function that can fail returns
//! [`Result`]; the CLI maps the classes to its exit codes
//! ([`Error::exit_code`]) and the Python package to exception classes.
//!
//! Messages read as anyhow's `{:#}` did: the outermost context first, each
//! cause after a `: `, so a message is one line.
//!
//! May import: nothing of the crate; every layer uses it.

/// A gridnav result.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What failed on a device.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DeviceFault {
    /// No adapter matched, or it could not be opened.
    Unavailable,
    /// The device was lost (driver reset, unplugged GPU).
    Lost,
    /// The device ran out of memory.
    OutOfMemory,
    /// A size over one of the device's limits (a binding, workgroup memory).
    Limit,
    /// Any other device or driver failure.
    Failed,
}

/// Everything that can go wrong, in classes a caller acts on.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The caller's input: a config value or a file it names (a map file),
    /// a flag, an adapter name or index, a shape that does not match.
    #[error("{0}")]
    Input(String),
    /// A checkpoint or run directory: missing, unreadable, corrupt, or from
    /// another config.
    #[error("{0}")]
    Checkpoint(String),
    /// The device: unavailable, lost, out of memory, over a limit.
    #[error("{message}")]
    Device { fault: DeviceFault, message: String },
    /// Stopped on request (Ctrl-C, SIGTERM); what was done is kept.
    #[error("{0}")]
    Interrupted(String),
    /// The run itself failed (a non-finite loss, I/O while writing, ranks
    /// out of sync) or a bug in gridnav.
    #[error("{0}")]
    Failed(String),
}

/// The class of an [`Error`], for callers that branch on it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ErrorKind {
    Input,
    Checkpoint,
    Device(DeviceFault),
    Interrupted,
    Failed,
}

impl Error {
    pub fn input(msg: impl std::fmt::Display) -> Self {
        Error::Input(msg.to_string())
    }
    pub fn checkpoint(msg: impl std::fmt::Display) -> Self {
        Error::Checkpoint(msg.to_string())
    }
    pub fn device(fault: DeviceFault, msg: impl std::fmt::Display) -> Self {
        Error::Device {
            fault,
            message: msg.to_string(),
        }
    }
    pub fn failed(msg: impl std::fmt::Display) -> Self {
        Error::Failed(msg.to_string())
    }

    pub fn kind(&self) -> ErrorKind {
        match self {
            Error::Input(_) => ErrorKind::Input,
            Error::Checkpoint(_) => ErrorKind::Checkpoint,
            Error::Device { fault, .. } => ErrorKind::Device(*fault),
            Error::Interrupted(_) => ErrorKind::Interrupted,
            Error::Failed(_) => ErrorKind::Failed,
        }
    }

    /// The CLI's exit code: 2 for input (files included), 130 for an
    /// interruption, 1 for any other failure.
    pub fn exit_code(&self) -> i32 {
        match self {
            Error::Input(_) | Error::Checkpoint(_) => 2,
            Error::Interrupted(_) => 130,
            Error::Device { .. } | Error::Failed(_) => 1,
        }
    }

    /// The same error with `context` in front of its message.
    pub fn context(self, context: impl std::fmt::Display) -> Self {
        let wrap = |m: String| format!("{context}: {m}");
        match self {
            Error::Input(m) => Error::Input(wrap(m)),
            Error::Checkpoint(m) => Error::Checkpoint(wrap(m)),
            Error::Device { fault, message } => Error::Device {
                fault,
                message: wrap(message),
            },
            Error::Interrupted(m) => Error::Interrupted(wrap(m)),
            Error::Failed(m) => Error::Failed(wrap(m)),
        }
    }

    /// The same message in another class (an engine's failure that was the
    /// caller's input after all, say).
    pub fn into_kind(self, kind: fn(String) -> Error) -> Self {
        match self {
            Error::Input(m)
            | Error::Checkpoint(m)
            | Error::Interrupted(m)
            | Error::Failed(m)
            | Error::Device { message: m, .. } => kind(m),
        }
    }
}

/// Context on a gridnav result, keeping its class.
pub trait Context<T> {
    fn context(self, context: impl std::fmt::Display) -> Result<T>;
    fn with_context<C: std::fmt::Display>(self, f: impl FnOnce() -> C) -> Result<T>;
}

impl<T> Context<T> for Result<T> {
    fn context(self, context: impl std::fmt::Display) -> Result<T> {
        self.map_err(|e| e.context(context))
    }
    fn with_context<C: std::fmt::Display>(self, f: impl FnOnce() -> C) -> Result<T> {
        self.map_err(|e| e.context(f()))
    }
}

/// A class for another library's error (or a missing value): `.or_input("reading
/// the config")?` is an [`Error::Input`] whose message ends in the cause's.
pub trait Classify<T> {
    fn classify(self, kind: fn(String) -> Error, context: &dyn std::fmt::Display) -> Result<T>;

    fn or_input(self, context: impl std::fmt::Display) -> Result<T>
    where
        Self: Sized,
    {
        self.classify(Error::Input, &context)
    }
    fn or_checkpoint(self, context: impl std::fmt::Display) -> Result<T>
    where
        Self: Sized,
    {
        self.classify(Error::Checkpoint, &context)
    }
    fn or_failed(self, context: impl std::fmt::Display) -> Result<T>
    where
        Self: Sized,
    {
        self.classify(Error::Failed, &context)
    }
    /// [`Classify::or_input`] with the context made only on failure.
    fn or_input_with<C: std::fmt::Display>(self, f: impl FnOnce() -> C) -> Result<T>;
    fn or_checkpoint_with<C: std::fmt::Display>(self, f: impl FnOnce() -> C) -> Result<T>;
    fn or_failed_with<C: std::fmt::Display>(self, f: impl FnOnce() -> C) -> Result<T>;
}

impl<T, E: std::fmt::Display> Classify<T> for std::result::Result<T, E> {
    fn classify(self, kind: fn(String) -> Error, context: &dyn std::fmt::Display) -> Result<T> {
        self.map_err(|e| kind(format!("{context}: {e}")))
    }
    fn or_input_with<C: std::fmt::Display>(self, f: impl FnOnce() -> C) -> Result<T> {
        self.map_err(|e| Error::Input(format!("{}: {e}", f())))
    }
    fn or_checkpoint_with<C: std::fmt::Display>(self, f: impl FnOnce() -> C) -> Result<T> {
        self.map_err(|e| Error::Checkpoint(format!("{}: {e}", f())))
    }
    fn or_failed_with<C: std::fmt::Display>(self, f: impl FnOnce() -> C) -> Result<T> {
        self.map_err(|e| Error::Failed(format!("{}: {e}", f())))
    }
}

impl<T> Classify<T> for Option<T> {
    fn classify(self, kind: fn(String) -> Error, context: &dyn std::fmt::Display) -> Result<T> {
        self.ok_or_else(|| kind(context.to_string()))
    }
    fn or_input_with<C: std::fmt::Display>(self, f: impl FnOnce() -> C) -> Result<T> {
        self.ok_or_else(|| Error::Input(f().to_string()))
    }
    fn or_checkpoint_with<C: std::fmt::Display>(self, f: impl FnOnce() -> C) -> Result<T> {
        self.ok_or_else(|| Error::Checkpoint(f().to_string()))
    }
    fn or_failed_with<C: std::fmt::Display>(self, f: impl FnOnce() -> C) -> Result<T> {
        self.ok_or_else(|| Error::Failed(f().to_string()))
    }
}

/// `bail!(Input, "...", args)`: return that class of error, formatted.
#[macro_export]
macro_rules! bail {
    ($kind:ident, $($arg:tt)+) => {
        return Err($crate::Error::$kind(format!($($arg)+)))
    };
}

/// `ensure!(cond, Input, "...", args)`: [`bail!`] unless `cond` holds.
#[macro_export]
macro_rules! ensure {
    ($cond:expr, $kind:ident, $($arg:tt)+) => {
        if !$cond {
            $crate::bail!($kind, $($arg)+);
        }
    };
}

impl Error {
    /// An error of this class with another message.
    pub fn with_message(&self, message: String) -> Self {
        match self {
            Error::Input(_) => Error::Input(message),
            Error::Checkpoint(_) => Error::Checkpoint(message),
            Error::Device { fault, .. } => Error::Device {
                fault: *fault,
                message,
            },
            Error::Interrupted(_) => Error::Interrupted(message),
            Error::Failed(_) => Error::Failed(message),
        }
    }

    /// The same message as the caller's input, whatever its class below
    /// (what fails before a run starts is input: the CLI's exit code 2).
    pub fn as_input(self) -> Self {
        self.into_kind(Error::Input)
    }

    /// The same message as a failure, unless it is the device's: a device
    /// error keeps its class (and fault).
    pub fn as_failure(self) -> Self {
        match self {
            d @ Error::Device { .. } => d,
            e => e.into_kind(Error::Failed),
        }
    }

    /// An untyped error: of the class of the typed error it wraps, if any,
    /// else `default`; its message is the whole chain.
    pub fn from_anyhow(e: anyhow::Error, default: fn(String) -> Error) -> Self {
        let message = format!("{e:#}");
        match e.chain().find_map(|c| c.downcast_ref::<Error>()) {
            Some(typed) => typed.with_message(message),
            None => default(message),
        }
    }
}

/// While modules move from `anyhow` to [`Error`]: an untyped error keeps
/// the class of a typed one it wraps, else is a failure. Removed with the
/// last `anyhow` use.
impl From<anyhow::Error> for Error {
    fn from(e: anyhow::Error) -> Self {
        Error::from_anyhow(e, Error::Failed)
    }
}
