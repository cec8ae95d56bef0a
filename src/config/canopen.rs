//! `kind = "canopen"` backends: CiA 402 drives (arm joints, the cobot's
//! steering motors and power cylinder) and CiA 401 I/O nodes (projector
//! laser drivers) on a CAN bus reached through a SocketCAN interface or
//! an slcan (Lawicel) serial adapter.
//!
//! ```toml
//! backend = { kind = "canopen", interface = "can0", node_ids = [1, 2, 3, 4, 5, 6], sync_period = 0.001, heartbeat = 0.1, counts_per_unit = 166886.0 }
//! backend = { kind = "canopen", port = "/dev/ttyACM0", bitrate = 500000, node_id = 20 }
//! ```
//!
//! Common keys: exactly one of `interface` (SocketCAN, at most 15
//! characters) or `port` (slcan serial device); `bitrate` (bit/s, a CiA
//! 301 rate, default 1 000 000; the adapter's for slcan, the interface's
//! configured rate for SocketCAN, used by the bus-load figures);
//! `heartbeat` (consumer timeout, s, default 0.1; the node produces one
//! every half of it); `eds` (the node's EDS or DCF, optional, a path
//! relative to the config file that must exist — checked when the config
//! was read from a file, see [`crate::config::load`]; text parsed from
//! memory under a name that is no file is not checked). When the cell
//! opens (`hotcell::cell::real`), the file is parsed (an error names the
//! file, line and section) and each node of the backend is checked against
//! it before it is configured: its identity (0x1000, 0x1018:01/02 against
//! `[DeviceInfo] VendorNumber` / `ProductNumber` and the default of 0x1000)
//! and every PDO mapping the driver writes (objects present, PDO-mappable,
//! of the mapped length); a node that does not fit does not open, named
//! with what it reported and what its EDS says. Without `eds` nothing is
//! checked. Drives add
//! `sync_period` (s, default 0.001). Node ids are 1 ..= 127 and unique
//! per bus (the same `interface` or `port`) across the whole cell.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::{ArmBackend, CellConfig, CobotBackend, ProjectorBackend, ValueError};

/// The CiA 301 bitrates, bit/s.
pub const CANOPEN_BITRATES: [u32; 8] = [
    10_000, 20_000, 50_000, 125_000, 250_000, 500_000, 800_000, 1_000_000,
];

const fn default_bitrate() -> u32 {
    1_000_000
}

const fn default_sync_period() -> f64 {
    0.001
}

const fn default_heartbeat() -> f64 {
    0.1
}

const fn default_group() -> u8 {
    1
}

const fn default_full_scale() -> i64 {
    32767
}

/// The CAN interface a canopen backend's nodes are on.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub enum CanTransport {
    /// A SocketCAN network interface (`can0`, `vcan0`).
    SocketCan(String),
    /// An slcan adapter on a serial device, at a bitrate.
    Slcan(String),
}

impl core::fmt::Display for CanTransport {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::SocketCan(i) => write!(f, "SocketCAN interface `{i}`"),
            Self::Slcan(p) => write!(f, "slcan port `{p}`"),
        }
    }
}

/// `kind = "canopen"` for an arm: one CiA 402 drive per joint.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanopenArmBackend {
    /// SocketCAN interface.
    #[serde(default)]
    pub interface: Option<String>,
    /// slcan serial device.
    #[serde(default)]
    pub port: Option<String>,
    /// Bitrate, bit/s.
    #[serde(default = "default_bitrate")]
    pub bitrate: u32,
    /// The drives' node ids, in joint order.
    pub node_ids: Vec<i64>,
    /// The drives' EDS/DCF (every drive of the backend is checked
    /// against it at open).
    #[serde(default)]
    pub eds: Option<String>,
    /// SYNC period, s.
    #[serde(default = "default_sync_period")]
    pub sync_period: f64,
    /// Heartbeat consumer timeout, s.
    #[serde(default = "default_heartbeat")]
    pub heartbeat: f64,
    /// Position counts (0x6064/0x607A) per rad (per m for a prismatic
    /// joint), motor encoder × gear ratio.
    pub counts_per_unit: f64,
    /// Velocity counts/s per rad/s (default: `counts_per_unit`).
    #[serde(default)]
    pub velocity_counts_per_unit: Option<f64>,
    /// The drives' rated torque (1000 ‰ of 0x6071/0x6077), N·m (default:
    /// each joint's `max_effort`).
    #[serde(default)]
    pub rated_torque: Option<f64>,
}

/// `kind = "canopen"` for the cobot: six steering drives (position) and
/// the cylinder drive (velocity).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanopenCobotBackend {
    /// SocketCAN interface.
    #[serde(default)]
    pub interface: Option<String>,
    /// slcan serial device.
    #[serde(default)]
    pub port: Option<String>,
    /// Bitrate, bit/s.
    #[serde(default = "default_bitrate")]
    pub bitrate: u32,
    /// The steering drives' node ids, leg order.
    pub wheel_node_ids: Vec<i64>,
    /// The cylinder drive's node id.
    pub cylinder_node_id: i64,
    /// The drives' EDS/DCF (every drive of the backend is checked
    /// against it at open).
    #[serde(default)]
    pub eds: Option<String>,
    /// SYNC period, s.
    #[serde(default = "default_sync_period")]
    pub sync_period: f64,
    /// Heartbeat consumer timeout, s.
    #[serde(default = "default_heartbeat")]
    pub heartbeat: f64,
    /// Steering position counts per rad.
    pub steering_counts_per_rad: f64,
    /// Cylinder position counts per rad (velocity: counts/s per rad/s).
    pub cylinder_counts_per_rad: f64,
    /// The power cylinder's radius, m (the wheels' transmission ratio).
    pub cylinder_radius: f64,
}

/// `kind = "canopen"` for a projector: its laser driver on a CiA 401 I/O
/// node.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanopenProjectorBackend {
    /// SocketCAN interface.
    #[serde(default)]
    pub interface: Option<String>,
    /// slcan serial device.
    #[serde(default)]
    pub port: Option<String>,
    /// Bitrate, bit/s.
    #[serde(default = "default_bitrate")]
    pub bitrate: u32,
    /// The I/O node's id.
    pub node_id: i64,
    /// The node's EDS/DCF (the node is checked against it at open).
    #[serde(default)]
    pub eds: Option<String>,
    /// Heartbeat consumer timeout, s.
    #[serde(default = "default_heartbeat")]
    pub heartbeat: f64,
    /// Digital output group (0x6200 sub-index) of the laser enable line.
    #[serde(default = "default_group")]
    pub enable_group: u8,
    /// The enable line's bit, 0 ..= 7.
    #[serde(default)]
    pub enable_bit: u8,
    /// Analogue output (0x6411 sub-index) of the intensity.
    #[serde(default = "default_group")]
    pub intensity_channel: u8,
    /// The analogue value of full intensity, 1 ..= 32767.
    #[serde(default = "default_full_scale")]
    pub full_scale: i64,
}

/// What every canopen backend has.
struct Link<'a> {
    interface: Option<&'a str>,
    port: Option<&'a str>,
    bitrate: u32,
    eds: Option<&'a str>,
    heartbeat: f64,
    sync_period: Option<f64>,
}

impl CanopenArmBackend {
    fn link(&self) -> Link<'_> {
        Link {
            interface: self.interface.as_deref(),
            port: self.port.as_deref(),
            bitrate: self.bitrate,
            eds: self.eds.as_deref(),
            heartbeat: self.heartbeat,
            sync_period: Some(self.sync_period),
        }
    }
}

impl CanopenCobotBackend {
    fn link(&self) -> Link<'_> {
        Link {
            interface: self.interface.as_deref(),
            port: self.port.as_deref(),
            bitrate: self.bitrate,
            eds: self.eds.as_deref(),
            heartbeat: self.heartbeat,
            sync_period: Some(self.sync_period),
        }
    }
}

impl CanopenProjectorBackend {
    fn link(&self) -> Link<'_> {
        Link {
            interface: self.interface.as_deref(),
            port: self.port.as_deref(),
            bitrate: self.bitrate,
            eds: self.eds.as_deref(),
            heartbeat: self.heartbeat,
            sync_period: None,
        }
    }
}

impl Link<'_> {
    fn check(
        &self,
        span: &core::ops::Range<usize>,
        owner: &str,
        base: Option<&Path>,
    ) -> Result<CanTransport, ValueError> {
        let bad = |m: String| ValueError::invalid(span.clone(), format!("{owner}: {m}"));
        let transport = match (self.interface, self.port) {
            (Some(i), None) => {
                let i = i.trim();
                if i.is_empty() || i.len() > 15 || i.contains(['/', ' ']) {
                    return Err(bad(format!(
                        "`interface` = \"{i}\" must be a network interface name (1–15 characters, no `/` or space)"
                    )));
                }
                CanTransport::SocketCan(i.to_owned())
            }
            (None, Some(p)) => {
                if p.trim().is_empty() {
                    return Err(bad("`port` must name a serial device".into()));
                }
                CanTransport::Slcan(p.trim().to_owned())
            }
            (Some(_), Some(_)) => {
                return Err(bad(
                    "give either `interface` (SocketCAN) or `port` (slcan), not both".into(),
                ));
            }
            (None, None) => {
                return Err(bad(
                    "the bus is missing: give `interface` (SocketCAN) or `port` (slcan)".into(),
                ));
            }
        };
        if !CANOPEN_BITRATES.contains(&self.bitrate) {
            return Err(bad(format!(
                "`bitrate` = {} must be a CiA 301 bitrate ({})",
                self.bitrate,
                CANOPEN_BITRATES.map(|r| r.to_string()).join(", ")
            )));
        }
        if !(self.heartbeat.is_finite() && self.heartbeat > 0.0 && self.heartbeat <= 60.0) {
            return Err(bad(format!(
                "`heartbeat` = {} s must be in (0, 60]",
                self.heartbeat
            )));
        }
        if self.heartbeat < 0.002 {
            return Err(bad(format!(
                "`heartbeat` = {} s is below the 1 ms resolution of a heartbeat period",
                self.heartbeat
            )));
        }
        if let Some(p) = self.sync_period
            && !(p.is_finite() && (1e-4..=1.0).contains(&p))
        {
            return Err(bad(format!("`sync_period` = {p} s must be in [0.0001, 1]")));
        }
        if let (Some(eds), Some(base)) = (self.eds, base) {
            let path = resolve(base, eds);
            if !path.is_file() {
                return Err(bad(format!(
                    "`eds` = \"{eds}\": no such file ({})",
                    path.display()
                )));
            }
        }
        Ok(transport)
    }
}

/// `eds` relative to the config file's directory.
fn resolve(base: &Path, p: &str) -> PathBuf {
    let p = Path::new(p);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    }
}

fn node_id(
    span: &core::ops::Range<usize>,
    owner: &str,
    what: &str,
    v: i64,
) -> Result<u8, ValueError> {
    match u8::try_from(v) {
        Ok(n @ 1..=127) => Ok(n),
        _ => Err(ValueError::invalid(
            span.clone(),
            format!("{owner}: `{what}` {v} must be a CANopen node id, 1 ..= 127"),
        )),
    }
}

fn positive(
    span: &core::ops::Range<usize>,
    owner: &str,
    what: &str,
    v: f64,
) -> Result<(), ValueError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ValueError::invalid(
            span.clone(),
            format!("{owner}: `{what}` = {v} must be finite and > 0"),
        ))
    }
}

/// A node of the cell's CAN buses, for the uniqueness check.
struct Claim {
    device: String,
}

impl CellConfig {
    /// The directory relative paths of the config resolve against, when
    /// the config names a file.
    fn base_dir(&self) -> Option<PathBuf> {
        let file = Path::new(self.file());
        file.is_file().then(|| {
            file.parent()
                .map_or_else(|| PathBuf::from("."), Path::to_path_buf)
        })
    }

    /// Where a canopen backend's `eds` is: relative to the config file's
    /// directory (as [`crate::config::load`] checked it), or the path as
    /// given when the config names no file.
    #[must_use]
    pub fn eds_path(&self, eds: &str) -> PathBuf {
        self.base_dir()
            .map_or_else(|| PathBuf::from(eds), |base| resolve(&base, eds))
    }

    /// Checks every `canopen` backend and that no two nodes of one bus
    /// share an id.
    pub(super) fn check_canopen(&self) -> Result<(), ValueError> {
        let base = self.base_dir();
        let mut claims: BTreeMap<(CanTransport, u8), Claim> = BTreeMap::new();
        let mut claim = |transport: &CanTransport,
                         id: u8,
                         device: &str,
                         span: &core::ops::Range<usize>,
                         owner: &str|
         -> Result<(), ValueError> {
            if let Some(c) = claims.get(&(transport.clone(), id)) {
                return Err(ValueError::invalid(
                    span.clone(),
                    format!(
                        "{owner}: node id {id} on {transport} is already `{}`'s",
                        c.device
                    ),
                ));
            }
            claims.insert(
                (transport.clone(), id),
                Claim {
                    device: device.to_owned(),
                },
            );
            Ok(())
        };
        for a in &self.arm {
            let a = a.get_ref();
            let ArmBackend::Canopen(b) = a.backend.get_ref() else {
                continue;
            };
            let span = a.backend.span();
            let owner = format!("arm `{}`: canopen backend", a.name());
            let t = b.link().check(&span, &owner, base.as_deref())?;
            positive(&span, &owner, "counts_per_unit", b.counts_per_unit)?;
            if let Some(v) = b.velocity_counts_per_unit {
                positive(&span, &owner, "velocity_counts_per_unit", v)?;
            }
            if let Some(v) = b.rated_torque {
                positive(&span, &owner, "rated_torque", v)?;
            }
            let joints = a.joints.get_ref();
            if b.node_ids.len() != joints.len() {
                return Err(ValueError::invalid(
                    span,
                    format!(
                        "{owner}: {} `node_ids` for {} joints",
                        b.node_ids.len(),
                        joints.len()
                    ),
                ));
            }
            for (j, id) in joints.iter().zip(&b.node_ids) {
                let n = node_id(&span, &owner, "node_ids", *id)?;
                claim(&t, n, j.get_ref().name.get_ref(), &span, &owner)?;
            }
        }
        for p in &self.projector {
            let p = p.get_ref();
            let ProjectorBackend::Canopen(b) = p.backend.get_ref() else {
                continue;
            };
            let span = p.backend.span();
            let owner = format!("projector `{}`: canopen backend", p.name());
            let t = b.link().check(&span, &owner, base.as_deref())?;
            let bad = |m: String| ValueError::invalid(span.clone(), format!("{owner}: {m}"));
            if b.enable_bit > 7 {
                return Err(bad(format!(
                    "`enable_bit` = {} must be 0 ..= 7",
                    b.enable_bit
                )));
            }
            if b.enable_group == 0 || b.intensity_channel == 0 {
                return Err(bad(
                    "`enable_group` and `intensity_channel` are sub-indices, 1 ..= 255".into(),
                ));
            }
            if !(1..=32767).contains(&b.full_scale) {
                return Err(bad(format!(
                    "`full_scale` = {} must be 1 ..= 32767",
                    b.full_scale
                )));
            }
            let n = node_id(&span, &owner, "node_id", b.node_id)?;
            claim(&t, n, p.name(), &span, &owner)?;
        }
        if let Some(c) = &self.cobot {
            let c = c.get_ref();
            if let CobotBackend::Canopen(b) = c.backend.get_ref() {
                let span = c.backend.span();
                let owner = "cobot: canopen backend".to_owned();
                let t = b.link().check(&span, &owner, base.as_deref())?;
                positive(
                    &span,
                    &owner,
                    "steering_counts_per_rad",
                    b.steering_counts_per_rad,
                )?;
                positive(
                    &span,
                    &owner,
                    "cylinder_counts_per_rad",
                    b.cylinder_counts_per_rad,
                )?;
                positive(&span, &owner, "cylinder_radius", b.cylinder_radius)?;
                let wheels = c.wheels.get_ref();
                if b.wheel_node_ids.len() != wheels.len() {
                    return Err(ValueError::invalid(
                        span,
                        format!(
                            "{owner}: {} `wheel_node_ids` for {} wheels",
                            b.wheel_node_ids.len(),
                            wheels.len()
                        ),
                    ));
                }
                for (w, id) in wheels.iter().zip(&b.wheel_node_ids) {
                    let n = node_id(&span, &owner, "wheel_node_ids", *id)?;
                    claim(&t, n, w.get_ref(), &span, &owner)?;
                }
                let n = node_id(&span, &owner, "cylinder_node_id", b.cylinder_node_id)?;
                claim(&t, n, c.cylinder.get_ref(), &span, &owner)?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use crate::config::{self, ArmBackend, BackendKind, CobotBackend, ProjectorBackend};

    const REAL_CELL: &str = include_str!("../../config/example-real-cell.toml");
    const FILE: &str = "config/example-real-cell.toml";

    /// The real cell with `from` replaced by `to` (once); the error text.
    fn error_of(from: &str, to: &str) -> String {
        assert_eq!(REAL_CELL.matches(from).count(), 1, "{from}");
        let text = REAL_CELL.replacen(from, to, 1);
        config::parse(&text, FILE).unwrap_err().to_string()
    }

    fn line_of(needle: &str) -> usize {
        REAL_CELL.lines().position(|l| l.contains(needle)).unwrap() + 1
    }

    #[test]
    fn the_real_cell_has_canopen_backends() {
        let c = config::parse(REAL_CELL, FILE).unwrap();
        let ArmBackend::Canopen(a) = c.arm[0].get_ref().backend.get_ref() else {
            panic!("arm not canopen");
        };
        assert_eq!(a.node_ids, [1, 2, 3, 4, 5, 6]);
        assert_eq!(a.interface.as_deref(), Some("can-arm"));
        assert_eq!(a.bitrate, 1_000_000);
        assert!((a.counts_per_unit - 166_886.0).abs() < 1e-9);
        let ProjectorBackend::Canopen(p) = c.projector[2].get_ref().backend.get_ref() else {
            panic!("projector not canopen");
        };
        assert_eq!((p.node_id, p.enable_bit, p.full_scale), (22, 0, 32767));
        let CobotBackend::Canopen(b) = c.cobot.as_ref().unwrap().get_ref().backend.get_ref() else {
            panic!("cobot not canopen");
        };
        assert_eq!(b.cylinder_node_id, 7);
        assert_eq!(c.device("cobot-w3").unwrap().backend, BackendKind::Canopen);
        assert!(BackendKind::Canopen.is_real());
        assert_eq!(BackendKind::Canopen.to_string(), "canopen");
    }

    #[test]
    fn eds_paths_resolve_against_the_config_file() {
        let eds = "../can/eds/hotcell-cia402-drive.eds";
        // `FILE` is a file (tests run in the package root): its directory.
        let c = config::parse(REAL_CELL, FILE).unwrap();
        let p = c.eds_path(eds);
        assert_eq!(p, std::path::Path::new("config").join(eds));
        assert!(p.is_file(), "{}", p.display());
        assert_eq!(c.eds_path("/abs/x.eds"), std::path::Path::new("/abs/x.eds"));
        // Text under a name that is no file: the path as given.
        let c = config::parse(REAL_CELL, "no-such-dir/cell.toml").unwrap();
        assert_eq!(c.eds_path(eds), std::path::Path::new(eds));
    }

    #[test]
    fn bad_canopen_backends_are_located() {
        let arm = "interface = \"can-arm\", node_ids = [1, 2, 3, 4, 5, 6]";
        let at = line_of(arm);
        for (to, want) in [
            (
                "interface = \"can-arm\", port = \"/dev/ttyACM0\", node_ids = [1, 2, 3, 4, 5, 6]",
                "not both",
            ),
            (
                "interface = \"can-arm\", node_ids = [1, 2, 3, 4, 5, 200]",
                "`node_ids` 200 must be a CANopen node id, 1 ..= 127",
            ),
            (
                "interface = \"can-arm\", node_ids = [1, 2, 3, 4, 5]",
                "5 `node_ids` for 6 joints",
            ),
            (
                "interface = \"can-arm\", node_ids = [1, 2, 3, 4, 5, 5]",
                "node id 5 on SocketCAN interface `can-arm` is already `arm-j5`'s",
            ),
            (
                "interface = \"can-arm\", bitrate = 300000, node_ids = [1, 2, 3, 4, 5, 6]",
                "`bitrate` = 300000 must be a CiA 301 bitrate",
            ),
            (
                "interface = \"a/b\", node_ids = [1, 2, 3, 4, 5, 6]",
                "must be a network interface name",
            ),
        ] {
            let e = error_of(arm, to);
            assert!(e.starts_with(&format!("{FILE}:{at}:")), "{e}");
            assert!(e.contains("arm `arm`: canopen backend"), "{e}");
            assert!(e.contains(want), "{want}: {e}");
        }
        let e = error_of(
            "\"../can/eds/hotcell-cia401-io.eds\" }\n# In simulation:\n# backend = { kind = \"sim\" }\n\n# sl-wrist",
            "\"../can/eds/missing.eds\" }\n# In simulation:\n# backend = { kind = \"sim\" }\n\n# sl-wrist",
        );
        assert!(
            e.contains("`eds` = \"../can/eds/missing.eds\": no such file"),
            "{e}"
        );
        assert!(e.contains("projector `sl-base-projector`"), "{e}");
        // A projector on a drive's node id, same bus.
        let e = error_of("node_id = 21,", "node_id = 3,");
        assert!(
            e.contains("node id 3 on SocketCAN interface `can-arm` is already `arm-j3`'s"),
            "{e}"
        );
        // The same ids on another bus are fine (the cobot's 1–7 on can1).
        let e = error_of(
            "wheel_node_ids = [1, 2, 3, 4, 5, 6]",
            "wheel_node_ids = [1, 2, 3, 4, 5]",
        );
        assert!(
            e.contains("cobot: canopen backend: 5 `wheel_node_ids` for 6 wheels"),
            "{e}"
        );
        let e = error_of(
            "cylinder_radius = 0.02, eds",
            "cylinder_radius = -0.02, eds",
        );
        assert!(
            e.contains("`cylinder_radius` = -0.02 must be finite and > 0"),
            "{e}"
        );
        let e = error_of(
            "heartbeat = 0.1, enable_group = 1, enable_bit = 0, intensity_channel = 1, full_scale = 32767, eds = \"../can/eds/hotcell-cia401-io.eds\" }\n# In simulation:\n# backend = { kind = \"sim\" }\n\n# sl-wrist",
            "heartbeat = 0.1, enable_bit = 9, eds = \"../can/eds/hotcell-cia401-io.eds\" }\n# In simulation:\n# backend = { kind = \"sim\" }\n\n# sl-wrist",
        );
        assert!(e.contains("`enable_bit` = 9 must be 0 ..= 7"), "{e}");
        // Unknown keys are refused by the format.
        let e = error_of(
            arm,
            "interface = \"can-arm\", nodes = [1], node_ids = [1, 2, 3, 4, 5, 6]",
        );
        assert!(e.contains("nodes"), "{e}");
    }
}
