//! A simulated E-stop input: the E-stop loop wired to a digital input of
//! the cell's CiA 401 I/O node, as the cell daemon reads it. Pressing the
//! mushroom button opens the loop: the input reads active until it is
//! released. Clones share the button (one is the daemon's device, another
//! the test's or simulated operator's hand on it).

use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};

use hotcell_hal::ErrorType;
use hotcell_hal::digital::DigitalInput;

use crate::error::SimError;

const RELEASED: u8 = 0;
const PRESSED: u8 = 1;
const DISCONNECTED: u8 = 2;

/// A simulated E-stop button on a digital input.
#[derive(Debug, Clone)]
pub struct SimEStopInput {
    name: String,
    state: Arc<AtomicU8>,
}

impl SimEStopInput {
    /// A released button named `name`.
    #[must_use]
    pub fn new(name: &str) -> Self {
        Self {
            name: name.to_owned(),
            state: Arc::new(AtomicU8::new(RELEASED)),
        }
    }

    /// The input's name.
    #[must_use]
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Presses the button (the loop opens; the input reads active).
    pub fn press(&self) {
        self.state.store(PRESSED, Ordering::SeqCst);
    }

    /// Releases the button (the loop closes; the input reads inactive).
    pub fn release(&self) {
        self.state.store(RELEASED, Ordering::SeqCst);
    }

    /// Cuts the input's wire to the I/O node: reads fail with
    /// [`SimError::Disconnected`] until [`Self::release`] or
    /// [`Self::press`].
    pub fn disconnect(&self) {
        self.state.store(DISCONNECTED, Ordering::SeqCst);
    }
}

impl ErrorType for SimEStopInput {
    type Error = SimError;
}

impl DigitalInput for SimEStopInput {
    fn is_active(&mut self) -> Result<bool, SimError> {
        match self.state.load(Ordering::SeqCst) {
            RELEASED => Ok(false),
            PRESSED => Ok(true),
            _ => Err(SimError::Disconnected {
                device: self.name.clone(),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hotcell_hal::{Error as _, ErrorKind};

    #[test]
    fn press_release_and_a_cut_wire_are_read_through_the_clone() {
        let button = SimEStopInput::new("estop");
        let mut input = button.clone();
        assert!(!input.is_active().unwrap());
        button.press();
        assert!(input.is_active().unwrap());
        button.release();
        assert!(!input.is_active().unwrap());
        button.disconnect();
        let e = input.is_active().unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
        assert!(e.to_string().contains("estop"), "{e}");
        assert_eq!(input.name(), "estop");
    }
}
