//! Typed SDO values for `hotcell can sdo`: the type from an EDS entry or
//! `--type`, the value parsed from the command line and the bytes read
//! printed as that type.

use core::fmt::Write as _;

use hotcell_can::eds::DataType;

/// How the bytes of an object are read and written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Ty {
    /// BOOLEAN (one byte, 0 or 1).
    Bool,
    /// An integer of `bytes` bytes.
    Int {
        /// INTEGERn (true) or UNSIGNEDn.
        signed: bool,
        /// 1 ..= 8.
        bytes: usize,
    },
    /// REAL32.
    Real32,
    /// REAL64.
    Real64,
    /// VISIBLE_STRING.
    Text,
    /// DOMAIN, OCTET_STRING or no type known: hex bytes.
    Bytes,
}

/// The `--type` names, for the help text and error messages.
pub(crate) const TYPE_NAMES: &str =
    "bool, u8, u16, u24, u32, u64, i8, i16, i24, i32, i64, real32, real64, visible_string, domain";

impl Ty {
    /// The type named on the command line (`--type`).
    pub(crate) fn from_name(name: &str) -> Option<Self> {
        let int = |signed, bytes| Some(Self::Int { signed, bytes });
        match name.to_ascii_lowercase().as_str() {
            "bool" | "boolean" => Some(Self::Bool),
            "u8" | "unsigned8" => int(false, 1),
            "u16" | "unsigned16" => int(false, 2),
            "u24" | "unsigned24" => int(false, 3),
            "u32" | "unsigned32" => int(false, 4),
            "u64" | "unsigned64" => int(false, 8),
            "i8" | "integer8" => int(true, 1),
            "i16" | "integer16" => int(true, 2),
            "i24" | "integer24" => int(true, 3),
            "i32" | "integer32" => int(true, 4),
            "i64" | "integer64" => int(true, 8),
            "real32" | "f32" => Some(Self::Real32),
            "real64" | "f64" => Some(Self::Real64),
            "visible_string" | "string" => Some(Self::Text),
            "domain" | "octet_string" | "bytes" => Some(Self::Bytes),
            _ => None,
        }
    }

    /// The type of an EDS entry.
    pub(crate) fn from_data_type(t: DataType) -> Self {
        match t {
            DataType::Boolean => Self::Bool,
            DataType::Real32 => Self::Real32,
            DataType::Real64 => Self::Real64,
            DataType::VisibleString => Self::Text,
            _ => match t.integer() {
                Some((signed, bits)) => Self::Int {
                    signed,
                    bytes: bits as usize / 8,
                },
                None => Self::Bytes,
            },
        }
    }

    /// The fixed size, bytes (none: any length).
    pub(crate) const fn size(self) -> Option<usize> {
        match self {
            Self::Bool => Some(1),
            Self::Int { bytes, .. } => Some(bytes),
            Self::Real32 => Some(4),
            Self::Real64 => Some(8),
            Self::Text | Self::Bytes => None,
        }
    }
}

/// Bytes as lowercase hex pairs separated by spaces (`-` for none).
pub(crate) fn hex(data: &[u8]) -> String {
    if data.is_empty() {
        return "-".into();
    }
    let mut s = String::with_capacity(data.len() * 3);
    for (i, b) in data.iter().enumerate() {
        if i > 0 {
            s.push(' ');
        }
        let _ = write!(s, "{b:02x}");
    }
    s
}

/// An integer of `data.len()` (≤ 8) little-endian bytes.
pub(crate) fn le_int(data: &[u8], signed: bool) -> i128 {
    let mut b = [0u8; 8];
    let n = data.len().min(8);
    b[..n].copy_from_slice(&data[..n]);
    let u = u64::from_le_bytes(b);
    if signed && (1..8).contains(&n) {
        let shift = 64 - 8 * n as u32;
        i128::from(((u << shift) as i64) >> shift)
    } else if signed {
        i128::from(u as i64)
    } else {
        i128::from(u)
    }
}

/// Formats an integer as `ty` prints it: unsigned as decimal with the hex
/// in parentheses, signed as decimal.
pub(crate) fn format_int(v: i128, signed: bool, bytes: usize) -> String {
    if signed {
        v.to_string()
    } else {
        format!("{v} (0x{v:0w$X})", w = bytes * 2)
    }
}

/// The bytes read, printed as `ty`; bytes of the wrong length for a
/// fixed-size type print as hex with the reason.
pub(crate) fn format(ty: Ty, data: &[u8]) -> String {
    if let Some(n) = ty.size()
        && n != data.len()
    {
        return format!(
            "{} ({} bytes, not the {n} of the type)",
            hex(data),
            data.len()
        );
    }
    match ty {
        Ty::Bool => (data.first().copied().unwrap_or(0) != 0).to_string(),
        Ty::Int { signed, bytes } => format_int(le_int(data, signed), signed, bytes),
        Ty::Real32 => {
            let mut b = [0u8; 4];
            b.copy_from_slice(&data[..4]);
            f32::from_le_bytes(b).to_string()
        }
        Ty::Real64 => {
            let mut b = [0u8; 8];
            b.copy_from_slice(&data[..8]);
            f64::from_le_bytes(b).to_string()
        }
        Ty::Text => String::from_utf8_lossy(data).into_owned(),
        Ty::Bytes => hex(data),
    }
}

/// Parses a decimal or `0x` hexadecimal integer, with an optional sign.
pub(crate) fn parse_integer(s: &str) -> Option<i128> {
    let s = s.trim().replace('_', "");
    let (neg, body) = match s.strip_prefix('-') {
        Some(b) => (true, b.to_owned()),
        None => (false, s.strip_prefix('+').unwrap_or(&s).to_owned()),
    };
    let v = match body.strip_prefix("0x").or_else(|| body.strip_prefix("0X")) {
        Some(h) => i128::from_str_radix(h, 16).ok()?,
        None => body.parse::<i128>().ok()?,
    };
    Some(if neg { -v } else { v })
}

/// Parses hex bytes: `01 02 ff`, `0102ff`, `0x0102ff`.
pub(crate) fn parse_hex_bytes(s: &str) -> Option<Vec<u8>> {
    let t: String = s.chars().filter(|c| !c.is_whitespace()).collect();
    let t = t
        .strip_prefix("0x")
        .or_else(|| t.strip_prefix("0X"))
        .unwrap_or(&t);
    if !t.len().is_multiple_of(2) || !t.is_ascii() {
        return None;
    }
    (0..t.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&t[i..i + 2], 16).ok())
        .collect()
}

/// The bytes to write for `text` as `ty`.
///
/// # Errors
/// Why the value does not fit the type.
pub(crate) fn encode(ty: Ty, text: &str) -> Result<Vec<u8>, String> {
    match ty {
        Ty::Bool => match text.trim().to_ascii_lowercase().as_str() {
            "1" | "true" | "on" => Ok(vec![1]),
            "0" | "false" | "off" => Ok(vec![0]),
            _ => Err(format!("`{text}` is not a boolean (true, false, 1, 0)")),
        },
        Ty::Int { signed, bytes } => {
            let v = parse_integer(text).ok_or_else(|| format!("`{text}` is not an integer"))?;
            let bits = 8 * bytes as u32;
            let (lo, hi) = if signed {
                (-(1i128 << (bits - 1)), (1i128 << (bits - 1)) - 1)
            } else {
                (0, (1i128 << bits) - 1)
            };
            if v < lo || v > hi {
                let kind = if signed { "i" } else { "u" };
                return Err(format!("{v} does not fit {kind}{bits} ({lo} ..= {hi})"));
            }
            Ok((v as i64).to_le_bytes()[..bytes].to_vec())
        }
        Ty::Real32 => text
            .trim()
            .parse::<f32>()
            .map(|v| v.to_le_bytes().to_vec())
            .map_err(|_| format!("`{text}` is not a number")),
        Ty::Real64 => text
            .trim()
            .parse::<f64>()
            .map(|v| v.to_le_bytes().to_vec())
            .map_err(|_| format!("`{text}` is not a number")),
        Ty::Text => Ok(text.as_bytes().to_vec()),
        Ty::Bytes => parse_hex_bytes(text)
            .ok_or_else(|| format!("`{text}` is not hex bytes (e.g. `01 02 ff` or `0102ff`)")),
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn integers_round_trip_and_refuse_what_does_not_fit() {
        let i16t = Ty::from_name("i16").unwrap();
        assert_eq!(encode(i16t, "-2").unwrap(), [0xFE, 0xFF]);
        assert_eq!(format(i16t, &[0xFE, 0xFF]), "-2");
        assert!(encode(i16t, "40000").is_err());
        let u32t = Ty::from_data_type(DataType::Unsigned32);
        assert_eq!(
            encode(u32t, "0x00020192").unwrap(),
            [0x92, 0x01, 0x02, 0x00]
        );
        assert_eq!(
            format(u32t, &[0x92, 0x01, 0x02, 0x00]),
            "131474 (0x00020192)"
        );
        assert!(encode(u32t, "-1").is_err());
        assert!(encode(u32t, "12abc").is_err());
        // A length the type does not have is shown, not misread.
        assert!(format(u32t, &[1, 2]).contains("2 bytes"));
    }

    #[test]
    fn strings_reals_bytes_and_booleans() {
        assert_eq!(format(Ty::Text, b"drive"), "drive");
        assert_eq!(encode(Ty::Real32, "1.5").unwrap(), 1.5f32.to_le_bytes());
        assert_eq!(format(Ty::Real32, &1.5f32.to_le_bytes()), "1.5");
        assert_eq!(encode(Ty::Bytes, "01 02 ff").unwrap(), [1, 2, 0xFF]);
        assert_eq!(encode(Ty::Bytes, "0x0102").unwrap(), [1, 2]);
        assert!(encode(Ty::Bytes, "123").is_err());
        assert_eq!(hex(&[0xAB, 0x01]), "ab 01");
        assert_eq!(encode(Ty::Bool, "true").unwrap(), [1]);
        assert_eq!(format(Ty::Bool, &[0]), "false");
        assert_eq!(Ty::from_data_type(DataType::Domain), Ty::Bytes);
        assert_eq!(Ty::from_name("nope"), None);
    }
}
