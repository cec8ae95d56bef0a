//! Teleautonomy (the paper's §III): reactive motor schemas, their
//! coordination by vector summation into behaviour assemblages, the D&D
//! state machine (inspection → move_to_goal → apply_tool, with failure
//! edges and the jam → escape → resume loop) under the operator's
//! supervision, and the arm's resolved-rate Cartesian control.
//!
//! - [`schemas`]: the six motor schemas of apply_tool and move_to_goal's
//!   avoid_obstacle, each a pure function of a typed input returning a
//!   twist `[v; Ω]` (base frame, linear first).
//! - [`path`]: the work-piece model ([`path::PipeModel`], from perception)
//!   and `generate_tool_path` (the circumferential cut as an arc, a
//!   function of the path parameter).
//! - [`rate`]: damped-least-squares resolved-rate control within the
//!   joints' limits for any input.
//! - [`controller`]: [`TeleautoController`], generic over
//!   [`hotcell_hal::servo::ArmVelocity`] and
//!   [`hotcell_hal::force::ForceSensor`].

pub mod controller;
pub mod path;
pub mod rate;
pub mod schemas;

pub use controller::{
    Active, Hold, Mode, MoveStage, State, TeleautoConfig, TeleautoController, TickReport, ToolStage,
};
pub use path::{ArcPath, CutSpec, PipeModel, generate_tool_path};
pub use rate::{RateCommand, RateConfig, ResolvedRate};

use hotcell_hal::ErrorKind;

/// Why teleautonomy refused or stopped.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TeleautoError {
    /// A parameter is unusable.
    #[error("{what}: {reason}")]
    InvalidParameter {
        /// Which parameter.
        what: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// A device failed in a way the controller does not handle by
    /// waiting or escaping (the cell goes to its safe state).
    #[error("{device}: {kind}")]
    Device {
        /// Which device (`"arm"`, `"force sensor"`).
        device: &'static str,
        /// The error's kind.
        kind: ErrorKind,
        /// The device's error.
        #[source]
        source: Box<dyn core::error::Error + Send + Sync>,
    },
}

impl TeleautoError {
    pub(crate) fn invalid(what: &'static str, reason: impl Into<String>) -> Self {
        Self::InvalidParameter {
            what,
            reason: reason.into(),
        }
    }

    /// The portable classification.
    #[must_use]
    pub const fn kind(&self) -> ErrorKind {
        match self {
            Self::InvalidParameter { .. } => ErrorKind::InvalidCommand,
            Self::Device { kind, .. } => *kind,
        }
    }
}

impl hotcell_hal::Error for TeleautoError {
    fn kind(&self) -> ErrorKind {
        Self::kind(self)
    }
}
