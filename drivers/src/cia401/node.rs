//! [`Cia401Node`]: the CANopen master of one CiA 401 I/O node.

use core::fmt;
use core::time::Duration;

use hotcell_can::canopen::pdo::PdoMapping;
use hotcell_can::canopen::{CodecError, Message, NmtCommand, NmtState, NodeId, classify};
use hotcell_can::eds::{MappingError, ObjectDictionary};
use hotcell_can::{CanBus, CanFrame, ReceivedFrame};
use hotcell_hal::{Clock, Error, ErrorKind, FaultCode, Timestamp};

use crate::canopen::{
    BusIoError, HeartbeatConsumer, IdentityMismatch, NodeIdentity, PdoConfig, PdoKind, SdoClient,
    SdoError, check_identity, check_pdo, configure_pdo, default_pdo_cob_id, send_nmt,
};

/// Digital inputs, 8 bits per sub-index (0x6000).
pub const DIGITAL_INPUTS: u16 = 0x6000;
/// Digital outputs, 8 bits per sub-index (0x6200).
pub const DIGITAL_OUTPUTS: u16 = 0x6200;
/// Analogue outputs, 16 bit (0x6411).
pub const ANALOGUE_OUTPUTS: u16 = 0x6411;
/// CiA 401's device-profile number (low 16 bits of 0x1000).
pub const PROFILE_401: u32 = 401;

/// How the driver talks to the node.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Cia401Config {
    /// The device's name in the cell config.
    pub name: String,
    /// The node id.
    pub node_id: NodeId,
    /// No heartbeat for longer means the node is lost; the node is told to
    /// produce one every half of it (0x1017). Zero: not watched.
    pub heartbeat_timeout: Duration,
    /// Wall time to wait for each SDO response.
    pub sdo_timeout: Duration,
}

/// An error of the CiA 401 driver.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Cia401Error {
    /// An SDO transfer failed (the text names the object and an abort
    /// code by name).
    #[error("{device}: {source}")]
    Sdo {
        /// Device name.
        device: String,
        /// The SDO error.
        #[source]
        source: SdoError,
    },
    /// The node is gone (unacknowledged frames, heartbeat loss, reboot).
    /// Latched: open the driver again to recover.
    #[error("{device}: disconnected: {why}")]
    Disconnected {
        /// Device name.
        device: String,
        /// What happened.
        why: String,
    },
    /// The node sent an EMCY; latched.
    #[error("{device}: I/O node fault {code}")]
    Fault {
        /// Device name.
        device: String,
        /// The EMCY error code.
        code: FaultCode,
    },
    /// The node is not a CiA 401 device.
    #[error("{device}: device type {device_type:#010X} is not a CiA 401 I/O node")]
    NotAnIoNode {
        /// Device name.
        device: String,
        /// Object 0x1000.
        device_type: u32,
    },
    /// A command outside its range, refused before anything was sent.
    #[error("{device}: {what} {value} outside {range}; refused")]
    OutOfRange {
        /// Device name.
        device: String,
        /// What was commanded.
        what: &'static str,
        /// The value.
        value: f64,
        /// The allowed range, as text.
        range: &'static str,
    },
    /// A NaN or infinite command, refused.
    #[error("{device}: {what} is not finite ({value})")]
    NonFinite {
        /// Device name.
        device: String,
        /// What was commanded.
        what: &'static str,
        /// The value.
        value: f64,
    },
    /// The node answered with data of the wrong size.
    #[error("{device}: {index:04X}:{sub:02X} holds {got} bytes, expected {expected}")]
    Size {
        /// Device name.
        device: String,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Bytes expected.
        expected: usize,
        /// Bytes received.
        got: usize,
    },
    /// The configuration is unusable.
    #[error("{device}: invalid configuration: {detail}")]
    InvalidConfig {
        /// Device name.
        device: String,
        /// What is wrong.
        detail: String,
    },
    /// The outputs' RPDO could not be built.
    #[error("{device}: PDO codec error")]
    Pdo {
        /// Device name.
        device: String,
        /// The codec error.
        #[source]
        source: CodecError,
    },
    /// [`Cia401Node::write_mapped_outputs`] before
    /// [`Cia401Node::map_outputs`].
    #[error("{device}: outputs not mapped to an RPDO")]
    NotMapped {
        /// Device name.
        device: String,
    },
    /// The node is not the device its EDS describes (vendor, product code
    /// or device type differ).
    #[error("{device}: {source}")]
    Identity {
        /// Device name.
        device: String,
        /// What the node reported and what its EDS says (boxed: the
        /// error stays small).
        #[source]
        source: Box<IdentityMismatch>,
    },
    /// The outputs' RPDO1 mapping does not fit the node's EDS (an object
    /// missing, not PDO-mappable, of another length); nothing was sent.
    #[error("{device}: RPDO1 mapping refused by the node's EDS: {source}")]
    EdsMapping {
        /// Device name.
        device: String,
        /// The entry that does not fit, by index:sub.
        #[source]
        source: MappingError,
    },
}

impl Error for Cia401Error {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::Sdo { source, .. } => source.kind(),
            Self::Disconnected { .. } => ErrorKind::Disconnected,
            Self::Fault { code, .. } => ErrorKind::DeviceFault(*code),
            Self::NotAnIoNode { .. } => ErrorKind::InvalidData,
            Self::OutOfRange { .. } => ErrorKind::OutOfRange,
            Self::NonFinite { .. } | Self::InvalidConfig { .. } => ErrorKind::InvalidCommand,
            Self::Size { .. } | Self::Pdo { .. } => ErrorKind::Protocol,
            Self::NotMapped { .. } => ErrorKind::InvalidCommand,
            Self::Identity { source, .. } => source.kind(),
            Self::EdsMapping { source, .. } => source.kind(),
        }
    }
}

/// One CiA 401 I/O node: digital inputs and outputs in 8-bit groups,
/// 16-bit analogue outputs, through confirmed SDO transfers (a write
/// returns once the node acknowledged it; a read asks the node) — or, for
/// the outputs in use, through RPDO1 ([`Cia401Node::map_outputs`], mapped
/// through SDO at start-up, then [`Cia401Node::write_mapped_outputs`]: one
/// frame, no SDO round trip).
///
/// - Open: checks the device type (profile 401), reads the device name,
///   sets the producer heartbeat, starts the node.
/// - Heartbeat loss (timed on the driver's clock, checked before every
///   transfer), an unacknowledged frame or a boot-up message latch
///   [`ErrorKind::Disconnected`]; an EMCY with a non-zero code latches
///   [`ErrorKind::DeviceFault`] for the writes ([`Cia401Node::clear_fault`]
///   clears it); reads keep working.
pub struct Cia401Node<B: CanBus, C: Clock> {
    bus: B,
    clock: C,
    config: Cia401Config,
    sdo: SdoClient,
    model: String,
    heartbeat: Option<HeartbeatConsumer>,
    lost: Option<String>,
    fault: Option<FaultCode>,
    mapped: Option<MappedOutputs>,
    /// The node's object dictionary, when opened with one: the mappings
    /// are checked against it.
    eds: Option<ObjectDictionary>,
}

/// The outputs RPDO1 carries, and what was last sent in it.
#[derive(Debug, Clone, Copy)]
struct MappedOutputs {
    mapping: [u32; 2],
    bits: u8,
    analogue: i16,
}

impl<B: CanBus, C: Clock> fmt::Debug for Cia401Node<B, C> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Cia401Node")
            .field("name", &self.config.name)
            .field("node", &self.config.node_id)
            .field("lost", &self.lost)
            .field("fault", &self.fault)
            .finish_non_exhaustive()
    }
}

fn le_u32(d: &[u8]) -> u32 {
    let mut b = [0u8; 4];
    let n = d.len().min(4);
    b[..n].copy_from_slice(&d[..n]);
    u32::from_le_bytes(b)
}

impl<B: CanBus, C: Clock> Cia401Node<B, C> {
    /// Opens the node on `bus`, timing heartbeats with `clock`.
    ///
    /// # Errors
    /// [`Cia401Error::InvalidConfig`] (zero SDO timeout),
    /// [`Cia401Error::Sdo`], [`Cia401Error::NotAnIoNode`],
    /// [`Cia401Error::Disconnected`].
    pub fn open_with_clock(bus: B, config: Cia401Config, clock: C) -> Result<Self, Cia401Error> {
        Self::open_with_eds(bus, config, clock, None)
    }

    /// [`Cia401Node::open_with_clock`], checking the node against its
    /// object dictionary `eds` (from its EDS or DCF; none: as
    /// [`Cia401Node::open_with_clock`]): after the device-type check the
    /// node's 0x1000 and identity 0x1018:01/02 are compared with the EDS's
    /// `[DeviceInfo] VendorNumber` / `ProductNumber` and the default of
    /// 0x1000 ([`check_identity`]); the dictionary is kept, and
    /// [`Cia401Node::map_outputs`] checks its mapping against it before
    /// sending anything.
    ///
    /// # Errors
    /// As [`Cia401Node::open_with_clock`]; [`Cia401Error::Identity`] when
    /// the node is not the device of its EDS.
    pub fn open_with_eds(
        bus: B,
        config: Cia401Config,
        clock: C,
        eds: Option<&ObjectDictionary>,
    ) -> Result<Self, Cia401Error> {
        if config.sdo_timeout.is_zero() {
            return Err(Cia401Error::InvalidConfig {
                device: config.name.clone(),
                detail: "sdo_timeout must be non-zero".into(),
            });
        }
        let sdo = SdoClient {
            node: config.node_id,
            timeout: config.sdo_timeout,
        };
        let mut n = Self {
            bus,
            clock,
            config,
            sdo,
            model: String::new(),
            heartbeat: None,
            lost: None,
            fault: None,
            mapped: None,
            eds: eds.cloned(),
        };
        // The boot-up message predates us.
        while let Ok(Some(_)) = n.bus.receive(Duration::ZERO) {}
        let dt = le_u32(&n.upload(0x1000, 0)?);
        if dt & 0xFFFF != PROFILE_401 {
            return Err(Cia401Error::NotAnIoNode {
                device: n.config.name.clone(),
                device_type: dt,
            });
        }
        if let Some(eds) = eds {
            let read = NodeIdentity {
                device_type: Some(dt),
                vendor: n.upload_identity(1)?,
                product: n.upload_identity(2)?,
            };
            check_identity(eds, n.config.node_id, &read).map_err(|source| {
                Cia401Error::Identity {
                    device: n.config.name.clone(),
                    source: Box::new(source),
                }
            })?;
        }
        let name = n.upload(0x1008, 0)?;
        n.model = String::from_utf8_lossy(&name)
            .trim_end_matches('\0')
            .trim()
            .to_owned();
        let hb_ms = if n.config.heartbeat_timeout.is_zero() {
            0
        } else {
            u16::try_from((n.config.heartbeat_timeout / 2).as_millis())
                .unwrap_or(u16::MAX)
                .max(1)
        };
        n.download(0x1017, 0, &hb_ms.to_le_bytes())?;
        let node = n.config.node_id;
        if let Err(e) = send_nmt(&mut n.bus, NmtCommand::Start, Some(node)) {
            return Err(n.bus_failed(BusIoError::new(e)));
        }
        if hb_ms != 0 {
            n.heartbeat = Some(HeartbeatConsumer::new(
                node,
                n.config.heartbeat_timeout,
                n.clock.now(),
            ));
        }
        Ok(n)
    }

    /// The configuration.
    #[must_use]
    pub const fn config(&self) -> &Cia401Config {
        &self.config
    }

    /// The device name the node reports (0x1008).
    #[must_use]
    pub fn model(&self) -> &str {
        &self.model
    }

    /// Whether the node is lost (latched).
    #[must_use]
    pub const fn is_lost(&self) -> bool {
        self.lost.is_some()
    }

    /// The latched EMCY code, if any.
    #[must_use]
    pub const fn fault(&self) -> Option<FaultCode> {
        self.fault
    }

    /// Clears a latched EMCY fault.
    pub fn clear_fault(&mut self) {
        self.fault = None;
    }

    /// Maps digital output group `group` (0x6200:`group`) and analogue
    /// output `channel` (0x6411:`channel`) to the node's RPDO1 (default
    /// COB-ID, transmission type 255: applied on receipt), through SDO, and
    /// reads their present values as the starting output image.
    ///
    /// Opened with the node's EDS ([`Cia401Node::open_with_eds`]), the
    /// mapping is checked against it first and nothing is sent when it
    /// does not fit.
    ///
    /// # Errors
    /// A latched disconnect; [`Cia401Error::EdsMapping`]; the SDO's error
    /// (an abort names why the node refused the mapping); a wrong size.
    pub fn map_outputs(&mut self, group: u8, channel: u8) -> Result<(), Cia401Error> {
        let raw = [
            u32::from(DIGITAL_OUTPUTS) << 16 | u32::from(group) << 8 | 8,
            u32::from(ANALOGUE_OUTPUTS) << 16 | u32::from(channel) << 8 | 16,
        ];
        let mapping = PdoMapping::try_new(&raw).map_err(|source| Cia401Error::Pdo {
            device: self.config.name.clone(),
            source,
        })?;
        let pdo = PdoConfig {
            kind: PdoKind::Rpdo,
            number: 1,
            cob_id: default_pdo_cob_id(PdoKind::Rpdo, 1, self.config.node_id),
            transmission: 255,
            mapping,
        };
        if let Some(eds) = &self.eds {
            check_pdo(eds, &pdo).map_err(|source| Cia401Error::EdsMapping {
                device: self.config.name.clone(),
                source,
            })?;
        }
        self.with_sdo(|bus, sdo, other| configure_pdo(bus, sdo, &pdo, other))?;
        let bits = self.read_outputs(group)?;
        let analogue = self.read_analogue(channel)?;
        self.mapped = Some(MappedOutputs {
            mapping: raw,
            bits,
            analogue,
        });
        Ok(())
    }

    /// Sends the mapped outputs ([`Cia401Node::map_outputs`]) in RPDO1:
    /// digital group `bits`, analogue `value`. Unconfirmed (a PDO), but an
    /// unacknowledged frame latches the disconnect.
    ///
    /// # Errors
    /// [`Cia401Error::NotMapped`]; a latched fault or disconnect; the
    /// transport's error (→ [`Cia401Error::Disconnected`]).
    pub fn write_mapped_outputs(&mut self, bits: u8, value: i16) -> Result<(), Cia401Error> {
        self.check_fault()?;
        self.service()?;
        let Some(m) = self.mapped else {
            return Err(Cia401Error::NotMapped {
                device: self.config.name.clone(),
            });
        };
        let pdo_err = |device: String| move |source| Cia401Error::Pdo { device, source };
        let payload = PdoMapping::try_new(&m.mapping)
            .and_then(|p| p.pack(&[u64::from(bits), u64::from(value as u16)]))
            .map_err(pdo_err(self.config.name.clone()))?;
        let cob = default_pdo_cob_id(PdoKind::Rpdo, 1, self.config.node_id);
        let frame = CanFrame::standard(cob, &payload)
            .map_err(|e| pdo_err(self.config.name.clone())(e.into()))?;
        if let Err(e) = self.bus.send(&frame) {
            return Err(self.bus_failed(BusIoError::new(e)));
        }
        self.mapped = Some(MappedOutputs {
            bits,
            analogue: value,
            ..m
        });
        Ok(())
    }

    /// The mapped outputs as last sent (digital group, analogue value),
    /// after the link checks (heartbeat, boot-up, EMCY).
    ///
    /// # Errors
    /// [`Cia401Error::NotMapped`]; a latched disconnect.
    pub fn mapped_outputs(&mut self) -> Result<(u8, i16), Cia401Error> {
        self.service()?;
        self.mapped
            .map(|m| (m.bits, m.analogue))
            .ok_or_else(|| Cia401Error::NotMapped {
                device: self.config.name.clone(),
            })
    }

    /// Writes digital output group `group` (0x6200:`group`, 8 bits).
    ///
    /// # Errors
    /// A latched fault or disconnect, the SDO's error.
    pub fn write_outputs(&mut self, group: u8, bits: u8) -> Result<(), Cia401Error> {
        self.check_fault()?;
        self.download(DIGITAL_OUTPUTS, group, &[bits])?;
        if let Some(m) = &mut self.mapped
            && m.mapping[0] >> 8 & 0xFF == u32::from(group)
        {
            // The RPDO's image follows (the next RPDO keeps the lines).
            m.bits = bits;
        }
        Ok(())
    }

    /// Reads digital output group `group` back from the node.
    ///
    /// # Errors
    /// A latched disconnect, the SDO's error, a wrong size.
    pub fn read_outputs(&mut self, group: u8) -> Result<u8, Cia401Error> {
        let d = self.upload_sized(DIGITAL_OUTPUTS, group, 1)?;
        Ok(d[0])
    }

    /// Reads digital input group `group` (0x6000:`group`).
    ///
    /// # Errors
    /// As [`Cia401Node::read_outputs`].
    pub fn read_inputs(&mut self, group: u8) -> Result<u8, Cia401Error> {
        let d = self.upload_sized(DIGITAL_INPUTS, group, 1)?;
        Ok(d[0])
    }

    /// Writes analogue output `channel` (0x6411:`channel`).
    ///
    /// # Errors
    /// As [`Cia401Node::write_outputs`] (a value the node refuses is an
    /// SDO abort naming why).
    pub fn write_analogue(&mut self, channel: u8, value: i16) -> Result<(), Cia401Error> {
        self.check_fault()?;
        self.download(ANALOGUE_OUTPUTS, channel, &value.to_le_bytes())?;
        if let Some(m) = &mut self.mapped
            && m.mapping[1] >> 8 & 0xFF == u32::from(channel)
        {
            m.analogue = value;
        }
        Ok(())
    }

    /// Reads analogue output `channel` back from the node.
    ///
    /// # Errors
    /// As [`Cia401Node::read_outputs`].
    pub fn read_analogue(&mut self, channel: u8) -> Result<i16, Cia401Error> {
        let d = self.upload_sized(ANALOGUE_OUTPUTS, channel, 2)?;
        Ok(i16::from_le_bytes([d[0], d[1]]))
    }

    // ----- plumbing -------------------------------------------------------

    fn check_fault(&self) -> Result<(), Cia401Error> {
        match self.fault {
            Some(code) => Err(Cia401Error::Fault {
                device: self.config.name.clone(),
                code,
            }),
            None => Ok(()),
        }
    }

    fn lost_error(&self) -> Result<(), Cia401Error> {
        match &self.lost {
            Some(why) => Err(Cia401Error::Disconnected {
                device: self.config.name.clone(),
                why: why.clone(),
            }),
            None => Ok(()),
        }
    }

    fn bus_failed(&mut self, e: BusIoError) -> Cia401Error {
        let why = e.to_string();
        self.lost = Some(why.clone());
        Cia401Error::Disconnected {
            device: self.config.name.clone(),
            why,
        }
    }

    fn absorb(&mut self, rf: &ReceivedFrame) {
        let me = self.config.node_id;
        match classify(&rf.frame) {
            Ok(Message::Emcy { node, emcy }) if node == me && emcy.code != 0 => {
                self.fault = Some(FaultCode(u32::from(emcy.code)));
            }
            Ok(Message::Heartbeat { node, state }) if node == me => {
                if state == NmtState::BootUp {
                    self.lost = Some("the node rebooted (boot-up message)".into());
                } else if let Some(hb) = &mut self.heartbeat {
                    hb.observe(self.clock.now(), state);
                }
            }
            _ => {}
        }
    }

    /// Handles what arrived, then checks the heartbeat.
    fn service(&mut self) -> Result<(), Cia401Error> {
        self.lost_error()?;
        loop {
            match self.bus.receive(Duration::ZERO) {
                Ok(Some(rf)) => self.absorb(&rf),
                Ok(None) => break,
                Err(e) => {
                    let e = BusIoError::new(e);
                    if e.kind() == ErrorKind::Disconnected {
                        return Err(self.bus_failed(e));
                    }
                    break;
                }
            }
        }
        let now: Timestamp = self.clock.now();
        if let Some(hb) = &self.heartbeat
            && hb.is_lost(now)
        {
            self.lost = Some(format!(
                "no heartbeat for {:?} (timeout {:?})",
                now.saturating_since(hb.last()),
                hb.timeout
            ));
        }
        self.lost_error()
    }

    fn with_sdo<T>(
        &mut self,
        f: impl FnOnce(&mut B, &SdoClient, &mut dyn FnMut(&ReceivedFrame)) -> Result<T, SdoError>,
    ) -> Result<T, Cia401Error> {
        self.service()?;
        let mut stash = Vec::new();
        let sdo = self.sdo;
        let r = f(&mut self.bus, &sdo, &mut |rf| stash.push(*rf));
        for rf in &stash {
            self.absorb(rf);
        }
        r.map_err(|source| match source {
            SdoError::Bus { source, .. } if source.kind() == ErrorKind::Disconnected => {
                self.bus_failed(source)
            }
            source => Cia401Error::Sdo {
                device: self.config.name.clone(),
                source,
            },
        })
    }

    fn upload(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, Cia401Error> {
        self.with_sdo(|bus, sdo, other| sdo.upload(bus, index, sub, other))
    }

    /// 0x1018:`sub` (none: the node aborted the read).
    fn upload_identity(&mut self, sub: u8) -> Result<Option<u32>, Cia401Error> {
        match self.upload(0x1018, sub) {
            Ok(v) => Ok(Some(le_u32(&v))),
            Err(Cia401Error::Sdo {
                source: SdoError::Abort { .. },
                ..
            }) => Ok(None),
            Err(e) => Err(e),
        }
    }

    fn upload_sized(&mut self, index: u16, sub: u8, n: usize) -> Result<Vec<u8>, Cia401Error> {
        let d = self.upload(index, sub)?;
        if d.len() == n {
            Ok(d)
        } else {
            Err(Cia401Error::Size {
                device: self.config.name.clone(),
                index,
                sub,
                expected: n,
                got: d.len(),
            })
        }
    }

    fn download(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), Cia401Error> {
        self.with_sdo(|bus, sdo, other| sdo.download(bus, index, sub, data, other))
    }
}
