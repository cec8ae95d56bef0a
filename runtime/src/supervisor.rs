//! The safety supervisor: decides, once per cycle of the fastest loop,
//! whether the cell may move.
//!
//! The cell starts in its safe state ([`SafeReason::Startup`]: waiting for a
//! controller). A controller process heartbeats every cycle; it arms the
//! cell by echoing the current safe-state *epoch* ([`Supervisor::epoch`],
//! published with the safety state) in a heartbeat. Every entry into the
//! safe state starts a new epoch, so an arm request from before the trip —
//! or from a restarted controller that has not read the new state — cannot
//! re-arm: a restarted controller always resumes from the safe state and
//! must re-arm explicitly.
//!
//! While armed, the cell trips to its safe state in the cycle a cause is
//! seen:
//! - the heartbeat is late: more than [`SupervisorConfig::heartbeat_deadline`]
//!   cycles since the last fresh one (the controller died or stalled) —
//!   detected at cycle `last + deadline + 1`, one cycle after the deadline;
//! - a different controller instance heartbeats (the controller restarted);
//! - a driver reports a fault or disconnect, or its task ended
//!   ([`Fault::DriverDead`]); a driver task stopped answering
//!   ([`Fault::DriverLate`]); a sensor's data is stale ([`Fault::Stale`]);
//! - an E-stop is engaged (the console's, or an E-stop input).
//!
//! The reason is latched (with its cycle and a text) until a re-arm, which
//! is refused while any cause persists — and, with
//! [`Supervisor::with_fault_clearance`], until no device has faulted for
//! that many consecutive cycles: a device whose read came late (its driver
//! not scheduled in time) reports nothing for a cycle, which is not a
//! device seen healthy. What the safe state *is* (drives
//! quick-stopped, wheels φ = 0, cylinder stopped, projectors off) is the
//! daemon's to apply when [`Transition::EnteredSafe`] is returned.

use core::fmt;

/// Why the cell is in its safe state. The discriminant is the wire code of
/// the safety-state message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum SafeReason {
    /// Started: waiting for a controller to heartbeat and arm.
    Startup = 1,
    /// The controller's heartbeat missed its deadline (dead or late).
    ControllerLate = 2,
    /// A different controller instance heartbeats: the controller restarted.
    ControllerRestarted = 3,
    /// A driver reported a fault or lost its device.
    DriverDead = 4,
    /// A sensor's data is stale.
    StaleData = 5,
    /// An E-stop is engaged (the operator console or an E-stop input).
    EStop = 6,
    /// The daemon is shutting down (SIGTERM/SIGINT); never re-armed.
    Shutdown = 7,
    /// A driver task stopped answering (hung).
    DriverLate = 8,
}

impl SafeReason {
    /// The wire code.
    #[must_use]
    pub const fn code(self) -> u32 {
        self as u32
    }

    /// The reason of a wire code.
    #[must_use]
    pub const fn from_code(code: u32) -> Option<Self> {
        Some(match code {
            1 => Self::Startup,
            2 => Self::ControllerLate,
            3 => Self::ControllerRestarted,
            4 => Self::DriverDead,
            5 => Self::StaleData,
            6 => Self::EStop,
            7 => Self::Shutdown,
            8 => Self::DriverLate,
            _ => return None,
        })
    }

    /// A short name, e.g. `controller-late`.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Startup => "startup",
            Self::ControllerLate => "controller-late",
            Self::ControllerRestarted => "controller-restarted",
            Self::DriverDead => "driver-dead",
            Self::StaleData => "stale-data",
            Self::EStop => "e-stop",
            Self::Shutdown => "shutdown",
            Self::DriverLate => "driver-late",
        }
    }
}

impl fmt::Display for SafeReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A latched trip: why, when, and a text for the operator.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Trip {
    /// The cause.
    pub reason: SafeReason,
    /// The cycle the safe state was entered.
    pub cycle: u64,
    /// What happened, naming the controller or device.
    pub detail: String,
}

/// The cell's safety state.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SafetyState {
    /// Nothing moves; commands are ignored.
    Safe {
        /// The latched trip.
        trip: Trip,
        /// The epoch a controller must echo to re-arm.
        epoch: u32,
    },
    /// A controller is in charge.
    Armed {
        /// The controller instance.
        controller: u64,
        /// The cycle it armed.
        since: u64,
    },
}

/// One fresh heartbeat from a controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Heartbeat {
    /// The controller instance (unique per process start: e.g. its pid and
    /// start time).
    pub controller_id: u64,
    /// Increments with every heartbeat of the instance.
    pub sequence: u64,
    /// `0`, or the safe-state epoch to arm from.
    pub arm_epoch: u32,
}

/// A device-level cause for the safe state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault<'a> {
    /// A driver's device failed (fault, disconnect, timeout).
    DriverDead {
        /// The device.
        device: &'a str,
    },
    /// A sensor's data is stale.
    Stale {
        /// The sensor.
        device: &'a str,
    },
    /// A driver task stopped answering (hung, or far behind).
    DriverLate {
        /// The device.
        device: &'a str,
        /// Cycles it has owed a reply.
        cycles: u64,
    },
}

/// What the supervisor sees in one cycle.
#[derive(Debug, Clone, Copy, Default)]
pub struct CycleInput<'a> {
    /// The newest heartbeat received this cycle, if any.
    pub heartbeat: Option<Heartbeat>,
    /// An engaged E-stop: its source, e.g. `console` or `input estop-1`
    /// (named in the trip's text as `e-stop (SOURCE)`).
    pub estop: Option<&'a str>,
    /// Device faults seen this cycle.
    pub faults: &'a [Fault<'a>],
}

/// What changed in a cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transition {
    /// Nothing.
    None,
    /// The cell must be put in its safe state now.
    EnteredSafe,
    /// A controller armed the cell.
    Armed,
}

/// Supervisor settings, in cycles of the fastest loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SupervisorConfig {
    /// Cycles a heartbeat may be missing before the controller counts as
    /// dead or late (≥ 1).
    pub heartbeat_deadline: u64,
}

impl Default for SupervisorConfig {
    /// 10 cycles (10 ms at 1 kHz).
    fn default() -> Self {
        Self {
            heartbeat_deadline: 10,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct LastBeat {
    controller_id: u64,
    sequence: u64,
    cycle: u64,
}

/// The safety supervisor.
#[derive(Debug, Clone)]
pub struct Supervisor {
    config: SupervisorConfig,
    state: SafetyState,
    epoch: u32,
    last: Option<LastBeat>,
    trips: u64,
    /// Cycles without a device fault needed before a re-arm.
    fault_clearance: u64,
    /// The last cycle a device fault was seen.
    last_fault: Option<u64>,
}

impl Supervisor {
    /// A supervisor in the safe state ([`SafeReason::Startup`], epoch 1).
    #[must_use]
    pub fn new(config: SupervisorConfig) -> Self {
        let config = SupervisorConfig {
            heartbeat_deadline: config.heartbeat_deadline.max(1),
        };
        Self {
            config,
            state: SafetyState::Safe {
                trip: Trip {
                    reason: SafeReason::Startup,
                    cycle: 0,
                    detail: "waiting for a controller to heartbeat and arm".to_owned(),
                },
                epoch: 1,
            },
            epoch: 1,
            last: None,
            trips: 0,
            fault_clearance: 0,
            last_fault: None,
        }
    }

    /// Refuses a re-arm until no device fault has been seen for `cycles`
    /// consecutive cycles (0, the default: only the arming cycle must be
    /// free of faults). A device that faulted must be seen healthy for
    /// longer than a late driver can hide its fault (the daemon's driver
    /// deadline): until its driver reports late, a driver that has not
    /// answered reports nothing, and the controller, asking to arm every
    /// cycle, would re-arm on a fault that persists. Tripping is not
    /// delayed: a fault trips an armed cell in the cycle it is seen.
    #[must_use]
    pub const fn with_fault_clearance(mut self, cycles: u64) -> Self {
        self.fault_clearance = cycles;
        self
    }

    /// The cycles without a device fault a re-arm needs.
    #[must_use]
    pub const fn fault_clearance(&self) -> u64 {
        self.fault_clearance
    }

    /// Whether a device fault was seen at `cycle` or in the
    /// [`Self::fault_clearance`] cycles before it (re-arming is refused
    /// meanwhile).
    #[must_use]
    pub fn recently_faulted(&self, cycle: u64) -> bool {
        self.last_fault
            .is_some_and(|f| cycle.saturating_sub(f) <= self.fault_clearance)
    }

    /// The settings.
    #[must_use]
    pub const fn config(&self) -> SupervisorConfig {
        self.config
    }

    /// The current state.
    #[must_use]
    pub const fn state(&self) -> &SafetyState {
        &self.state
    }

    /// Whether a controller is in charge.
    #[must_use]
    pub const fn is_armed(&self) -> bool {
        matches!(self.state, SafetyState::Armed { .. })
    }

    /// The epoch a controller must echo to arm.
    #[must_use]
    pub const fn epoch(&self) -> u32 {
        self.epoch
    }

    /// Safe-state entries since start (the startup state not counted).
    #[must_use]
    pub const fn trips(&self) -> u64 {
        self.trips
    }

    /// The cycle of the last fresh heartbeat.
    #[must_use]
    pub fn last_heartbeat_cycle(&self) -> Option<u64> {
        self.last.map(|l| l.cycle)
    }

    /// Enters the safe state for `reason` at `cycle` (e.g. shutdown). A
    /// supervisor already safe keeps its latched trip, except that
    /// [`SafeReason::Shutdown`] always replaces it.
    pub fn trip(&mut self, cycle: u64, reason: SafeReason, detail: String) -> Transition {
        let already_safe = !self.is_armed();
        if already_safe && reason != SafeReason::Shutdown {
            return Transition::None;
        }
        self.epoch = self.epoch.wrapping_add(1).max(1);
        self.trips += 1;
        self.state = SafetyState::Safe {
            trip: Trip {
                reason,
                cycle,
                detail,
            },
            epoch: self.epoch,
        };
        if already_safe {
            Transition::None
        } else {
            Transition::EnteredSafe
        }
    }

    /// One cycle: takes in the heartbeat, E-stop and faults and decides.
    pub fn step(&mut self, cycle: u64, input: &CycleInput<'_>) -> Transition {
        let previous = self.last;
        let fresh = input.heartbeat.filter(|hb| {
            previous.is_none_or(|l| l.controller_id != hb.controller_id || hb.sequence > l.sequence)
        });
        if let Some(hb) = fresh {
            self.last = Some(LastBeat {
                controller_id: hb.controller_id,
                sequence: hb.sequence,
                cycle,
            });
        }
        if !input.faults.is_empty() {
            self.last_fault = Some(self.last_fault.map_or(cycle, |f| f.max(cycle)));
        }
        match self.state {
            SafetyState::Armed { controller, .. } => {
                if let Some(t) = self.armed_cause(cycle, controller, input) {
                    self.trip(cycle, t.0, t.1)
                } else {
                    Transition::None
                }
            }
            SafetyState::Safe { ref trip, epoch } => {
                let Some(hb) = fresh else {
                    return Transition::None;
                };
                let may_arm = trip.reason != SafeReason::Shutdown
                    && hb.arm_epoch != 0
                    && hb.arm_epoch == epoch
                    && input.estop.is_none()
                    && input.faults.is_empty()
                    && !self.recently_faulted(cycle);
                if may_arm {
                    self.state = SafetyState::Armed {
                        controller: hb.controller_id,
                        since: cycle,
                    };
                    Transition::Armed
                } else {
                    Transition::None
                }
            }
        }
    }

    fn armed_cause(
        &self,
        cycle: u64,
        controller: u64,
        input: &CycleInput<'_>,
    ) -> Option<(SafeReason, String)> {
        if let Some(source) = input.estop {
            return Some((SafeReason::EStop, format!("e-stop ({source}) engaged")));
        }
        if let Some(f) = input.faults.first() {
            return Some(match *f {
                Fault::DriverDead { device } => (
                    SafeReason::DriverDead,
                    format!("driver of `{device}` failed"),
                ),
                Fault::Stale { device } => (
                    SafeReason::StaleData,
                    format!("data of `{device}` is stale"),
                ),
                Fault::DriverLate { device, cycles } => (
                    SafeReason::DriverLate,
                    format!("driver of `{device}` has not answered for {cycles} cycles"),
                ),
            });
        }
        let last = self.last?;
        if last.controller_id != controller {
            return Some((
                SafeReason::ControllerRestarted,
                format!(
                    "controller {controller:#x} replaced by {:#x} (restart)",
                    last.controller_id
                ),
            ));
        }
        let since = cycle.saturating_sub(last.cycle);
        (since > self.config.heartbeat_deadline).then(|| {
            (
                SafeReason::ControllerLate,
                format!(
                    "controller {controller:#x} heartbeat late: last at cycle {}, {since} cycles ago (deadline {})",
                    last.cycle, self.config.heartbeat_deadline
                ),
            )
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::periodic::{Periodic, SimLoopClock};
    use core::time::Duration;
    use hotcell_hal::ManualClock;

    fn beat(id: u64, seq: u64, arm_epoch: u32) -> CycleInput<'static> {
        CycleInput {
            heartbeat: Some(Heartbeat {
                controller_id: id,
                sequence: seq,
                arm_epoch,
            }),
            ..CycleInput::default()
        }
    }

    fn armed(deadline: u64) -> Supervisor {
        let mut s = Supervisor::new(SupervisorConfig {
            heartbeat_deadline: deadline,
        });
        assert_eq!(
            s.step(0, &beat(7, 1, 0)),
            Transition::None,
            "no arm request"
        );
        assert_eq!(s.step(1, &beat(7, 2, 1)), Transition::Armed);
        s
    }

    #[test]
    fn starts_safe_waiting_for_a_controller() {
        let mut s = Supervisor::new(SupervisorConfig::default());
        match s.state() {
            SafetyState::Safe { trip, epoch } => {
                assert_eq!(trip.reason, SafeReason::Startup);
                assert_eq!(*epoch, 1);
            }
            other => panic!("{other:?}"),
        }
        // No heartbeat: stays safe forever.
        for c in 0..100 {
            assert_eq!(s.step(c, &CycleInput::default()), Transition::None);
        }
        // A wrong epoch does not arm.
        assert_eq!(s.step(100, &beat(1, 1, 2)), Transition::None);
        assert!(!s.is_armed());
    }

    #[test]
    fn dead_controller_trips_one_cycle_after_the_deadline_on_a_manual_clock() {
        // The loop on an injected clock: the controller heartbeats every
        // cycle until cycle 50, then dies.
        let clock = ManualClock::new();
        let mut lp = Periodic::new(SimLoopClock::new(clock), Duration::from_millis(1)).unwrap();
        let deadline = 5;
        let mut s = Supervisor::new(SupervisorConfig {
            heartbeat_deadline: deadline,
        });
        let mut entered = None;
        for _ in 0..100 {
            let tick = lp.wait();
            let c = tick.index;
            let input = if c <= 50 {
                beat(42, c + 1, if c == 3 { 1 } else { 0 })
            } else {
                CycleInput::default()
            };
            if s.step(c, &input) == Transition::EnteredSafe {
                assert!(entered.is_none(), "entered twice");
                entered = Some(c);
            }
        }
        // Last beat at 50; deadline 5 cycles → late at 56, within two
        // cycles of the deadline (55).
        assert_eq!(entered, Some(50 + deadline + 1));
        match s.state() {
            SafetyState::Safe { trip, epoch } => {
                assert_eq!(trip.reason, SafeReason::ControllerLate);
                assert_eq!(trip.cycle, 56);
                assert!(trip.detail.contains("0x2a"), "{}", trip.detail);
                assert_eq!(*epoch, 2);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn repeated_sequence_is_not_a_heartbeat() {
        let mut s = armed(3);
        for c in 2..=4 {
            // The same sample read again (a stuck publisher).
            assert_eq!(s.step(c, &beat(7, 2, 0)), Transition::None);
        }
        assert_eq!(s.step(5, &beat(7, 2, 0)), Transition::EnteredSafe);
    }

    #[test]
    fn restart_resumes_from_the_safe_state_and_needs_an_explicit_re_arm() {
        let mut s = armed(10);
        // A new instance (restart) heartbeats, even with the old epoch.
        assert_eq!(s.step(2, &beat(8, 1, 1)), Transition::EnteredSafe);
        let SafetyState::Safe { trip, epoch } = s.state().clone() else {
            panic!("not safe")
        };
        assert_eq!(trip.reason, SafeReason::ControllerRestarted);
        assert_eq!(epoch, 2);
        // Heartbeats alone, or echoing the stale epoch, do not re-arm.
        assert_eq!(s.step(3, &beat(8, 2, 0)), Transition::None);
        assert_eq!(s.step(4, &beat(8, 3, 1)), Transition::None);
        assert!(!s.is_armed());
        // The reason stays latched meanwhile.
        assert!(
            matches!(s.state(), SafetyState::Safe { trip, .. } if trip.reason == SafeReason::ControllerRestarted)
        );
        // Echoing the current epoch does.
        assert_eq!(s.step(5, &beat(8, 4, 2)), Transition::Armed);
    }

    #[test]
    fn estop_and_faults_trip_and_block_re_arming() {
        let mut s = armed(10);
        let estop = CycleInput {
            estop: Some("console"),
            ..beat(7, 3, 0)
        };
        assert_eq!(s.step(2, &estop), Transition::EnteredSafe);
        assert_eq!(s.epoch(), 2);
        let SafetyState::Safe { trip, .. } = s.state() else {
            panic!()
        };
        assert_eq!(trip.reason, SafeReason::EStop);
        assert!(trip.detail.contains("e-stop (console)"), "{}", trip.detail);
        let held = CycleInput {
            estop: Some("input estop"),
            ..beat(7, 4, 2)
        };
        assert_eq!(s.step(3, &held), Transition::None, "E-stop still held");
        assert_eq!(s.step(4, &beat(7, 5, 2)), Transition::Armed);

        let faults = [Fault::Stale { device: "wrist-ft" }];
        let stale = CycleInput {
            faults: &faults,
            ..beat(7, 6, 0)
        };
        assert_eq!(s.step(5, &stale), Transition::EnteredSafe);
        let SafetyState::Safe { trip, .. } = s.state() else {
            panic!()
        };
        assert_eq!(trip.reason, SafeReason::StaleData);
        assert!(trip.detail.contains("wrist-ft"));
        let dead = [Fault::DriverDead { device: "arm" }];
        let blocked = CycleInput {
            faults: &dead,
            ..beat(7, 7, 3)
        };
        assert_eq!(s.step(6, &blocked), Transition::None);
        assert_eq!(s.step(7, &beat(7, 8, 3)), Transition::Armed);
        let dead_in = CycleInput {
            faults: &dead,
            ..beat(7, 9, 0)
        };
        assert_eq!(s.step(8, &dead_in), Transition::EnteredSafe);
        assert!(
            matches!(s.state(), SafetyState::Safe { trip, .. } if trip.reason == SafeReason::DriverDead)
        );
        assert_eq!(s.trips(), 3);
        // A hung driver: late, named, and re-arming refused while it is.
        assert_eq!(s.step(9, &beat(7, 10, 4)), Transition::Armed);
        let late = [Fault::DriverLate {
            device: "wheel-3",
            cycles: 1,
        }];
        let hung = CycleInput {
            faults: &late,
            ..beat(7, 11, 0)
        };
        assert_eq!(s.step(10, &hung), Transition::EnteredSafe);
        let SafetyState::Safe { trip, .. } = s.state() else {
            panic!()
        };
        assert_eq!(trip.reason, SafeReason::DriverLate);
        assert!(trip.detail.contains("wheel-3"), "{}", trip.detail);
        let still = CycleInput {
            faults: &late,
            ..beat(7, 12, 5)
        };
        assert_eq!(s.step(11, &still), Transition::None);
    }

    fn faulted<'a>(faults: &'a [Fault<'a>], id: u64, seq: u64, arm_epoch: u32) -> CycleInput<'a> {
        CycleInput {
            faults,
            ..beat(id, seq, arm_epoch)
        }
    }

    #[test]
    fn a_device_that_faulted_must_be_seen_healthy_for_the_clearance_before_re_arming() {
        let mut s = Supervisor::new(SupervisorConfig {
            heartbeat_deadline: 10,
        })
        .with_fault_clearance(3);
        assert_eq!(s.fault_clearance(), 3);
        assert_eq!(s.step(1, &beat(7, 1, 1)), Transition::Armed, "no fault yet");
        // The fault trips the cell in the cycle it is seen: the clearance
        // never delays a trip.
        let dead = [Fault::DriverDead { device: "arm" }];
        assert_eq!(s.step(5, &faulted(&dead, 7, 2, 0)), Transition::EnteredSafe);
        let SafetyState::Safe { trip, epoch } = s.state().clone() else {
            panic!("not safe")
        };
        assert_eq!((trip.reason, trip.cycle), (SafeReason::DriverDead, 5));
        // The controller asks to arm every cycle with the new epoch: the
        // three cycles after the fault are not enough…
        for c in 6..=8 {
            assert!(s.recently_faulted(c), "cycle {c}");
            assert_eq!(s.step(c, &beat(7, c, epoch)), Transition::None, "cycle {c}");
        }
        // …a fault seen again (a read that came late hid it for a cycle)
        // starts the count over…
        assert_eq!(s.step(9, &faulted(&dead, 7, 9, epoch)), Transition::None);
        for c in 10..=12 {
            assert_eq!(s.step(c, &beat(7, c, epoch)), Transition::None, "cycle {c}");
        }
        assert!(
            matches!(s.state(), SafetyState::Safe { trip, .. } if trip.reason == SafeReason::DriverDead && trip.cycle == 5),
            "the first trip stays latched"
        );
        // …and three healthy cycles in a row allow it.
        assert!(!s.recently_faulted(13));
        assert_eq!(s.step(13, &beat(7, 13, epoch)), Transition::Armed);
        assert_eq!(s.trips(), 1);
    }

    #[test]
    fn a_fault_hidden_every_other_cycle_never_lets_the_cell_re_arm() {
        // A driver starved of the CPU: its read answers too late every
        // other cycle, so the persisting fault is seen every second cycle.
        let stale = [Fault::Stale {
            device: "handle-ft",
        }];
        for clearance in [1, 2, 20] {
            let mut s =
                Supervisor::new(SupervisorConfig::default()).with_fault_clearance(clearance);
            assert_eq!(s.step(1, &beat(7, 1, 1)), Transition::Armed);
            assert_eq!(
                s.step(2, &faulted(&stale, 7, 2, 0)),
                Transition::EnteredSafe
            );
            let epoch = s.epoch();
            for c in 3..200 {
                let input = if c % 2 == 0 {
                    faulted(&stale, 7, c, epoch)
                } else {
                    beat(7, c, epoch)
                };
                assert_eq!(
                    s.step(c, &input),
                    Transition::None,
                    "clearance {clearance}, cycle {c}"
                );
            }
            assert!(!s.is_armed());
        }
        // Without a clearance (the default) the hidden cycle re-arms it:
        // the hazard the clearance is for.
        let mut s = Supervisor::new(SupervisorConfig::default());
        assert_eq!(s.fault_clearance(), 0);
        assert_eq!(s.step(1, &beat(7, 1, 1)), Transition::Armed);
        assert_eq!(
            s.step(2, &faulted(&stale, 7, 2, 0)),
            Transition::EnteredSafe
        );
        let epoch = s.epoch();
        assert_eq!(s.step(3, &beat(7, 3, epoch)), Transition::Armed);
    }

    #[test]
    fn the_clearance_does_not_hold_an_e_stop_reset_or_a_controller_restart() {
        // Only device faults start the clearance: a released E-stop, or a
        // restarted controller, re-arms at once.
        let mut s = Supervisor::new(SupervisorConfig::default()).with_fault_clearance(5);
        assert_eq!(s.step(1, &beat(7, 1, 1)), Transition::Armed);
        let estop = CycleInput {
            estop: Some("console"),
            ..beat(7, 2, 0)
        };
        assert_eq!(s.step(2, &estop), Transition::EnteredSafe);
        assert!(!s.recently_faulted(3));
        assert_eq!(s.step(3, &beat(7, 3, s.epoch())), Transition::Armed);
        assert_eq!(s.step(4, &beat(8, 1, 0)), Transition::EnteredSafe);
        assert_eq!(s.step(5, &beat(8, 2, s.epoch())), Transition::Armed);
    }

    #[test]
    fn shutdown_is_final() {
        let mut s = armed(10);
        assert_eq!(
            s.trip(2, SafeReason::Shutdown, "SIGTERM".into()),
            Transition::EnteredSafe
        );
        let e = s.epoch();
        assert_eq!(s.step(3, &beat(7, 3, e)), Transition::None);
        assert!(!s.is_armed());
    }

    #[test]
    fn reason_codes_round_trip() {
        for code in 1..=8 {
            let r = SafeReason::from_code(code).unwrap();
            assert_eq!(r.code(), code);
            assert!(!r.as_str().is_empty());
        }
        assert_eq!(SafeReason::from_code(0), None);
        assert_eq!(SafeReason::from_code(9), None);
    }
}
