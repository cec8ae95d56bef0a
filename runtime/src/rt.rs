//! Real-time setup: `SCHED_FIFO` for the loop thread (through the
//! `thread-priority` crate) and locked memory (`mlockall` through `rustix`),
//! each applied when permitted.
//!
//! Neither is an error when refused: an unprivileged process (no
//! `CAP_SYS_NICE`, `RLIMIT_RTPRIO` of 0, `RLIMIT_MEMLOCK` too small) still
//! runs, with a clear note of what it did not get and how to grant it (the
//! systemd unit sets `LimitRTPRIO` and `LimitMEMLOCK`).

use core::fmt;

use thread_priority::{
    RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
};

/// What to ask for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RtRequest {
    /// `SCHED_FIFO` priority (1–99) for the calling thread; `None` keeps the
    /// normal scheduler.
    pub fifo_priority: Option<u8>,
    /// Lock current and future memory (`mlockall(MCL_CURRENT|MCL_FUTURE)`).
    pub lock_memory: bool,
}

/// The outcome of one request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RtOutcome {
    /// Not asked for.
    NotRequested,
    /// Granted.
    Applied,
    /// Refused by the system; the text says why and how to grant it.
    Refused(String),
}

/// What [`apply`] achieved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RtReport {
    /// `SCHED_FIFO` for the calling thread.
    pub fifo: RtOutcome,
    /// Locked memory.
    pub memory: RtOutcome,
}

impl fmt::Display for RtReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let part = |o: &RtOutcome| match o {
            RtOutcome::NotRequested => "not requested".to_owned(),
            RtOutcome::Applied => "applied".to_owned(),
            RtOutcome::Refused(why) => format!("not applied ({why})"),
        };
        write!(
            f,
            "SCHED_FIFO: {}; locked memory: {}",
            part(&self.fifo),
            part(&self.memory)
        )
    }
}

/// Applies `request` to the calling thread and process, as far as the
/// system permits. Never fails: refusals are reported in the result.
#[must_use]
pub fn apply(request: RtRequest) -> RtReport {
    let fifo = match request.fifo_priority {
        None => RtOutcome::NotRequested,
        Some(p) => set_fifo(p),
    };
    let memory = if request.lock_memory {
        match rustix::mm::mlockall(
            rustix::mm::MlockAllFlags::CURRENT | rustix::mm::MlockAllFlags::FUTURE,
        ) {
            Ok(()) => RtOutcome::Applied,
            Err(e) => RtOutcome::Refused(format!(
                "mlockall: {e}; raise RLIMIT_MEMLOCK (systemd: LimitMEMLOCK=infinity) or grant CAP_IPC_LOCK"
            )),
        }
    } else {
        RtOutcome::NotRequested
    };
    RtReport { fifo, memory }
}

/// Puts the calling thread under `SCHED_FIFO` at `priority` (1–99), as
/// far as the system permits (a driver thread of the daemon: its device
/// I/O then preempts the machine's ordinary load, as the loop does).
/// Never fails: a refusal is the outcome.
#[must_use]
pub fn fifo_for_this_thread(priority: u8) -> RtOutcome {
    set_fifo(priority)
}

fn set_fifo(priority: u8) -> RtOutcome {
    if !(1..=99).contains(&priority) {
        return RtOutcome::Refused(format!("priority {priority} is outside 1..=99"));
    }
    let value = match ThreadPriorityValue::try_from(priority) {
        Ok(v) => v,
        Err(e) => return RtOutcome::Refused(format!("priority {priority}: {e}")),
    };
    match thread_priority::set_thread_priority_and_policy(
        thread_priority::thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    ) {
        Ok(()) => RtOutcome::Applied,
        Err(e) => RtOutcome::Refused(format!(
            "SCHED_FIFO {priority}: {e}; raise RLIMIT_RTPRIO (systemd: LimitRTPRIO=99) or grant CAP_SYS_NICE"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nothing_requested_changes_nothing() {
        let r = apply(RtRequest::default());
        assert_eq!(r.fifo, RtOutcome::NotRequested);
        assert_eq!(r.memory, RtOutcome::NotRequested);
        assert_eq!(
            r.to_string(),
            "SCHED_FIFO: not requested; locked memory: not requested"
        );
    }

    #[test]
    fn an_impossible_priority_is_refused_with_a_reason() {
        let r = apply(RtRequest {
            fifo_priority: Some(0),
            lock_memory: false,
        });
        match r.fifo {
            RtOutcome::Refused(why) => assert!(why.contains("outside 1..=99"), "{why}"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn fifo_request_is_applied_or_explained() {
        // Run in a scratch thread so the test harness's threads keep their
        // policy. Root gets FIFO; an unprivileged user gets a reason.
        let r = std::thread::spawn(|| {
            apply(RtRequest {
                fifo_priority: Some(10),
                lock_memory: false,
            })
        })
        .join()
        .unwrap();
        match r.fifo {
            RtOutcome::Applied => {}
            RtOutcome::Refused(why) => assert!(why.contains("RLIMIT_RTPRIO"), "{why}"),
            RtOutcome::NotRequested => panic!("requested"),
        }
    }
}
