//! Bright-dot detection with sub-pixel centroids and their covariance.
//!
//! Per frame:
//! 1. **Local background and threshold.** The image is cut into
//!    [`DetectorConfig::tile`]-pixel tiles; each tile's median (from a 2×2
//!    subsampled histogram) is its background level `b`, and its threshold
//!    is `b + max(k·σ(b), min_contrast)` with σ from the pixel-noise model.
//!    A tile-wise threshold follows uneven exposure and ambient shading; a
//!    dot covers a few percent of a tile, so the median is the background.
//! 2. **Connected components** (8-connected) of the pixels above their
//!    tile's threshold, by a flood fill on a reused stack and label buffer
//!    (cleared pixel by pixel after use: no per-frame allocation once the
//!    buffers have grown to the frame).
//! 3. **Centroid.** Around each blob's peak a square window of half-size
//!    `h ≈ 3.5 σ_spot` (σ_spot from the blob's second moments); the
//!    background is a plane `b₀ + g·(p − p₀)` fitted to a 2-pixel ring just
//!    outside the window (a constant would leave the slope of uneven
//!    exposure in the window and bias the centroid) and is subtracted; the
//!    centroid is the intensity-weighted mean of the window,
//!    weights not clipped (clipping biases towards the peak). A window that
//!    is symmetric about the spot keeps the centroid of a pixel-integrated
//!    Gaussian unbiased to ~1e-3 px.
//! 4. **Gates**: area, peak contrast (in σ of the noise), elongation of the
//!    second moments (merged spots, streaks), window inside the image (dots
//!    cut by the image edge are biased and rejected), and crowding (another
//!    blob inside the window).
//!
//! # Pixel-noise model and the centroid covariance
//! A pixel of value `v` DN has variance `σ²(v) = read² + g·v + 1/12`: read
//! noise, shot noise of gain `g` DN per electron, and quantisation. The sim
//! camera (`hotcell_sim::SimCameraParams`) uses read noise 1.5 DN and shot
//! noise of variance equal to the signal in DN (`g = 1`), which is
//! [`PixelNoise::default`]. With weights `w_i = v_i − b(p_i)` over the
//! window (`N` pixels, sum `S`, centre `p̄`) and the ring's plane estimates
//! `b₀, g` of variances `σ_b²`, `σ_g²`, the first-order covariance of the
//! centroid `c` is
//! `Σ = Σ_i (p_i − c)(p_i − c)ᵀ σ²(v_i) / S²` (pixel noise)
//! `+ σ_b² N² (p̄ − c)(p̄ − c)ᵀ / S²` (the level error pulling the centroid
//! towards the window centre)
//! `+ diag(σ_gx², σ_gy²) (Σ_i dx_i²)² / S²` (the slope error shifting it).

use hotcell_hal::camera::{CameraIntrinsics, Frame, PixelFormat};
use nalgebra::{Matrix2, Point2};

use super::PerceptionError;

/// Thickness of the background ring around the centroid window, pixels.
const RING: i64 = 2;

/// Half-size of the shape-moment window, in spot σ.
const SHAPE_SIGMAS: f64 = 2.5;

/// Variance of a unit Gaussian truncated to ±[`SHAPE_SIGMAS`] (the shape
/// moments' correction).
const SHAPE_VARIANCE: f64 = 0.93;

/// The pixel-noise model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelNoise {
    /// Read-noise standard deviation, DN.
    pub read_noise_dn: f64,
    /// Shot-noise gain: variance added per DN of signal (DN per electron).
    pub shot_gain: f64,
}

impl Default for PixelNoise {
    /// The sim camera's model: 1.5 DN read noise, shot noise variance equal
    /// to the signal.
    fn default() -> Self {
        Self {
            read_noise_dn: 1.5,
            shot_gain: 1.0,
        }
    }
}

impl PixelNoise {
    /// The variance of a pixel reading `v` DN, DN².
    #[must_use]
    pub fn variance(&self, v: f64) -> f64 {
        self.read_noise_dn * self.read_noise_dn + self.shot_gain * v.max(0.0) + 1.0 / 12.0
    }
}

/// Detection parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorConfig {
    /// The pixel-noise model.
    pub noise: PixelNoise,
    /// Background tile size, pixels.
    pub tile: u32,
    /// Threshold above the local background, in σ of the background noise.
    pub threshold_sigmas: f64,
    /// Smallest threshold above the local background, DN.
    pub min_contrast: f64,
    /// Smallest peak above the background, in σ of the background noise.
    pub min_peak_sigmas: f64,
    /// Fewest pixels above the threshold.
    pub min_area: u32,
    /// Most pixels above the threshold.
    pub max_area: u32,
    /// Largest ratio of the principal standard deviations of the
    /// thresholded pixels (merged dots, streaks).
    pub max_elongation: f64,
    /// Spot σ range accepted, pixels.
    pub sigma_range: (f64, f64),
    /// Centroid window half-size in spot σ.
    pub window_sigmas: f64,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            noise: PixelNoise::default(),
            tile: 32,
            threshold_sigmas: 6.0,
            min_contrast: 10.0,
            min_peak_sigmas: 12.0,
            min_area: 3,
            max_area: 600,
            max_elongation: 1.9,
            sigma_range: (0.4, 5.0),
            window_sigmas: 3.5,
        }
    }
}

/// One detected dot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// Background-subtracted intensity-weighted centroid, pixels (pixel
    /// (0, 0) is the centre of the top-left pixel).
    pub centroid: Point2<f64>,
    /// Covariance of the centroid from the pixel-noise model, px².
    pub covariance: Matrix2<f64>,
    /// Brightest pixel, DN.
    pub peak: u8,
    /// Local background, DN.
    pub background: f64,
    /// Background-subtracted sum over the window, DN.
    pub flux: f64,
    /// Spot σ from the second moments, pixels.
    pub sigma_px: f64,
    /// Pixels above the threshold.
    pub area: u32,
    /// Whether a pixel of the window is saturated (255).
    pub saturated: bool,
}

/// What detection did with the blobs of the last frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DetectStats {
    /// Connected components above the threshold.
    pub blobs: usize,
    /// Rejected: too few or too many pixels.
    pub area: usize,
    /// Rejected: peak too faint above the background.
    pub faint: usize,
    /// Rejected: window cut by the image edge.
    pub edge: usize,
    /// Rejected: elongated or of implausible size.
    pub shape: usize,
    /// Rejected: another blob inside the window.
    pub crowded: usize,
    /// Accepted.
    pub accepted: usize,
}

/// A dot detector keeping its buffers between frames.
#[derive(Debug, Clone, Default)]
pub struct Detector {
    config: DetectorConfig,
    thresholds: Vec<f32>,
    backgrounds: Vec<f32>,
    labels: Vec<u32>,
    touched: Vec<u32>,
    stack: Vec<u32>,
    blobs: Vec<Blob>,
    detections: Vec<Detection>,
    stats: DetectStats,
}

#[derive(Debug, Clone, Copy)]
struct Blob {
    peak_index: u32,
    peak: u8,
    area: u32,
    tile_bg: f32,
    label: u32,
    /// Elongation of the thresholded pixels' second moments.
    elongation: f64,
}

/// Elongation (ratio of principal standard deviations) of second moments.
fn elongation(a: f64, c: f64, b: f64) -> f64 {
    let tr = a + c;
    let disc = ((a - c) * (a - c) / 4.0 + b * b).sqrt();
    let (l1, l2) = (tr / 2.0 + disc, tr / 2.0 - disc);
    if l2 > 0.0 {
        (l1 / l2).sqrt()
    } else {
        f64::INFINITY
    }
}

/// A borrowed 8-bit luminance view of a frame.
struct Luma<'a> {
    data: &'a [u8],
    width: usize,
    height: usize,
    stride: usize,
    step: usize,
}

impl Luma<'_> {
    #[inline]
    fn at(&self, x: usize, y: usize) -> u8 {
        self.data
            .get(y * self.stride + x * self.step)
            .copied()
            .unwrap_or(0)
    }
}

fn luma<'a>(frame: &Frame<'a>, k: &CameraIntrinsics) -> Result<Luma<'a>, PerceptionError> {
    let f = &frame.meta.format;
    let step = match f.pixel_format {
        PixelFormat::Grey8 => 1,
        PixelFormat::Yuyv => 2,
        other => {
            return Err(PerceptionError::InvalidFrame {
                reason: format!("pixel format {other} (need GREY or YUYV)"),
            });
        }
    };
    if f.width != k.width || f.height != k.height {
        return Err(PerceptionError::InvalidFrame {
            reason: format!(
                "frame {}x{} but intrinsics for {}x{}",
                f.width, f.height, k.width, k.height
            ),
        });
    }
    let (w, h, stride) = (f.width as usize, f.height as usize, f.stride as usize);
    let needed = if h == 0 {
        0
    } else {
        (h - 1) * stride + w * step
    };
    if w == 0 || h == 0 || stride < w * step || frame.data.len() < needed {
        return Err(PerceptionError::InvalidFrame {
            reason: format!(
                "{} bytes for {}x{} {} with stride {stride}",
                frame.data.len(),
                f.width,
                f.height,
                f.pixel_format
            ),
        });
    }
    Ok(Luma {
        data: frame.data,
        width: w,
        height: h,
        stride,
        step,
    })
}

impl Detector {
    /// A detector with empty buffers.
    #[must_use]
    pub fn new(config: DetectorConfig) -> Self {
        Self {
            config,
            ..Self::default()
        }
    }

    /// The configuration.
    #[must_use]
    pub const fn config(&self) -> &DetectorConfig {
        &self.config
    }

    /// What the last [`Detector::detect`] did.
    #[must_use]
    pub const fn stats(&self) -> DetectStats {
        self.stats
    }

    /// Finds the dots of `frame` (a `Grey8` or `Yuyv` frame of the size of
    /// `intrinsics`), in raster order of their peaks.
    ///
    /// # Errors
    /// [`PerceptionError::InvalidFrame`] for another pixel format, a size
    /// different from the intrinsics' or a short buffer;
    /// [`PerceptionError::InvalidParameter`] for a configuration with a
    /// zero tile or non-finite thresholds.
    pub fn detect(
        &mut self,
        frame: &Frame<'_>,
        intrinsics: &CameraIntrinsics,
    ) -> Result<&[Detection], PerceptionError> {
        self.detect_with_ambient(frame, None, intrinsics)
    }

    /// As [`Detector::detect`], the centroids measured against `ambient`:
    /// a frame of the same view with the projector off (same format and
    /// size). The light that is not the projector's (ambient shading,
    /// silhouettes, reflections of the room) is then subtracted pixel by
    /// pixel instead of modelled by the ring's plane, which cannot follow
    /// a background that curves or steps under the spot — at a pipe's
    /// silhouette the shading falls to zero and the wall behind starts,
    /// and the plane's error there biases the centroid by up to ~0.2 px,
    /// the same in every frame of the view. The ring's plane is still
    /// fitted, to the difference, and the ambient frame's pixel noise is
    /// in the covariance (each pixel's variance `σ²(v) + σ²(a)`).
    /// Thresholds and blobs are found on `frame` alone.
    ///
    /// # Errors
    /// As [`Detector::detect`], for either frame.
    pub fn detect_with_ambient(
        &mut self,
        frame: &Frame<'_>,
        ambient: Option<&Frame<'_>>,
        intrinsics: &CameraIntrinsics,
    ) -> Result<&[Detection], PerceptionError> {
        let cfg = self.config;
        if cfg.tile < 4 {
            return Err(PerceptionError::InvalidParameter {
                what: "detector tile",
                reason: "must be at least 4 pixels",
            });
        }
        let finite = [
            cfg.threshold_sigmas,
            cfg.min_contrast,
            cfg.min_peak_sigmas,
            cfg.max_elongation,
            cfg.sigma_range.0,
            cfg.sigma_range.1,
            cfg.window_sigmas,
            cfg.noise.read_noise_dn,
            cfg.noise.shot_gain,
        ];
        if !finite.iter().all(|v| v.is_finite()) {
            return Err(PerceptionError::NonFinite {
                what: "detector configuration",
            });
        }
        let img = luma(frame, intrinsics)?;
        let amb = ambient.map(|a| luma(a, intrinsics)).transpose()?;
        self.stats = DetectStats::default();
        self.detections.clear();
        self.tile_thresholds(&img);
        self.label_blobs(&img);
        for bi in 0..self.blobs.len() {
            let b = self.blobs[bi];
            if let Some(d) = self.measure_blob(&img, amb.as_ref(), &b) {
                self.detections.push(d);
            }
        }
        // Clear the labels touched (keeps the buffer zero for the next
        // frame without a full pass).
        for &i in &self.touched {
            if let Some(l) = self.labels.get_mut(i as usize) {
                *l = 0;
            }
        }
        self.touched.clear();
        self.stats.accepted = self.detections.len();
        Ok(&self.detections)
    }

    fn tile_thresholds(&mut self, img: &Luma<'_>) {
        let cfg = &self.config;
        let t = cfg.tile as usize;
        let (tx, ty) = (img.width.div_ceil(t), img.height.div_ceil(t));
        self.thresholds.clear();
        self.backgrounds.clear();
        let mut hist = [0_u32; 256];
        for j in 0..ty {
            for i in 0..tx {
                hist.fill(0);
                let mut n = 0_u32;
                let (x1, y1) = (((i + 1) * t).min(img.width), ((j + 1) * t).min(img.height));
                for y in (j * t..y1).step_by(2) {
                    for x in (i * t..x1).step_by(2) {
                        hist[usize::from(img.at(x, y))] += 1;
                        n += 1;
                    }
                }
                let half = n.div_ceil(2);
                let mut acc = 0;
                let mut median = 0_usize;
                for (v, &c) in hist.iter().enumerate() {
                    acc += c;
                    if acc >= half {
                        median = v;
                        break;
                    }
                }
                let bg = median as f64;
                let sigma = cfg.noise.variance(bg).sqrt();
                let thr = bg + (cfg.threshold_sigmas * sigma).max(cfg.min_contrast);
                self.backgrounds.push(bg as f32);
                self.thresholds.push(thr as f32);
            }
        }
    }

    fn label_blobs(&mut self, img: &Luma<'_>) {
        let (w, h) = (img.width, img.height);
        let t = self.config.tile as usize;
        let tx = w.div_ceil(t);
        if self.labels.len() != w * h {
            self.labels.clear();
            self.labels.resize(w * h, 0);
        }
        self.blobs.clear();
        let thr_at = |thr: &[f32], x: usize, y: usize| -> f32 {
            thr.get((y / t) * tx + x / t)
                .copied()
                .unwrap_or(f32::INFINITY)
        };
        let mut next = 1_u32;
        for y in 0..h {
            let row_thr_base = (y / t) * tx;
            for x in 0..w {
                let v = img.at(x, y);
                let thr = self
                    .thresholds
                    .get(row_thr_base + x / t)
                    .copied()
                    .unwrap_or(f32::INFINITY);
                if f32::from(v) <= thr || self.labels[y * w + x] != 0 {
                    continue;
                }
                // Flood fill from (x, y).
                let label = next;
                next += 1;
                let start = (y * w + x) as u32;
                self.labels[y * w + x] = label;
                self.touched.push(start);
                self.stack.clear();
                self.stack.push(start);
                let mut area = 0_u32;
                let (mut peak, mut peak_index) = (v, start);
                let (mut m1x, mut m1y, mut m2x, mut m2y, mut m2xy) = (0.0, 0.0, 0.0, 0.0, 0.0);
                while let Some(p) = self.stack.pop() {
                    area += 1;
                    let (px, py) = (p as usize % w, p as usize / w);
                    let (fx, fy) = (px as f64 - x as f64, py as f64 - y as f64);
                    m1x += fx;
                    m1y += fy;
                    m2x += fx * fx;
                    m2y += fy * fy;
                    m2xy += fx * fy;
                    let pv = img.at(px, py);
                    if pv > peak {
                        peak = pv;
                        peak_index = p;
                    }
                    for dy in -1_i64..=1 {
                        for dx in -1_i64..=1 {
                            let (nx, ny) = (px as i64 + dx, py as i64 + dy);
                            if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                                continue;
                            }
                            let (nx, ny) = (nx as usize, ny as usize);
                            let ni = ny * w + nx;
                            if self.labels[ni] == 0
                                && f32::from(img.at(nx, ny)) > thr_at(&self.thresholds, nx, ny)
                            {
                                self.labels[ni] = label;
                                self.touched.push(ni as u32);
                                self.stack.push(ni as u32);
                            }
                        }
                    }
                }
                let (px, py) = (peak_index as usize % w, peak_index as usize / w);
                let na = f64::from(area);
                let (mx, my) = (m1x / na, m1y / na);
                // Pixels are unit squares: + 1/12 each way.
                let shape = elongation(
                    m2x / na - mx * mx + 1.0 / 12.0,
                    m2y / na - my * my + 1.0 / 12.0,
                    m2xy / na - mx * my,
                );
                self.blobs.push(Blob {
                    peak_index,
                    peak,
                    area,
                    tile_bg: self
                        .backgrounds
                        .get((py / t) * tx + px / t)
                        .copied()
                        .unwrap_or(0.0),
                    label,
                    elongation: shape,
                });
            }
        }
        self.stats.blobs = self.blobs.len();
    }

    /// Centroid, covariance and gates of one blob.
    fn measure_blob(
        &mut self,
        img: &Luma<'_>,
        amb: Option<&Luma<'_>>,
        b: &Blob,
    ) -> Option<Detection> {
        let cfg = self.config;
        let noise = cfg.noise;
        // The ambient frame's value and its variance at a pixel (zero
        // without one).
        let ambient = |x: usize, y: usize| -> (f64, f64) {
            amb.map_or((0.0, 0.0), |a| {
                let v = f64::from(a.at(x, y));
                (v, noise.variance(v))
            })
        };
        if b.area < cfg.min_area || b.area > cfg.max_area {
            self.stats.area += 1;
            return None;
        }
        let bg_sigma = noise.variance(f64::from(b.tile_bg)).sqrt();
        if f64::from(b.peak) - f64::from(b.tile_bg) < cfg.min_peak_sigmas * bg_sigma {
            self.stats.faint += 1;
            return None;
        }
        let w = img.width;
        let (mut cx, mut cy) = (
            (b.peak_index as usize % w) as f64,
            (b.peak_index as usize / w) as f64,
        );
        // Spot σ from the blob's area: a Gaussian of peak A above a
        // threshold T covers 2πσ² ln(A/T) pixels, ≥ 2πσ² for the dots worth
        // measuring, so this errs large (a wider window: safe). The windows
        // are fixed by it; the centroid is re-centred twice.
        let sigma = (f64::from(b.area) / (2.0 * core::f64::consts::PI))
            .sqrt()
            .clamp(0.8, 4.0);
        let h = (cfg.window_sigmas * sigma).ceil().clamp(3.0, 14.0) as i64;
        let hs = (SHAPE_SIGMAS * sigma).ceil().clamp(3.0, 10.0).min(h as f64) as i64;
        let mut result = None;
        for _ in 0..3 {
            let (ix, iy) = (cx.round() as i64, cy.round() as i64);
            let outer = h + RING;
            if ix - outer < 0
                || iy - outer < 0
                || ix + outer >= img.width as i64
                || iy + outer >= img.height as i64
            {
                self.stats.edge += 1;
                return None;
            }
            // Background plane b0 + gx·dx + gy·dy fitted to the ring (a
            // square ring about (ix, iy) is a symmetric design: the three
            // estimates decouple).
            let (mut ring_sum, mut ring_sx, mut ring_sy, mut ring_n) = (0.0, 0.0, 0.0, 0.0);
            let (mut ring_dxx, mut ring_dyy) = (0.0, 0.0);
            // The ring's level in `frame` and its ambient variance (for the
            // noise model).
            let (mut ring_on, mut ring_amb_var) = (0.0, 0.0);
            let mut crowded = false;
            for yy in (iy - outer)..=(iy + outer) {
                for xx in (ix - outer)..=(ix + outer) {
                    let (ux, uy) = (xx as usize, yy as usize);
                    let label = self.labels[uy * w + ux];
                    if label != 0 && label != b.label {
                        crowded = true;
                    }
                    let on_ring = (yy - iy).abs().max((xx - ix).abs()) > h;
                    if on_ring {
                        let (a, a_var) = ambient(ux, uy);
                        let on = f64::from(img.at(ux, uy));
                        ring_on += on;
                        ring_amb_var += a_var;
                        let v = on - a;
                        let (dx, dy) = ((xx - ix) as f64, (yy - iy) as f64);
                        ring_sum += v;
                        ring_sx += v * dx;
                        ring_sy += v * dy;
                        ring_dxx += dx * dx;
                        ring_dyy += dy * dy;
                        ring_n += 1.0;
                    }
                }
            }
            if crowded {
                self.stats.crowded += 1;
                return None;
            }
            let bg = ring_sum / ring_n;
            let level = ring_on / ring_n;
            let (gx, gy) = (ring_sx / ring_dxx, ring_sy / ring_dyy);
            let ring_var = noise.variance(level) + ring_amb_var / ring_n;
            let (var_b0, var_gx, var_gy) =
                (ring_var / ring_n, ring_var / ring_dxx, ring_var / ring_dyy);
            let (mut s, mut sx, mut sy) = (0.0, 0.0, 0.0);
            let mut saturated = false;
            for yy in (iy - h)..=(iy + h) {
                for xx in (ix - h)..=(ix + h) {
                    let v = img.at(xx as usize, yy as usize);
                    saturated |= v == 255;
                    let (a, _) = ambient(xx as usize, yy as usize);
                    let wgt = f64::from(v) - a - bg - gx * (xx - ix) as f64 - gy * (yy - iy) as f64;
                    s += wgt;
                    sx += wgt * xx as f64;
                    sy += wgt * yy as f64;
                }
            }
            if s <= 0.0 {
                self.stats.faint += 1;
                return None;
            }
            let (mx, my) = (sx / s, sy / s);
            let (mut mxx, mut myy, mut mxy) = (0.0, 0.0, 0.0);
            let (mut cxx, mut cyy, mut cxy) = (0.0, 0.0, 0.0);
            let mut sdd = 0.0;
            // Shape moments on a smaller window (less noise); they only
            // gate.
            let mut ss = 0.0;
            for yy in (iy - h)..=(iy + h) {
                for xx in (ix - h)..=(ix + h) {
                    let on = f64::from(img.at(xx as usize, yy as usize));
                    let (a, a_var) = ambient(xx as usize, yy as usize);
                    let v = on - a;
                    let (dx, dy) = (xx as f64 - mx, yy as f64 - my);
                    let wgt = v - bg - gx * (xx - ix) as f64 - gy * (yy - iy) as f64;
                    if (xx - ix).abs().max((yy - iy).abs()) <= hs {
                        mxx += wgt * dx * dx;
                        myy += wgt * dy * dy;
                        mxy += wgt * dx * dy;
                        ss += wgt;
                    }
                    let var = noise.variance(on) + a_var;
                    cxx += dx * dx * var;
                    cyy += dy * dy * var;
                    cxy += dx * dy * var;
                    sdd += ((xx - ix) * (xx - ix)) as f64;
                }
            }
            let n = ((2 * h + 1) * (2 * h + 1)) as f64;
            let (ox, oy) = (ix as f64 - mx, iy as f64 - my);
            let s2 = s * s;
            // Pixel noise, then the background plane's errors: b0 pulls the
            // centroid towards the window centre, gx (gy) shifts x (y) by
            // Σdx²/S per DN/px (Σdx² = Σdy² on a square window).
            let cov = Matrix2::new(
                (cxx + var_b0 * n * n * ox * ox + var_gx * sdd * sdd) / s2,
                (cxy + var_b0 * n * n * ox * oy) / s2,
                (cxy + var_b0 * n * n * ox * oy) / s2,
                (cyy + var_b0 * n * n * oy * oy + var_gy * sdd * sdd) / s2,
            );
            // Second moments of a pixel-integrated Gaussian: σ² + 1/12.
            if ss <= 0.0 {
                self.stats.faint += 1;
                return None;
            }
            let (a, c, bb) = (
                mxx / ss / SHAPE_VARIANCE - 1.0 / 12.0,
                myy / ss / SHAPE_VARIANCE - 1.0 / 12.0,
                mxy / ss / SHAPE_VARIANCE,
            );
            let tr = a + c;
            let disc = ((a - c) * (a - c) / 4.0 + bb * bb).sqrt();
            let (l1, l2) = (tr / 2.0 + disc, tr / 2.0 - disc);
            // Noise can make the weighted moments indefinite for a faint
            // spot: the area's estimate stands in.
            let new_sigma = if l2 > 0.0 && l1.is_finite() {
                (l1 * l2).sqrt().sqrt()
            } else {
                sigma
            };
            cx = mx;
            cy = my;
            result = Some((
                Detection {
                    centroid: Point2::new(mx, my),
                    covariance: cov,
                    peak: b.peak,
                    background: level,
                    flux: s,
                    sigma_px: new_sigma,
                    area: b.area,
                    saturated,
                },
                (l1 / l2).sqrt(),
            ));
            if (mx.round() as i64, my.round() as i64) == (ix, iy) {
                break;
            }
        }
        let (d, _) = result?;
        if b.elongation > cfg.max_elongation
            || d.sigma_px < cfg.sigma_range.0
            || d.sigma_px > cfg.sigma_range.1
            || !d.covariance.iter().all(|v| v.is_finite())
        {
            self.stats.shape += 1;
            return None;
        }
        Some(d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hotcell_hal::Timestamp;
    use hotcell_hal::camera::{FrameFormat, FrameMeta};

    /// Pixel-integrated Gaussian spots on a background (sloping with
    /// noise), with a deterministic LCG noise of the given model.
    pub(crate) fn synth(
        w: usize,
        h: usize,
        spots: &[(f64, f64, f64, f64)],
        noise: Option<(PixelNoise, u64)>,
    ) -> Vec<u8> {
        let mut acc = vec![0.0_f64; w * h];
        for y in 0..h {
            for x in 0..w {
                // Uneven exposure: a ramp, with noise only (rounding a
                // noiseless ramp to DN leaves a staircase that no
                // background model follows).
                let ramp = if noise.is_some() {
                    10.0 * x as f64 / w as f64 + 6.0 * y as f64 / h as f64
                } else {
                    0.0
                };
                acc[y * w + x] = 12.0 + ramp;
            }
        }
        let erf_cdf = |z: f64| 0.5 * (1.0 + erf(z / core::f64::consts::SQRT_2));
        for &(sx, sy, sigma, amp) in spots {
            let r = (5.0 * sigma).ceil() as i64;
            for yy in (sy.round() as i64 - r)..=(sy.round() as i64 + r) {
                for xx in (sx.round() as i64 - r)..=(sx.round() as i64 + r) {
                    if xx < 0 || yy < 0 || xx >= w as i64 || yy >= h as i64 {
                        continue;
                    }
                    let fx = erf_cdf((xx as f64 + 0.5 - sx) / sigma)
                        - erf_cdf((xx as f64 - 0.5 - sx) / sigma);
                    let fy = erf_cdf((yy as f64 + 0.5 - sy) / sigma)
                        - erf_cdf((yy as f64 - 0.5 - sy) / sigma);
                    acc[yy as usize * w + xx as usize] +=
                        amp * 2.0 * core::f64::consts::PI * sigma * sigma * fx * fy;
                }
            }
        }
        let mut state = noise.map_or(0, |(_, s)| s.wrapping_mul(6364136223846793005) | 1);
        let mut normal = || {
            // Irwin–Hall(12) − 6: a deterministic near-normal deviate.
            let mut s = 0.0;
            for _ in 0..12 {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                s += (state >> 11) as f64 / (1u64 << 53) as f64;
            }
            s - 6.0
        };
        acc.iter()
            .map(|&v| {
                let v = match noise {
                    Some((m, _)) => v + (m.variance(v) - 1.0 / 12.0).sqrt() * normal(),
                    None => v,
                };
                v.round().clamp(0.0, 255.0) as u8
            })
            .collect()
    }

    /// Abramowitz–Stegun 7.1.26 is too coarse for centroid tests; use the
    /// series/continued-fraction free Chebyshev fit of Numerical Recipes
    /// (erfc, |ε| < 1.2e-7).
    pub(crate) fn erf(x: f64) -> f64 {
        let z = x.abs();
        let t = 1.0 / (1.0 + 0.5 * z);
        let r = t
            * (-z * z - 1.265_512_23
                + t * (1.000_023_68
                    + t * (0.374_091_96
                        + t * (0.096_784_18
                            + t * (-0.186_288_06
                                + t * (0.278_868_07
                                    + t * (-1.135_203_98
                                        + t * (1.488_515_87
                                            + t * (-0.822_152_23 + t * 0.170_872_77)))))))))
                .exp();
        if x >= 0.0 { 1.0 - r } else { r - 1.0 }
    }

    pub(crate) fn frame(data: &[u8], w: u32, h: u32) -> Frame<'_> {
        Frame {
            meta: FrameMeta {
                stamp: Timestamp::from_nanos(0),
                sequence: 1,
                format: FrameFormat::packed(PixelFormat::Grey8, w, h),
                exposure: core::time::Duration::from_millis(2),
            },
            data,
        }
    }

    fn k(w: u32, h: u32) -> CameraIntrinsics {
        CameraIntrinsics::try_new(w, h, 500.0, 500.0, f64::from(w) / 2.0, f64::from(h) / 2.0)
            .unwrap()
    }

    #[test]
    fn centroids_are_unbiased_on_noiseless_spots() {
        let spots = [
            (20.3, 15.8, 1.2, 150.0),
            (60.55, 40.1, 1.0, 90.0),
            (90.0, 20.0, 2.0, 120.0),
            (33.71, 55.27, 1.4, 60.0),
        ];
        let img = synth(128, 72, &spots, None);
        let mut d = Detector::new(DetectorConfig::default());
        let found = d
            .detect(&frame(&img, 128, 72), &k(128, 72))
            .unwrap()
            .to_vec();
        assert_eq!(found.len(), spots.len(), "{:?}", d.stats());
        for s in &spots {
            let best = found
                .iter()
                .map(|f| (f.centroid - Point2::new(s.0, s.1)).norm())
                .fold(f64::INFINITY, f64::min);
            // Rounding to whole DN limits it (σ_q = √(Σdx²/12)/S, ≈ 0.01 px
            // here); the estimator's own bias is far below.
            assert!(best < 0.05, "spot {s:?}: error {best}");
        }
    }

    #[test]
    fn centroid_scatter_matches_predicted_covariance() {
        let noise = PixelNoise::default();
        let truth = (40.37, 30.61);
        let mut d = Detector::new(DetectorConfig::default());
        let (mut sum_chi2, mut n) = (0.0, 0);
        for seed in 0..300 {
            let img = synth(
                80,
                60,
                &[(truth.0, truth.1, 1.2, 120.0)],
                Some((noise, seed)),
            );
            let found = d.detect(&frame(&img, 80, 60), &k(80, 60)).unwrap().to_vec();
            assert_eq!(found.len(), 1, "{:?}", d.stats());
            let e = found[0].centroid - Point2::new(truth.0, truth.1);
            let chi2 = (e.transpose() * found[0].covariance.try_inverse().unwrap() * e)[0];
            sum_chi2 += chi2;
            n += 1;
        }
        // E[χ²₂] = 2.
        let mean = sum_chi2 / f64::from(n);
        assert!((1.6..2.5).contains(&mean), "mean χ² {mean}");
    }

    #[test]
    fn gates_reject_edge_faint_merged_and_streaks() {
        let mut spots = vec![
            (1.5, 30.0, 1.2, 150.0),  // cut by the left edge
            (40.0, 30.0, 1.2, 150.0), // good
            (70.0, 30.0, 1.2, 6.0),   // too faint
            (100.0, 30.0, 1.2, 150.0),
            (104.5, 30.5, 1.2, 150.0), // merged with the previous
        ];
        // A streak: many spots along a line.
        for i in 0..12 {
            spots.push((20.0 + f64::from(i) * 0.8, 55.0, 1.0, 120.0));
        }
        let img = synth(128, 72, &spots, None);
        let mut d = Detector::new(DetectorConfig::default());
        let found = d
            .detect(&frame(&img, 128, 72), &k(128, 72))
            .unwrap()
            .to_vec();
        assert_eq!(found.len(), 1, "{:?} {:?}", found, d.stats());
        assert!((found[0].centroid - Point2::new(40.0, 30.0)).norm() < 0.05);
        let st = d.stats();
        assert!(st.edge >= 1 && st.shape >= 1, "{st:?}");
    }

    #[test]
    fn bad_frames_are_refused_and_buffers_are_reused() {
        let img = synth(64, 48, &[(30.0, 20.0, 1.2, 100.0)], None);
        let mut d = Detector::new(DetectorConfig::default());
        assert!(matches!(
            d.detect(&frame(&img[..100], 64, 48), &k(64, 48)),
            Err(PerceptionError::InvalidFrame { .. })
        ));
        assert!(d.detect(&frame(&img, 64, 48), &k(32, 48)).is_err());
        let mut rgb = frame(&img, 64, 16);
        rgb.meta.format = FrameFormat::packed(PixelFormat::Rgb8, 64, 16);
        assert!(d.detect(&rgb, &k(64, 16)).is_err());
        assert_eq!(d.detect(&frame(&img, 64, 48), &k(64, 48)).unwrap().len(), 1);
        let cap = d.labels.capacity();
        assert_eq!(d.detect(&frame(&img, 64, 48), &k(64, 48)).unwrap().len(), 1);
        assert_eq!(d.labels.capacity(), cap);
        assert!(d.labels.iter().all(|&l| l == 0));
    }

    proptest::proptest! {
        #[test]
        fn any_spot_inside_is_found_where_it_is(x in 20.0_f64..76.0, y in 20.0_f64..52.0,
                                                sigma in 0.8_f64..2.0, amp in 90.0_f64..200.0) {
            let img = synth(96, 72, &[(x, y, sigma, amp)], None);
            let mut d = Detector::new(DetectorConfig::default());
            let found = d.detect(&frame(&img, 96, 72), &k(96, 72)).unwrap();
            proptest::prop_assert_eq!(found.len(), 1);
            let e = (found[0].centroid - Point2::new(x, y)).norm();
            // Rounding to whole DN: σ_q = √(Σdx²/12)/S per axis.
            let h = (3.5 * found[0].sigma_px).ceil();
            let sdx2 = (2.0 * h + 1.0) * h * (h + 1.0) * (2.0 * h + 1.0) / 3.0;
            let q = (sdx2 / 12.0).sqrt() / found[0].flux;
            proptest::prop_assert!(e < 4.0 * q + 2e-3, "error {} vs quantisation {}", e, q);
        }
    }
}
