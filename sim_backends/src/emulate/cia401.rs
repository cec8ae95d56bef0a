//! An emulated CANopen CiA 401 I/O node on a [`VirtualBus`]: the
//! structured-light projector's laser driver, switching a simulated
//! projector (any [`ProjectorIntensity`] + [`Device`], normally a
//! [`crate::SimProjector`]).
//!
//! # Object dictionary
//! Built from the node's EDS, `can/eds/hotcell-cia401-io.eds` (or one
//! given to [`Cia401Emulator::with_eds`]) with `$NODEID` resolved: device
//! type 0x000F_0191, identity, heartbeat, PDO parameters, digital inputs
//! 0x6000, digital outputs 0x6200, analogue inputs 0x6401, analogue
//! outputs 0x6411.
//!
//! # Behaviour
//! - NMT: boots pre-operational (boot-up message); SDO in every state but
//!   stopped; RPDOs only when operational, applied on receipt (their
//!   transmission type is event-driven, 255).
//! - SDO: expedited upload and download, segmented upload (strings);
//!   abort codes for missing objects and sub-indices, read-only or
//!   write-only entries, wrong lengths and values outside an entry's
//!   `LowLimit`/`HighLimit`.
//! - Outputs: after any write of 0x6200 or 0x6411 the laser enable bit
//!   ([`Cia401EmulatorConfig::laser_bit`] of output group 1) switches the
//!   projector and analogue output
//!   [`Cia401EmulatorConfig::intensity_channel`] sets its intensity
//!   (value / [`Cia401EmulatorConfig::full_scale`]).
//! - Inputs: [`Cia401Emulator::set_inputs`] sets input group 1 (0x6000:01)
//!   and, when operational, sends TPDO1 if it changed.
//! - A projector that refuses a switch (disconnected, faulted) makes the
//!   node send EMCY 0x5000 (device hardware) once.
//! - [`Cia401Emulator::advance`] sends the heartbeats that fell due.

use core::time::Duration;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use hotcell_can::canopen::pdo::{COB_ID_INVALID, PdoMapping, RPDO_COMM, RPDO_MAP};
use hotcell_can::canopen::{
    Emcy, FunctionCode, HeartbeatSchedule, InitiatePayload, Message, NmtCommand, NmtState, NodeId,
    SdoAbortCode, SdoData, SdoRequest, SdoResponse, classify,
};
use hotcell_can::eds::{AccessType, EdsError, ObjectDictionary, Value};
use hotcell_can::{CanFrame, NodeHandle, ReceivedFrame, Responder, VirtualBus};
use hotcell_hal::projector::ProjectorIntensity;
use hotcell_hal::{Device, Timestamp};

/// The EDS the emulated node is built from by default.
pub const EDS: &str = include_str!("../../../can/eds/hotcell-cia401-io.eds");

/// Digital inputs, group 1.
const INPUTS: (u16, u8) = (0x6000, 1);
/// Digital outputs, group 1.
const OUTPUTS: (u16, u8) = (0x6200, 1);
/// Analogue outputs.
const ANALOGUE_OUT: u16 = 0x6411;

/// The emulated I/O node's configuration.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Cia401EmulatorConfig {
    /// Its node id.
    pub node: NodeId,
    /// The bit of output group 1 (0x6200:01) that enables the laser, 0 ..= 7.
    pub laser_bit: u8,
    /// The analogue output (sub-index of 0x6411) setting the intensity.
    pub intensity_channel: u8,
    /// The analogue value of full intensity.
    pub full_scale: i16,
    /// Producer heartbeat time at boot, ms (0: off), overriding the EDS.
    pub heartbeat_ms: u16,
}

impl Default for Cia401EmulatorConfig {
    fn default() -> Self {
        Self {
            node: NodeId::MIN,
            laser_bit: 0,
            intensity_channel: 1,
            full_scale: i16::MAX,
            heartbeat_ms: 0,
        }
    }
}

/// What the emulated node has seen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Cia401EmulatorStats {
    /// SDO requests handled.
    pub sdo_requests: u64,
    /// SDO aborts sent.
    pub sdo_aborts: u64,
    /// RPDOs applied.
    pub rpdos: u64,
    /// TPDOs sent.
    pub tpdos: u64,
    /// EMCYs sent.
    pub emcys: u64,
}

#[derive(Debug, Clone)]
struct Entry {
    readable: bool,
    writable: bool,
    size: Option<usize>,
    low: Option<i128>,
    high: Option<i128>,
    signed: bool,
    data: Vec<u8>,
}

fn as_int(v: &Value) -> Option<i128> {
    match v {
        Value::Signed(s) => Some(i128::from(*s)),
        Value::Unsigned(u) => Some(i128::from(*u)),
        Value::Bool(b) => Some(i128::from(*b)),
        _ => None,
    }
}

fn le_int(d: &[u8], signed: bool) -> i128 {
    let mut b = [0u8; 8];
    let n = d.len().min(8);
    b[..n].copy_from_slice(&d[..n]);
    let u = u64::from_le_bytes(b);
    if signed && n > 0 && n < 8 {
        let shift = 64 - 8 * n as u32;
        i128::from(((u << shift) as i64) >> shift)
    } else if signed {
        i128::from(u as i64)
    } else {
        i128::from(u)
    }
}

struct Node<P> {
    cfg: Cia401EmulatorConfig,
    projector: P,
    od: BTreeMap<(u16, u8), Entry>,
    nmt: NmtState,
    upload: Option<(u16, u8, Vec<u8>, usize, bool)>,
    heartbeat: HeartbeatSchedule,
    projector_failed: bool,
    stats: Cia401EmulatorStats,
}

fn abort(index: u16, sub: u8, code: SdoAbortCode) -> SdoResponse {
    SdoResponse::Abort { index, sub, code }
}

impl<P: ProjectorIntensity + Device> Node<P> {
    fn new(cfg: Cia401EmulatorConfig, projector: P, od: &ObjectDictionary) -> Self {
        let mut map = BTreeMap::new();
        for (index, sub, e) in od.entries() {
            let signed = e.data_type.integer().is_some_and(|(signed, _)| signed);
            map.insert(
                (index, sub),
                Entry {
                    readable: !matches!(e.access, AccessType::WriteOnly),
                    writable: matches!(
                        e.access,
                        AccessType::WriteOnly
                            | AccessType::ReadWrite
                            | AccessType::ReadWriteInput
                            | AccessType::ReadWriteOutput
                    ),
                    size: e.data_type.size(),
                    low: e.low_limit.as_ref().and_then(as_int),
                    high: e.high_limit.as_ref().and_then(as_int),
                    signed,
                    data: e.value_bytes(),
                },
            );
        }
        let mut n = Self {
            cfg,
            projector,
            od: map,
            nmt: NmtState::PreOperational,
            upload: None,
            heartbeat: HeartbeatSchedule::new(),
            projector_failed: false,
            stats: Cia401EmulatorStats::default(),
        };
        if n.cfg.heartbeat_ms != 0
            && let Some(e) = n.od.get_mut(&(0x1017, 0))
        {
            e.data = n.cfg.heartbeat_ms.to_le_bytes().to_vec();
        }
        n
    }

    fn int(&self, index: u16, sub: u8) -> i128 {
        self.od
            .get(&(index, sub))
            .map_or(0, |e| le_int(&e.data, e.signed))
    }

    /// The abort for an entry that is not in the dictionary: no such
    /// sub-index of an object that exists, or no such object.
    fn missing(&self, index: u16) -> SdoAbortCode {
        if self.od.range((index, 0)..=(index, 255)).next().is_some() {
            SdoAbortCode::NO_SUB_INDEX
        } else {
            SdoAbortCode::NO_OBJECT
        }
    }

    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbortCode> {
        let missing = self.missing(index);
        let Some(e) = self.od.get_mut(&(index, sub)) else {
            return Err(missing);
        };
        if !e.writable {
            return Err(SdoAbortCode::READ_ONLY);
        }
        if let Some(n) = e.size
            && n != data.len()
        {
            return Err(if data.len() > n {
                SdoAbortCode::LENGTH_TOO_HIGH
            } else {
                SdoAbortCode::LENGTH_TOO_LOW
            });
        }
        let v = le_int(data, e.signed);
        if e.high.is_some_and(|h| v > h) {
            return Err(SdoAbortCode::VALUE_TOO_HIGH);
        }
        if e.low.is_some_and(|l| v < l) {
            return Err(SdoAbortCode::VALUE_TOO_LOW);
        }
        e.data = data.to_vec();
        if index == OUTPUTS.0 || index == ANALOGUE_OUT {
            self.apply_outputs();
        }
        Ok(())
    }

    /// Switches the projector as the outputs say.
    fn apply_outputs(&mut self) {
        let on = self.int(OUTPUTS.0, OUTPUTS.1) & (1 << self.cfg.laser_bit.min(7)) != 0;
        let raw = self.int(ANALOGUE_OUT, self.cfg.intensity_channel);
        let full = f64::from(self.cfg.full_scale.max(1));
        let intensity = (raw as f64 / full).clamp(0.0, 1.0);
        let ok = self.projector.set_intensity(intensity).is_ok()
            && self.projector.set_enabled(on).is_ok();
        if !ok {
            self.projector_failed = true;
        }
    }

    fn sdo(&mut self, req: SdoRequest) -> Option<SdoResponse> {
        self.stats.sdo_requests += 1;
        let upload = self.upload.take();
        let r = match (req, upload) {
            (SdoRequest::Abort { .. }, _) => return None,
            (SdoRequest::InitiateUpload { index, sub }, _) => match self.od.get(&(index, sub)) {
                None => abort(index, sub, self.missing(index)),
                Some(e) if !e.readable => abort(index, sub, SdoAbortCode::WRITE_ONLY),
                Some(e) if e.size.is_some() && e.data.len() <= 4 && !e.data.is_empty() => {
                    SdoResponse::InitiateUpload {
                        index,
                        sub,
                        payload: InitiatePayload::Expedited(
                            SdoData::try_new(&e.data).unwrap_or_default(),
                        ),
                    }
                }
                Some(e) => {
                    let data = e.data.clone();
                    let size = data.len() as u32;
                    self.upload = Some((index, sub, data, 0, false));
                    SdoResponse::InitiateUpload {
                        index,
                        sub,
                        payload: InitiatePayload::Segmented(Some(size)),
                    }
                }
            },
            (SdoRequest::UploadSegment { toggle }, Some((index, sub, data, at, want))) => {
                if toggle == want {
                    let end = (at + 7).min(data.len());
                    let last = end == data.len();
                    let seg = SdoData::try_new(&data[at..end]).unwrap_or_default();
                    if !last {
                        self.upload = Some((index, sub, data, end, !want));
                    }
                    SdoResponse::UploadSegment {
                        toggle,
                        data: seg,
                        last,
                    }
                } else {
                    abort(index, sub, SdoAbortCode::TOGGLE_NOT_ALTERNATED)
                }
            }
            (
                SdoRequest::InitiateDownload {
                    index,
                    sub,
                    payload: InitiatePayload::Expedited(d),
                },
                _,
            ) => match self.write(index, sub, d.as_slice()) {
                Ok(()) => SdoResponse::InitiateDownload { index, sub },
                Err(code) => abort(index, sub, code),
            },
            (SdoRequest::InitiateDownload { index, sub, .. }, _) => {
                abort(index, sub, SdoAbortCode::UNSUPPORTED_ACCESS)
            }
            _ => abort(0, 0, SdoAbortCode::INVALID_COMMAND),
        };
        if matches!(r, SdoResponse::Abort { .. }) {
            self.stats.sdo_aborts += 1;
        }
        Some(r)
    }

    /// Applies an RPDO by its configured COB-ID; whether it was one.
    fn rpdo(&mut self, cob: u32, data: &[u8]) -> bool {
        for k in 0..4u16 {
            if !self.od.contains_key(&(RPDO_COMM + k, 1)) {
                continue;
            }
            let c = self.int(RPDO_COMM + k, 1) as u32;
            if c & COB_ID_INVALID != 0 || c & 0x7FF != cob {
                continue;
            }
            if self.nmt != NmtState::Operational {
                return true;
            }
            let n = self.int(RPDO_MAP + k, 0).clamp(0, 8) as u8;
            let raw: Vec<u32> = (1..=n).map(|s| self.int(RPDO_MAP + k, s) as u32).collect();
            let Ok(m) = PdoMapping::try_new(&raw) else {
                return true;
            };
            let Ok(values) = m.unpack(data) else {
                return true;
            };
            for (e, v) in m.entries().iter().zip(values) {
                let bytes = v.to_le_bytes()[..usize::from(e.bits / 8)].to_vec();
                let _ = self.write(e.index, e.sub, &bytes);
            }
            self.stats.rpdos += 1;
            return true;
        }
        false
    }

    fn on_frame(&mut self, rf: &ReceivedFrame, out: &mut Vec<CanFrame>) {
        let me = self.cfg.node;
        if let CanFrame::Data(d) = &rf.frame
            && !d.id().is_extended()
            && self.rpdo(d.id().as_raw(), d.data())
        {
            self.emcy_if_failed(out);
            return;
        }
        match classify(&rf.frame) {
            Ok(Message::Nmt { command, target }) if target.is_none_or(|t| t == me) => match command
            {
                NmtCommand::Start => self.nmt = NmtState::Operational,
                NmtCommand::Stop => self.nmt = NmtState::Stopped,
                NmtCommand::EnterPreOperational => self.nmt = NmtState::PreOperational,
                NmtCommand::ResetNode | NmtCommand::ResetCommunication => {
                    self.nmt = NmtState::PreOperational;
                    self.upload = None;
                    if let Ok(f) = CanFrame::standard(FunctionCode::Heartbeat.cob_id(me), &[0]) {
                        out.push(f);
                    }
                }
            },
            Ok(Message::SdoRequest { node, request })
                if node == me && self.nmt != NmtState::Stopped =>
            {
                if let Some(r) = self.sdo(request)
                    && let Ok(f) = CanFrame::standard(FunctionCode::SdoTx.cob_id(me), &r.encode())
                {
                    out.push(f);
                }
                self.emcy_if_failed(out);
            }
            _ => {}
        }
    }

    fn emcy_if_failed(&mut self, out: &mut Vec<CanFrame>) {
        if !self.projector_failed {
            return;
        }
        self.projector_failed = false;
        if let Some(e) = self.od.get_mut(&(0x1001, 0)) {
            e.data = vec![0x01];
        }
        let emcy = Emcy {
            code: 0x5000,
            register: 0x01,
            manufacturer: [0; 5],
        };
        if let Ok(f) = CanFrame::standard(FunctionCode::Emcy.cob_id(self.cfg.node), &emcy.encode())
        {
            self.stats.emcys += 1;
            out.push(f);
        }
    }

    fn heartbeat_due(&mut self, now: Timestamp) -> Option<CanFrame> {
        let ms = u64::try_from(self.int(0x1017, 0)).unwrap_or(0);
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

struct Shared<P>(Arc<Mutex<Node<P>>>);

fn locked<P>(m: &Mutex<Node<P>>) -> MutexGuard<'_, Node<P>> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl<P: ProjectorIntensity + Device + Send> Responder for Shared<P> {
    fn on_frame(&mut self, frame: &ReceivedFrame, out: &mut Vec<CanFrame>) {
        locked(&self.0).on_frame(frame, out);
    }
}

/// An emulated CiA 401 I/O node attached to a virtual bus.
pub struct Cia401Emulator<P> {
    node: Arc<Mutex<Node<P>>>,
    handle: NodeHandle,
    bus: VirtualBus,
}

impl<P> core::fmt::Debug for Cia401Emulator<P> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Cia401Emulator")
            .field("attached", &self.handle.is_attached())
            .finish_non_exhaustive()
    }
}

impl<P: ProjectorIntensity + Device + Send + 'static> Cia401Emulator<P> {
    /// Attaches a node built from [`EDS`] switching `projector` to `bus`;
    /// it sends its boot-up message.
    ///
    /// # Errors
    /// The EDS does not parse (an edited file).
    pub fn new(
        bus: &VirtualBus,
        projector: P,
        config: Cia401EmulatorConfig,
    ) -> Result<Self, EdsError> {
        Self::with_eds(bus, projector, config, EDS)
    }

    /// As [`Cia401Emulator::new`], the object dictionary from `eds`.
    ///
    /// # Errors
    /// The EDS does not parse.
    pub fn with_eds(
        bus: &VirtualBus,
        projector: P,
        config: Cia401EmulatorConfig,
        eds: &str,
    ) -> Result<Self, EdsError> {
        let od = ObjectDictionary::parse(eds, Some(config.node))?;
        let me = config.node;
        let node = Arc::new(Mutex::new(Node::new(config, projector, &od)));
        let handle = bus.attach(Arc::new(Mutex::new(Shared(Arc::clone(&node)))));
        if let Ok(f) = CanFrame::standard(FunctionCode::Heartbeat.cob_id(me), &[0]) {
            let _ = handle.send(&f);
        }
        Ok(Self {
            node,
            handle,
            bus: bus.clone(),
        })
    }

    /// Sends the heartbeat if one fell due at the bus clock's time (`dt`
    /// is not used: the node has no dynamics of its own).
    pub fn advance(&mut self, _dt: Duration) {
        let now = self.bus.now();
        let f = locked(&self.node).heartbeat_due(now);
        if let Some(f) = f {
            let _ = self.handle.send(&f);
        }
    }

    /// Sets digital input group 1 (0x6000:01); when operational and
    /// changed, sends TPDO1.
    pub fn set_inputs(&self, bits: u8) {
        let frame = {
            let mut n = locked(&self.node);
            let changed = n.int(INPUTS.0, INPUTS.1) as u8 != bits;
            if let Some(e) = n.od.get_mut(&INPUTS) {
                e.data = vec![bits];
            }
            let cob = n.int(0x1800, 1) as u32;
            (changed && n.nmt == NmtState::Operational && cob & COB_ID_INVALID == 0)
                .then(|| CanFrame::standard((cob & 0x7FF) as u16, &[bits]).ok())
                .flatten()
        };
        if let Some(f) = frame {
            locked(&self.node).stats.tpdos += 1;
            let _ = self.handle.send(&f);
        }
    }

    /// Digital output group 1 (0x6200:01).
    #[must_use]
    pub fn outputs(&self) -> u8 {
        locked(&self.node).int(OUTPUTS.0, OUTPUTS.1) as u8
    }

    /// Analogue output `channel` (0x6411).
    #[must_use]
    pub fn analogue_output(&self, channel: u8) -> i16 {
        locked(&self.node).int(ANALOGUE_OUT, channel) as i16
    }

    /// The NMT state.
    #[must_use]
    pub fn nmt_state(&self) -> NmtState {
        locked(&self.node).nmt
    }

    /// Counters.
    #[must_use]
    pub fn stats(&self) -> Cia401EmulatorStats {
        locked(&self.node).stats
    }

    /// Takes the node off the bus for good.
    pub fn disconnect(&mut self) {
        self.handle.detach();
    }
}
