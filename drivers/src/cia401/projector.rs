//! [`Cia401Projector`]: the structured-light projector's laser driver on a
//! CiA 401 I/O node.

use hotcell_can::CanBus;
use hotcell_hal::projector::{BeamPattern, Projector, ProjectorIntensity};
use hotcell_hal::{Clock, Device, DeviceClass, DeviceInfo, ErrorType, Health};

use super::node::{Cia401Error, Cia401Node};

/// Where the laser is wired on the I/O node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LaserWiring {
    /// The digital output group (sub-index of 0x6200) of the enable line.
    pub enable_group: u8,
    /// The enable line's bit in that group, 0 ..= 7.
    pub enable_bit: u8,
    /// The analogue output (sub-index of 0x6411) setting the intensity.
    pub intensity_channel: u8,
    /// The analogue value of full intensity (1.0), > 0.
    pub full_scale: i16,
}

/// A projector whose laser enable is a digital output bit and whose
/// intensity is an analogue output of a [`Cia401Node`].
///
/// - [`Cia401Projector::new`] maps the enable group and the intensity
///   channel to the node's RPDO1 through SDO ([`Cia401Node::map_outputs`],
///   which also reads their present values); afterwards SDO is not used:
///   every switch and intensity change is one RPDO carrying both.
/// - [`Projector::set_enabled`] changes the enable bit only of the group's
///   output image (the other lines keep their state) and sends it;
///   [`Projector::is_enabled`] reports the image after the link checks.
/// - [`ProjectorIntensity::set_intensity`] refuses NaN
///   ([`hotcell_hal::ErrorKind::InvalidCommand`]) and values outside
///   `[0, 1]` ([`hotcell_hal::ErrorKind::OutOfRange`]) before sending;
///   sends `round(i · full_scale)`; [`ProjectorIntensity::intensity`]
///   divides the image's value.
/// - Errors as [`Cia401Node`]'s: a lost node reports
///   [`hotcell_hal::ErrorKind::Disconnected`].
#[derive(Debug)]
pub struct Cia401Projector<B: CanBus, C: Clock> {
    node: Cia401Node<B, C>,
    wiring: LaserWiring,
    pattern: BeamPattern,
}

impl<B: CanBus, C: Clock> Cia401Projector<B, C> {
    /// The projector on an opened node: maps its outputs to RPDO1, switches
    /// the laser off.
    ///
    /// # Errors
    /// [`Cia401Error::InvalidConfig`] for a bit above 7 or a full scale
    /// not positive; the node's errors mapping the outputs and switching
    /// the laser off.
    pub fn new(
        node: Cia401Node<B, C>,
        wiring: LaserWiring,
        pattern: BeamPattern,
    ) -> Result<Self, Cia401Error> {
        if wiring.enable_bit > 7 || wiring.full_scale <= 0 {
            return Err(Cia401Error::InvalidConfig {
                device: node.config().name.clone(),
                detail: format!(
                    "laser enable bit {} must be 0 ..= 7 and full scale {} positive",
                    wiring.enable_bit, wiring.full_scale
                ),
            });
        }
        let mut node = node;
        node.map_outputs(wiring.enable_group, wiring.intensity_channel)?;
        let mut p = Self {
            node,
            wiring,
            pattern,
        };
        p.set_enabled(false)?;
        Ok(p)
    }

    /// The I/O node (its other inputs and outputs).
    pub const fn node_mut(&mut self) -> &mut Cia401Node<B, C> {
        &mut self.node
    }

    fn mask(&self) -> u8 {
        1 << self.wiring.enable_bit
    }
}

impl<B: CanBus, C: Clock> ErrorType for Cia401Projector<B, C> {
    type Error = Cia401Error;
}

impl<B: CanBus, C: Clock> Device for Cia401Projector<B, C> {
    fn info(&self) -> DeviceInfo {
        DeviceInfo {
            name: self.node.config().name.clone(),
            class: DeviceClass::Projector,
            vendor: "CANopen CiA 401".into(),
            model: self.node.model().to_owned(),
            serial: None,
            firmware: None,
        }
    }
    fn health(&mut self) -> Health {
        if self.node.is_lost() {
            Health::Disconnected
        } else if let Some(code) = self.node.fault() {
            Health::Fault(code)
        } else {
            Health::Ok
        }
    }
}

impl<B: CanBus, C: Clock> Projector for Cia401Projector<B, C> {
    fn set_enabled(&mut self, on: bool) -> Result<(), Cia401Error> {
        let (bits, value) = self.node.mapped_outputs()?;
        let new = if on {
            bits | self.mask()
        } else {
            bits & !self.mask()
        };
        self.node.write_mapped_outputs(new, value)
    }

    fn is_enabled(&mut self) -> Result<bool, Cia401Error> {
        Ok(self.node.mapped_outputs()?.0 & self.mask() != 0)
    }

    fn pattern(&self) -> &BeamPattern {
        &self.pattern
    }
}

impl<B: CanBus, C: Clock> ProjectorIntensity for Cia401Projector<B, C> {
    fn set_intensity(&mut self, intensity: f64) -> Result<(), Cia401Error> {
        const WHAT: &str = "intensity";
        let device = || self.node.config().name.clone();
        if !intensity.is_finite() {
            return Err(Cia401Error::NonFinite {
                device: device(),
                what: WHAT,
                value: intensity,
            });
        }
        if !(0.0..=1.0).contains(&intensity) {
            return Err(Cia401Error::OutOfRange {
                device: device(),
                what: WHAT,
                value: intensity,
                range: "[0, 1]",
            });
        }
        let raw = (intensity * f64::from(self.wiring.full_scale)).round() as i16;
        let (bits, _) = self.node.mapped_outputs()?;
        self.node.write_mapped_outputs(bits, raw)
    }

    fn intensity(&mut self) -> Result<f64, Cia401Error> {
        let (_, raw) = self.node.mapped_outputs()?;
        Ok(f64::from(raw) / f64::from(self.wiring.full_scale))
    }
}
