//! The CANopen (CiA 301) master side over any [`CanBus`]: the SDO client
//! ([`SdoClient`], expedited and segmented, toggle checked, aborts decoded
//! into [`SdoError::Abort`]), NMT commands ([`send_nmt`]), the heartbeat
//! consumer ([`HeartbeatConsumer`]), SYNC ([`sync_frame`]) and PDO
//! configuration through SDO ([`configure_pdo`]); the checks of a node
//! against its EDS or DCF: its identity ([`check_identity`]) and the PDO
//! mappings written to it ([`check_pdo`], [`configure_pdo_checked`]). The pure frame codecs
//! are `hotcell_can::canopen`, re-exported as [`codec`].
//!
//! Frames that arrive during an SDO transfer and are not part of it are
//! handed to the caller's `other` sink, so a driver loses no heartbeat,
//! EMCY or PDO while it talks SDO.

pub mod network;

use core::time::Duration;
use std::time::Instant;

pub use hotcell_can::canopen as codec;
use hotcell_can::canopen::pdo::{COB_ID_INVALID, PdoMapping};
use hotcell_can::canopen::{
    CodecError, FunctionCode, InitiatePayload, NmtCommand, NmtState, NodeId, SdoAbortCode, SdoData,
    SdoRequest, SdoResponse,
};
use hotcell_can::eds::{MappingError, ObjectDictionary, PdoDirection, Value};
use hotcell_can::{CanBus, CanFrame, ReceivedFrame};
use hotcell_hal::{Error, ErrorKind, Timestamp};

/// A transport error, kept with its kind.
#[derive(Debug, thiserror::Error)]
#[error("CAN bus: {source}")]
pub struct BusIoError {
    kind: ErrorKind,
    /// The transport's error.
    #[source]
    source: Box<dyn core::error::Error + Send + Sync>,
}

impl BusIoError {
    /// Wraps a transport error.
    pub fn new<E: Error + Send + Sync + 'static>(e: E) -> Self {
        Self {
            kind: e.kind(),
            source: Box::new(e),
        }
    }
}

impl Error for BusIoError {
    fn kind(&self) -> ErrorKind {
        self.kind
    }
}

/// A failed SDO transfer.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SdoError {
    /// The server (or this client) aborted the transfer.
    #[error("SDO {index:04X}:{sub:02X} aborted: {code}")]
    Abort {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// The abort code, named.
        code: SdoAbortCode,
    },
    /// No answer within the client's timeout (the client sent abort
    /// 0x0504_0000).
    #[error("SDO {index:04X}:{sub:02X}: no answer within {timeout:?}")]
    Timeout {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// The timeout.
        timeout: Duration,
    },
    /// A malformed SDO response.
    #[error("SDO {index:04X}:{sub:02X}: malformed response")]
    Malformed {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// What was wrong.
        #[source]
        source: CodecError,
    },
    /// A well-formed response that does not fit the transfer (wrong
    /// command, object, toggle bit or size).
    #[error("SDO {index:04X}:{sub:02X}: unexpected response: {what}")]
    Unexpected {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// What was wrong.
        what: &'static str,
    },
    /// The transport failed.
    #[error("SDO {index:04X}:{sub:02X}: transport error")]
    Bus {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// The transport error.
        #[source]
        source: BusIoError,
    },
}

impl Error for SdoError {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::Abort { code, .. } => match *code {
                SdoAbortCode::TIMED_OUT => ErrorKind::Timeout,
                SdoAbortCode::VALUE_RANGE
                | SdoAbortCode::VALUE_TOO_HIGH
                | SdoAbortCode::VALUE_TOO_LOW => ErrorKind::OutOfRange,
                SdoAbortCode::HARDWARE_ERROR => ErrorKind::Other,
                SdoAbortCode::TOGGLE_NOT_ALTERNATED
                | SdoAbortCode::INVALID_COMMAND
                | SdoAbortCode::CRC_ERROR => ErrorKind::Protocol,
                _ => ErrorKind::InvalidCommand,
            },
            Self::Timeout { .. } => ErrorKind::Timeout,
            Self::Malformed { .. } | Self::Unexpected { .. } => ErrorKind::Protocol,
            Self::Bus { source, .. } => source.kind(),
        }
    }
}

/// The largest object a segmented upload accepts (bytes).
pub const MAX_UPLOAD: usize = 64 * 1024;

/// An SDO client for one server node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SdoClient {
    /// The server.
    pub node: NodeId,
    /// Wall time to wait for each response.
    pub timeout: Duration,
}

impl SdoClient {
    fn exchange<B: CanBus>(
        &self,
        bus: &mut B,
        index: u16,
        sub: u8,
        req: SdoRequest,
        other: &mut dyn FnMut(&ReceivedFrame),
    ) -> Result<SdoResponse, SdoError> {
        let bus_err = |e: B::Error| SdoError::Bus {
            index,
            sub,
            source: BusIoError::new(e),
        };
        let f = CanFrame::standard(FunctionCode::SdoRx.cob_id(self.node), &req.encode()).map_err(
            |e| SdoError::Malformed {
                index,
                sub,
                source: e.into(),
            },
        )?;
        bus.send(&f).map_err(bus_err)?;
        let want = u32::from(FunctionCode::SdoTx.cob_id(self.node));
        let deadline = Instant::now() + self.timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let Some(rf) = bus.receive(left).map_err(bus_err)? else {
                let abort = SdoRequest::Abort {
                    index,
                    sub,
                    code: SdoAbortCode::TIMED_OUT,
                };
                if let Ok(f) =
                    CanFrame::standard(FunctionCode::SdoRx.cob_id(self.node), &abort.encode())
                {
                    let _ = bus.send(&f);
                }
                return Err(SdoError::Timeout {
                    index,
                    sub,
                    timeout: self.timeout,
                });
            };
            if rf.frame.id().map(|i| (i.as_raw(), i.is_extended())) != Some((want, false)) {
                other(&rf);
                continue;
            }
            let r = SdoResponse::decode(rf.frame.data()).map_err(|source| SdoError::Malformed {
                index,
                sub,
                source,
            })?;
            if let SdoResponse::Abort { code, .. } = r {
                return Err(SdoError::Abort { index, sub, code });
            }
            return Ok(r);
        }
    }

    /// Reads `index`:`sub` (expedited or segmented, as the server chooses).
    ///
    /// # Errors
    /// [`SdoError`]: an abort (named), a timeout, a malformed or unexpected
    /// response (toggle bit, size), a transport error.
    pub fn upload<B: CanBus>(
        &self,
        bus: &mut B,
        index: u16,
        sub: u8,
        other: &mut dyn FnMut(&ReceivedFrame),
    ) -> Result<Vec<u8>, SdoError> {
        let unexpected = |what| SdoError::Unexpected { index, sub, what };
        let r = self.exchange(
            bus,
            index,
            sub,
            SdoRequest::InitiateUpload { index, sub },
            other,
        )?;
        let SdoResponse::InitiateUpload {
            index: i,
            sub: s,
            payload,
        } = r
        else {
            return Err(unexpected("not an upload response"));
        };
        if (i, s) != (index, sub) {
            return Err(unexpected("response for another object"));
        }
        let size = match payload {
            InitiatePayload::Expedited(d) => return Ok(d.as_slice().to_vec()),
            InitiatePayload::Segmented(size) => size,
        };
        let mut data = Vec::new();
        let mut toggle = false;
        loop {
            let r = self.exchange(bus, index, sub, SdoRequest::UploadSegment { toggle }, other)?;
            let SdoResponse::UploadSegment {
                toggle: t,
                data: seg,
                last,
            } = r
            else {
                return Err(unexpected("not an upload segment"));
            };
            if t != toggle {
                self.abort(bus, index, sub, SdoAbortCode::TOGGLE_NOT_ALTERNATED);
                return Err(SdoError::Abort {
                    index,
                    sub,
                    code: SdoAbortCode::TOGGLE_NOT_ALTERNATED,
                });
            }
            data.extend_from_slice(seg.as_slice());
            if data.len() > MAX_UPLOAD {
                self.abort(bus, index, sub, SdoAbortCode::OUT_OF_MEMORY);
                return Err(unexpected("object larger than MAX_UPLOAD"));
            }
            if last {
                break;
            }
            toggle = !toggle;
        }
        if size.is_some_and(|n| n as usize != data.len()) {
            return Err(unexpected("size differs from the size indicated"));
        }
        Ok(data)
    }

    /// Writes `data` to `index`:`sub` (expedited up to four bytes,
    /// segmented beyond).
    ///
    /// # Errors
    /// As [`SdoClient::upload`].
    pub fn download<B: CanBus>(
        &self,
        bus: &mut B,
        index: u16,
        sub: u8,
        data: &[u8],
        other: &mut dyn FnMut(&ReceivedFrame),
    ) -> Result<(), SdoError> {
        let unexpected = |what| SdoError::Unexpected { index, sub, what };
        let payload = if data.len() <= 4 && !data.is_empty() {
            InitiatePayload::Expedited(
                SdoData::try_new(data).map_err(|source| SdoError::Malformed {
                    index,
                    sub,
                    source,
                })?,
            )
        } else {
            InitiatePayload::Segmented(Some(
                u32::try_from(data.len()).map_err(|_| unexpected("object too large"))?,
            ))
        };
        let r = self.exchange(
            bus,
            index,
            sub,
            SdoRequest::InitiateDownload {
                index,
                sub,
                payload,
            },
            other,
        )?;
        if r != (SdoResponse::InitiateDownload { index, sub }) {
            return Err(unexpected("not a download response for this object"));
        }
        if matches!(payload, InitiatePayload::Expedited(_)) {
            return Ok(());
        }
        let mut toggle = false;
        let chunks: Vec<&[u8]> = if data.is_empty() {
            vec![&[]]
        } else {
            data.chunks(7).collect()
        };
        for (i, chunk) in chunks.iter().enumerate() {
            let last = i + 1 == chunks.len();
            let seg = SdoData::try_new(chunk).map_err(|source| SdoError::Malformed {
                index,
                sub,
                source,
            })?;
            let r = self.exchange(
                bus,
                index,
                sub,
                SdoRequest::DownloadSegment {
                    toggle,
                    data: seg,
                    last,
                },
                other,
            )?;
            if r != (SdoResponse::DownloadSegment { toggle }) {
                self.abort(bus, index, sub, SdoAbortCode::TOGGLE_NOT_ALTERNATED);
                return Err(unexpected("segment not acknowledged with its toggle bit"));
            }
            if last {
                break;
            }
            toggle = !toggle;
        }
        Ok(())
    }

    fn abort<B: CanBus>(&self, bus: &mut B, index: u16, sub: u8, code: SdoAbortCode) {
        let r = SdoRequest::Abort { index, sub, code };
        if let Ok(f) = CanFrame::standard(FunctionCode::SdoRx.cob_id(self.node), &r.encode()) {
            let _ = bus.send(&f);
        }
    }
}

/// Sends an NMT command to `node` (none: all nodes).
///
/// # Errors
/// The transport's error.
pub fn send_nmt<B: CanBus>(
    bus: &mut B,
    command: NmtCommand,
    node: Option<NodeId>,
) -> Result<(), B::Error> {
    bus.send(&command.frame(node))
}

/// The SYNC frame (COB-ID 0x080, no counter).
#[must_use]
pub fn sync_frame() -> CanFrame {
    codec::sync_frame()
}

/// Watches one node's heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HeartbeatConsumer {
    /// The node.
    pub node: NodeId,
    /// How long without a heartbeat means the node is lost.
    pub timeout: Duration,
    last: Timestamp,
    state: Option<NmtState>,
}

impl HeartbeatConsumer {
    /// Starts watching at `now` (the node has `timeout` to send its first
    /// heartbeat).
    #[must_use]
    pub const fn new(node: NodeId, timeout: Duration, now: Timestamp) -> Self {
        Self {
            node,
            timeout,
            last: now,
            state: None,
        }
    }

    /// Records a heartbeat received at `stamp`.
    pub fn observe(&mut self, stamp: Timestamp, state: NmtState) {
        if stamp > self.last {
            self.last = stamp;
        }
        self.state = Some(state);
    }

    /// The state last reported.
    #[must_use]
    pub const fn state(&self) -> Option<NmtState> {
        self.state
    }

    /// When the last heartbeat arrived.
    #[must_use]
    pub const fn last(&self) -> Timestamp {
        self.last
    }

    /// Whether the node is lost at `now` (no heartbeat for longer than the
    /// timeout).
    #[must_use]
    pub fn is_lost(&self, now: Timestamp) -> bool {
        now.saturating_since(self.last) > self.timeout
    }
}

/// Which kind of PDO.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PdoKind {
    /// Received by the node (master → node).
    Rpdo,
    /// Transmitted by the node.
    Tpdo,
}

impl core::fmt::Display for PdoKind {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::Rpdo => "RPDO",
            Self::Tpdo => "TPDO",
        })
    }
}

/// One PDO's configuration.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PdoConfig {
    /// RPDO or TPDO.
    pub kind: PdoKind,
    /// Its number, 1 ..= 4.
    pub number: u8,
    /// Its COB-ID (11-bit).
    pub cob_id: u16,
    /// Its transmission type (1: every SYNC).
    pub transmission: u8,
    /// What it carries.
    pub mapping: PdoMapping,
}

/// Configures a PDO of `sdo.node` through SDO: disables it, clears and
/// writes the mapping, sets the transmission type, and re-enables it on
/// its COB-ID.
///
/// # Errors
/// The first [`SdoError`] (an abort names why the node refused, e.g.
/// 0x0604_0041 "object cannot be mapped to the PDO").
pub fn configure_pdo<B: CanBus>(
    bus: &mut B,
    sdo: &SdoClient,
    pdo: &PdoConfig,
    other: &mut dyn FnMut(&ReceivedFrame),
) -> Result<(), SdoError> {
    use hotcell_can::canopen::pdo::{RPDO_COMM, RPDO_MAP, TPDO_COMM, TPDO_MAP};
    let k = u16::from(pdo.number.clamp(1, 4) - 1);
    let (comm, map) = match pdo.kind {
        PdoKind::Rpdo => (RPDO_COMM + k, RPDO_MAP + k),
        PdoKind::Tpdo => (TPDO_COMM + k, TPDO_MAP + k),
    };
    let cob = u32::from(pdo.cob_id & 0x7FF);
    let entries = pdo.mapping.entries();
    sdo.download(bus, comm, 1, &(cob | COB_ID_INVALID).to_le_bytes(), other)?;
    sdo.download(bus, map, 0, &[0], other)?;
    for (s, e) in entries.iter().enumerate() {
        sdo.download(bus, map, s as u8 + 1, &e.raw().to_le_bytes(), other)?;
    }
    sdo.download(bus, map, 0, &[entries.len() as u8], other)?;
    sdo.download(bus, comm, 2, &[pdo.transmission], other)?;
    sdo.download(bus, comm, 1, &cob.to_le_bytes(), other)
}

/// The default COB-ID of PDO `number` (1 ..= 4) of `node`.
#[must_use]
pub const fn default_pdo_cob_id(kind: PdoKind, number: u8, node: NodeId) -> u16 {
    match kind {
        PdoKind::Rpdo => FunctionCode::Rpdo(number).cob_id(node),
        PdoKind::Tpdo => FunctionCode::Tpdo(number).cob_id(node),
    }
}

/// A PDO that could not be configured.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PdoError {
    /// The node's EDS refuses the mapping; nothing was sent.
    #[error("PDO mapping refused by the EDS: {0}")]
    Mapping(#[from] MappingError),
    /// An SDO write failed.
    #[error(transparent)]
    Sdo(#[from] SdoError),
}

impl Error for PdoError {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::Mapping(e) => e.kind(),
            Self::Sdo(e) => e.kind(),
        }
    }
}

/// Checks `pdo`'s mapping against the node's object dictionary (from its
/// EDS or DCF): every mapped entry exists, is PDO-mappable, has an access
/// fit for the direction and is mapped with its type's length.
///
/// # Errors
/// The first entry that does not fit.
pub fn check_pdo(eds: &ObjectDictionary, pdo: &PdoConfig) -> Result<(), MappingError> {
    let direction = match pdo.kind {
        PdoKind::Rpdo => PdoDirection::Receive,
        PdoKind::Tpdo => PdoDirection::Transmit,
    };
    eds.check_pdo_mapping(direction, &pdo.mapping)
}

/// [`configure_pdo`], after checking the mapping against the node's EDS
/// when one is given ([`check_pdo`]): a mapping the EDS refuses is not
/// sent to the node at all.
///
/// # Errors
/// [`PdoError::Mapping`] before anything is sent, or the first
/// [`SdoError`].
pub fn configure_pdo_checked<B: CanBus>(
    bus: &mut B,
    sdo: &SdoClient,
    pdo: &PdoConfig,
    eds: Option<&ObjectDictionary>,
    other: &mut dyn FnMut(&ReceivedFrame),
) -> Result<(), PdoError> {
    if let Some(eds) = eds {
        check_pdo(eds, pdo)?;
    }
    Ok(configure_pdo(bus, sdo, pdo, other)?)
}

/// What identifies a node: its device type (0x1000) and the vendor-ID and
/// product code of its identity object (0x1018:01, 0x1018:02). Each is
/// `None` where it is unknown: not given by an EDS, or a read the node
/// aborted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NodeIdentity {
    /// Device type, 0x1000.
    pub device_type: Option<u32>,
    /// Vendor-ID, 0x1018:01.
    pub vendor: Option<u32>,
    /// Product code, 0x1018:02.
    pub product: Option<u32>,
}

impl NodeIdentity {
    /// What a node's EDS or DCF says it is: `[DeviceInfo] VendorNumber`
    /// and `ProductNumber`, and the default (or DCF parameter) value of
    /// 0x1000 where the file gives one.
    #[must_use]
    pub fn from_eds(eds: &ObjectDictionary) -> Self {
        let info = eds.device_info();
        let device_type = eds
            .entry(0x1000, 0)
            .and_then(|e| e.value())
            .and_then(|v| match v {
                Value::Unsigned(u) => u32::try_from(*u).ok(),
                Value::Signed(s) => u32::try_from(*s).ok(),
                _ => None,
            });
        Self {
            device_type,
            vendor: info.vendor_number,
            product: info.product_number,
        }
    }
}

impl core::fmt::Display for NodeIdentity {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let show =
            |v: Option<u32>| v.map_or_else(|| "unknown".to_owned(), |v| format!("{v:#010X}"));
        write!(
            f,
            "vendor {} product {} device type {}",
            show(self.vendor),
            show(self.product),
            show(self.device_type)
        )
    }
}

/// A node that is not the device its EDS describes (another vendor,
/// product or device type answered at that node id).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("node {node} is {read}, its EDS says {expected}")]
pub struct IdentityMismatch {
    /// The node id.
    pub node: u8,
    /// What the node reported (unknown: it aborted the read).
    pub read: NodeIdentity,
    /// What its EDS says (unknown: the EDS does not say).
    pub expected: NodeIdentity,
}

impl Error for IdentityMismatch {
    /// [`ErrorKind::InvalidData`]: the node answered by the protocol, but
    /// what it answered is not what the cell was configured for — as for a
    /// node that is no drive at all (`Cia402Error::NotADrive`).
    fn kind(&self) -> ErrorKind {
        ErrorKind::InvalidData
    }
}

/// Checks what `node` reported (`read`) against its EDS: every field the
/// EDS gives ([`NodeIdentity::from_eds`]) must have been read, equal.
///
/// # Errors
/// [`IdentityMismatch`] naming the node, what it read and what the EDS
/// says.
pub fn check_identity(
    eds: &ObjectDictionary,
    node: NodeId,
    read: &NodeIdentity,
) -> Result<(), IdentityMismatch> {
    let expected = NodeIdentity::from_eds(eds);
    let fits = |want: Option<u32>, got: Option<u32>| want.is_none_or(|w| got == Some(w));
    if fits(expected.vendor, read.vendor)
        && fits(expected.product, read.product)
        && fits(expected.device_type, read.device_type)
    {
        Ok(())
    } else {
        Err(IdentityMismatch {
            node: node.get(),
            read: *read,
            expected,
        })
    }
}

#[cfg(test)]
mod identity_tests {
    #![allow(clippy::unwrap_used)]

    use super::*;
    use hotcell_can::eds::CIA402_DRIVE_EDS;

    fn eds() -> ObjectDictionary {
        ObjectDictionary::parse(CIA402_DRIVE_EDS, None).unwrap()
    }

    fn node() -> NodeId {
        NodeId::try_new(5).unwrap()
    }

    #[test]
    fn the_eds_identity_is_its_device_info_and_device_type() {
        let id = NodeIdentity::from_eds(&eds());
        assert_eq!(id.vendor, Some(0x0DEA));
        assert_eq!(id.product, Some(0x0402));
        assert_eq!(id.device_type, Some(0x0002_0192));
    }

    #[test]
    fn a_matching_node_passes_and_any_difference_is_named() {
        let eds = eds();
        let good = NodeIdentity::from_eds(&eds);
        assert_eq!(check_identity(&eds, node(), &good), Ok(()));
        for bad in [
            NodeIdentity {
                product: Some(0x0403),
                ..good
            },
            NodeIdentity {
                vendor: None,
                ..good
            },
            NodeIdentity {
                device_type: Some(0x0002_0191),
                ..good
            },
        ] {
            let e = check_identity(&eds, node(), &bad).unwrap_err();
            assert_eq!(e.kind(), ErrorKind::InvalidData);
            assert_eq!(e.read, bad);
            let t = e.to_string();
            assert!(t.starts_with("node 5 is vendor"), "{t}");
            assert!(
                t.contains("its EDS says vendor 0x00000DEA product 0x00000402"),
                "{t}"
            );
        }
    }

    #[test]
    fn what_the_eds_does_not_give_is_not_checked() {
        let text = CIA402_DRIVE_EDS
            .replace("VendorNumber=0x00000DEA\n", "")
            .replace("DefaultValue=0x00020192\n", "");
        let eds = ObjectDictionary::parse(&text, None).unwrap();
        let id = NodeIdentity::from_eds(&eds);
        assert_eq!((id.vendor, id.device_type), (None, None));
        let read = NodeIdentity {
            device_type: Some(0x0001_0192),
            vendor: Some(0x1234),
            product: Some(0x0402),
        };
        assert_eq!(check_identity(&eds, node(), &read), Ok(()));
    }
}
