//! The simulated camera: renders real pixels of the projected dots on the
//! scene (see [`crate::render`]), in GREY or YUYV at two resolutions, with
//! exposure, gain and noise.
//!
//! A frame's noise is a property of the frame, not of its grab: it is drawn
//! from the camera's own stream for the frame's index on the frame clock
//! (ChaCha stream `index + 1` of the camera's seed; frame `index` ends its
//! exposure at `index` frame periods), as the force sensor's noise is keyed
//! to its sample's sequence number. So grabbing more often, less often or
//! not at all before a frame (an in-process measurement, `hotcell run`
//! answering a controller's grabs) gives that frame the same pixels.

use core::time::Duration;

use hotcell_hal::camera::{
    Camera, CameraCalibration, CameraExposure, CameraFormats, CameraIntrinsics, FormatDescriptor,
    FormatRequest, Frame, FrameFormat, FrameMeta, PixelFormat,
};
use hotcell_hal::{Bounds, Device, DeviceClass, DeviceInfo, ErrorType, Health, Timestamp};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;

use crate::error::{SimError, check_in, out_of_range};
use crate::fault::Faults;
use crate::pantilt::health_of;
use crate::render::{ProjectorView, RenderParams, Renderer};
use crate::world::{ResolvedMount, Shared, lock};

/// Simulation parameters of a camera.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimCameraParams {
    /// Frame rate at start-up, Hz.
    pub frame_rate: f64,
    /// Exposure at start-up, s.
    pub exposure: f64,
    /// Gain at start-up, dB.
    pub gain: f64,
    /// Spot size of a dot at `reference_distance`, pixels (σ).
    pub spot_sigma_px: f64,
    /// Distance at which the spot size and brightness are given, m.
    pub reference_distance: f64,
    /// Peak DN of a dot at the reference distance, 1 ms, 0 dB.
    pub peak_signal: f64,
    /// Ambient DN at 1 ms, 0 dB.
    pub ambient: f64,
    /// Read noise σ, DN.
    pub read_noise: f64,
    /// Whether to add shot noise.
    pub shot_noise: bool,
    /// Whether to add any noise at all (off for exact-geometry tests).
    pub noise: bool,
    /// Response deadline (timeout fault), s.
    pub timeout: f64,
}

impl Default for SimCameraParams {
    fn default() -> Self {
        let r = RenderParams::default();
        Self {
            frame_rate: 30.0,
            exposure: 0.002,
            gain: 0.0,
            spot_sigma_px: r.spot_sigma_px,
            reference_distance: r.reference_distance,
            peak_signal: r.peak_signal,
            ambient: r.ambient,
            read_noise: r.read_noise,
            shot_noise: r.shot_noise,
            noise: true,
            timeout: 0.5,
        }
    }
}

const RATES: [f64; 2] = [30.0, 15.0];
/// Exposure range of the simulated camera, s.
pub const EXPOSURE_RANGE: (f64, f64) = (20e-6, 0.1);
/// Gain range of the simulated camera, dB.
pub const GAIN_RANGE: (f64, f64) = (0.0, 24.0);
const EXPOSURE: (f64, f64) = EXPOSURE_RANGE;
const GAIN: (f64, f64) = GAIN_RANGE;

/// Checks a camera's start-up exposure and gain against its ranges.
pub(crate) fn check_start_settings(name: &str, p: &SimCameraParams) -> Result<(), SimError> {
    if !(p.exposure >= EXPOSURE.0 && p.exposure <= EXPOSURE.1) {
        return Err(SimError::Build(format!(
            "`{name}`: exposure {} s outside [{}, {}] s",
            p.exposure, EXPOSURE.0, EXPOSURE.1
        )));
    }
    if !(p.gain >= GAIN.0 && p.gain <= GAIN.1) {
        return Err(SimError::Build(format!(
            "`{name}`: gain {} dB outside [{}, {}] dB",
            p.gain, GAIN.0, GAIN.1
        )));
    }
    Ok(())
}

#[derive(Debug)]
pub(crate) struct CameraPlant {
    pub(crate) name: String,
    pub(crate) mount: ResolvedMount,
    native: CameraIntrinsics,
    pub(crate) params: SimCameraParams,
    format: FrameFormat,
    rate: f64,
    exposure: f64,
    gain: f64,
    renderer: Renderer,
    /// The noise's generator (never drawn from: each frame's stream is set
    /// from its frame-clock index).
    rng: ChaCha8Rng,
    pub(crate) faults: Faults,
    /// Index of the last frame delivered on the frame clock (frame k ends
    /// its exposure at k · period).
    last_frame: Option<u64>,
    sequence: u64,
}

impl CameraPlant {
    pub(crate) fn new(
        name: String,
        mount: ResolvedMount,
        native: CameraIntrinsics,
        params: SimCameraParams,
        rng: ChaCha8Rng,
    ) -> Self {
        Self {
            name,
            mount,
            native,
            params,
            format: FrameFormat::packed(PixelFormat::Grey8, native.width, native.height),
            rate: params.frame_rate,
            exposure: params.exposure,
            gain: params.gain,
            renderer: Renderer::new(),
            rng,
            faults: Faults::default(),
            last_frame: None,
            sequence: 0,
        }
    }

    fn modes(&self) -> Vec<FormatDescriptor> {
        let (w, h) = (self.native.width, self.native.height);
        let mut v = Vec::new();
        for pf in [PixelFormat::Grey8, PixelFormat::Yuyv] {
            for (mw, mh) in [(w, h), (w / 2, h / 2)] {
                v.push(FormatDescriptor {
                    format: FrameFormat::packed(pf, mw, mh),
                    frame_rates: RATES.to_vec(),
                });
            }
        }
        v
    }

    /// Intrinsics at the current resolution (binning scales the pinhole).
    fn intrinsics(&self) -> CameraIntrinsics {
        let s = f64::from(self.format.width) / f64::from(self.native.width);
        let mut k = self.native;
        k.width = self.format.width;
        k.height = self.format.height;
        k.fx *= s;
        k.fy *= s;
        k.cx = (k.cx + 0.5) * s - 0.5;
        k.cy = (k.cy + 0.5) * s - 0.5;
        k
    }

    fn gate(&self, t: Timestamp) -> Result<(), SimError> {
        self.faults
            .gate(t, &self.name, crate::fault::secs(self.params.timeout))
    }
}

/// A handle on a simulated camera; it owns the buffer frames borrow from.
#[derive(Debug, Clone)]
pub struct SimCamera {
    pub(crate) world: Shared,
    pub(crate) idx: usize,
    pub(crate) name: String,
    grey: Vec<u8>,
    buffer: Vec<u8>,
    meta: Option<FrameMeta>,
}

impl SimCamera {
    pub(crate) fn new(world: Shared, idx: usize, name: String) -> Self {
        Self {
            world,
            idx,
            name,
            grey: Vec::new(),
            buffer: Vec::new(),
            meta: None,
        }
    }

    fn with<R>(
        &self,
        f: impl FnOnce(&mut CameraPlant) -> Result<R, SimError>,
    ) -> Result<R, SimError> {
        let mut w = lock(&self.world);
        let t = w.now;
        let c = &mut w.cameras[self.idx];
        c.gate(t)?;
        f(c)
    }
}

impl ErrorType for SimCamera {
    type Error = SimError;
}

impl Device for SimCamera {
    fn info(&self) -> DeviceInfo {
        crate::world::sim_info(
            &self.name,
            DeviceClass::Camera,
            "sim structured-light camera",
        )
    }
    fn health(&mut self) -> Health {
        health_of(self.with(|_| Ok(())))
    }
}

impl Camera for SimCamera {
    fn format(&mut self) -> Result<FrameFormat, SimError> {
        self.with(|c| Ok(c.format))
    }

    fn capture(&mut self) -> Result<Frame<'_>, SimError> {
        let mut guard = lock(&self.world);
        let w = &mut *guard;
        let t = w.now;
        let cam = &w.cameras[self.idx];
        cam.gate(t)?;
        if cam.faults.nan(t) {
            return Err(SimError::InvalidData {
                device: cam.name.clone(),
                what: "frame (corrupt buffer)",
            });
        }
        let period_ns = ((1e9 / cam.rate).round() as u64).max(1);
        let frame = t.as_nanos() / period_ns;
        if cam.last_frame.is_some_and(|last| frame <= last) {
            return Err(SimError::Busy {
                device: cam.name.clone(),
                why: "no new frame exposed yet",
            });
        }
        let stuck = cam.faults.stuck(t) && self.meta.is_some();
        let world_from_camera = w.world_from(&cam.mount);
        let poses: Vec<_> = w
            .projectors
            .iter()
            .map(|p| (w.world_from(&p.mount), p.shining(t)))
            .collect();
        let cam = &mut w.cameras[self.idx];
        let k = cam.intrinsics();
        let format = cam.format;
        if !stuck {
            let views: Vec<ProjectorView<'_>> = w
                .projectors
                .iter()
                .zip(&poses)
                .map(|(p, (pose, on))| ProjectorView {
                    pattern: &p.pattern,
                    world_from_projector: *pose,
                    intensity: p.intensity,
                    enabled: *on,
                })
                .collect();
            let burst = cam.faults.noise(t);
            let pr = &cam.params;
            let params = RenderParams {
                spot_sigma_px: pr.spot_sigma_px,
                reference_distance: pr.reference_distance,
                peak_signal: pr.peak_signal,
                ambient: pr.ambient,
                read_noise: (pr.read_noise * pr.read_noise + burst * burst).sqrt(),
                shot_noise: pr.shot_noise,
            };
            let mut frame_rng = cam.rng.clone();
            frame_rng.set_stream(frame.wrapping_add(1));
            let rng = if pr.noise || burst > 0.0 {
                Some(&mut frame_rng)
            } else {
                None
            };
            cam.renderer.render_grey8(
                &w.scene,
                &k,
                &world_from_camera,
                &views,
                cam.exposure,
                cam.gain,
                &params,
                rng,
                &mut self.grey,
            );
            match format.pixel_format {
                PixelFormat::Yuyv => {
                    self.buffer.clear();
                    self.buffer.reserve(self.grey.len() * 2);
                    for y in &self.grey {
                        self.buffer.push(*y);
                        self.buffer.push(128);
                    }
                }
                _ => core::mem::swap(&mut self.buffer, &mut self.grey),
            }
        }
        cam.sequence += 1;
        cam.last_frame = Some(frame);
        let lat = cam.faults.latency(t);
        let meta = FrameMeta {
            stamp: Timestamp::from_nanos((frame * period_ns).saturating_sub((lat * 1e9) as u64)),
            sequence: cam.sequence,
            format,
            exposure: crate::fault::secs(cam.exposure),
        };
        self.meta = Some(meta);
        drop(guard);
        Ok(Frame {
            meta,
            data: &self.buffer,
        })
    }
}

impl CameraFormats for SimCamera {
    fn supported_formats(&mut self) -> Result<Vec<FormatDescriptor>, SimError> {
        self.with(|c| Ok(c.modes()))
    }

    fn negotiate(&mut self, req: &FormatRequest) -> Result<(FrameFormat, f64), SimError> {
        self.with(|c| {
            let modes = c.modes();
            let best = modes
                .iter()
                .filter(|m| m.format.pixel_format == req.pixel_format)
                .min_by_key(|m| {
                    (i64::from(m.format.width) - i64::from(req.width)).abs()
                        + (i64::from(m.format.height) - i64::from(req.height)).abs()
                });
            let Some(m) = best else {
                return Err(out_of_range(
                    &c.name,
                    "pixel format (not offered)",
                    0.0,
                    Bounds::ZERO,
                ));
            };
            let rate = m
                .frame_rates
                .iter()
                .copied()
                .min_by(|a, b| {
                    (a - req.frame_rate)
                        .abs()
                        .total_cmp(&(b - req.frame_rate).abs())
                })
                .unwrap_or(RATES[0]);
            c.format = m.format;
            c.rate = rate;
            c.last_frame = None;
            Ok((c.format, rate))
        })
    }
}

impl CameraExposure for SimCamera {
    fn exposure_range(&self) -> Bounds {
        Bounds::try_new(EXPOSURE.0, EXPOSURE.1).unwrap_or(Bounds::ZERO)
    }
    fn set_exposure(&mut self, exposure: Duration) -> Result<(), SimError> {
        let b = self.exposure_range();
        self.with(|c| {
            c.exposure = check_in(&c.name, "exposure", exposure.as_secs_f64(), b)?;
            Ok(())
        })
    }
    fn exposure(&mut self) -> Result<Duration, SimError> {
        self.with(|c| Ok(crate::fault::secs(c.exposure)))
    }
    fn gain_range(&self) -> Bounds {
        Bounds::try_new(GAIN.0, GAIN.1).unwrap_or(Bounds::ZERO)
    }
    fn set_gain(&mut self, gain_db: f64) -> Result<(), SimError> {
        let b = self.gain_range();
        self.with(|c| {
            c.gain = check_in(&c.name, "gain", gain_db, b)?;
            Ok(())
        })
    }
    fn gain(&mut self) -> Result<f64, SimError> {
        self.with(|c| Ok(c.gain))
    }
}

impl CameraCalibration for SimCamera {
    fn intrinsics(&self) -> CameraIntrinsics {
        lock(&self.world).cameras[self.idx].intrinsics()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use core::time::Duration;

    use hotcell_hal::camera::Camera as _;
    use hotcell_hal::projector::Projector as _;

    use crate::tests::small_cell;

    /// Frame `index` of a fresh cell of `seed`, grabbed after the frames
    /// `before` (indices on the 30 Hz frame clock).
    fn frame(seed: u64, before: &[u64], index: u64) -> (u64, Vec<u8>) {
        let cell = small_cell(seed);
        cell.projector("proj").unwrap().set_enabled(true).unwrap();
        let mut cam = cell.camera("cam").unwrap();
        let period = 1e9 / 30.0;
        let to = |k: u64| {
            let t = Duration::from_nanos((k as f64 * period).ceil() as u64);
            t.saturating_sub(Duration::from_nanos(cell.now().as_nanos()))
        };
        for &k in before {
            cell.step(to(k));
            cam.capture().unwrap();
        }
        cell.step(to(index));
        let f = cam.capture().unwrap();
        (f.meta.stamp.as_nanos(), f.data.to_vec())
    }

    /// A frame's pixels depend on the frame, not on how many frames were
    /// grabbed before it; another frame (or seed) has other noise.
    #[test]
    fn a_frames_noise_does_not_depend_on_the_grabs_before_it() {
        let alone = frame(3, &[], 12);
        let after_grabs = frame(3, &[1, 4, 5, 9], 12);
        assert_eq!(alone.0, after_grabs.0, "the same frame");
        assert_eq!(alone.1, after_grabs.1, "the same pixels");
        let next = frame(3, &[], 13);
        assert_ne!(alone.1, next.1, "the next frame has its own noise");
        let other_seed = frame(4, &[], 12);
        assert_ne!(alone.1, other_seed.1, "another seed has other noise");
    }
}
