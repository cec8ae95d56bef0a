//! Driver tasks: each device's driver runs on its own thread, and the
//! fixed-rate loop talks to it through queues, never calling the device
//! itself.
//!
//! The loop *submits* a job (read the device, apply a command) for its
//! cycle and *waits* for the reply until a deadline it chooses (a fraction
//! of its period), so a slow device costs the loop that wait, never more.
//! A driver that has not answered is *busy*: it gets no new jobs (they
//! would queue up behind a hung one) until it answers, and the loop reports
//! it late once it owes a reply for more cycles than its deadline
//! ([`DriverTask::late_since`]). A driver whose thread ended — a job
//! panicked (the panic is caught on the driver's thread, and its message
//! kept), or it was told to stop — is *dead* ([`DriverTask::dead`]). The
//! loop's thread never panics because a driver did.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender, TryRecvError};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::Instant;

use crate::rt::{RtOutcome, fifo_for_this_thread};

/// A job for a driver: runs on the driver's thread with its device.
pub type Job<D, R> = Box<dyn FnOnce(&mut D) -> R + Send>;

/// What [`DriverTask::wait`] saw.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Poll<R> {
    /// The reply to the outstanding job.
    Ready(R),
    /// No job is outstanding.
    Idle,
    /// The deadline passed first: the driver is still busy.
    Pending,
    /// The driver's thread has ended.
    Dead,
}

enum Message<D, R> {
    Job(u64, Job<D, R>),
    Stop,
}

/// One device's driver on its own thread.
pub struct DriverTask<D, R> {
    name: String,
    jobs: Sender<Message<D, R>>,
    replies: Receiver<(u64, R)>,
    next_seq: u64,
    /// The outstanding job: its sequence number and the cycle it was
    /// submitted in.
    owed: Option<(u64, u64)>,
    /// The outstanding job was submitted by the last `submit` and not
    /// waited for yet.
    fresh: bool,
    dead: Option<String>,
    panicked: Arc<Mutex<Option<String>>>,
    thread: Option<JoinHandle<()>>,
    /// Which late replies [`DriverTask::check`] keeps for the next wait
    /// rather than drops ([`DriverTask::keeping_late`]).
    keep_late: fn(&R) -> bool,
    /// A late reply kept: handed over by the next wait or take, first.
    kept: Option<R>,
}

/// Keeps no late reply (the default).
const fn keep_none<R>(_: &R) -> bool {
    false
}

impl<D, R> core::fmt::Debug for DriverTask<D, R> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("DriverTask")
            .field("name", &self.name)
            .field("owed", &self.owed)
            .field("dead", &self.dead)
            .finish_non_exhaustive()
    }
}

fn panic_text(p: &(dyn core::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic".to_owned())
}

impl<D: Send + 'static, R: Send + 'static> DriverTask<D, R> {
    /// Starts the driver of `device` on a thread named `driver:<name>`.
    ///
    /// # Errors
    /// The thread could not be started.
    pub fn spawn(name: &str, device: D) -> std::io::Result<Self> {
        Self::spawn_with(name, device, None).map(|(task, _)| task)
    }

    /// As [`DriverTask::spawn`], the thread under `SCHED_FIFO` at `fifo`
    /// when given (the daemon's `--rt-priority`: its device I/O is then not
    /// starved by the machine's ordinary load); returns what the system
    /// granted ([`RtOutcome::NotRequested`] without `fifo`).
    ///
    /// # Errors
    /// The thread could not be started.
    pub fn spawn_with(
        name: &str,
        mut device: D,
        fifo: Option<u8>,
    ) -> std::io::Result<(Self, RtOutcome)> {
        let (jobs, job_rx) = mpsc::channel::<Message<D, R>>();
        let (reply_tx, replies) = mpsc::channel();
        let (granted_tx, granted) = mpsc::sync_channel(1);
        let panicked = Arc::new(Mutex::new(None));
        let slot = Arc::clone(&panicked);
        let thread = std::thread::Builder::new()
            .name(format!("driver:{name}"))
            .spawn(move || {
                let outcome = fifo.map_or(RtOutcome::NotRequested, fifo_for_this_thread);
                if granted_tx.send(outcome).is_err() {
                    return;
                }
                while let Ok(Message::Job(seq, job)) = job_rx.recv() {
                    match catch_unwind(AssertUnwindSafe(|| job(&mut device))) {
                        Ok(r) => {
                            if reply_tx.send((seq, r)).is_err() {
                                return;
                            }
                        }
                        Err(p) => {
                            *slot.lock().unwrap_or_else(PoisonError::into_inner) =
                                Some(panic_text(p.as_ref()));
                            return;
                        }
                    }
                }
            })?;
        // The thread reports first thing; one that died before (it cannot)
        // would leave the outcome unknown: refused, saying so.
        let outcome = granted.recv().unwrap_or_else(|_| {
            RtOutcome::Refused("the driver thread ended before it started".to_owned())
        });
        let task = Self {
            name: name.to_owned(),
            jobs,
            replies,
            next_seq: 0,
            owed: None,
            fresh: false,
            dead: None,
            panicked,
            thread: Some(thread),
            keep_late: keep_none,
            kept: None,
        };
        Ok((task, outcome))
    }

    /// Keeps the late replies `keep` accepts (a device's error, typically)
    /// instead of dropping them: a busy driver's reply that arrives after
    /// the loop's wait and before its next submit is otherwise dropped by
    /// that submit (the driver is free again, the device read afresh), and
    /// a one-off error in it would never reach the loop. A kept reply is
    /// what the next [`DriverTask::wait`] or [`DriverTask::try_take`]
    /// returns, before the reply to the job submitted meanwhile (taken by
    /// a later one).
    #[must_use]
    pub fn keeping_late(mut self, keep: fn(&R) -> bool) -> Self {
        self.keep_late = keep;
        self
    }

    /// The device's name.
    #[must_use]
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Submits `job` for `cycle`, unless the driver still owes the reply
    /// to an earlier job or is dead. Returns whether it was submitted.
    pub fn submit(&mut self, cycle: u64, job: impl FnOnce(&mut D) -> R + Send + 'static) -> bool {
        self.check();
        if self.dead.is_some() || self.owed.is_some() {
            return false;
        }
        self.next_seq += 1;
        if self
            .jobs
            .send(Message::Job(self.next_seq, Box::new(job)))
            .is_err()
        {
            self.mark_dead();
            return false;
        }
        self.owed = Some((self.next_seq, cycle));
        self.fresh = true;
        true
    }

    /// Waits until `deadline` for the reply to the job just submitted.
    /// A job owed from before (the driver was busy, and the last submit
    /// refused) is not waited for: only a reply already there is taken
    /// (as [`Self::try_take`]), so that a late reply — a device's error
    /// above all — reaches the loop in the cycle it arrives rather than
    /// being dropped, hiding the fault for a cycle.
    pub fn wait(&mut self, deadline: Instant) -> Poll<R> {
        let fresh = core::mem::take(&mut self.fresh);
        if let Some(r) = self.kept.take() {
            return Poll::Ready(r);
        }
        if self.dead.is_some() {
            return Poll::Dead;
        }
        let Some((seq, _)) = self.owed else {
            return Poll::Idle;
        };
        if !fresh {
            return self.try_take();
        }
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.replies.recv_timeout(left) {
                Ok((s, r)) if s == seq => {
                    self.owed = None;
                    return Poll::Ready(r);
                }
                // A reply to a job given up on: dropped.
                Ok(_) => {}
                Err(RecvTimeoutError::Timeout) => return Poll::Pending,
                Err(RecvTimeoutError::Disconnected) => {
                    self.mark_dead();
                    return Poll::Dead;
                }
            }
        }
    }

    /// Takes the reply to the job the driver owes if it has arrived, however
    /// old; never blocks. For jobs that take several cycles (a camera
    /// grab): the loop submits, goes on, and takes the reply when it is
    /// there.
    pub fn try_take(&mut self) -> Poll<R> {
        self.fresh = false;
        if let Some(r) = self.kept.take() {
            return Poll::Ready(r);
        }
        if self.dead.is_some() {
            return Poll::Dead;
        }
        let Some((seq, _)) = self.owed else {
            return Poll::Idle;
        };
        loop {
            match self.replies.try_recv() {
                Ok((s, r)) if s == seq => {
                    self.owed = None;
                    return Poll::Ready(r);
                }
                // A reply to a job given up on: dropped.
                Ok(_) => {}
                Err(TryRecvError::Empty) => {
                    return if self.thread.as_ref().is_some_and(JoinHandle::is_finished) {
                        self.mark_dead();
                        Poll::Dead
                    } else {
                        Poll::Pending
                    };
                }
                Err(TryRecvError::Disconnected) => {
                    self.mark_dead();
                    return Poll::Dead;
                }
            }
        }
    }

    /// Waits until `deadline` for the reply to the job the driver owes,
    /// however old (the last chance before the caller reports it late);
    /// whether it answered (or owed nothing).
    pub fn wait_owed(&mut self, deadline: Instant) -> bool {
        // A kept late reply is not this wait's to take: it stays for the
        // next wait or take.
        let kept = self.kept.take();
        self.fresh = self.owed.is_some();
        let answered = !matches!(self.wait(deadline), Poll::Pending | Poll::Dead);
        self.kept = kept;
        answered
    }

    /// Takes in a reply that arrived since (a busy driver answering
    /// late: the driver is free again, the reply dropped unless
    /// [`DriverTask::keeping_late`] keeps it) and notices a driver thread
    /// that ended. Never blocks.
    pub fn check(&mut self) {
        if self.dead.is_some() {
            return;
        }
        loop {
            match self.replies.try_recv() {
                Ok((s, r)) => {
                    if self.owed.is_some_and(|(seq, _)| seq == s) {
                        self.owed = None;
                        if (self.keep_late)(&r) && self.kept.is_none() {
                            self.kept = Some(r);
                        }
                    }
                }
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    self.mark_dead();
                    break;
                }
            }
        }
        if self.owed.is_none() && self.thread.as_ref().is_some_and(JoinHandle::is_finished) {
            self.mark_dead();
        }
    }

    /// The cycle of the job the driver still owes a reply for.
    #[must_use]
    pub fn late_since(&self) -> Option<u64> {
        self.owed.map(|(_, cycle)| cycle)
    }

    /// Why the driver's thread ended, once it has.
    #[must_use]
    pub fn dead(&self) -> Option<&str> {
        self.dead.as_deref()
    }

    fn mark_dead(&mut self) {
        if self.dead.is_some() {
            return;
        }
        let why = self
            .panicked
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .take()
            .map_or_else(
                || "its thread ended".to_owned(),
                |p| format!("its thread panicked: {p}"),
            );
        self.dead = Some(why);
        self.owed = None;
    }

    /// Tells the driver to stop after its current job (its thread ends;
    /// the task is then dead).
    pub fn stop(&mut self) {
        let _ = self.jobs.send(Message::Stop);
    }
}

impl<D, R> Drop for DriverTask<D, R> {
    fn drop(&mut self) {
        let _ = self.jobs.send(Message::Stop);
        // A hung driver is not waited for: its thread is left to the
        // process's exit.
        if let Some(t) = self.thread.take()
            && t.is_finished()
        {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::time::Duration;
    use std::sync::atomic::{AtomicBool, Ordering};

    fn soon() -> Instant {
        Instant::now() + Duration::from_secs(10)
    }

    #[test]
    fn jobs_run_on_the_drivers_thread_with_its_device_in_order() {
        let mut t = DriverTask::<Vec<u32>, usize>::spawn("dev", Vec::new()).unwrap();
        assert_eq!(t.wait(soon()), Poll::Idle);
        for i in 0..5 {
            assert!(t.submit(i.into(), move |d: &mut Vec<u32>| {
                d.push(i);
                d.len()
            }));
            assert_eq!(t.wait(soon()), Poll::Ready(usize::try_from(i).unwrap() + 1));
        }
        let name = std::thread::current().name().map(str::to_owned);
        assert!(t.submit(5, move |_| {
            usize::from(std::thread::current().name().map(str::to_owned) != name)
        }));
        assert_eq!(t.wait(soon()), Poll::Ready(1), "another thread");
        assert_eq!(t.name(), "dev");
        assert!(t.dead().is_none());
    }

    #[test]
    fn a_panicking_job_kills_the_driver_not_the_caller() {
        let mut t = DriverTask::<(), u8>::spawn("arm", ()).unwrap();
        assert!(t.submit(3, |()| -> u8 { panic!("encoder lost") }));
        assert_eq!(t.wait(soon()), Poll::Dead);
        let why = t.dead().unwrap();
        assert!(
            why.contains("panicked") && why.contains("encoder lost"),
            "{why}"
        );
        assert!(!t.submit(4, |()| 1), "a dead driver takes no jobs");
        assert_eq!(t.wait(soon()), Poll::Dead);
    }

    #[test]
    fn a_stopped_driver_is_dead() {
        let mut t = DriverTask::<(), u8>::spawn("ft", ()).unwrap();
        t.stop();
        let start = Instant::now();
        while t.dead().is_none() {
            assert!(start.elapsed() < Duration::from_secs(10), "never ended");
            t.check();
            std::thread::yield_now();
        }
        assert_eq!(t.dead(), Some("its thread ended"));
    }

    #[test]
    fn a_hung_driver_stays_busy_and_takes_no_more_jobs_until_it_answers() {
        let release = Arc::new(AtomicBool::new(false));
        let r = Arc::clone(&release);
        let mut t = DriverTask::<(), u8>::spawn("wheel", ()).unwrap();
        assert!(t.submit(7, move |()| {
            while !r.load(Ordering::SeqCst) {
                std::thread::park_timeout(Duration::from_millis(1));
            }
            1
        }));
        // An already-passed deadline: no waiting.
        assert_eq!(t.wait(Instant::now()), Poll::Pending);
        assert_eq!(t.late_since(), Some(7));
        assert!(!t.submit(8, |()| 2), "busy");
        assert_eq!(t.late_since(), Some(7));
        let waited = Instant::now();
        assert_eq!(
            t.wait(soon()),
            Poll::Pending,
            "an old job is not waited for"
        );
        assert!(
            waited.elapsed() < Duration::from_secs(5),
            "it was waited for"
        );
        assert!(!t.wait_owed(Instant::now()), "still owed");
        let start = Instant::now();
        release.store(true, Ordering::SeqCst);
        while t.late_since().is_some() {
            assert!(start.elapsed() < Duration::from_secs(10), "never answered");
            t.check();
            std::thread::yield_now();
        }
        assert_eq!(t.wait(soon()), Poll::Idle, "the late reply was dropped");
        assert!(t.wait_owed(soon()), "nothing owed");
        assert!(t.submit(9, |()| 3));
        assert_eq!(t.wait(soon()), Poll::Ready(3));
    }

    #[test]
    fn a_driver_thread_reports_what_it_got_of_sched_fifo_and_runs_either_way() {
        let (mut t, got) = DriverTask::<u32, u32>::spawn_with("dev", 7, None).unwrap();
        assert_eq!(got, RtOutcome::NotRequested);
        assert!(t.submit(1, |d| *d + 1));
        assert_eq!(t.wait(soon()), Poll::Ready(8));
        // An impossible priority: refused, saying why; the driver runs.
        let (mut t, got) = DriverTask::<u32, u32>::spawn_with("dev", 7, Some(0)).unwrap();
        let RtOutcome::Refused(why) = got else {
            panic!("priority 0 granted: {got:?}")
        };
        assert!(why.contains("outside 1..=99"), "{why}");
        assert!(t.submit(1, |d| *d * 2));
        assert_eq!(t.wait(soon()), Poll::Ready(14));
        // A possible one: granted or refused by the system's limits (this
        // machine's privileges), the driver runs under whichever it got.
        let (mut t, got) = DriverTask::<u32, u32>::spawn_with("dev", 7, Some(1)).unwrap();
        assert_ne!(got, RtOutcome::NotRequested);
        assert!(t.submit(1, |d| *d));
        assert_eq!(t.wait(soon()), Poll::Ready(7));
    }

    #[test]
    fn a_late_reply_is_taken_by_the_next_wait_not_dropped() {
        // A read that answers after the loop's deadline (its driver not
        // scheduled in time) with the device's error: the loop's next wait,
        // its submit refused meanwhile, takes that error.
        let release = Arc::new(AtomicBool::new(false));
        let r = Arc::clone(&release);
        let mut t = DriverTask::<(), Result<u8, String>>::spawn("ft", ()).unwrap();
        assert!(t.submit(1, move |()| {
            while !r.load(Ordering::SeqCst) {
                std::thread::park_timeout(Duration::from_millis(1));
            }
            Err("timed out".to_owned())
        }));
        assert_eq!(t.wait(Instant::now()), Poll::Pending, "cycle 1: late");
        assert!(!t.submit(2, |()| Ok(2)), "cycle 2: still busy");
        assert_eq!(t.wait(Instant::now()), Poll::Pending, "not answered yet");
        release.store(true, Ordering::SeqCst);
        let start = Instant::now();
        let got = loop {
            match t.wait(Instant::now()) {
                Poll::Pending => {
                    assert!(start.elapsed() < Duration::from_secs(10), "never answered");
                    std::thread::yield_now();
                }
                other => break other,
            }
        };
        assert_eq!(got, Poll::Ready(Err("timed out".to_owned())));
        assert_eq!(t.late_since(), None, "free again");
        assert!(t.submit(4, |()| Ok(4)));
        assert_eq!(t.wait(soon()), Poll::Ready(Ok(4)));
    }

    #[test]
    fn a_late_error_that_arrives_before_the_next_submit_is_kept_for_its_wait() {
        // A read that answers with the device's error after the loop's
        // wait, and before its next submit: that submit frees the driver
        // and reads afresh; the kept error is what the next wait returns,
        // the fresh read the one after it. A late success is dropped.
        for (late, kept) in [(Err("timed out".to_owned()), true), (Ok(1), false)] {
            let release = Arc::new(AtomicBool::new(false));
            let r = Arc::clone(&release);
            let mut t = DriverTask::<(), Result<u8, String>>::spawn("ft", ())
                .unwrap()
                .keeping_late(Result::is_err);
            let answer = late.clone();
            assert!(t.submit(1, move |()| {
                while !r.load(Ordering::SeqCst) {
                    std::thread::park_timeout(Duration::from_millis(1));
                }
                answer
            }));
            assert_eq!(t.wait(Instant::now()), Poll::Pending, "cycle 1: late");
            release.store(true, Ordering::SeqCst);
            // The reply arrives before cycle 2's submit.
            let start = Instant::now();
            while t.late_since().is_some() {
                assert!(start.elapsed() < Duration::from_secs(10), "never answered");
                std::thread::sleep(Duration::from_millis(1));
                t.check();
            }
            assert!(t.submit(2, |()| Ok(2)), "cycle 2: free again");
            if kept {
                assert_eq!(t.wait(soon()), Poll::Ready(late), "the late error first");
                assert_eq!(t.late_since(), Some(2));
                let start = Instant::now();
                let got = loop {
                    match t.try_take() {
                        Poll::Pending => {
                            assert!(start.elapsed() < Duration::from_secs(10));
                            std::thread::yield_now();
                        }
                        other => break other,
                    }
                };
                assert_eq!(got, Poll::Ready(Ok(2)), "then the fresh read");
            } else {
                assert_eq!(
                    t.wait(soon()),
                    Poll::Ready(Ok(2)),
                    "the late success dropped"
                );
            }
            assert!(t.submit(3, |()| Ok(3)));
            assert_eq!(t.wait(soon()), Poll::Ready(Ok(3)));
        }
        // A kept error is not `wait_owed`'s to take: it waits for the job
        // owed (answered), and the error stays for the next wait.
        let mut t = DriverTask::<(), Result<u8, String>>::spawn("ft", ())
            .unwrap()
            .keeping_late(Result::is_err);
        assert!(t.submit(1, |()| {
            std::thread::sleep(Duration::from_millis(20));
            Err("timed out".to_owned())
        }));
        assert_eq!(t.wait(Instant::now()), Poll::Pending);
        while t.late_since().is_some() {
            std::thread::sleep(Duration::from_millis(1));
            t.check();
        }
        assert!(t.submit(2, |()| Ok(2)));
        assert!(t.wait_owed(soon()), "the owed job answered");
        assert_eq!(t.late_since(), None);
        assert_eq!(t.wait(soon()), Poll::Ready(Err("timed out".to_owned())));
        assert_eq!(t.wait(soon()), Poll::Idle);
    }

    #[test]
    fn a_slow_job_is_taken_when_it_is_done_without_blocking() {
        let release = Arc::new(AtomicBool::new(false));
        let r = Arc::clone(&release);
        let mut t = DriverTask::<(), u8>::spawn("camera", ()).unwrap();
        assert_eq!(t.try_take(), Poll::Idle);
        assert!(t.submit(3, move |()| {
            while !r.load(Ordering::SeqCst) {
                std::thread::park_timeout(Duration::from_millis(1));
            }
            42
        }));
        assert_eq!(t.try_take(), Poll::Pending);
        assert_eq!(t.late_since(), Some(3));
        release.store(true, Ordering::SeqCst);
        let start = Instant::now();
        let got = loop {
            match t.try_take() {
                Poll::Pending => {
                    assert!(start.elapsed() < Duration::from_secs(10), "never answered");
                    std::thread::yield_now();
                }
                other => break other,
            }
        };
        assert_eq!(got, Poll::Ready(42), "the late reply is kept, not dropped");
        assert_eq!(t.try_take(), Poll::Idle);
        assert!(t.submit(4, |()| -> u8 { panic!("gone") }));
        let start = Instant::now();
        while t.try_take() == Poll::Pending {
            assert!(start.elapsed() < Duration::from_secs(10), "never ended");
            std::thread::yield_now();
        }
        assert!(t.dead().is_some());
    }
}
