//! An emulated CANopen CiA 402 drive on a [`VirtualBus`], its motor a
//! simulated joint (any [`ServoPosition`] + [`ServoVelocity`] +
//! [`ServoTorque`] device, normally a [`crate::SimServo`]).
//!
//! The node answers on the bus synchronously (it is a
//! [`hotcell_can::Responder`]): SDO expedited and segmented upload and
//! download with abort codes, NMT commands, SYNC, RPDOs and TPDOs through
//! its configurable mapping objects, heartbeats and EMCY.
//!
//! # Object dictionary
//! Built from the drive's EDS, `can/eds/hotcell-cia402-drive.eds`
//! ([`hotcell_can::eds::CIA402_DRIVE_EDS`]), so the file engineers and
//! other tools read and the emulator cannot drift apart:
//!
//! | index | sub | type | access | meaning |
//! |---|---|---|---|---|
//! | 1000 | 0 | u32 | ro | device type 0x0002_0192 (CiA 402 servo drive) |
//! | 1001 | 0 | u8 | ro | error register |
//! | 1008 | 0 | string | ro | device name (segmented upload) |
//! | 1017 | 0 | u16 | rw | producer heartbeat time, ms (0: off) |
//! | 1018 | 0–4 | u32 | ro | identity |
//! | 1400–1403, 1800–1803 | 1, 2 | u32, u8 | rw | PDO COB-ID, transmission type |
//! | 1600–1603, 1A00–1A03 | 0–8 | u8, u32 | rw | PDO mappings |
//! | 2000 | 0 | domain | rw | scratch (segmented download tests) |
//! | 603F | 0 | u16 | ro | error code |
//! | 6040 / 6041 | 0 | u16 | rw / ro | controlword / statusword |
//! | 6060 / 6061 | 0 | i8 | rw / ro | mode of operation / display (1, 3, 8, 9, 10) |
//! | 6064 / 606C / 6077 | 0 | i32, i32, i16 | ro | position, velocity, torque actual |
//! | 607A / 60FF / 6071 | 0 | i32, i32, i16 | rw | target position, velocity, torque |
//! | 6502 | 0 | u32 | ro | supported drive modes 0x385 (the modes above) |
//!
//! Defaults: RPDO1 (0x200 + node) = 6040 + 607A, RPDO2 (0x300 + node) =
//! 60FF + 6071, TPDO1 (0x180 + node) = 6041 + 6064 + 6061, TPDO2 (0x280 +
//! node) = 606C + 6077, all transmission type 1; PDOs 3 and 4 disabled.
//!
//! # Behaviour
//! - NMT: the node boots into pre-operational (sending its boot-up
//!   message); PDOs are exchanged only when operational.
//! - RPDOs with a synchronous transmission type (0 ..= 240) take effect at
//!   the next SYNC, others at once. At every SYNC the node applies them,
//!   runs its power state machine ([`hotcell_can::cia402::transition`]) and
//!   its mode — the set-point in force is applied at the SYNC whether or
//!   not it changed (cyclic synchronous semantics) — then sends its
//!   synchronous TPDOs with the plant's state.
//! - Modes: profile position (1: a rising new-set-point bit 4 commands
//!   607A, acknowledged in statusword bit 12), cyclic synchronous position
//!   (8: 607A at every SYNC), profile and cyclic synchronous velocity
//!   (3, 9: 60FF at every SYNC), cyclic synchronous torque (10: 6071, per
//!   mille of the rated torque, at every SYNC). The plant's own profile
//!   limits speed and acceleration. On entering operation enabled, and on
//!   a mode change, the drive holds position until the next SYNC applies
//!   the mode's set-point.
//! - Quick stop (option code 2): decelerate, then switch on disabled.
//! - A plant fault latches the fault state and sends EMCY with the fault's
//!   code (low 16 bits) and error register bit 0 (generic error); fault
//!   reset (controlword bit 7 rising) resets the plant.
//! - [`Cia402Emulator::disconnect`] takes the node off the bus;
//!   [`Cia402Emulator::set_silent`] keeps it on the bus (it still
//!   acknowledges frames) but mute, as a node whose application died;
//!   [`Cia402Emulator::set_refuse_enable`] keeps it from entering
//!   operation enabled, as a drive whose power stage will not come up.
//!
//! # Time
//! Nothing happens between calls of [`Cia402Emulator::advance`], which
//! steps the plant (with the closure given to [`Cia402Emulator::new`],
//! normally `SimCell::step`), checks it for faults and sends the heartbeats
//! that fell due, stamped with the bus clock.

use core::time::Duration;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use hotcell_can::canopen::pdo::{
    COB_ID_INVALID, PdoMapEntry, PdoMapping, RPDO_COMM, RPDO_MAP, TPDO_COMM, TPDO_MAP, sign_extend,
};
use hotcell_can::canopen::{
    Emcy, FunctionCode, HeartbeatSchedule, InitiatePayload, Message, NmtCommand, NmtState, NodeId,
    SdoAbortCode, SdoData, SdoRequest, SdoResponse, classify,
};
use hotcell_can::cia402::{self as p402, Mode, State};
use hotcell_can::eds::{CIA402_DRIVE_EDS, EdsError, ObjectDictionary};
use hotcell_can::{CanFrame, NodeHandle, ReceivedFrame, Responder, VirtualBus};
use hotcell_hal::servo::{ServoPosition, ServoTorque, ServoVelocity};
use hotcell_hal::{Device, Health, Timestamp};

/// The emulated drive's configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Cia402EmulatorConfig {
    /// Its node id.
    pub node: NodeId,
    /// Position counts per rad (or m).
    pub position_counts_per_unit: f64,
    /// Velocity counts/s per rad/s (or m/s).
    pub velocity_counts_per_unit: f64,
    /// Rated torque (1000 ‰), N·m (or N).
    pub rated_torque: f64,
    /// Producer heartbeat time at boot, ms (0: off).
    pub heartbeat_ms: u16,
    /// The device name (object 0x1008).
    pub device_name: String,
}

impl Default for Cia402EmulatorConfig {
    fn default() -> Self {
        Self {
            node: NodeId::MIN,
            position_counts_per_unit: 1e6,
            velocity_counts_per_unit: 1e6,
            rated_torque: 100.0,
            heartbeat_ms: 0,
            device_name: "hotcell emulated CiA 402 drive".into(),
        }
    }
}

/// What the emulated drive has seen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Cia402EmulatorStats {
    /// SYNCs handled.
    pub syncs: u64,
    /// SDO requests handled.
    pub sdo_requests: u64,
    /// SDO aborts sent.
    pub sdo_aborts: u64,
    /// Frames addressed to the node that did not decode.
    pub malformed: u64,
    /// EMCYs sent.
    pub emcys: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Access {
    Ro,
    Rw,
}

#[derive(Debug, Clone)]
struct Entry {
    access: Access,
    /// Fixed size in bytes; none for strings and domains.
    size: Option<usize>,
    data: Vec<u8>,
    mappable: bool,
}

#[derive(Debug)]
enum Transfer {
    Idle,
    Upload {
        index: u16,
        sub: u8,
        data: Vec<u8>,
        at: usize,
        toggle: bool,
    },
    Download {
        index: u16,
        sub: u8,
        data: Vec<u8>,
        toggle: bool,
    },
}

struct Node<S> {
    cfg: Cia402EmulatorConfig,
    servo: S,
    od: BTreeMap<(u16, u8), Entry>,
    nmt: NmtState,
    state: State,
    prev_cw: u16,
    /// RPDO payloads waiting for the next SYNC.
    pending: Vec<(usize, Vec<u8>)>,
    transfer: Transfer,
    setpoint_ack: bool,
    silent: bool,
    /// Refuses to enter operation enabled (stays where it is).
    refuse_enable: bool,
    heartbeat: HeartbeatSchedule,
    stats: Cia402EmulatorStats,
}

fn abort(index: u16, sub: u8, code: SdoAbortCode) -> SdoResponse {
    SdoResponse::Abort { index, sub, code }
}

/// The node's object dictionary, from `eds` (normally
/// [`CIA402_DRIVE_EDS`]) with `$NODEID` resolved: every entry's access,
/// size, default and PDO-mappability come from the EDS; the device name
/// (0x1008) and heartbeat time (0x1017) from the configuration.
fn dictionary(cfg: &Cia402EmulatorConfig, eds: &ObjectDictionary) -> BTreeMap<(u16, u8), Entry> {
    let mut od: BTreeMap<(u16, u8), Entry> = eds
        .entries()
        .map(|(index, sub, e)| {
            let entry = Entry {
                access: if e.access.writable() {
                    Access::Rw
                } else {
                    Access::Ro
                },
                size: e.data_type.size(),
                data: e.value_bytes(),
                mappable: e.pdo_mappable,
            };
            ((index, sub), entry)
        })
        .collect();
    if let Some(e) = od.get_mut(&(0x1008, 0)) {
        e.data = cfg.device_name.as_bytes().to_vec();
    }
    if let Some(e) = od.get_mut(&(0x1017, 0)) {
        e.data = cfg.heartbeat_ms.to_le_bytes().to_vec();
    }
    od
}

impl<S> Node<S>
where
    S: ServoPosition + ServoVelocity + ServoTorque + Device,
{
    fn new(cfg: Cia402EmulatorConfig, servo: S, eds: &ObjectDictionary) -> Self {
        let od = dictionary(&cfg, eds);
        let mut node = Self {
            cfg,
            servo,
            od,
            nmt: NmtState::PreOperational,
            state: State::SwitchOnDisabled,
            prev_cw: 0,
            pending: Vec::new(),
            transfer: Transfer::Idle,
            setpoint_ack: false,
            silent: false,
            refuse_enable: false,
            heartbeat: HeartbeatSchedule::new(),
            stats: Cia402EmulatorStats::default(),
        };
        node.refresh();
        node
    }

    fn int(&self, index: u16, sub: u8) -> i64 {
        self.od.get(&(index, sub)).map_or(0, |e| {
            let mut b = [0u8; 8];
            let n = e.data.len().min(8);
            b[..n].copy_from_slice(&e.data[..n]);
            sign_extend(u64::from_le_bytes(b), (n * 8) as u8)
        })
    }

    fn uint(&self, index: u16, sub: u8) -> u64 {
        self.od.get(&(index, sub)).map_or(0, |e| {
            let mut b = [0u8; 8];
            let n = e.data.len().min(8);
            b[..n].copy_from_slice(&e.data[..n]);
            u64::from_le_bytes(b)
        })
    }

    fn set_int(&mut self, index: u16, sub: u8, v: i64) {
        if let Some(e) = self.od.get_mut(&(index, sub)) {
            let n = e.data.len().min(8);
            e.data.copy_from_slice(&v.to_le_bytes()[..n]);
        }
    }

    fn cob(&self) -> u16 {
        u16::from(self.cfg.node.get())
    }

    fn mapping(&self, map: u16) -> Option<PdoMapping> {
        let n = self.uint(map, 0) as u8;
        let raw: Vec<u32> = (1..=n.min(8)).map(|s| self.uint(map, s) as u32).collect();
        PdoMapping::try_new(&raw).ok()
    }

    /// Validates a write before it is stored.
    fn check_write(&self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbortCode> {
        let Some(e) = self.od.get(&(index, sub)) else {
            return Err(
                if self.od.range((index, 0)..=(index, 255)).next().is_some() {
                    SdoAbortCode::NO_SUB_INDEX
                } else {
                    SdoAbortCode::NO_OBJECT
                },
            );
        };
        if e.access == Access::Ro {
            return Err(SdoAbortCode::READ_ONLY);
        }
        match e.size {
            Some(n) if data.len() > n => return Err(SdoAbortCode::LENGTH_TOO_HIGH),
            Some(n) if data.len() < n => return Err(SdoAbortCode::LENGTH_TOO_LOW),
            _ => {}
        }
        let mut b = [0u8; 8];
        let k = data.len().min(8);
        b[..k].copy_from_slice(&data[..k]);
        let v = u64::from_le_bytes(b);
        if index == p402::MODES_OF_OPERATION && !matches!(v as i8, 1 | 3 | 8 | 9 | 10) {
            return Err(SdoAbortCode::VALUE_RANGE);
        }
        let is_map =
            (RPDO_MAP..RPDO_MAP + 4).contains(&index) || (TPDO_MAP..TPDO_MAP + 4).contains(&index);
        if is_map {
            let comm = if index < TPDO_MAP {
                index - RPDO_MAP + RPDO_COMM
            } else {
                index - TPDO_MAP + TPDO_COMM
            };
            if self.uint(comm, 1) as u32 & COB_ID_INVALID == 0 {
                // Mappings change only while the PDO is disabled.
                return Err(SdoAbortCode::DEVICE_STATE);
            }
            if sub == 0 {
                if v > 8 {
                    return Err(SdoAbortCode::VALUE_RANGE);
                }
                let raw: Vec<u32> = (1..=v as u8).map(|s| self.uint(index, s) as u32).collect();
                let m = PdoMapping::try_new(&raw).map_err(|_| SdoAbortCode::PDO_TOO_LONG)?;
                for en in m.entries() {
                    match self.od.get(&(en.index, en.sub)) {
                        Some(t) if t.mappable && t.size == Some(usize::from(en.bits / 8)) => {}
                        _ => return Err(SdoAbortCode::NOT_MAPPABLE),
                    }
                }
            } else if self.uint(index, 0) != 0 {
                return Err(SdoAbortCode::DEVICE_STATE);
            }
        }
        Ok(())
    }

    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbortCode> {
        self.check_write(index, sub, data)?;
        if let Some(e) = self.od.get_mut(&(index, sub)) {
            e.data = data.to_vec();
        }
        self.after_write(index);
        Ok(())
    }

    fn after_write(&mut self, index: u16) {
        match index {
            p402::MODES_OF_OPERATION => {
                let m = self.int(index, 0);
                self.set_int(p402::MODES_DISPLAY, 0, m);
                self.hold();
            }
            p402::CONTROLWORD => self.control(),
            0x1017 => self.heartbeat.reset(),
            _ => {}
        }
    }

    /// Holds position until the next SYNC: on entering operation enabled
    /// and on a mode change, the motor is commanded to stay where it is (it
    /// does not keep executing the old mode's command); the mode's
    /// set-point takes over at the next SYNC (profile position: at the
    /// next new-set-point edge).
    fn hold(&mut self) {
        if self.state == State::OperationEnabled
            && let Ok(s) = self.servo.state()
        {
            let _ = self.servo.command_position(s.position);
        }
    }

    fn target(&self) -> i64 {
        match self.int(p402::MODES_OF_OPERATION, 0) {
            1 | 8 => self.int(p402::TARGET_POSITION, 0),
            3 | 9 => self.int(p402::TARGET_VELOCITY, 0),
            10 => self.int(p402::TARGET_TORQUE, 0),
            _ => 0,
        }
    }

    /// Runs the state machine on the controlword and the mode on targets.
    fn control(&mut self) {
        let cw = self.int(p402::CONTROLWORD, 0) as u16;
        let before = self.state;
        let mut after = p402::transition(before, self.prev_cw, cw);
        if after == State::OperationEnabled && before != after && self.refuse_enable {
            after = before;
        }
        if before == State::Fault && after != State::Fault {
            if self.servo.reset_fault().is_err() {
                after = State::Fault;
            } else {
                self.set_int(p402::ERROR_CODE, 0, 0);
                self.set_int(0x1001, 0, 0);
            }
        }
        if after != before {
            match after {
                State::OperationEnabled => {
                    let _ = self.servo.enable();
                    self.state = after;
                    self.hold();
                }
                State::QuickStopActive => {
                    let _ = self.servo.quick_stop();
                }
                State::Fault => {}
                _ => {
                    let _ = self.servo.disable();
                }
            }
            self.state = after;
        }
        let prev = self.prev_cw;
        self.prev_cw = cw;
        if self.state != State::OperationEnabled {
            self.setpoint_ack = false;
            return;
        }
        let mode = self.int(p402::MODES_OF_OPERATION, 0) as i8;
        let target = self.target();
        if mode == 1 {
            let rising = prev & p402::CW_NEW_SETPOINT == 0 && cw & p402::CW_NEW_SETPOINT != 0;
            if rising {
                let _ = self
                    .servo
                    .command_position(target as f64 / self.cfg.position_counts_per_unit);
            }
            self.setpoint_ack = cw & p402::CW_NEW_SETPOINT != 0;
            return;
        }
        let _ = match mode {
            8 => self
                .servo
                .command_position(target as f64 / self.cfg.position_counts_per_unit),
            3 | 9 => self
                .servo
                .command_velocity(target as f64 / self.cfg.velocity_counts_per_unit),
            10 => self
                .servo
                .command_effort(target as f64 * self.cfg.rated_torque / 1000.0),
            _ => Ok(()),
        };
    }

    /// Updates the actual values and the statusword from the plant; returns
    /// an EMCY to send if the plant faulted.
    fn refresh(&mut self) -> Option<Emcy> {
        let mut emcy = None;
        match self.servo.health() {
            Health::Fault(code) if self.state != State::Fault => {
                let _ = self.servo.disable();
                self.state = State::Fault;
                let c = (code.0 & 0xFFFF) as u16;
                self.set_int(p402::ERROR_CODE, 0, i64::from(c));
                self.set_int(0x1001, 0, 0x01);
                emcy = Some(Emcy {
                    code: c,
                    register: 0x01,
                    manufacturer: [0; 5],
                });
            }
            _ => {}
        }
        if matches!(self.state, State::QuickStopActive | State::OperationEnabled)
            && matches!(self.servo.is_enabled(), Ok(false))
        {
            // Quick stop completed (option code 2), or the plant disabled itself.
            self.state = State::SwitchOnDisabled;
        }
        if let Ok(s) = self.servo.state() {
            self.set_int(
                p402::POSITION_ACTUAL,
                0,
                (s.position * self.cfg.position_counts_per_unit).round() as i64,
            );
            self.set_int(
                p402::VELOCITY_ACTUAL,
                0,
                (s.velocity * self.cfg.velocity_counts_per_unit).round() as i64,
            );
            let t = (s.effort / self.cfg.rated_torque * 1000.0)
                .round()
                .clamp(-32768.0, 32767.0);
            self.set_int(p402::TORQUE_ACTUAL, 0, t as i64);
        }
        let mut sw = self.state.statusword() | p402::SW_REMOTE;
        if self.setpoint_ack {
            sw |= p402::SW_SETPOINT_ACK;
        }
        if self.int(p402::ERROR_CODE, 0) as u16 == 0x8611 {
            sw |= p402::SW_FOLLOWING_ERROR;
        }
        let vel = self.int(p402::VELOCITY_ACTUAL, 0);
        let err = (self.int(p402::POSITION_ACTUAL, 0) - self.int(p402::TARGET_POSITION, 0)).abs();
        if vel == 0 && err <= 10 {
            sw |= p402::SW_TARGET_REACHED;
        }
        self.set_int(p402::STATUSWORD, 0, i64::from(sw));
        emcy
    }

    fn emcy_frame(&mut self, e: &Emcy) -> Option<CanFrame> {
        self.stats.emcys += 1;
        CanFrame::standard(0x80 + self.cob(), &e.encode()).ok()
    }

    fn sdo(&mut self, req: SdoRequest) -> SdoResponse {
        self.stats.sdo_requests += 1;
        let transfer = core::mem::replace(&mut self.transfer, Transfer::Idle);
        let resp = match (req, transfer) {
            (SdoRequest::Abort { .. }, _) => return SdoResponse::DownloadSegment { toggle: false },
            (SdoRequest::InitiateUpload { index, sub }, _) => match self.od.get(&(index, sub)) {
                None => abort(
                    index,
                    sub,
                    if self.od.range((index, 0)..=(index, 255)).next().is_some() {
                        SdoAbortCode::NO_SUB_INDEX
                    } else {
                        SdoAbortCode::NO_OBJECT
                    },
                ),
                Some(e) if e.data.len() <= 4 && e.size.is_some() => SdoResponse::InitiateUpload {
                    index,
                    sub,
                    payload: InitiatePayload::Expedited(
                        SdoData::try_new(&e.data).unwrap_or_default(),
                    ),
                },
                Some(e) => {
                    let data = e.data.clone();
                    let size = data.len() as u32;
                    self.transfer = Transfer::Upload {
                        index,
                        sub,
                        data,
                        at: 0,
                        toggle: false,
                    };
                    SdoResponse::InitiateUpload {
                        index,
                        sub,
                        payload: InitiatePayload::Segmented(Some(size)),
                    }
                }
            },
            (
                SdoRequest::UploadSegment { toggle },
                Transfer::Upload {
                    index,
                    sub,
                    data,
                    at,
                    toggle: want,
                },
            ) => {
                if toggle != want {
                    abort(index, sub, SdoAbortCode::TOGGLE_NOT_ALTERNATED)
                } else {
                    let end = (at + 7).min(data.len());
                    let last = end == data.len();
                    let seg = SdoData::try_new(&data[at..end]).unwrap_or_default();
                    if !last {
                        self.transfer = Transfer::Upload {
                            index,
                            sub,
                            data,
                            at: end,
                            toggle: !want,
                        };
                    }
                    SdoResponse::UploadSegment {
                        toggle,
                        data: seg,
                        last,
                    }
                }
            }
            (
                SdoRequest::InitiateDownload {
                    index,
                    sub,
                    payload,
                },
                _,
            ) => match payload {
                InitiatePayload::Expedited(d) => match self.write(index, sub, d.as_slice()) {
                    Ok(()) => SdoResponse::InitiateDownload { index, sub },
                    Err(code) => abort(index, sub, code),
                },
                InitiatePayload::Segmented(_) => match self.od.get(&(index, sub)) {
                    None => abort(index, sub, SdoAbortCode::NO_OBJECT),
                    Some(e) if e.access == Access::Ro => abort(index, sub, SdoAbortCode::READ_ONLY),
                    Some(_) => {
                        self.transfer = Transfer::Download {
                            index,
                            sub,
                            data: Vec::new(),
                            toggle: false,
                        };
                        SdoResponse::InitiateDownload { index, sub }
                    }
                },
            },
            (
                SdoRequest::DownloadSegment {
                    toggle,
                    data: seg,
                    last,
                },
                Transfer::Download {
                    index,
                    sub,
                    mut data,
                    toggle: want,
                },
            ) => {
                if toggle != want {
                    abort(index, sub, SdoAbortCode::TOGGLE_NOT_ALTERNATED)
                } else if data.len() + seg.as_slice().len() > 4096 {
                    abort(index, sub, SdoAbortCode::OUT_OF_MEMORY)
                } else {
                    data.extend_from_slice(seg.as_slice());
                    if last {
                        match self.write(index, sub, &data) {
                            Ok(()) => SdoResponse::DownloadSegment { toggle },
                            Err(code) => abort(index, sub, code),
                        }
                    } else {
                        self.transfer = Transfer::Download {
                            index,
                            sub,
                            data,
                            toggle: !want,
                        };
                        SdoResponse::DownloadSegment { toggle }
                    }
                }
            }
            (_, _) => abort(0, 0, SdoAbortCode::INVALID_COMMAND),
        };
        if matches!(resp, SdoResponse::Abort { .. }) {
            self.stats.sdo_aborts += 1;
        }
        resp
    }

    fn sync(&mut self, out: &mut Vec<CanFrame>) {
        self.stats.syncs += 1;
        for (k, data) in core::mem::take(&mut self.pending) {
            self.apply_rpdo(k, &data);
        }
        // Cyclic synchronous semantics: the set-points in force (received
        // before this SYNC) are applied at the SYNC, every SYNC.
        self.control();
        if let Some(e) = self.refresh()
            && let Some(f) = self.emcy_frame(&e)
        {
            out.push(f);
        }
        for k in 0..4u16 {
            let cob = self.uint(TPDO_COMM + k, 1) as u32;
            let tt = self.uint(TPDO_COMM + k, 2) as u8;
            if cob & COB_ID_INVALID != 0 || tt > 240 {
                continue;
            }
            let Some(m) = self.mapping(TPDO_MAP + k) else {
                continue;
            };
            let values: Vec<u64> = m
                .entries()
                .iter()
                .map(|e| self.uint(e.index, e.sub))
                .collect();
            if let Ok(payload) = m.pack(&values)
                && let Ok(f) = CanFrame::standard((cob & 0x7FF) as u16, &payload)
            {
                out.push(f);
            }
        }
    }

    /// Writes an RPDO's mapped objects; whether the controlword or a
    /// target changed.
    fn apply_rpdo(&mut self, k: usize, data: &[u8]) -> bool {
        let Some(m) = self.mapping(RPDO_MAP + k as u16) else {
            return false;
        };
        let Ok(values) = m.unpack(data) else {
            self.stats.malformed += 1;
            return false;
        };
        for (e, v) in m.entries().iter().zip(values) {
            let PdoMapEntry { index, sub, bits } = *e;
            if let Some(en) = self.od.get_mut(&(index, sub)) {
                en.data = v.to_le_bytes()[..usize::from(bits / 8)].to_vec();
            }
        }
        true
    }

    fn on_frame(&mut self, rf: &ReceivedFrame, out: &mut Vec<CanFrame>) {
        if self.silent {
            return;
        }
        let me = self.cfg.node;
        // RPDOs by their configured COB-IDs.
        if let CanFrame::Data(d) = &rf.frame
            && !d.id().is_extended()
        {
            for k in 0..4u16 {
                let cob = self.uint(RPDO_COMM + k, 1) as u32;
                if cob & COB_ID_INVALID == 0 && (cob & 0x7FF) == d.id().as_raw() {
                    if self.nmt == NmtState::Operational {
                        if self.uint(RPDO_COMM + k, 2) as u8 <= 240 {
                            self.pending.push((usize::from(k), d.data().to_vec()));
                        } else if self.apply_rpdo(usize::from(k), d.data()) {
                            self.control();
                        }
                    }
                    return;
                }
            }
        }
        let msg = match classify(&rf.frame) {
            Ok(m) => m,
            Err(_) => {
                let ours = rf
                    .frame
                    .id()
                    .is_some_and(|id| id.as_raw() == u32::from(FunctionCode::SdoRx.cob_id(me)));
                if ours {
                    self.stats.malformed += 1;
                    // A malformed request gets the generic "invalid command" abort.
                    if let Ok(f) = CanFrame::standard(
                        FunctionCode::SdoTx.cob_id(me),
                        &abort(0, 0, SdoAbortCode::INVALID_COMMAND).encode(),
                    ) {
                        out.push(f);
                    }
                }
                return;
            }
        };
        match msg {
            Message::Nmt { command, target } if target.is_none_or(|t| t == me) => match command {
                NmtCommand::Start => self.nmt = NmtState::Operational,
                NmtCommand::Stop => self.nmt = NmtState::Stopped,
                NmtCommand::EnterPreOperational => self.nmt = NmtState::PreOperational,
                NmtCommand::ResetNode | NmtCommand::ResetCommunication => {
                    self.nmt = NmtState::PreOperational;
                    self.pending.clear();
                    self.transfer = Transfer::Idle;
                    if let Ok(f) = CanFrame::standard(FunctionCode::Heartbeat.cob_id(me), &[0]) {
                        out.push(f);
                    }
                }
            },
            Message::Sync(_) if self.nmt == NmtState::Operational => self.sync(out),
            Message::SdoRequest { node, request }
                if node == me && self.nmt != NmtState::Stopped =>
            {
                let r = self.sdo(request);
                if let SdoRequest::Abort { .. } = request {
                    return;
                }
                if let Ok(f) = CanFrame::standard(FunctionCode::SdoTx.cob_id(me), &r.encode()) {
                    out.push(f);
                }
            }
            _ => {}
        }
    }

    fn heartbeat_due(&mut self, now: Timestamp) -> Option<CanFrame> {
        let ms = self.uint(0x1017, 0);
        if self.silent {
            self.heartbeat.reset();
            return None;
        }
        if !self.heartbeat.due(now, ms) {
            return None;
        }
        CanFrame::standard(
            FunctionCode::Heartbeat.cob_id(self.cfg.node),
            &[self.nmt.byte()],
        )
        .ok()
    }
}

struct Shared<S>(Arc<Mutex<Node<S>>>);

fn locked<S>(m: &Mutex<Node<S>>) -> MutexGuard<'_, Node<S>> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl<S> Responder for Shared<S>
where
    S: ServoPosition + ServoVelocity + ServoTorque + Device + Send,
{
    fn on_frame(&mut self, frame: &ReceivedFrame, out: &mut Vec<CanFrame>) {
        locked(&self.0).on_frame(frame, out);
    }
}

/// An emulated CiA 402 drive attached to a virtual bus.
pub struct Cia402Emulator<S> {
    node: Arc<Mutex<Node<S>>>,
    handle: NodeHandle,
    bus: VirtualBus,
    step: Box<dyn FnMut(Duration) + Send>,
}

impl<S> core::fmt::Debug for Cia402Emulator<S> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Cia402Emulator")
            .field("attached", &self.handle.is_attached())
            .finish_non_exhaustive()
    }
}

impl<S> Cia402Emulator<S>
where
    S: ServoPosition + ServoVelocity + ServoTorque + Device + Send + 'static,
{
    /// Attaches a drive driving `servo` to `bus`; `step` advances the plant
    /// (normally `move |dt| cell.step(dt)`). The node sends its boot-up
    /// message (unacknowledged if it is alone on the bus).
    ///
    /// # Panics
    /// If the built-in EDS does not parse (the crate's tests parse it).
    #[must_use]
    pub fn new(
        bus: &VirtualBus,
        servo: S,
        step: impl FnMut(Duration) + Send + 'static,
        config: Cia402EmulatorConfig,
    ) -> Self {
        match Self::with_eds(bus, servo, step, config, CIA402_DRIVE_EDS) {
            Ok(e) => e,
            Err(e) => panic!("the built-in CiA 402 drive EDS is invalid: {e}"),
        }
    }

    /// As [`Cia402Emulator::new`], the object dictionary from the EDS (or
    /// DCF) text `eds` instead of [`CIA402_DRIVE_EDS`] (`hotcell emulate
    /// cia402 --eds FILE`). The drive's behaviour still expects the CiA 402
    /// objects of the table above; an EDS without one makes the drive
    /// answer its SDO with an abort and run without it.
    ///
    /// # Errors
    /// The EDS does not parse.
    pub fn with_eds(
        bus: &VirtualBus,
        servo: S,
        step: impl FnMut(Duration) + Send + 'static,
        config: Cia402EmulatorConfig,
        eds: &str,
    ) -> Result<Self, EdsError> {
        let od = ObjectDictionary::parse(eds, Some(config.node))?;
        let me = config.node;
        let node = Arc::new(Mutex::new(Node::new(config, servo, &od)));
        let handle = bus.attach(Arc::new(Mutex::new(Shared(Arc::clone(&node)))));
        if let Ok(f) = CanFrame::standard(FunctionCode::Heartbeat.cob_id(me), &[0]) {
            let _ = handle.send(&f);
        }
        Ok(Self {
            node,
            handle,
            bus: bus.clone(),
            step: Box::new(step),
        })
    }

    /// Steps the plant by `dt`, then latches any plant fault (sending EMCY)
    /// and sends the heartbeat if one fell due.
    pub fn advance(&mut self, dt: Duration) {
        (self.step)(dt);
        let now = self.bus.now();
        let frames: Vec<CanFrame> = {
            let mut n = locked(&self.node);
            let mut v = Vec::new();
            if let Some(e) = n.refresh()
                && !n.silent
                && let Some(f) = n.emcy_frame(&e)
            {
                v.push(f);
            }
            v.extend(n.heartbeat_due(now));
            v
        };
        for f in frames {
            // Alone on the bus: nobody to hear it, nothing to do.
            let _ = self.handle.send(&f);
        }
    }

    /// Takes the node off the bus for good.
    pub fn disconnect(&mut self) {
        self.handle.detach();
    }

    /// Mutes (or unmutes) the node: it stays on the bus and acknowledges
    /// frames but sends nothing, heartbeats included.
    pub fn set_silent(&self, silent: bool) {
        locked(&self.node).silent = silent;
    }

    /// Makes the drive refuse (or accept again) to enable: the controlword
    /// asking for operation enabled leaves it in the state it is in
    /// (switched on, typically), as a drive whose power stage will not
    /// come up. A drive already enabled stays enabled.
    pub fn set_refuse_enable(&self, refuse: bool) {
        locked(&self.node).refuse_enable = refuse;
    }

    /// The drive's power state.
    #[must_use]
    pub fn state(&self) -> State {
        locked(&self.node).state
    }

    /// The NMT state.
    #[must_use]
    pub fn nmt_state(&self) -> NmtState {
        locked(&self.node).nmt
    }

    /// The mode of operation shown in 0x6061.
    #[must_use]
    pub fn mode(&self) -> Option<Mode> {
        Mode::from_value(locked(&self.node).int(p402::MODES_DISPLAY, 0) as i8).ok()
    }

    /// Counters.
    #[must_use]
    pub fn stats(&self) -> Cia402EmulatorStats {
        locked(&self.node).stats
    }

    /// Sends an arbitrary frame from the node (for tests).
    ///
    /// # Errors
    /// As [`NodeHandle::send`].
    pub fn send_raw(&self, frame: &CanFrame) -> Result<(), hotcell_can::VirtualBusError> {
        self.handle.send(frame)
    }
}
