//! Re-opening a lost serial link, shared by the serial drivers: the
//! adapter was unplugged or the unit powered off, and it comes back under
//! the same name (a udev symlink under `/dev/hotcell/`).

use core::fmt;
use core::time::Duration;
use std::io;
use std::time::Instant;

/// Opens the link again.
pub(crate) type Reopen<P> = Box<dyn FnMut() -> io::Result<P> + Send>;

/// A driver's way back to its device: how to re-open it and how often to
/// try.
pub(crate) struct Relink<P> {
    reopen: Option<Reopen<P>>,
    interval: Duration,
    last: Option<Instant>,
}

impl<P> fmt::Debug for Relink<P> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Relink")
            .field("can_reopen", &self.reopen.is_some())
            .field("interval", &self.interval)
            .finish_non_exhaustive()
    }
}

impl<P> Relink<P> {
    /// No way back (the driver was handed a port it cannot re-open).
    pub(crate) const fn none(interval: Duration) -> Self {
        Self {
            reopen: None,
            interval,
            last: None,
        }
    }

    /// Re-opens with `reopen` from now on.
    pub(crate) fn set(&mut self, reopen: impl FnMut() -> io::Result<P> + Send + 'static) {
        self.reopen = Some(Box::new(reopen));
    }

    /// Tries to re-open the link, at most once per interval (wall time):
    /// `None` when there is no way back or the next try is not due yet.
    pub(crate) fn attempt(&mut self) -> Option<io::Result<P>> {
        let due = self.last.is_none_or(|t| t.elapsed() >= self.interval);
        let reopen = self.reopen.as_mut().filter(|_| due)?;
        self.last = Some(Instant::now());
        Some(reopen())
    }
}

/// Opens the serial device at `path` as 8N1 at `baud` with read timeout
/// `timeout`; the returned opener can be called again to re-open it.
#[cfg(unix)]
pub(crate) fn serial_opener(
    path: &str,
    baud: u32,
    timeout: Duration,
) -> impl FnMut() -> io::Result<serialport::TTYPort> + Clone + Send + 'static {
    let path = path.to_owned();
    move || {
        serialport::new(&path, baud)
            .timeout(timeout)
            .open_native()
            .map_err(io::Error::from)
    }
}

/// Whether `e` says the serial link is gone (the adapter unplugged, the
/// far end of a pty closed): the driver marks the link lost and re-opens.
pub(crate) fn is_disconnect(e: &io::Error) -> bool {
    use io::ErrorKind as K;
    matches!(
        e.kind(),
        K::BrokenPipe
            | K::UnexpectedEof
            | K::ConnectionReset
            | K::ConnectionAborted
            | K::NotConnected
    ) || matches!(e.raw_os_error(), Some(5 | 6 | 19)) // EIO, ENXIO, ENODEV
}

/// Writes `bytes` to `port` and waits until they have left (flush).
///
/// `serialport`'s flush is `tcdrain`, and it reports every failure other
/// than `EINTR` as an `Other` "flush failed" without the errno; on a tty
/// that was open a moment ago `tcdrain` fails only when the device went
/// away (`EIO` on a hung-up pty, `ENXIO`/`ENODEV` on an unplugged adapter,
/// `EBADF`), so such a failure is reported as a lost link
/// ([`io::ErrorKind::BrokenPipe`], the original kept as its source).
///
/// # Errors
/// The write's error as it is; a flush error of kind `Other` as
/// `BrokenPipe`, others as they are.
pub(crate) fn write_and_drain<P: io::Write>(port: &mut P, bytes: &[u8]) -> io::Result<()> {
    port.write_all(bytes)?;
    port.flush().map_err(|e| {
        if e.kind() == io::ErrorKind::Other && e.raw_os_error().is_none() {
            io::Error::new(io::ErrorKind::BrokenPipe, e)
        } else {
            e
        }
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    /// A port whose writes go through and whose flush fails as
    /// `serialport`'s does on a hung-up pty.
    struct HungUp(io::ErrorKind);

    impl io::Write for HungUp {
        fn write(&mut self, b: &[u8]) -> io::Result<usize> {
            Ok(b.len())
        }
        fn flush(&mut self) -> io::Result<()> {
            Err(io::Error::new(self.0, "flush failed"))
        }
    }

    #[test]
    fn a_failed_drain_is_a_lost_link() {
        let e = write_and_drain(&mut HungUp(io::ErrorKind::Other), b"x").unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::BrokenPipe);
        assert!(is_disconnect(&e));
        // A timed-out drain stays a timeout.
        let e = write_and_drain(&mut HungUp(io::ErrorKind::TimedOut), b"x").unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::TimedOut);
        assert!(!is_disconnect(&e));
        assert!(is_disconnect(&io::Error::from_raw_os_error(5)));
    }

    #[test]
    fn attempts_are_rate_limited() {
        let mut r: Relink<u32> = Relink::none(Duration::from_secs(3600));
        assert!(r.attempt().is_none(), "no way back");
        let mut n = 0;
        r.set(move || {
            n += 1;
            Ok(n)
        });
        assert_eq!(r.attempt().unwrap().unwrap(), 1);
        assert!(r.attempt().is_none(), "not due for an hour");
        let mut r: Relink<u32> = Relink::none(Duration::ZERO);
        r.set(|| Err(io::Error::from(io::ErrorKind::NotFound)));
        assert!(r.attempt().unwrap().is_err());
        assert!(r.attempt().unwrap().is_err());
    }

    #[test]
    fn a_missing_device_fails_to_open() {
        let mut open = serial_opener("/nonexistent/hotcell-tty", 9600, Duration::from_millis(10));
        assert!(open().is_err());
    }
}
