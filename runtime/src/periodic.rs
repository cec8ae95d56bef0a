//! Absolute-deadline periodic execution.
//!
//! Tick `k` is due at `deadline_k = start + k·period`: the loop sleeps to
//! that absolute time (`clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`
//! on the real clock), so lateness never accumulates into drift. When a tick
//! wakes so late that later deadlines have already passed, those ticks are
//! skipped (not run in a burst) and counted as misses.
//!
//! The clock is a [`LoopClock`]: [`MonotonicLoopClock`] sleeps; [`SimLoopClock`]
//! moves a [`ManualClock`] to each deadline and never sleeps, so a simulated
//! loop is bit-reproducible and runs as fast as its body.
//!
//! ```
//! use core::time::Duration;
//! use hotcell_hal::ManualClock;
//! use hotcell_runtime::periodic::{Periodic, SimLoopClock};
//!
//! let clock = ManualClock::new();
//! let mut lp = Periodic::new(SimLoopClock::new(clock.clone()), Duration::from_millis(1))?;
//! for _ in 0..3 {
//!     let tick = lp.wait();
//!     assert_eq!(tick.lateness, Duration::ZERO);
//! }
//! assert_eq!(clock.now().as_nanos(), 2_000_000);
//! # use hotcell_hal::Clock as _;
//! # Ok::<(), hotcell_runtime::periodic::PeriodError>(())
//! ```

use core::time::Duration;

use hotcell_hal::{Clock, ManualClock, Timestamp};
use rustix::time::{ClockId, Timespec};

/// A clock a periodic loop can sleep on.
pub trait LoopClock {
    /// The current time.
    fn now(&self) -> Timestamp;

    /// Returns at `deadline` or later (at once when it has passed).
    fn sleep_until(&mut self, deadline: Timestamp);
}

/// The host's `CLOCK_MONOTONIC` (epoch: boot), sleeping with
/// `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicLoopClock;

/// `CLOCK_MONOTONIC` now, as a [`Timestamp`] (nanoseconds since boot).
#[must_use]
pub fn monotonic_now() -> Timestamp {
    let t = rustix::time::clock_gettime(ClockId::Monotonic);
    let secs = u64::try_from(t.tv_sec).unwrap_or(0);
    let nanos = u64::try_from(t.tv_nsec).unwrap_or(0);
    Timestamp::from_nanos(secs.saturating_mul(1_000_000_000).saturating_add(nanos))
}

impl LoopClock for MonotonicLoopClock {
    fn now(&self) -> Timestamp {
        monotonic_now()
    }

    fn sleep_until(&mut self, deadline: Timestamp) {
        let n = deadline.as_nanos();
        let request = Timespec {
            tv_sec: i64::try_from(n / 1_000_000_000).unwrap_or(i64::MAX),
            tv_nsec: i64::try_from(n % 1_000_000_000).unwrap_or(0),
        };
        // Restart after a signal: the deadline is absolute, so a restarted
        // sleep still ends on time. Any other error (there is none for a
        // valid timespec on CLOCK_MONOTONIC) returns at once.
        while let Err(rustix::io::Errno::INTR) =
            rustix::thread::clock_nanosleep_absolute(ClockId::Monotonic, &request)
        {}
    }
}

/// A simulated clock: sleeping moves the [`ManualClock`] to the deadline.
#[derive(Debug, Clone, Default)]
pub struct SimLoopClock {
    clock: ManualClock,
}

impl SimLoopClock {
    /// A loop clock that drives `clock`.
    #[must_use]
    pub const fn new(clock: ManualClock) -> Self {
        Self { clock }
    }

    /// The driven clock.
    #[must_use]
    pub const fn clock(&self) -> &ManualClock {
        &self.clock
    }
}

impl LoopClock for SimLoopClock {
    fn now(&self) -> Timestamp {
        self.clock.now()
    }

    fn sleep_until(&mut self, deadline: Timestamp) {
        self.clock.advance_to(deadline);
    }
}

/// A period that is not usable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("loop period {0:?} must be between 1 µs and 1 h")]
pub struct PeriodError(pub Duration);

/// One tick of a [`Periodic`] loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    /// The tick's number `k` (deadline `start + k·period`); skipped ticks
    /// leave gaps.
    pub index: u64,
    /// When the tick was due.
    pub deadline: Timestamp,
    /// When the loop woke for it.
    pub woke: Timestamp,
    /// `woke − deadline`.
    pub lateness: Duration,
    /// Ticks skipped before this one because their deadlines had passed
    /// by the time this one woke (`⌊lateness / period⌋`).
    pub skipped: u64,
}

impl Tick {
    /// Periods elapsed since the previous tick (`1 + skipped`).
    #[must_use]
    pub const fn periods(&self) -> u64 {
        1 + self.skipped
    }
}

/// An absolute-deadline periodic loop on a [`LoopClock`].
#[derive(Debug, Clone)]
pub struct Periodic<C> {
    clock: C,
    period: u64,
    start: Timestamp,
    next: u64,
    missed: u64,
}

impl<C: LoopClock> Periodic<C> {
    /// A loop whose tick 0 is due now.
    ///
    /// # Errors
    /// [`PeriodError`] for a period below 1 µs or above 1 h.
    pub fn new(clock: C, period: Duration) -> Result<Self, PeriodError> {
        let start = clock.now();
        Self::starting_at(clock, period, start)
    }

    /// A loop whose tick 0 is due at `start`.
    ///
    /// # Errors
    /// [`PeriodError`] for a period below 1 µs or above 1 h.
    pub fn starting_at(clock: C, period: Duration, start: Timestamp) -> Result<Self, PeriodError> {
        if period < Duration::from_micros(1) || period > Duration::from_secs(3600) {
            return Err(PeriodError(period));
        }
        Ok(Self {
            clock,
            // ≤ 3.6e12 ns: fits.
            period: u64::try_from(period.as_nanos()).map_err(|_| PeriodError(period))?,
            start,
            next: 0,
            missed: 0,
        })
    }

    /// The period.
    #[must_use]
    pub const fn period(&self) -> Duration {
        Duration::from_nanos(self.period)
    }

    /// The loop clock.
    #[must_use]
    pub const fn clock(&self) -> &C {
        &self.clock
    }

    /// Ticks skipped so far.
    #[must_use]
    pub const fn missed(&self) -> u64 {
        self.missed
    }

    /// The deadline of tick `k`.
    #[must_use]
    pub fn deadline(&self, k: u64) -> Timestamp {
        Timestamp::from_nanos(
            self.start
                .as_nanos()
                .saturating_add(k.saturating_mul(self.period)),
        )
    }

    /// Sleeps to the next tick's deadline and returns the tick. A tick
    /// that wakes a whole period or more late skips the ticks whose
    /// deadlines passed meanwhile (counted in [`Tick::skipped`]).
    pub fn wait(&mut self) -> Tick {
        let index = self.next;
        let deadline = self.deadline(index);
        self.clock.sleep_until(deadline);
        let woke = self.clock.now().max(deadline);
        let lateness = woke - deadline;
        let late = u64::try_from(lateness.as_nanos()).unwrap_or(u64::MAX);
        let skipped = late / self.period;
        self.missed = self.missed.saturating_add(skipped);
        self.next = index.saturating_add(1).saturating_add(skipped);
        Tick {
            index,
            deadline,
            woke,
            lateness,
            skipped,
        }
    }
}

/// A device's stream of samples, as a device-clocked loop reads it: the
/// queue between the device's driver (which receives what the device sends
/// at its own rhythm: CAN SYNC, a force sensor's RDT stream) and the loop.
pub trait SampleStream {
    /// One sample.
    type Sample;

    /// The oldest waiting sample, waiting up to `timeout` for one; `None`
    /// when none came (or the stream ended).
    fn recv_timeout(&mut self, timeout: Duration) -> Option<Self::Sample>;

    /// The oldest waiting sample, never blocking.
    fn try_recv(&mut self) -> Option<Self::Sample>;
}

impl<T> SampleStream for std::sync::mpsc::Receiver<T> {
    type Sample = T;

    fn recv_timeout(&mut self, timeout: Duration) -> Option<T> {
        std::sync::mpsc::Receiver::recv_timeout(self, timeout).ok()
    }

    fn try_recv(&mut self) -> Option<T> {
        std::sync::mpsc::Receiver::try_recv(self).ok()
    }
}

/// One tick of a [`DeviceClocked`] loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceTick<T> {
    /// Ticks run so far, this one included.
    pub index: u64,
    /// The newest sample.
    pub sample: T,
    /// Older samples that were waiting too, dropped ("drain to newest"):
    /// the loop fell behind the device by that many samples.
    pub drained: u64,
}

/// The device sent nothing within the loop's timeout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("the pacing device sent nothing for {0:?}")]
pub struct StreamSilent(pub Duration);

/// A device-clocked loop: instead of a timer, the device's own rhythm
/// paces it. Each [`DeviceClocked::wait`] blocks until the device's next
/// sample, then drains the queue and hands the newest one to the loop
/// body, so a loop that fell behind catches up at once (on the freshest
/// data) instead of working through stale samples; the dropped ones are
/// counted. A silent device ends the wait after the timeout, for the
/// caller to treat as stale data.
#[derive(Debug)]
pub struct DeviceClocked<S> {
    stream: S,
    timeout: Duration,
    ticks: u64,
    drained: u64,
    silences: u64,
}

impl<S: SampleStream> DeviceClocked<S> {
    /// A loop paced by `stream`, waiting up to `timeout` per tick.
    #[must_use]
    pub const fn new(stream: S, timeout: Duration) -> Self {
        Self {
            stream,
            timeout,
            ticks: 0,
            drained: 0,
            silences: 0,
        }
    }

    /// Waits for the device's next sample and drains to the newest.
    ///
    /// # Errors
    /// [`StreamSilent`] when nothing arrived within the timeout.
    pub fn wait(&mut self) -> Result<DeviceTick<S::Sample>, StreamSilent> {
        let Some(mut sample) = self.stream.recv_timeout(self.timeout) else {
            self.silences += 1;
            return Err(StreamSilent(self.timeout));
        };
        let mut drained = 0;
        while let Some(newer) = self.stream.try_recv() {
            sample = newer;
            drained += 1;
        }
        self.ticks += 1;
        self.drained += drained;
        Ok(DeviceTick {
            index: self.ticks,
            sample,
            drained,
        })
    }

    /// Ticks run.
    #[must_use]
    pub const fn ticks(&self) -> u64 {
        self.ticks
    }

    /// Samples dropped by draining, in all.
    #[must_use]
    pub const fn drained(&self) -> u64 {
        self.drained
    }

    /// Waits that ended in silence.
    #[must_use]
    pub const fn silences(&self) -> u64 {
        self.silences
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn sim_loop_hits_every_deadline_without_drift() {
        let clock = ManualClock::new();
        clock.advance(Duration::from_nanos(123));
        let mut lp = Periodic::new(SimLoopClock::new(clock.clone()), MS).unwrap();
        for k in 0..1000 {
            let t = lp.wait();
            assert_eq!(t.index, k);
            assert_eq!(t.deadline.as_nanos(), 123 + k * 1_000_000);
            assert_eq!(t.lateness, Duration::ZERO);
            assert_eq!(t.skipped, 0);
            // A body shorter than the period does not shift later deadlines.
            clock.advance(Duration::from_micros(300));
        }
        assert_eq!(lp.missed(), 0);
    }

    #[test]
    fn overrun_skips_and_counts_missed_ticks() {
        let clock = ManualClock::new();
        let mut lp = Periodic::new(SimLoopClock::new(clock.clone()), MS).unwrap();
        assert_eq!(lp.wait().index, 0);
        // The body of tick 0 takes 3.5 periods: ticks 1..=3 are due while
        // it runs. Tick 1 wakes 2.5 periods late and skips 2 and 3.
        clock.advance(Duration::from_micros(3500));
        let t = lp.wait();
        assert_eq!(t.index, 1);
        assert_eq!(t.lateness, Duration::from_micros(2500));
        assert_eq!(t.skipped, 2);
        assert_eq!(t.periods(), 3);
        // Back on the grid: tick 4 at 4 ms, on time.
        let t = lp.wait();
        assert_eq!((t.index, t.lateness, t.skipped), (4, Duration::ZERO, 0));
        assert_eq!(t.deadline.as_nanos(), 4_000_000);
        assert_eq!(lp.missed(), 2);
    }

    #[test]
    fn a_late_tick_under_one_period_skips_nothing() {
        let clock = ManualClock::new();
        let mut lp = Periodic::new(SimLoopClock::new(clock.clone()), MS).unwrap();
        lp.wait();
        clock.advance(Duration::from_micros(1999));
        let t = lp.wait();
        assert_eq!((t.index, t.skipped), (1, 0));
        assert_eq!(t.lateness, Duration::from_micros(999));
    }

    #[test]
    fn bad_periods_are_refused() {
        let c = SimLoopClock::default();
        assert!(Periodic::new(c.clone(), Duration::ZERO).is_err());
        assert!(Periodic::new(c.clone(), Duration::from_nanos(999)).is_err());
        assert!(Periodic::new(c, Duration::from_secs(3601)).is_err());
    }

    #[test]
    fn monotonic_clock_sleeps_to_the_deadline() {
        // Not a timing assertion: an absolute sleep never returns early.
        let mut c = MonotonicLoopClock;
        let deadline = c.now() + Duration::from_micros(200);
        c.sleep_until(deadline);
        assert!(c.now() >= deadline);
        // A past deadline returns at once (no panic, no error).
        c.sleep_until(Timestamp::from_nanos(1));
    }

    #[test]
    fn device_clocked_loop_takes_the_newest_sample_and_counts_the_drained() {
        let (tx, rx) = std::sync::mpsc::channel::<u64>();
        let mut lp = DeviceClocked::new(rx, Duration::from_millis(5));
        tx.send(1).unwrap();
        let t = lp.wait().unwrap();
        assert_eq!((t.index, t.sample, t.drained), (1, 1, 0));
        // The loop fell behind by three samples: it runs once, on the
        // newest.
        for s in 2..=5 {
            tx.send(s).unwrap();
        }
        let t = lp.wait().unwrap();
        assert_eq!((t.index, t.sample, t.drained), (2, 5, 3));
        assert_eq!(lp.drained(), 3);
        // Silence: an error after the timeout, not a tick.
        assert_eq!(lp.wait(), Err(StreamSilent(Duration::from_millis(5))));
        assert_eq!((lp.ticks(), lp.silences()), (2, 1));
        // A producer on its own thread paces the loop.
        let producer = std::thread::spawn(move || {
            for s in 6..=8 {
                tx.send(s).unwrap();
            }
        });
        producer.join().unwrap();
        let t = lp.wait().unwrap();
        assert_eq!((t.sample, t.drained), (8, 2));
    }
}
