//! Digital inputs: one bit read from a device (an E-stop loop, a limit
//! switch, a CiA 401 I/O node's input line).

use crate::ErrorType;

/// One digital input line.
pub trait DigitalInput: ErrorType {
    /// Whether the input is active now (for an E-stop: pressed, i.e. its
    /// safety loop is open).
    ///
    /// # Errors
    /// The device's error when the line cannot be read (disconnected, no
    /// answer): a caller treats an unreadable E-stop as engaged.
    fn is_active(&mut self) -> Result<bool, Self::Error>;
}

impl<T: DigitalInput + ?Sized> DigitalInput for &mut T {
    fn is_active(&mut self) -> Result<bool, Self::Error> {
        (**self).is_active()
    }
}
