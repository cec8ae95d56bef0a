//! `hotcell can dump`: received frames decoded as CANopen, one line each.

use std::collections::BTreeMap;

use hotcell_can::CanFrame;
use hotcell_can::canopen::pdo::{PdoMapEntry, sign_extend};
use hotcell_can::canopen::{
    FunctionCode, InitiatePayload, Message, NmtCommand, SdoAbortCode, SdoRequest, SdoResponse,
    classify,
};
use hotcell_can::eds::DataType;

use super::value::{Ty, format, hex};

/// One mapped object of a PDO, with what is known of it.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Mapped {
    /// The mapping entry.
    pub(crate) entry: PdoMapEntry,
    /// Its name, from an EDS.
    pub(crate) name: Option<String>,
    /// Its data type, from an EDS.
    pub(crate) data_type: Option<DataType>,
}

/// The PDO mappings known by COB-ID.
pub(crate) type Mappings = BTreeMap<u16, Vec<Mapped>>;

/// The name of a CiA 301 / CiA 402 EMCY error code (the class when the
/// code has no name of its own).
pub(crate) fn emcy_name(code: u16) -> String {
    let name = match code {
        0x0000 => "error reset or no error",
        0x1000 => "generic error",
        0x2000 => "current",
        0x2100 => "current, device input side",
        0x2200 => "current inside the device",
        0x2300 => "current, device output side",
        0x2310 => "continuous over-current",
        0x2320 => "short circuit / earth leakage",
        0x3000 => "voltage",
        0x3100 => "mains voltage",
        0x3200 => "voltage inside the device",
        0x3210 => "DC link over-voltage",
        0x3220 => "DC link under-voltage",
        0x3300 => "output voltage",
        0x4000 => "temperature",
        0x4100 => "ambient temperature",
        0x4200 => "device temperature",
        0x4210 => "excess temperature device",
        0x4310 => "excess temperature drive",
        0x5000 => "device hardware",
        0x5530 => "flash memory error",
        0x6000 => "device software",
        0x6100 => "internal software",
        0x6200 => "user software",
        0x6300 => "data set",
        0x7000 => "additional modules",
        0x7121 => "motor blocked",
        0x7300 => "sensor",
        0x7305 => "incremental sensor 1 fault",
        0x8000 => "monitoring",
        0x8100 => "communication",
        0x8110 => "CAN overrun (objects lost)",
        0x8120 => "CAN in error passive mode",
        0x8130 => "life guard error or heartbeat error",
        0x8140 => "recovered from bus off",
        0x8150 => "CAN-ID collision",
        0x8200 => "protocol error",
        0x8210 => "PDO not processed due to length error",
        0x8220 => "PDO length exceeded",
        0x8240 => "unexpected SYNC data length",
        0x8250 => "RPDO timeout",
        0x8400 => "velocity speed controller",
        0x8500 => "position controller",
        0x8600 => "positioning controller",
        0x8611 => "following error",
        0x8612 => "reference limit",
        0x9000 => "external error",
        0xF000 => "additional functions",
        0xFF00 => "device specific",
        _ => {
            let class = hotcell_can::canopen::Emcy {
                code,
                register: 0,
                manufacturer: [0; 5],
            }
            .class();
            return format!("{class} (no name for the code)");
        }
    };
    name.to_owned()
}

fn abort_text(code: SdoAbortCode) -> String {
    format!(
        "abort {:#010x}: {}",
        code.0,
        code.name().unwrap_or("unknown abort code")
    )
}

fn nmt_name(c: NmtCommand) -> &'static str {
    match c {
        NmtCommand::Start => "start",
        NmtCommand::Stop => "stop",
        NmtCommand::EnterPreOperational => "preop",
        NmtCommand::ResetNode => "reset",
        NmtCommand::ResetCommunication => "reset-comm",
    }
}

fn payload(p: &InitiatePayload) -> String {
    match p {
        InitiatePayload::Expedited(d) => format!("= {}", hex(d.as_slice())),
        InitiatePayload::Segmented(Some(n)) => format!("segmented, {n} bytes"),
        InitiatePayload::Segmented(None) => "segmented".into(),
    }
}

fn request(r: &SdoRequest) -> String {
    match r {
        SdoRequest::InitiateDownload {
            index,
            sub,
            payload: p,
        } => format!("download {index:04X}:{sub:02X} {}", payload(p)),
        SdoRequest::DownloadSegment { toggle, data, last } => format!(
            "download segment t={} {}{}",
            u8::from(*toggle),
            hex(data.as_slice()),
            if *last { " (last)" } else { "" }
        ),
        SdoRequest::InitiateUpload { index, sub } => format!("upload {index:04X}:{sub:02X}"),
        SdoRequest::UploadSegment { toggle } => {
            format!("upload segment t={}", u8::from(*toggle))
        }
        SdoRequest::Abort { index, sub, code } => {
            format!("{index:04X}:{sub:02X} {}", abort_text(*code))
        }
    }
}

fn response(r: &SdoResponse) -> String {
    match r {
        SdoResponse::InitiateDownload { index, sub } => {
            format!("download {index:04X}:{sub:02X} ok")
        }
        SdoResponse::DownloadSegment { toggle } => {
            format!("download segment t={} ok", u8::from(*toggle))
        }
        SdoResponse::InitiateUpload {
            index,
            sub,
            payload: p,
        } => format!("upload {index:04X}:{sub:02X} {}", payload(p)),
        SdoResponse::UploadSegment { toggle, data, last } => format!(
            "upload segment t={} {}{}",
            u8::from(*toggle),
            hex(data.as_slice()),
            if *last { " (last)" } else { "" }
        ),
        SdoResponse::Abort { index, sub, code } => {
            format!("{index:04X}:{sub:02X} {}", abort_text(*code))
        }
    }
}

/// The values of a PDO's payload through its mapping.
fn pdo_values(mapping: &[Mapped], data: &[u8]) -> String {
    let entries: Vec<PdoMapEntry> = mapping.iter().map(|m| m.entry).collect();
    let values =
        hotcell_can::canopen::pdo::PdoMapping::from_entries(entries).and_then(|m| m.unpack(data));
    let Ok(values) = values else {
        return format!("{} (does not fit the mapping)", hex(data));
    };
    let mut out = Vec::with_capacity(values.len());
    for (m, v) in mapping.iter().zip(values) {
        let label = m
            .name
            .clone()
            .unwrap_or_else(|| format!("{:04X}:{:02X}", m.entry.index, m.entry.sub));
        let bits = m.entry.bits;
        let text = match m.data_type.map(Ty::from_data_type) {
            Some(Ty::Int { signed: true, .. }) => sign_extend(v, bits).to_string(),
            Some(ty @ (Ty::Real32 | Ty::Real64 | Ty::Bool)) if bits % 8 == 0 => {
                format(ty, &v.to_le_bytes()[..usize::from(bits / 8).min(8)])
            }
            _ => format!("{v} (0x{v:X})"),
        };
        out.push(format!("{label}={text}"));
    }
    out.join(" ")
}

/// One frame, decoded: `ID [DLC] BYTES  DECODED`.
pub(crate) fn describe(frame: &CanFrame, mappings: &Mappings) -> String {
    let raw = match frame {
        CanFrame::Error(e) => return format!("error frame: {}", e.error()),
        CanFrame::Remote(r) => {
            return format!("{:>8} [{}] remote", id_text(frame), r.dlc());
        }
        CanFrame::Data(d) => format!(
            "{:>8} [{}] {:<23}",
            id_text(frame),
            d.data().len(),
            hex(d.data())
        ),
    };
    let decoded = match classify(frame) {
        Ok(m) => message(&m, frame, mappings),
        Err(e) => format!("(not CANopen: {e})"),
    };
    format!("{raw}  {decoded}")
}

fn id_text(frame: &CanFrame) -> String {
    match frame.id() {
        Some(id) if id.is_extended() => format!("{:08X}", id.as_raw()),
        Some(id) => format!("{:03X}", id.as_raw()),
        None => "-".into(),
    }
}

fn message(m: &Message, frame: &CanFrame, mappings: &Mappings) -> String {
    match m {
        Message::Nmt { command, target } => match target {
            Some(n) => format!("NMT {} node {n}", nmt_name(*command)),
            None => format!("NMT {} all", nmt_name(*command)),
        },
        Message::Sync(None) => "SYNC".into(),
        Message::Sync(Some(c)) => format!("SYNC counter {c}"),
        Message::Time => "TIME".into(),
        Message::Emcy { node, emcy } => format!(
            "EMCY node {node}: {:#06x} {}, error register {:#04x}, manufacturer {}",
            emcy.code,
            emcy_name(emcy.code),
            emcy.register,
            hex(&emcy.manufacturer)
        ),
        Message::SdoRequest { node, request: r } => {
            format!("SDO request node {node}: {}", request(r))
        }
        Message::SdoResponse { node, response: r } => {
            format!("SDO response node {node}: {}", response(r))
        }
        Message::Heartbeat { node, state } => match state {
            hotcell_can::canopen::NmtState::BootUp => format!("boot-up node {node}"),
            s => format!("heartbeat node {node}: {s}"),
        },
        Message::Pdo {
            function,
            node,
            data,
        } => {
            let label = match function {
                FunctionCode::Tpdo(n) => format!("TPDO{n}"),
                FunctionCode::Rpdo(n) => format!("RPDO{n}"),
                _ => "PDO".into(),
            };
            let cob = frame.id().map_or(0, |i| i.as_raw() as u16);
            match mappings.get(&cob) {
                Some(map) => format!("{label} node {node}: {}", pdo_values(map, data.as_slice())),
                None => format!("{label} node {node}"),
            }
        }
        _ => "(CANopen message)".into(),
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;
    use hotcell_can::canopen::{Emcy, NodeId};

    fn f(cob: u16, data: &[u8]) -> CanFrame {
        CanFrame::standard(cob, data).unwrap()
    }

    #[test]
    fn every_kind_of_frame_is_decoded() {
        let none = Mappings::new();
        let d = |fr: &CanFrame| describe(fr, &none);
        assert!(d(&f(0x000, &[0x02, 5])).ends_with("NMT stop node 5"));
        assert!(d(&f(0x000, &[0x81, 0])).ends_with("NMT reset all"));
        assert!(d(&f(0x080, &[])).ends_with("SYNC"));
        assert!(d(&f(0x705, &[0x05])).ends_with("heartbeat node 5: operational"));
        assert!(d(&f(0x705, &[0x00])).ends_with("boot-up node 5"));
        let emcy = Emcy {
            code: 0x8611,
            register: 1,
            manufacturer: [0; 5],
        };
        let t = d(&f(0x085, &emcy.encode()));
        assert!(t.contains("EMCY node 5: 0x8611 following error"), "{t}");
        assert!(emcy_name(0x8F01).contains("monitoring"));
        let t = d(&f(0x605, &[0x40, 0x18, 0x10, 0x01, 0, 0, 0, 0]));
        assert!(t.ends_with("SDO request node 5: upload 1018:01"), "{t}");
        let t = d(&f(0x585, &[0x80, 0x34, 0x12, 0x00, 0x00, 0x00, 0x02, 0x06]));
        assert!(
            t.ends_with(
                "SDO response node 5: 1234:00 abort 0x06020000: object does not exist in the object dictionary"
            ),
            "{t}"
        );
        let t = d(&f(0x185, &[0x37, 0x02]));
        assert!(t.ends_with("TPDO1 node 5"), "{t}");
        let t = d(&CanFrame::try_new(hotcell_can::CanId::extended(0x1234).unwrap(), &[1]).unwrap());
        assert!(t.contains("not CANopen"), "{t}");
        let _ = NodeId::MIN;
    }

    #[test]
    fn pdos_show_their_mapped_values() {
        let mut maps = Mappings::new();
        maps.insert(
            0x185,
            vec![
                Mapped {
                    entry: PdoMapEntry {
                        index: 0x6041,
                        sub: 0,
                        bits: 16,
                    },
                    name: Some("Statusword".into()),
                    data_type: Some(DataType::Unsigned16),
                },
                Mapped {
                    entry: PdoMapEntry {
                        index: 0x6064,
                        sub: 0,
                        bits: 32,
                    },
                    name: None,
                    data_type: Some(DataType::Integer32),
                },
            ],
        );
        let mut data = vec![0x37, 0x02];
        data.extend_from_slice(&(-5i32).to_le_bytes());
        let t = describe(&f(0x185, &data), &maps);
        assert!(
            t.ends_with("TPDO1 node 5: Statusword=567 (0x237) 6064:00=-5"),
            "{t}"
        );
        let t = describe(&f(0x185, &[1]), &maps);
        assert!(t.contains("does not fit the mapping"), "{t}");
    }
}
