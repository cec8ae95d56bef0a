//! Inspection (the paper's §III, the D&D state machine's first state): a
//! structured-light sensor on a pan/tilt unit scans its range until the
//! work piece is found and modelled.
//!
//! 1. **Pattern.** Views on a grid of pan/tilt directions over the search
//!    region (the unit's travel, or a part of it), visited as a square
//!    spiral from the start direction (the unit's current one by default):
//!    ring by ring of grid steps, each ring counter-clockwise from its
//!    lowest-pan, lowest-tilt corner. The step is the projected grid's
//!    angular field of view (its dots' spread in azimuth and elevation
//!    about the head, at pan = tilt = 0) times `1 − overlap`, so that
//!    neighbouring views overlap.
//! 2. **View.** Move, wait until the unit reports it has settled at the
//!    target, projector on, wait [`InspectionConfig::capture_delay`] (a
//!    frame exposed with the projector on), grab, projector off. The
//!    chain `base_from_cam` uses the unit's *measured* angles, known to
//!    [`SensorGeometry::angle_sigma`] (an encoder's quantisation): each
//!    view's model carries that uncertainty through the head's kinematics
//!    ([`SensorGeometry::chain_covariance`], [`fuse::base_covariance`]).
//! 3. **Depth unknown.** The pipe's depth is unknown, and a dot grid is
//!    unambiguous only over a depth window whose disparity spread is below
//!    one pitch ([`CorrespondenceConfig::unambiguous_range`]). The
//!    detections are matched in each window of a ladder covering the
//!    search depths (windows of `margin · pitch` disparity, overlapping by
//!    half), triangulated and fitted; the window whose fit keeps the most
//!    inliers is the view's hypothesis (ties: the lower normalised RMS).
//!    A labelling shifted by one dot (the alias of a neighbouring window)
//!    is a projective image of the surface (`X' = X/(1 + c·z)`): a cone or
//!    an elliptic cylinder, which the covariance-weighted cylinder fit
//!    explains worse (fewer inliers, larger normalised RMS).
//! 4. **Found.** The target is in view when the fit keeps at least
//!    [`InspectionConfig::min_inliers`] points, its normalised RMS is at
//!    most [`InspectionConfig::max_normalized_rms`] (1.2) and its radius lies in
//!    [`InspectionConfig::radius_range`]. Nothing of the pipe's pose is
//!    used: only the search region and the expected radius range.
//! 5. **Verified.** The unit is re-centred on the fitted pipe: the
//!    head's x axis at the axis point nearest the head, within the extent
//!    seen (where the surface faces the sensor, its depth spread
//!    smallest); the working range is set on the fitted cylinder's
//!    predicted visible surface (centred in inverse depth, as `hotcell
//!    measure` plans it) and the pipe measured again
//!    ([`InspectionConfig::final_frames`] frames fitted together; with
//!    [`InspectionConfig::ambient_frames`], each paired with a
//!    projector-off frame whose ambient light is subtracted from the
//!    centroids);
//!    repeated while the aim moves by more than
//!    [`InspectionConfig::recentre_tolerance`], at most
//!    [`InspectionConfig::recentre_views`] times. The re-measured model
//!    must agree with the found one within their covariances (the squared
//!    Mahalanobis distance of their five parameters,
//!    [`fuse::disagreement`], at most [`InspectionConfig::verify_gate`]);
//!    otherwise — or when no re-measurement is plausible — the find is
//!    rejected ([`ViewRecord::rejected`]) and the scan resumes at the next
//!    view.
//! 6. **Modelled.** [`InspectionConfig::fusion_views`] more views aimed
//!    along the axis (up to ± [`InspectionConfig::fusion_spread`] of the
//!    extent seen), each measured as the re-centred one; the views that
//!    agree with the model so far (the same gate) are fused with the
//!    re-centred view's by information weighting ([`fuse::fuse`]): their
//!    encoder errors and pixel noise are independent, so the chain's error
//!    that dominates one view averages down. The unit returns to the
//!    re-centred view, whose frame, chain and range map the result
//!    carries; the model is handed to the perceptual agent
//!    [`agents::pipe_model`].
//!
//! Errors: the whole pattern without a plausible cylinder is
//! [`InspectionError::NotFound`] (with the views scanned); a device error
//! propagates with its kind (the projector is switched off first).

use core::time::Duration;

use hotcell_hal::camera::{CameraCalibration, CameraIntrinsics, OwnedFrame};
use hotcell_hal::pantilt::{PanTilt, PanTiltLimits, PanTiltPair};
use hotcell_hal::projector::{BeamPattern, Projector};
use hotcell_hal::{Bounds, ErrorKind, Timestamp};
use nalgebra::{
    Isometry3, Matrix6, Matrix6x2, Point3, Translation3, UnitQuaternion, Vector3, Vector6,
};

use super::agents;
use super::correspond::{self, CorrespondenceConfig};
use super::cylinder::{self, WeightedPoint};
use super::detect::Detector;
use super::fuse;
use super::triangulate::{self, Observation};
use super::{CylinderMeasurement, Diagnostics, PerceptionConfig, PerceptionError};
use crate::pacer::Pacer;
use crate::teleauto::PipeModel;

/// Why inspection stopped without a model.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum InspectionError {
    /// The whole scan pattern was visited without a plausible cylinder.
    #[error("no cylinder of radius {:.3}–{:.3} m found in {views} views", radius_range.0, radius_range.1)]
    NotFound {
        /// Views scanned.
        views: usize,
        /// The radius range looked for, m.
        radius_range: (f64, f64),
    },
    /// The pan/tilt unit did not report settled at a view's target in time.
    #[error("pan/tilt unit not settled at ({pan:.4}, {tilt:.4}) rad after {waited:?}")]
    NotSettled {
        /// The target's pan, rad.
        pan: f64,
        /// The target's tilt, rad.
        tilt: f64,
        /// How long it was waited for.
        waited: Duration,
    },
    /// A configuration value is unusable.
    #[error("invalid inspection {what}: {reason}")]
    InvalidParameter {
        /// Which value.
        what: &'static str,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// A device failed.
    #[error("{device}: {kind}")]
    Device {
        /// `"pan/tilt"`, `"camera"` or `"projector"`.
        device: &'static str,
        /// The error's kind.
        kind: ErrorKind,
        /// The device's error.
        #[source]
        source: Box<dyn core::error::Error + Send + Sync>,
    },
    /// The perception chain refused its input in a way no view can fix (a
    /// bad frame format, non-finite intrinsics).
    #[error("perception")]
    Perception(#[from] PerceptionError),
}

impl InspectionError {
    /// The portable classification: not found is
    /// [`ErrorKind::InvalidData`] (nothing plausible was seen), not settled
    /// [`ErrorKind::Timeout`], a device error its own kind.
    #[must_use]
    pub const fn kind(&self) -> ErrorKind {
        match self {
            Self::NotFound { .. } => ErrorKind::InvalidData,
            Self::NotSettled { .. } => ErrorKind::Timeout,
            Self::InvalidParameter { .. } => ErrorKind::InvalidCommand,
            Self::Device { kind, .. } => *kind,
            Self::Perception(e) => e.kind(),
        }
    }
}

impl hotcell_hal::Error for InspectionError {
    fn kind(&self) -> ErrorKind {
        Self::kind(self)
    }
}

fn device<E>(device: &'static str) -> impl FnOnce(E) -> InspectionError
where
    E: hotcell_hal::Error + Send + Sync + 'static,
{
    move |e| InspectionError::Device {
        device,
        kind: e.kind(),
        source: Box::new(e),
    }
}

/// Where the structured-light sensor is: a camera and a projector on a
/// pan/tilt head. The head frame is x forward, z up at pan = tilt = 0; pan
/// turns about the mount's z, tilt about the panned y (positive tilt looks
/// down), the head `head_height` above the mount:
/// `mount_from_head = Tz(h) · Rz(pan) · Ry(tilt)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorGeometry {
    /// The unit's base in the robot base frame (fixed during the scan).
    pub base_from_mount: Isometry3<f64>,
    /// Height of the tilt axis above the mount, m.
    pub head_height: f64,
    /// The camera's optical frame on the head.
    pub head_from_cam: Isometry3<f64>,
    /// The projector's optical frame on the head.
    pub head_from_projector: Isometry3<f64>,
    /// The standard deviation of the unit's reported angles about the
    /// actual ones, per axis, rad (a quantising encoder: count/√12; zero:
    /// exact). It enters each measurement's covariance through
    /// [`SensorGeometry::chain_covariance`].
    pub angle_sigma: PanTiltPair,
}

impl SensorGeometry {
    /// The head on the unit's base at `a`.
    #[must_use]
    pub fn mount_from_head(&self, a: PanTiltPair) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.0, 0.0, self.head_height),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a.pan)
                * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), a.tilt),
        )
    }

    /// The paper's B1toC1 at the unit's angles `a`.
    #[must_use]
    pub fn base_from_cam(&self, a: PanTiltPair) -> Isometry3<f64> {
        self.base_from_mount * self.mount_from_head(a) * self.head_from_cam
    }

    /// How the chain `base_from_cam(a)` moves with the angles: the columns
    /// are the right perturbation `(t, ω)` (camera frame, m and rad, per
    /// rad) of a pan and of a tilt change. Pan turns the head about the
    /// mount's z through the head's origin, tilt about the panned y; a turn
    /// by `Δ` about the unit axis `u` through `q` (base frame) moves the
    /// camera by `t = Δ Rᵀ(u × (p − q))`, `ω = Δ Rᵀu` (`R`, `p`: the
    /// camera's rotation and origin in the base frame).
    #[must_use]
    pub fn chain_jacobian(&self, a: PanTiltPair) -> Matrix6x2<f64> {
        let base_from_head = self.base_from_mount * self.mount_from_head(a);
        let cam = base_from_head * self.head_from_cam;
        let q = base_from_head * Point3::origin();
        let p = cam * Point3::origin();
        let twist = |u: Vector3<f64>| {
            let t = cam.rotation.inverse() * u.cross(&(p - q));
            let w = cam.rotation.inverse() * u;
            Vector6::new(t.x, t.y, t.z, w.x, w.y, w.z)
        };
        let pan = twist(self.base_from_mount.rotation * Vector3::z());
        let tilt = twist(base_from_head.rotation * Vector3::y());
        Matrix6x2::from_columns(&[pan, tilt])
    }

    /// The covariance of the chain's right perturbation at the angles `a`
    /// from the angles' [`SensorGeometry::angle_sigma`] (independent per
    /// axis).
    #[must_use]
    pub fn chain_covariance(&self, a: PanTiltPair) -> Matrix6<f64> {
        let j = self.chain_jacobian(a);
        let s = nalgebra::Matrix2::from_diagonal(&nalgebra::Vector2::new(
            self.angle_sigma.pan.powi(2),
            self.angle_sigma.tilt.powi(2),
        ));
        j * s * j.transpose()
    }

    /// The projector in the camera frame.
    #[must_use]
    pub fn cam_from_projector(&self) -> Isometry3<f64> {
        self.head_from_cam.inverse() * self.head_from_projector
    }

    /// The angles that point the head's x axis at `target` (base frame),
    /// clamped to `limits`; `None` for a non-finite target.
    #[must_use]
    pub fn aim_at(&self, target: &Point3<f64>, limits: &PanTiltLimits) -> Option<PanTiltPair> {
        let d = self.base_from_mount.inverse() * target - Point3::new(0.0, 0.0, self.head_height);
        let pan = limits.pan.clamp(d.y.atan2(d.x))?;
        let tilt = limits.tilt.clamp((-d.z).atan2(d.x.hypot(d.y)))?;
        Some(PanTiltPair::new(pan, tilt))
    }
}

/// Inspection parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InspectionConfig {
    /// The pan range scanned, rad (within the unit's; `None`: all of it).
    pub pan: Option<Bounds>,
    /// The tilt range scanned, rad (within the unit's; `None`: all of it).
    pub tilt: Option<Bounds>,
    /// Where the spiral starts (`None`: the unit's current direction).
    pub start: Option<PanTiltPair>,
    /// The depths searched (camera z), m.
    pub depth_range: (f64, f64),
    /// The radii accepted as the target, m.
    pub radius_range: (f64, f64),
    /// Overlap of neighbouring views, a fraction of the grid's field of
    /// view in `[0, 0.9]`.
    pub overlap: f64,
    /// Each depth window's disparity spread, a fraction of one dot pitch
    /// (< 1).
    pub ambiguity_margin: f64,
    /// Fewest fit inliers for the target to count as found.
    pub min_inliers: usize,
    /// Largest normalised RMS of the fit for the target to count as found.
    pub max_normalized_rms: f64,
    /// Most views visited (the pattern is cut there).
    pub max_views: usize,
    /// How close to its target the unit must be, rad.
    pub settle_tolerance: f64,
    /// How long to wait for the unit to settle at each view.
    pub settle_timeout: Duration,
    /// The polling period while waiting.
    pub poll: Duration,
    /// Between switching the projector on and grabbing.
    pub capture_delay: Duration,
    /// Most views re-centring on the found pipe (at least one is taken
    /// when > 0).
    pub recentre_views: usize,
    /// Re-centring stops when the aim moves less than this, rad.
    pub recentre_tolerance: f64,
    /// Frames grabbed at each re-centred view and fitted together (≥ 1).
    pub final_frames: usize,
    /// Whether each of those frames is paired with one taken with the
    /// projector off, whose light (ambient shading, the pipe's silhouette
    /// against what is behind it) is subtracted pixel by pixel from the
    /// dots' centroids ([`Detector::detect_with_ambient`]). Without it the
    /// centroids rest on a background plane fitted around each spot, which
    /// is wrong where the shading curves or steps — near the silhouettes,
    /// the same in every frame and every view: a systematic error of the
    /// model that fusion would not average down (on the reference pipe
    /// scanned from `sl-base`, −0.023 mm of radius on average, 0.6 of the
    /// fused σ; on noiseless frames of the pipe across the view at the
    /// stand-off, 0.09 mm RMS per view, 0.006 mm with the ambient frame).
    /// The price is the ambient frame's pixel noise (σ_r ≈ 1.3× per view)
    /// and one more frame per final frame. Off by default: with it the
    /// scanned model's reported radius σ is ≈ 20 % larger than its RMS
    /// error (RMS err/σ 0.77–0.83 over 40 seeds, against 1.12 without, the
    /// bias included), which is not understood yet.
    pub ambient_frames: bool,
    /// Largest disagreement (squared Mahalanobis distance of the models'
    /// five parameters, [`fuse::disagreement`]) of the re-measured model
    /// from the found one for the find to stand, and of each fusion view
    /// from the model so far for it to be fused. χ² with 5 degrees of
    /// freedom when the covariances are right: 20.5 is its 99.9 %
    /// quantile.
    pub verify_gate: f64,
    /// Views taken after re-centring, aimed along the found axis, whose
    /// models are fused with the re-centred view's (0: the re-centred view
    /// alone).
    pub fusion_views: usize,
    /// How far along the axis the fusion views aim from the re-centred
    /// one, a fraction of the extent seen (at most ± this).
    pub fusion_spread: f64,
    /// The perception chain (its correspondence depth window is set per
    /// view).
    pub perception: PerceptionConfig,
}

impl Default for InspectionConfig {
    fn default() -> Self {
        Self {
            pan: None,
            tilt: None,
            start: None,
            depth_range: (0.4, 2.0),
            radius_range: (0.03, 0.6),
            overlap: 0.3,
            ambiguity_margin: 0.9,
            min_inliers: 40,
            max_normalized_rms: 1.2,
            max_views: 400,
            settle_tolerance: 2e-3,
            settle_timeout: Duration::from_secs(5),
            poll: Duration::from_millis(10),
            capture_delay: Duration::from_millis(40),
            recentre_views: 3,
            recentre_tolerance: 0.02,
            final_frames: 4,
            ambient_frames: false,
            verify_gate: 20.5,
            fusion_views: 4,
            fusion_spread: 0.25,
            perception: PerceptionConfig::default(),
        }
    }
}

impl InspectionConfig {
    fn check(&self) -> Result<(), InspectionError> {
        let bad = |what, reason| Err(InspectionError::InvalidParameter { what, reason });
        let (z0, z1) = self.depth_range;
        if !(z0.is_finite() && z1.is_finite() && z0 > 0.0 && z1 > z0) {
            return bad("depth range", "must be finite, positive and ordered");
        }
        let (r0, r1) = self.radius_range;
        if !(r0.is_finite() && r1.is_finite() && r0 > 0.0 && r1 >= r0) {
            return bad("radius range", "must be finite, positive and ordered");
        }
        if !(0.0..=0.9).contains(&self.overlap) {
            return bad("overlap", "must be in [0, 0.9]");
        }
        if !(self.ambiguity_margin > 0.0 && self.ambiguity_margin < 1.0) {
            return bad("ambiguity margin", "must be in (0, 1)");
        }
        if !(self.max_normalized_rms.is_finite() && self.max_normalized_rms > 0.0) {
            return bad("max normalised RMS", "must be positive");
        }
        if !(self.settle_tolerance.is_finite() && self.settle_tolerance > 0.0) {
            return bad("settle tolerance", "must be finite and positive");
        }
        if !(self.recentre_tolerance >= 0.0 && self.recentre_tolerance.is_finite()) {
            return bad("re-centre tolerance", "must be finite and ≥ 0");
        }
        if !(self.verify_gate.is_finite() && self.verify_gate > 0.0) {
            return bad("verification gate", "must be finite and positive");
        }
        if !(self.fusion_spread.is_finite() && (0.0..=0.5).contains(&self.fusion_spread)) {
            return bad("fusion spread", "must be in [0, 0.5]");
        }
        if self.poll.is_zero() || self.max_views == 0 || self.final_frames == 0 {
            return bad("poll period or view count", "must be positive");
        }
        Ok(())
    }
}

/// One view of the scan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewRecord {
    /// The commanded direction, rad.
    pub target: PanTiltPair,
    /// The unit's measured angles at the capture, rad.
    pub measured: PanTiltPair,
    /// Dots detected.
    pub detections: usize,
    /// The best hypothesis: (depth window, inliers, radius, normalised
    /// RMS), when any window gave a fit.
    pub best: Option<ViewFit>,
    /// Whether the target counted as found in this view.
    pub found: bool,
    /// The found model's disagreement with its re-measurement
    /// ([`fuse::disagreement`]), when it was found and re-measured.
    pub verification: Option<f64>,
    /// Whether the find was rejected (no plausible re-measurement, or one
    /// disagreeing beyond [`InspectionConfig::verify_gate`]) and the scan
    /// resumed.
    pub rejected: bool,
}

/// A view's best cylinder hypothesis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewFit {
    /// The correspondence window, m.
    pub depth_range: (f64, f64),
    /// Points the fit kept.
    pub inliers: usize,
    /// The fitted radius, m.
    pub radius: f64,
    /// Its normalised RMS.
    pub normalized_rms: f64,
}

/// What inspection found.
#[derive(Debug, Clone)]
pub struct Inspection {
    /// The final measurement (robot base frame).
    pub measurement: CylinderMeasurement,
    /// The perceptual agent's model of it ([`agents::pipe_model`]).
    pub pipe: PipeModel,
    /// The chain of the final measurement.
    pub base_from_cam: Isometry3<f64>,
    /// The unit's measured angles at the final capture, rad.
    pub pan_tilt: PanTiltPair,
    /// The final measurement's correspondence window, m.
    pub depth_range: (f64, f64),
    /// The predicted depth of the fitted surface in the final view, m.
    pub predicted_depth: (f64, f64),
    /// The final view's first frame.
    pub frame: OwnedFrame,
    /// How many of the measurement's range points come from `frame` (the
    /// first ones; the rest are the view's other frames').
    pub frame_points: usize,
    /// The camera's intrinsics.
    pub intrinsics: CameraIntrinsics,
    /// The perception configuration of the final measurement.
    pub perception: PerceptionConfig,
    /// Every scan view, in order (the re-centred and fusion views not
    /// included).
    pub views: Vec<ViewRecord>,
    /// Views taken after the finding one: re-centring on the fitted pipe,
    /// then the fusion views.
    pub final_views: usize,
    /// Whether the final measurement is a re-centred view's (`false`: the
    /// finding view's, no re-centred one was plausible).
    pub recentred: bool,
    /// When the scan started and ended (the pacer's clock).
    pub started: Timestamp,
    /// When the scan ended.
    pub finished: Timestamp,
}

impl Inspection {
    /// Time spent, from the first move to the final frame.
    #[must_use]
    pub fn duration(&self) -> Duration {
        self.finished.saturating_since(self.started)
    }
}

/// The angle between neighbouring dots at the grid's centre, rad.
#[must_use]
pub fn pitch(pattern: &BeamPattern) -> f64 {
    let (r, c) = (pattern.rows() / 2, pattern.cols() / 2);
    match (
        pattern.dot(r, c),
        pattern.dot(r, c + 1).or(pattern.dot(r, c.wrapping_sub(1))),
    ) {
        (Some(a), Some(b)) => a.ray.angle(&b.ray),
        _ => 0.0,
    }
}

/// The grid's angular spread about the head at pan = tilt = 0: (azimuth,
/// elevation), rad.
#[must_use]
pub fn field_of_view(pattern: &BeamPattern, head_from_projector: &Isometry3<f64>) -> (f64, f64) {
    let (mut az, mut el) = (
        (f64::INFINITY, f64::NEG_INFINITY),
        (f64::INFINITY, f64::NEG_INFINITY),
    );
    for d in pattern.dots() {
        let v = head_from_projector.rotation * d.ray.into_inner();
        let a = v.y.atan2(v.x);
        let e = v.z.atan2(v.x.hypot(v.y));
        az = (az.0.min(a), az.1.max(a));
        el = (el.0.min(e), el.1.max(e));
    }
    ((az.1 - az.0).max(0.0), (el.1 - el.0).max(0.0))
}

/// The scan's directions: a grid of `step` over `pan` × `tilt` through
/// `start`, the outermost nodes clamped onto the region's edges, as a
/// square spiral from `start` (ring by ring, each counter-clockwise from
/// its lowest corner), duplicates dropped, at most `max` of them.
#[must_use]
pub fn scan_pattern(
    pan: Bounds,
    tilt: Bounds,
    start: PanTiltPair,
    step: (f64, f64),
    max: usize,
) -> Vec<PanTiltPair> {
    let s = PanTiltPair::new(
        pan.clamp(start.pan).unwrap_or(pan.mid()),
        tilt.clamp(start.tilt).unwrap_or(tilt.mid()),
    );
    let reach = |lo: f64, hi: f64, x: f64, st: f64| -> (i64, i64) {
        if st > 0.0 && st.is_finite() {
            (
                -(((x - lo) / st).ceil() as i64),
                ((hi - x) / st).ceil() as i64,
            )
        } else {
            (0, 0)
        }
    };
    let (i0, i1) = reach(pan.min(), pan.max(), s.pan, step.0);
    let (j0, j1) = reach(tilt.min(), tilt.max(), s.tilt, step.1);
    let rings = i0.abs().max(i1).max(j0.abs()).max(j1);
    let node = |i: i64, j: i64| {
        PanTiltPair::new(
            pan.clamp(s.pan + i as f64 * step.0).unwrap_or(s.pan),
            tilt.clamp(s.tilt + j as f64 * step.1).unwrap_or(s.tilt),
        )
    };
    let mut out: Vec<PanTiltPair> = Vec::new();
    let push = |i: i64, j: i64, out: &mut Vec<PanTiltPair>| {
        if (i0..=i1).contains(&i) && (j0..=j1).contains(&j) && out.len() < max {
            let p = node(i, j);
            if !out.contains(&p) {
                out.push(p);
            }
        }
    };
    push(0, 0, &mut out);
    for k in 1..=rings {
        // Counter-clockwise from (−k, −k): bottom edge, right, top, left.
        for i in -k..k {
            push(i, -k, &mut out);
        }
        for j in -k..k {
            push(k, j, &mut out);
        }
        for i in (-k + 1..=k).rev() {
            push(i, k, &mut out);
        }
        for j in (-k + 1..=k).rev() {
            push(-k, j, &mut out);
        }
    }
    out
}

/// The ladder of correspondence windows over `depth` for a sensor of
/// `baseline` and `pitch`: each spans `margin · pitch` of disparity,
/// consecutive ones overlap by half.
#[must_use]
pub fn depth_windows(depth: (f64, f64), baseline: f64, pitch: f64, margin: f64) -> Vec<(f64, f64)> {
    let width = margin * pitch / baseline; // in inverse depth, 1/m
    let (inv_near, inv_far) = (1.0 / depth.0, 1.0 / depth.1);
    if !(width > 0.0 && width.is_finite() && inv_near > inv_far) {
        return Vec::new();
    }
    let mut out = Vec::new();
    let mut hi = inv_near;
    loop {
        let lo = hi - width;
        let far = if lo > 0.0 { 1.0 / lo } else { f64::INFINITY };
        out.push((1.0 / hi, far));
        if lo <= inv_far || out.len() > 10_000 {
            break;
        }
        hi -= 0.5 * width;
    }
    out
}

/// The predicted depth span of `cyl` (camera frame) over the dots of
/// `pattern` that hit it facing the camera, within `depth`; `None` when no
/// dot does.
fn predicted_surface(
    cyl: &cylinder::Cylinder,
    pattern: &BeamPattern,
    cam_from_projector: &Isometry3<f64>,
    depth: (f64, f64),
) -> Option<(f64, f64)> {
    let o = cam_from_projector * Point3::origin();
    let a = cyl.axis_dir.into_inner();
    let (mut zmin, mut zmax) = (f64::INFINITY, f64::NEG_INFINITY);
    for dot in pattern.dots() {
        let d = cam_from_projector.rotation * dot.ray.into_inner();
        // |(o + s d − c) × a|² = r²
        let w = o - cyl.axis_point;
        let (wp, dp) = (w - a * w.dot(&a), d - a * d.dot(&a));
        let (qa, qb, qc) = (
            dp.dot(&dp),
            2.0 * wp.dot(&dp),
            wp.dot(&wp) - cyl.radius.powi(2),
        );
        let disc = qb * qb - 4.0 * qa * qc;
        if qa <= 0.0 || disc <= 0.0 {
            continue;
        }
        let s = (-qb - disc.sqrt()) / (2.0 * qa);
        let p = o + d * s;
        if s <= 0.0 || cyl.normal_at(&p).dot(&(-p.coords)) <= 0.0 {
            continue;
        }
        if p.z >= depth.0 && p.z <= depth.1 {
            zmin = zmin.min(p.z);
            zmax = zmax.max(p.z);
        }
    }
    (zmin <= zmax).then_some((zmin, zmax))
}

/// The working range for a surface predicted at `z` (m): centred in
/// inverse depth when its disparity spread fits `margin · pitch`, from the
/// front surface back otherwise (the far part is then lost, not aliased).
#[must_use]
pub fn working_range(z: (f64, f64), baseline: f64, pitch: f64, margin: f64) -> (f64, f64) {
    let budget = margin * pitch;
    let spread = baseline * (1.0 / z.0 - 1.0 / z.1);
    let inv_mid = if spread <= budget {
        0.5 * (1.0 / z.0 + 1.0 / z.1)
    } else {
        1.0 / z.0 - 0.5 * budget / baseline
    };
    CorrespondenceConfig::unambiguous_range(1.0 / inv_mid, baseline, pitch, margin)
}

/// The pan/tilt scanner with its reusable perception buffers.
#[derive(Debug, Clone)]
pub struct Scanner {
    config: InspectionConfig,
    detector: Detector,
}

struct Grab {
    frame: OwnedFrame,
    measured: PanTiltPair,
}

/// What every view of one inspection shares.
struct Context<'a> {
    geometry: &'a SensorGeometry,
    pattern: &'a BeamPattern,
    cam_from_projector: Isometry3<f64>,
    baseline: f64,
    pitch: f64,
    intrinsics: &'a CameraIntrinsics,
    limits: PanTiltLimits,
}

/// A view's plausible cylinder, before it is verified.
struct Found {
    measurement: CylinderMeasurement,
    window: (f64, f64),
    grab: Grab,
    base_from_cam: Isometry3<f64>,
    target: PanTiltPair,
}

/// A modelled pipe (or one re-centred view of it).
struct Modelled {
    measurement: CylinderMeasurement,
    grab: Grab,
    base_from_cam: Isometry3<f64>,
    depth_range: (f64, f64),
    predicted_depth: (f64, f64),
    perception: PerceptionConfig,
    frame_points: usize,
    final_views: usize,
    recentred: bool,
}

/// A cylinder fit and the depth window (near, far), m, it came from.
type WindowFit = (CylinderMeasurement, (f64, f64));

impl Scanner {
    /// A scanner with `config`.
    ///
    /// # Errors
    /// [`InspectionError::InvalidParameter`] for a refused configuration.
    pub fn new(config: InspectionConfig) -> Result<Self, InspectionError> {
        config.check()?;
        Ok(Self {
            config,
            detector: Detector::new(config.perception.detect),
        })
    }

    /// The configuration.
    #[must_use]
    pub const fn config(&self) -> &InspectionConfig {
        &self.config
    }

    /// Scans with the sensor (`pan_tilt`, `camera`, `projector` at
    /// `geometry`) until a cylinder of the configured radius range is
    /// found, re-centres on it and measures it; time advances through
    /// `pacer`. The projector is off when this returns.
    ///
    /// # Errors
    /// [`InspectionError::NotFound`] after the whole pattern;
    /// [`InspectionError::NotSettled`] when the unit does not reach a view;
    /// [`InspectionError::Device`] for a device error;
    /// [`InspectionError::Perception`] for a frame the chain cannot read.
    pub fn inspect<P, C, J, K>(
        &mut self,
        geometry: &SensorGeometry,
        pan_tilt: &mut P,
        camera: &mut C,
        projector: &mut J,
        pacer: &mut K,
    ) -> Result<Inspection, InspectionError>
    where
        P: PanTilt,
        P::Error: Send + Sync + 'static,
        C: CameraCalibration,
        C::Error: Send + Sync + 'static,
        J: Projector,
        J::Error: Send + Sync + 'static,
        K: Pacer,
    {
        let cfg = self.config;
        let limits = pan_tilt.limits();
        let region =
            |r: Option<Bounds>, unit: Bounds| r.and_then(|r| r.intersect(&unit)).unwrap_or(unit);
        let (pan, tilt) = (region(cfg.pan, limits.pan), region(cfg.tilt, limits.tilt));
        let start = match cfg.start {
            Some(s) if s.is_finite() => s,
            _ => pan_tilt.state().map_err(device("pan/tilt"))?.position,
        };
        let sigma = geometry.angle_sigma;
        if !(sigma.is_finite() && sigma.pan >= 0.0 && sigma.tilt >= 0.0) {
            return Err(InspectionError::InvalidParameter {
                what: "sensor",
                reason: "the pan/tilt angle σ must be finite and ≥ 0",
            });
        }
        let pattern = projector.pattern().clone();
        let cam_from_projector = geometry.cam_from_projector();
        let baseline = cam_from_projector.translation.vector.norm();
        let pitch = pitch(&pattern);
        if !(baseline > 0.0 && pitch > 0.0) {
            return Err(InspectionError::InvalidParameter {
                what: "sensor",
                reason: "the camera–projector baseline and the grid pitch must be positive",
            });
        }
        let fov = field_of_view(&pattern, &geometry.head_from_projector);
        let step = ((1.0 - cfg.overlap) * fov.0, (1.0 - cfg.overlap) * fov.1);
        let views = scan_pattern(pan, tilt, start, step, cfg.max_views);
        let windows = depth_windows(cfg.depth_range, baseline, pitch, cfg.ambiguity_margin);
        let intrinsics = camera.intrinsics();
        let started = pacer.now();
        let mut records: Vec<ViewRecord> = Vec::with_capacity(views.len());
        let ctx = Context {
            geometry,
            pattern: &pattern,
            cam_from_projector,
            baseline,
            pitch,
            intrinsics: &intrinsics,
            limits,
        };
        for target in views {
            let grab = self.grab(target, pan_tilt, camera, projector, pacer)?;
            let base_from_cam = geometry.base_from_cam(grab.measured);
            let chain = geometry.chain_covariance(grab.measured);
            let (best, detections) = self.best_fit(
                &grab.frame,
                &intrinsics,
                &pattern,
                &cam_from_projector,
                (&base_from_cam, &chain),
                &windows,
            )?;
            let plausible = best.as_ref().is_some_and(|(m, _)| self.plausible(m));
            records.push(ViewRecord {
                target,
                measured: grab.measured,
                detections,
                best: best.as_ref().map(|(m, w)| ViewFit {
                    depth_range: *w,
                    inliers: m.points_used,
                    radius: m.radius,
                    normalized_rms: m.diagnostics.normalized_rms,
                }),
                found: plausible,
                verification: None,
                rejected: false,
            });
            let (true, Some((m, window))) = (plausible, best) else {
                continue;
            };
            let found = Found {
                measurement: m,
                window,
                grab,
                base_from_cam,
                target,
            };
            let (modelled, verification) =
                self.model(&ctx, found, pan_tilt, camera, projector, pacer)?;
            if let Some(r) = records.last_mut() {
                r.verification = verification;
                r.rejected = modelled.is_none();
            }
            let Some(md) = modelled else {
                continue;
            };
            let finished = pacer.now();
            let pipe = agents::pipe_model(&md.measurement).map_err(|_| {
                InspectionError::InvalidParameter {
                    what: "measurement",
                    reason: "the fitted cylinder is not a usable pipe model",
                }
            })?;
            return Ok(Inspection {
                measurement: md.measurement,
                pipe,
                base_from_cam: md.base_from_cam,
                pan_tilt: md.grab.measured,
                depth_range: md.depth_range,
                predicted_depth: md.predicted_depth,
                frame: md.grab.frame,
                intrinsics,
                perception: md.perception,
                views: records,
                frame_points: md.frame_points,
                final_views: md.final_views,
                recentred: md.recentred,
                started,
                finished,
            });
        }
        Err(InspectionError::NotFound {
            views: records.len(),
            radius_range: cfg.radius_range,
        })
    }

    /// Models a found pipe: re-centres on it and measures it again, until
    /// the aim settles; verifies the re-measured model against the found
    /// one (their disagreement within [`InspectionConfig::verify_gate`]);
    /// then measures it from [`InspectionConfig::fusion_views`] more views
    /// along its axis and fuses the agreeing ones with the re-centred
    /// view's ([`fuse::fuse`]). `None` when the find is rejected, with the
    /// disagreement found (when one could be stated).
    #[allow(clippy::too_many_lines)]
    fn model<P, C, J, K>(
        &mut self,
        ctx: &Context<'_>,
        found: Found,
        pan_tilt: &mut P,
        camera: &mut C,
        projector: &mut J,
        pacer: &mut K,
    ) -> Result<(Option<Modelled>, Option<f64>), InspectionError>
    where
        P: PanTilt,
        P::Error: Send + Sync + 'static,
        C: CameraCalibration,
        C::Error: Send + Sync + 'static,
        J: Projector,
        J::Error: Send + Sync + 'static,
        K: Pacer,
    {
        let cfg = self.config;
        let geometry = ctx.geometry;
        let found_depth = predicted_surface(
            &found.measurement.camera_fit.cylinder,
            ctx.pattern,
            &ctx.cam_from_projector,
            cfg.depth_range,
        )
        .unwrap_or(found.window);
        // Re-centre on the fitted pipe and measure again, until the aim
        // settles: the head's x axis at the axis point nearest the head,
        // within the middle half of the extent seen (each aim stays on pipe
        // seen, away from an end it may not know of).
        let head = geometry.base_from_mount * Point3::new(0.0, 0.0, geometry.head_height);
        let mut pc = cfg.perception;
        pc.correspond.depth_range = found.window;
        let mut current = Modelled {
            frame_points: found.measurement.points.len(),
            measurement: found.measurement.clone(),
            grab: found.grab,
            base_from_cam: found.base_from_cam,
            depth_range: found.window,
            predicted_depth: found_depth,
            perception: pc,
            final_views: 0,
            recentred: false,
        };
        let mut current_target = found.target;
        while current.final_views < cfg.recentre_views {
            let cm = &current.measurement;
            let a = cm.axis_dir.into_inner();
            let t = (head - cm.axis_point)
                .dot(&a)
                .clamp(-0.25 * cm.extent, 0.25 * cm.extent);
            let Some(aim) = geometry.aim_at(&(cm.axis_point + a * t), &ctx.limits) else {
                break;
            };
            let moved = (aim.pan - current_target.pan)
                .abs()
                .max((aim.tilt - current_target.tilt).abs());
            if current.final_views > 0 && moved < cfg.recentre_tolerance {
                break;
            }
            current.final_views += 1;
            let Some(view) = self.measure_view(ctx, cm, aim, pan_tilt, camera, projector, pacer)?
            else {
                break;
            };
            current = Modelled {
                final_views: current.final_views,
                recentred: true,
                ..view
            };
            current_target = aim;
        }
        // Verification: the re-measured model must agree with the found one.
        let mut verification = None;
        if cfg.recentre_views > 0 {
            if !current.recentred {
                return Ok((None, None));
            }
            verification = fuse::disagreement(&found.measurement, &current.measurement);
            if !verification.is_some_and(|d| d <= cfg.verify_gate) {
                return Ok((None, verification));
            }
        }
        // More views along the axis (independent encoder errors and pixel
        // noise), each kept when it agrees with the model so far, fused
        // with the re-centred view's (its range map and frame are the
        // result's).
        let mut models: Vec<CylinderMeasurement> = Vec::new();
        let mut fused = current.measurement.clone();
        let n = cfg.fusion_views;
        for k in 0..n {
            let cm = &current.measurement;
            let a = cm.axis_dir.into_inner();
            let t = (head - cm.axis_point)
                .dot(&a)
                .clamp(-0.25 * cm.extent, 0.25 * cm.extent);
            let sign = if k % 2 == 0 { -1.0 } else { 1.0 };
            let rings = n.div_ceil(2).max(1) as f64;
            let mag = 1.0 - (k / 2) as f64 / rings;
            let offset = sign * mag * cfg.fusion_spread * cm.extent;
            let Some(aim) = geometry.aim_at(&(cm.axis_point + a * (t + offset)), &ctx.limits)
            else {
                continue;
            };
            current.final_views += 1;
            let Some(view) =
                self.measure_view(ctx, &fused, aim, pan_tilt, camera, projector, pacer)?
            else {
                continue;
            };
            if !fuse::disagreement(&fused, &view.measurement).is_some_and(|d| d <= cfg.verify_gate)
            {
                continue;
            }
            models.push(view.measurement);
            let mut all = models.clone();
            all.push(current.measurement.clone());
            if let Ok(f) = fuse::fuse(&all) {
                fused = f;
            } else {
                models.pop();
            }
        }
        // Back to the re-centred view, whose frame and chain the result
        // carries.
        if n > 0 {
            self.settle(current_target, pan_tilt, pacer)?;
        }
        current.measurement = fused;
        Ok((Some(current), verification))
    }

    /// Aims at `aim`, grabs [`InspectionConfig::final_frames`] frames with
    /// the working range set on `model`'s predicted surface and fits them
    /// together (the first alone when together they are not plausible);
    /// `None` when the model is not in view or no fit is plausible.
    #[allow(clippy::too_many_arguments)]
    fn measure_view<P, C, J, K>(
        &mut self,
        ctx: &Context<'_>,
        model: &CylinderMeasurement,
        aim: PanTiltPair,
        pan_tilt: &mut P,
        camera: &mut C,
        projector: &mut J,
        pacer: &mut K,
    ) -> Result<Option<Modelled>, InspectionError>
    where
        P: PanTilt,
        P::Error: Send + Sync + 'static,
        C: CameraCalibration,
        C::Error: Send + Sync + 'static,
        J: Projector,
        J::Error: Send + Sync + 'static,
        K: Pacer,
    {
        let cfg = self.config;
        let g = self.grab(aim, pan_tilt, camera, projector, pacer)?;
        let b = ctx.geometry.base_from_cam(g.measured);
        let chain = ctx.geometry.chain_covariance(g.measured);
        // The model in the new camera frame.
        let cam_from_base = b.inverse();
        let cyl = cylinder::Cylinder {
            axis_point: cam_from_base * model.axis_point,
            axis_dir: nalgebra::Unit::new_normalize(
                cam_from_base.rotation * model.axis_dir.into_inner(),
            ),
            radius: model.radius,
        };
        let Some(z) =
            predicted_surface(&cyl, ctx.pattern, &ctx.cam_from_projector, cfg.depth_range)
        else {
            return Ok(None);
        };
        let range = working_range(z, ctx.baseline, ctx.pitch, cfg.ambiguity_margin);
        let mut pc = cfg.perception;
        pc.correspond.depth_range = range;
        // More frames of the same view: independent noise, fitted together
        // (σ down by √frames); each with its own projector-off frame.
        let ambient = |s: &Self, camera: &mut C, pacer: &mut K| {
            if cfg.ambient_frames {
                s.capture_ambient(camera, pacer).map(Some)
            } else {
                Ok(None)
            }
        };
        let mut frames = vec![(g.frame.clone(), ambient(self, camera, pacer)?)];
        for _ in 1..cfg.final_frames {
            let on = self.capture(camera, projector, pacer)?;
            frames.push((on, ambient(self, camera, pacer)?));
        }
        let fit = |s: &mut Self, frames: &[(OwnedFrame, Option<OwnedFrame>)]| {
            s.measure_frames(
                frames,
                ctx.intrinsics,
                ctx.pattern,
                &ctx.cam_from_projector,
                (&b, &chain),
                &pc,
            )
            .ok()
            .filter(|(m, _)| s.plausible(m))
        };
        let result = match fit(self, &frames) {
            Some(f) => Some(f),
            None => fit(self, &frames[..1]),
        };
        Ok(result.map(|(m, first)| Modelled {
            measurement: m,
            grab: g,
            base_from_cam: b,
            depth_range: range,
            predicted_depth: z,
            perception: pc,
            frame_points: first,
            final_views: 0,
            recentred: true,
        }))
    }

    fn plausible(&self, m: &CylinderMeasurement) -> bool {
        self.plausible_fit(m.points_used, m.diagnostics.normalized_rms, m.radius)
    }

    fn plausible_fit(&self, inliers: usize, normalized_rms: f64, radius: f64) -> bool {
        let c = &self.config;
        inliers >= c.min_inliers
            && normalized_rms <= c.max_normalized_rms
            && radius >= c.radius_range.0
            && radius <= c.radius_range.1
    }

    /// The cylinder fitted to the points of every frame in `frames` (one
    /// view, one chain `base_from_cam`); the first frame's points come
    /// first in the measurement's range map.
    fn measure_frames(
        &mut self,
        frames: &[(OwnedFrame, Option<OwnedFrame>)],
        intrinsics: &CameraIntrinsics,
        pattern: &BeamPattern,
        cam_from_projector: &Isometry3<f64>,
        (base_from_cam, chain): (&Isometry3<f64>, &Matrix6<f64>),
        pc: &PerceptionConfig,
    ) -> Result<(CylinderMeasurement, usize), PerceptionError> {
        let mut diag = Diagnostics::default();
        let mut points = Vec::new();
        let mut first = 0;
        for (i, (f, ambient)) in frames.iter().enumerate() {
            let ambient = ambient.as_ref().map(OwnedFrame::as_frame);
            let detections =
                self.detector
                    .detect_with_ambient(&f.as_frame(), ambient.as_ref(), intrinsics)?;
            let observations = triangulate::observe(detections, intrinsics)?;
            let (matches, stats) =
                correspond::correspond(&observations, pattern, cam_from_projector, &pc.correspond)?;
            if i == 0 {
                diag.detect = self.detector.stats();
                diag.correspond = stats;
            }
            points.extend(triangulate::triangulate_all(
                &observations,
                &matches,
                pattern,
                cam_from_projector,
            )?);
            if i == 0 {
                first = points.len();
            }
        }
        diag.triangulated = points.len();
        let weighted: Vec<WeightedPoint> = points
            .iter()
            .map(|p| WeightedPoint {
                point: p.point,
                covariance: p.covariance,
            })
            .collect();
        let fit = cylinder::fit_cylinder(&weighted, &pc.cylinder)?;
        diag.inliers = fit.inliers.len();
        diag.normalized_rms = fit.normalized_rms;
        diag.iterations = fit.iterations;
        Ok((
            super::to_base(fit, points, base_from_cam, chain, diag),
            first,
        ))
    }

    /// One more frame at the current view, with the projector on.
    fn capture<C, J, K>(
        &self,
        camera: &mut C,
        projector: &mut J,
        pacer: &mut K,
    ) -> Result<OwnedFrame, InspectionError>
    where
        C: CameraCalibration,
        C::Error: Send + Sync + 'static,
        J: Projector,
        J::Error: Send + Sync + 'static,
        K: Pacer,
    {
        projector.set_enabled(true).map_err(device("projector"))?;
        pacer.wait(self.config.capture_delay);
        let frame = camera
            .capture()
            .map(|f| f.to_owned_frame())
            .map_err(device("camera"));
        let off = projector.set_enabled(false).map_err(device("projector"));
        let frame = frame?;
        off?;
        Ok(frame)
    }

    /// One frame of the current view with the projector off (it is off
    /// between captures): the ambient light alone.
    fn capture_ambient<C, K>(
        &self,
        camera: &mut C,
        pacer: &mut K,
    ) -> Result<OwnedFrame, InspectionError>
    where
        C: CameraCalibration,
        C::Error: Send + Sync + 'static,
        K: Pacer,
    {
        pacer.wait(self.config.capture_delay);
        camera
            .capture()
            .map(|f| f.to_owned_frame())
            .map_err(device("camera"))
    }

    /// Moves to `target`, waits until settled, grabs one frame with the
    /// projector on.
    fn grab<P, C, J, K>(
        &self,
        target: PanTiltPair,
        pan_tilt: &mut P,
        camera: &mut C,
        projector: &mut J,
        pacer: &mut K,
    ) -> Result<Grab, InspectionError>
    where
        P: PanTilt,
        P::Error: Send + Sync + 'static,
        C: CameraCalibration,
        C::Error: Send + Sync + 'static,
        J: Projector,
        J::Error: Send + Sync + 'static,
        K: Pacer,
    {
        let measured = self.settle(target, pan_tilt, pacer)?;
        let frame = self.capture(camera, projector, pacer)?;
        Ok(Grab { frame, measured })
    }

    /// Moves to `target` and waits until the unit has settled there;
    /// returns its measured angles.
    fn settle<P, K>(
        &self,
        target: PanTiltPair,
        pan_tilt: &mut P,
        pacer: &mut K,
    ) -> Result<PanTiltPair, InspectionError>
    where
        P: PanTilt,
        P::Error: Send + Sync + 'static,
        K: Pacer,
    {
        let cfg = &self.config;
        pan_tilt.move_to(target).map_err(device("pan/tilt"))?;
        let mut waited = Duration::ZERO;
        loop {
            let s = pan_tilt.state().map_err(device("pan/tilt"))?;
            let close = (s.position.pan - target.pan).abs() <= cfg.settle_tolerance
                && (s.position.tilt - target.tilt).abs() <= cfg.settle_tolerance;
            if s.settled && close {
                return Ok(s.position);
            }
            if waited >= cfg.settle_timeout {
                return Err(InspectionError::NotSettled {
                    pan: target.pan,
                    tilt: target.tilt,
                    waited,
                });
            }
            pacer.wait(cfg.poll);
            waited += cfg.poll;
        }
    }

    /// The view's best cylinder over the depth windows, and the dots
    /// detected.
    fn best_fit(
        &mut self,
        frame: &OwnedFrame,
        intrinsics: &CameraIntrinsics,
        pattern: &BeamPattern,
        cam_from_projector: &Isometry3<f64>,
        (base_from_cam, chain): (&Isometry3<f64>, &Matrix6<f64>),
        windows: &[(f64, f64)],
    ) -> Result<(Option<WindowFit>, usize), InspectionError> {
        let detections = self.detector.detect(&frame.as_frame(), intrinsics)?;
        let n = detections.len();
        let observations: Vec<Observation> = triangulate::observe(detections, intrinsics)?;
        let detect = self.detector.stats();
        let mut best: Option<WindowFit> = None;
        for &w in windows {
            let mut cc = self.config.perception.correspond;
            cc.depth_range = w;
            let Ok((matches, stats)) =
                correspond::correspond(&observations, pattern, cam_from_projector, &cc)
            else {
                continue;
            };
            if matches.len() < self.config.min_inliers {
                continue;
            }
            let Ok(points) =
                triangulate::triangulate_all(&observations, &matches, pattern, cam_from_projector)
            else {
                continue;
            };
            let weighted: Vec<WeightedPoint> = points
                .iter()
                .map(|p| WeightedPoint {
                    point: p.point,
                    covariance: p.covariance,
                })
                .collect();
            let mut cyl = self.config.perception.cylinder;
            cyl.max_radius = cyl.max_radius.min(2.0 * self.config.radius_range.1);
            let Ok(fit) = cylinder::fit_cylinder(&weighted, &cyl) else {
                continue;
            };
            let ok = self.plausible_fit(fit.inliers.len(), fit.normalized_rms, fit.cylinder.radius);
            let better = best.as_ref().is_none_or(|(b, _)| {
                (ok, fit.inliers.len(), -fit.normalized_rms)
                    > (
                        self.plausible(b),
                        b.points_used,
                        -b.diagnostics.normalized_rms,
                    )
            });
            if better {
                let diag = Diagnostics {
                    detect,
                    correspond: stats,
                    triangulated: points.len(),
                    inliers: fit.inliers.len(),
                    normalized_rms: fit.normalized_rms,
                    iterations: fit.iterations,
                };
                best = Some((super::to_base(fit, points, base_from_cam, chain, diag), w));
            }
        }
        Ok((best, n))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::cell::RefCell;
    use hotcell_hal::camera::{Camera, Frame, FrameFormat, FrameMeta, PixelFormat};
    use hotcell_hal::pantilt::PanTiltState;
    use hotcell_hal::{DeviceError, ErrorType};
    use std::rc::Rc;

    const W: u32 = 640;
    const H: u32 = 480;

    /// The sim cell's `sl-base` geometry: 0.12 m baseline along head y,
    /// optical z along head x.
    fn geometry() -> SensorGeometry {
        let optical = UnitQuaternion::from_euler_angles(
            -core::f64::consts::FRAC_PI_2,
            0.0,
            -core::f64::consts::FRAC_PI_2,
        );
        SensorGeometry {
            base_from_mount: Isometry3::translation(0.0, 0.5, 0.9),
            head_height: 0.08,
            head_from_cam: Isometry3::from_parts(Translation3::new(0.0, 0.06, 0.0), optical),
            head_from_projector: Isometry3::from_parts(Translation3::new(0.0, -0.06, 0.0), optical),
            angle_sigma: PanTiltPair::new(0.0, 0.0),
        }
    }

    fn pattern() -> BeamPattern {
        let k = CameraIntrinsics::try_new(1024, 768, 1400.0, 1400.0, 511.5, 383.5).unwrap();
        BeamPattern::grid(15, 15, 40.0, k).unwrap()
    }

    fn intrinsics() -> CameraIntrinsics {
        CameraIntrinsics::try_new(W, H, 550.0, 550.0, 319.5, 239.5).unwrap()
    }

    fn limits() -> PanTiltLimits {
        PanTiltLimits {
            pan: Bounds::try_new(-1.2, 1.2).unwrap(),
            tilt: Bounds::try_new(-0.5, 0.8).unwrap(),
            max_speed: PanTiltPair::new(2.0, 2.0),
            max_acceleration: PanTiltPair::new(4.0, 4.0),
        }
    }

    /// The pipe of the sim cell: along base y through (0.65, 0, 0.35),
    /// r = 0.15 m.
    fn pipe() -> cylinder::Cylinder {
        cylinder::Cylinder {
            axis_point: Point3::new(0.65, 0.0, 0.35),
            axis_dir: Vector3::y_axis(),
            radius: 0.15,
        }
    }

    /// An in-memory cell: a unit that reaches its target after a few
    /// polls, a camera rendering the projector's dots on one cylinder
    /// (base frame; no occlusion, no noise), and failures to inject.
    #[derive(Debug)]
    struct World {
        position: PanTiltPair,
        target: PanTiltPair,
        polls_left: usize,
        never_settles: bool,
        projector_on: bool,
        projector_was_on_at_capture: usize,
        captures: usize,
        capture_fails: bool,
        cylinder: Option<cylinder::Cylinder>,
        now: Duration,
    }

    type Shared = Rc<RefCell<World>>;

    fn world(cylinder: Option<cylinder::Cylinder>) -> Shared {
        Rc::new(RefCell::new(World {
            position: PanTiltPair::new(0.0, 0.3),
            target: PanTiltPair::new(0.0, 0.3),
            polls_left: 0,
            never_settles: false,
            projector_on: false,
            projector_was_on_at_capture: 0,
            captures: 0,
            capture_fails: false,
            cylinder,
            now: Duration::ZERO,
        }))
    }

    struct Pt(Shared);
    struct Cam(Shared, Vec<u8>);
    struct Proj(Shared, BeamPattern);
    struct Clock(Shared);

    impl ErrorType for Pt {
        type Error = DeviceError;
    }
    impl ErrorType for Cam {
        type Error = DeviceError;
    }
    impl ErrorType for Proj {
        type Error = DeviceError;
    }

    impl PanTilt for Pt {
        fn limits(&self) -> PanTiltLimits {
            limits()
        }
        fn move_to(&mut self, target: PanTiltPair) -> Result<(), DeviceError> {
            if !limits().contains(&target) {
                return Err(DeviceError::new(ErrorKind::OutOfRange, "pt", "outside"));
            }
            let mut w = self.0.borrow_mut();
            w.target = target;
            w.polls_left = 3;
            Ok(())
        }
        fn move_by(&mut self, delta: PanTiltPair) -> Result<(), DeviceError> {
            let t = self.0.borrow().target;
            self.move_to(PanTiltPair::new(t.pan + delta.pan, t.tilt + delta.tilt))
        }
        fn halt(&mut self) -> Result<(), DeviceError> {
            Ok(())
        }
        fn state(&mut self) -> Result<PanTiltState, DeviceError> {
            let mut w = self.0.borrow_mut();
            let settled = w.polls_left == 0 && !w.never_settles;
            if settled {
                // An encoder count of error, as a real unit leaves.
                w.position = PanTiltPair::new(w.target.pan + 4e-4, w.target.tilt - 4e-4);
            } else {
                w.polls_left = w.polls_left.saturating_sub(1);
            }
            Ok(PanTiltState {
                stamp: Timestamp::ZERO,
                position: w.position,
                velocity: PanTiltPair::new(0.0, 0.0),
                settled,
            })
        }
    }

    impl Pacer for Clock {
        fn wait(&mut self, dt: Duration) {
            self.0.borrow_mut().now += dt;
        }
        fn now(&self) -> Timestamp {
            Timestamp::from_nanos(self.0.borrow().now.as_nanos() as u64)
        }
    }

    impl Projector for Proj {
        fn set_enabled(&mut self, on: bool) -> Result<(), DeviceError> {
            self.0.borrow_mut().projector_on = on;
            Ok(())
        }
        fn is_enabled(&mut self) -> Result<bool, DeviceError> {
            Ok(self.0.borrow().projector_on)
        }
        fn pattern(&self) -> &BeamPattern {
            &self.1
        }
    }

    impl Camera for Cam {
        fn format(&mut self) -> Result<FrameFormat, DeviceError> {
            Ok(FrameFormat::packed(PixelFormat::Grey8, W, H))
        }
        fn capture(&mut self) -> Result<Frame<'_>, DeviceError> {
            let g = geometry();
            let k = intrinsics();
            let pattern = pattern();
            let mut w = self.0.borrow_mut();
            w.captures += 1;
            if w.capture_fails {
                return Err(DeviceError::new(
                    ErrorKind::Disconnected,
                    "cam",
                    "unplugged",
                ));
            }
            if w.projector_on {
                w.projector_was_on_at_capture += 1;
            }
            let mut img = vec![12.0_f64; (W * H) as usize];
            if let (true, Some(c)) = (w.projector_on, w.cylinder) {
                let cam_from_base = g.base_from_cam(w.position).inverse();
                let cyl = cylinder::Cylinder {
                    axis_point: cam_from_base * c.axis_point,
                    axis_dir: nalgebra::Unit::new_normalize(
                        cam_from_base.rotation * c.axis_dir.into_inner(),
                    ),
                    radius: c.radius,
                };
                let cfp = g.cam_from_projector();
                let o = cfp * Point3::origin();
                for dot in pattern.dots() {
                    let d = cfp.rotation * dot.ray.into_inner();
                    let a = cyl.axis_dir.into_inner();
                    let wv = o - cyl.axis_point;
                    let (wp, dp) = (wv - a * wv.dot(&a), d - a * d.dot(&a));
                    let (qa, qb, qc) = (
                        dp.dot(&dp),
                        2.0 * wp.dot(&dp),
                        wp.dot(&wp) - c.radius.powi(2),
                    );
                    let disc = qb * qb - 4.0 * qa * qc;
                    if qa <= 0.0 || disc <= 0.0 {
                        continue;
                    }
                    let s = (-qb - disc.sqrt()) / (2.0 * qa);
                    let p = o + d * s;
                    if s <= 0.0 || cyl.normal_at(&p).dot(&(-p.coords)) <= 0.0 {
                        continue;
                    }
                    let Some(px) = k.project(&p) else { continue };
                    let sigma = 1.3;
                    for yy in (px.y as i64 - 6)..=(px.y as i64 + 6) {
                        for xx in (px.x as i64 - 6)..=(px.x as i64 + 6) {
                            if xx < 0 || yy < 0 || xx >= i64::from(W) || yy >= i64::from(H) {
                                continue;
                            }
                            let r2 = (xx as f64 - px.x).powi(2) + (yy as f64 - px.y).powi(2);
                            img[(yy as usize) * W as usize + xx as usize] +=
                                180.0 * (-0.5 * r2 / (sigma * sigma)).exp();
                        }
                    }
                }
            }
            let meta = FrameMeta {
                stamp: Timestamp::ZERO,
                sequence: w.captures as u64,
                format: FrameFormat::packed(PixelFormat::Grey8, W, H),
                exposure: Duration::from_millis(5),
            };
            drop(w);
            self.1 = img
                .iter()
                .map(|v| v.round().clamp(0.0, 255.0) as u8)
                .collect();
            Ok(Frame {
                meta,
                data: &self.1,
            })
        }
    }

    impl CameraCalibration for Cam {
        fn intrinsics(&self) -> CameraIntrinsics {
            intrinsics()
        }
    }

    fn config() -> InspectionConfig {
        InspectionConfig {
            pan: Some(Bounds::try_new(-1.0, 1.0).unwrap()),
            tilt: Some(Bounds::try_new(-0.2, 0.8).unwrap()),
            ..InspectionConfig::default()
        }
    }

    fn run(w: &Shared, cfg: InspectionConfig) -> Result<Inspection, InspectionError> {
        let mut s = Scanner::new(cfg)?;
        s.inspect(
            &geometry(),
            &mut Pt(w.clone()),
            &mut Cam(w.clone(), Vec::new()),
            &mut Proj(w.clone(), pattern()),
            &mut Clock(w.clone()),
        )
    }

    #[test]
    fn the_spiral_starts_at_the_start_and_covers_the_region_ring_by_ring() {
        let pan = Bounds::try_new(-1.0, 1.3).unwrap();
        let tilt = Bounds::try_new(-0.5, 0.5).unwrap();
        let start = PanTiltPair::new(0.2, 0.1);
        let step = (0.25, 0.2);
        let v = scan_pattern(pan, tilt, start, step, 10_000);
        assert_eq!(v[0], start);
        // Every node inside the region, none twice.
        for (i, a) in v.iter().enumerate() {
            assert!(pan.contains(a.pan) && tilt.contains(a.tilt), "{a:?}");
            assert!(v[i + 1..].iter().all(|b| b != a), "{a:?} twice");
        }
        // Rings in order: the Chebyshev distance in steps never decreases
        // (the clamped edge nodes count at their unclamped ring, ≥ theirs).
        let ring = |a: &PanTiltPair| {
            (((a.pan - start.pan) / step.0).abs().round() as i64)
                .max(((a.tilt - start.tilt) / step.1).abs().round() as i64)
        };
        let rings: Vec<i64> = v.iter().map(ring).collect();
        for w in rings.windows(2) {
            assert!(w[1] + 1 >= w[0], "{rings:?}");
        }
        // Coverage: every direction of the region within half a step
        // (per axis) of a view, the corners included.
        for i in 0..=40 {
            for j in 0..=20 {
                let p = pan.min() + pan.width() * f64::from(i) / 40.0;
                let t = tilt.min() + tilt.width() * f64::from(j) / 20.0;
                assert!(
                    v.iter().any(|a| (a.pan - p).abs() <= 0.5 * step.0 + 1e-12
                        && (a.tilt - t).abs() <= 0.5 * step.1 + 1e-12),
                    "({p}, {t}) uncovered"
                );
            }
        }
        // The count is bounded, and a degenerate step scans the start only.
        assert_eq!(scan_pattern(pan, tilt, start, step, 7).len(), 7);
        assert_eq!(
            scan_pattern(pan, tilt, start, (0.0, f64::NAN), 100),
            vec![start]
        );
    }

    #[test]
    fn the_step_follows_the_grid_field_of_view() {
        // 14 pitches of 40 px at f = 1400 px: ±atan(280/1400) each way.
        let (az, el) = field_of_view(&pattern(), &geometry().head_from_projector);
        let expected = 2.0 * (280.0f64 / 1400.0).atan();
        assert!(
            (az - expected).abs() < 1e-9 && (el - expected).abs() < 1e-9,
            "{az} {el}"
        );
        assert!((pitch(&pattern()) - (40.0f64 / 1400.0).atan()).abs() < 1e-9);
    }

    #[test]
    fn the_depth_ladder_covers_the_search_with_unambiguous_windows() {
        let (b, p, m) = (0.12, 0.02857, 0.9);
        let ws = depth_windows((0.4, 2.0), b, p, m);
        assert!(ws.len() > 2);
        assert!((ws[0].0 - 0.4).abs() < 1e-12);
        assert!(ws.last().unwrap().1 >= 2.0);
        for w in &ws {
            // Each spans margin·pitch of disparity: unambiguous.
            assert!((b * (1.0 / w.0 - 1.0 / w.1) - m * p).abs() < 1e-12, "{w:?}");
        }
        for pair in ws.windows(2) {
            // Overlapping by half: a surface of half a window's spread
            // lies whole in one of them.
            let (a, c) = (pair[0], pair[1]);
            assert!(c.0 < a.1 && c.0 > a.0);
            assert!((1.0 / a.0 - 1.0 / c.0 - 0.5 * m * p / b).abs() < 1e-9);
        }
        assert!(depth_windows((2.0, 0.4), b, p, m).is_empty());
        // The working range of a surface inside the budget is centred on it.
        let r = working_range((0.85, 0.9), b, p, m);
        assert!(r.0 < 0.85 && r.1 > 0.9);
        // Beyond the budget: from the front surface back.
        let r = working_range((0.5, 2.0), b, p, m);
        assert!((b * (1.0 / r.0 - 1.0 / r.1) - m * p).abs() < 1e-12);
        assert!((r.0 - 0.5).abs() < 1e-12 && r.1 < 2.0, "{r:?}");
    }

    /// The chain's Jacobian is the derivative of `base_from_cam` in the
    /// angles (central differences), and the covariance its square with
    /// the angles' σ.
    #[test]
    fn the_chain_jacobian_is_the_derivative_of_the_chain() {
        let g = SensorGeometry {
            base_from_mount: Isometry3::from_parts(
                Translation3::new(0.1, 0.5, 0.9),
                UnitQuaternion::from_euler_angles(0.05, -0.1, 0.3),
            ),
            angle_sigma: PanTiltPair::new(2e-4, 3e-4),
            ..geometry()
        };
        let a = PanTiltPair::new(-0.4, 0.6);
        let j = g.chain_jacobian(a);
        let h = 1e-6;
        let b = g.base_from_cam(a);
        for (k, step) in [PanTiltPair::new(h, 0.0), PanTiltPair::new(0.0, h)]
            .iter()
            .enumerate()
        {
            let plus = b.inverse()
                * g.base_from_cam(PanTiltPair::new(a.pan + step.pan, a.tilt + step.tilt));
            let minus = b.inverse()
                * g.base_from_cam(PanTiltPair::new(a.pan - step.pan, a.tilt - step.tilt));
            let t = (plus.translation.vector - minus.translation.vector) / (2.0 * h);
            let w = (plus.rotation.scaled_axis() - minus.rotation.scaled_axis()) / (2.0 * h);
            let numeric = Vector6::new(t.x, t.y, t.z, w.x, w.y, w.z);
            assert!(
                (j.column(k) - numeric).norm() < 1e-7,
                "{k}: {} vs {numeric}",
                j.column(k)
            );
        }
        let c = g.chain_covariance(a);
        let expected = j.column(0) * j.column(0).transpose() * 4e-8
            + j.column(1) * j.column(1).transpose() * 9e-8;
        assert!((c - expected).norm() < 1e-18);
    }

    #[test]
    fn aiming_puts_the_head_axis_on_the_target() {
        let g = geometry();
        let target = Point3::new(0.6, -0.2, 0.3);
        let a = g.aim_at(&target, &limits()).unwrap();
        let base_from_head = g.base_from_mount * g.mount_from_head(a);
        let x = base_from_head.rotation * Vector3::x();
        let d = target - base_from_head * Point3::origin();
        assert!(x.cross(&d.normalize()).norm() < 1e-12 && x.dot(&d) > 0.0);
        assert!(
            g.aim_at(&Point3::new(f64::NAN, 0.0, 0.0), &limits())
                .is_none()
        );
    }

    #[test]
    fn the_scan_finds_the_pipe_away_from_the_start_and_models_it() {
        let w = world(Some(pipe()));
        let i = run(&w, config()).unwrap();
        let views = i.views.len();
        eprintln!(
            "{views} views, {:?} simulated, window {:?}, predicted {:?}, r = {}, {} points, nrms {}",
            i.duration(),
            i.depth_range,
            i.predicted_depth,
            i.measurement.radius,
            i.measurement.points_used,
            i.measurement.diagnostics.normalized_rms
        );
        for v in &i.views {
            eprintln!("{v:?}");
        }
        // Not in the first view (the start looks elsewhere), found in the
        // last one scanned, after misses.
        assert!(views > 1, "{:?}", i.views);
        assert!(i.views.iter().rev().skip(1).all(|v| !v.found));
        assert!(i.views.last().is_some_and(|v| v.found));
        assert!(i.recentred && i.final_views >= 1);
        let m = &i.measurement;
        let truth = pipe();
        assert!((m.radius - truth.radius).abs() < 2e-3, "r = {}", m.radius);
        let angle = cylinder::axis_angle(&m.axis_dir, &truth.axis_dir);
        assert!(angle < 0.01, "axis {angle} rad off");
        assert!(cylinder::distance_to_axis(&truth, &m.axis_point) < 3e-3);
        assert!(m.points_used >= 100, "{}", m.points_used);
        // The perceptual agent's model is the measurement's.
        assert!((i.pipe.radius - m.radius).abs() < 1e-15);
        // One frame per view plus the re-centred and fusion views' ones,
        // each with the projector on, each final frame paired with one with
        // it off; the projector off afterwards; time advanced.
        let wb = w.borrow();
        let frames = views + i.final_views * config().final_frames;
        let ambient = if config().ambient_frames {
            i.final_views * config().final_frames
        } else {
            0
        };
        assert_eq!(wb.captures, frames + ambient);
        assert_eq!(wb.projector_was_on_at_capture, frames);
        assert!(!wb.projector_on);
        assert!(i.duration() >= Duration::from_millis(40) * frames as u32);
        // The frames of the final view are fitted together.
        assert!(i.measurement.points.len() > 2 * i.frame_points);
        // The find was verified, and the model fuses the re-centred view
        // with the fusion views: tighter than the re-centred view alone.
        let finding = i.views.last().unwrap();
        assert!(!finding.rejected);
        assert!(
            finding
                .verification
                .is_some_and(|d| d <= config().verify_gate)
        );
        assert_eq!(i.measurement.views, 1 + config().fusion_views);
        let alone = run(
            &world(Some(pipe())),
            InspectionConfig {
                fusion_views: 0,
                ..config()
            },
        )
        .unwrap();
        assert_eq!(alone.measurement.views, 1);
        assert!(i.measurement.radius_sigma < 0.7 * alone.measurement.radius_sigma);
        assert!(
            i.measurement.axis_point_covariance.trace()
                < 0.7 * alone.measurement.axis_point_covariance.trace()
        );
        // The working range starts at the predicted front surface or
        // before it (front-anchored when the surface's spread exceeds one
        // unambiguous window).
        assert!(i.depth_range.0 <= i.predicted_depth.0 + 1e-12);
        assert!(i.depth_range.1 > i.predicted_depth.0);
    }

    /// With ambient frames, each final frame is paired with one taken with
    /// the projector off, and the model is the same pipe.
    #[test]
    fn ambient_frames_pair_each_final_frame_with_a_dark_one() {
        let w = world(Some(pipe()));
        let cfg = InspectionConfig {
            ambient_frames: true,
            ..config()
        };
        let i = run(&w, cfg).unwrap();
        let wb = w.borrow();
        let lit = i.views.len() + i.final_views * cfg.final_frames;
        assert_eq!(wb.projector_was_on_at_capture, lit);
        assert_eq!(wb.captures, lit + i.final_views * cfg.final_frames);
        assert!(!wb.projector_on);
        let truth = pipe();
        assert!((i.measurement.radius - truth.radius).abs() < 2e-3);
        assert!(cylinder::distance_to_axis(&truth, &i.measurement.axis_point) < 3e-3);
    }

    /// A find whose re-measurement disagrees with it is rejected and the
    /// scan resumes: with a gate no pair of measurements meets, every find
    /// is rejected, the whole pattern is scanned and nothing is found.
    #[test]
    fn a_find_its_re_measurement_disagrees_with_is_rejected() {
        let w = world(Some(pipe()));
        let cfg = InspectionConfig {
            verify_gate: 1e-12,
            ..config()
        };
        let e = run(&w, cfg).unwrap_err();
        let InspectionError::NotFound { views, .. } = e else {
            panic!("{e:?}");
        };
        let good = run(&world(Some(pipe())), config()).unwrap();
        // The find of the accepted run, rejected here, and the scan went on.
        assert!(views > good.views.len(), "{views} views");
        // Re-measured views were taken after each rejected find (no fusion
        // views: the find never stood).
        let finds = w.borrow().captures - views;
        assert!(finds >= cfg.final_frames, "{finds}");
        assert!(!w.borrow().projector_on);
    }

    #[test]
    fn nothing_in_the_whole_pattern_is_not_found() {
        let w = world(None);
        let cfg = config();
        let e = run(&w, cfg).unwrap_err();
        let expected = {
            let fov = field_of_view(&pattern(), &geometry().head_from_projector);
            scan_pattern(
                cfg.pan.unwrap(),
                cfg.tilt.unwrap(),
                PanTiltPair::new(0.0, 0.3),
                (0.7 * fov.0, 0.7 * fov.1),
                cfg.max_views,
            )
            .len()
        };
        assert!(
            matches!(e, InspectionError::NotFound { views, .. } if views == expected),
            "{e:?}"
        );
        assert_eq!(e.kind(), ErrorKind::InvalidData);
        assert_eq!(w.borrow().captures, expected);
        assert!(!w.borrow().projector_on);
    }

    #[test]
    fn device_errors_propagate_with_the_projector_off() {
        let w = world(Some(pipe()));
        w.borrow_mut().capture_fails = true;
        let e = run(&w, config()).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Disconnected);
        assert!(matches!(
            e,
            InspectionError::Device {
                device: "camera",
                ..
            }
        ));
        assert!(core::error::Error::source(&e).is_some());
        assert!(!w.borrow().projector_on);
        assert_eq!(w.borrow().captures, 1);

        let w = world(Some(pipe()));
        w.borrow_mut().never_settles = true;
        let cfg = InspectionConfig {
            settle_timeout: Duration::from_millis(200),
            ..config()
        };
        let e = run(&w, cfg).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Timeout);
        assert!(matches!(e, InspectionError::NotSettled { .. }));
        assert_eq!(w.borrow().captures, 0);
        assert!(w.borrow().now >= Duration::from_millis(200));
    }

    #[test]
    fn unusable_configurations_are_refused() {
        for cfg in [
            InspectionConfig {
                depth_range: (f64::NAN, 2.0),
                ..InspectionConfig::default()
            },
            InspectionConfig {
                depth_range: (1.0, 0.5),
                ..InspectionConfig::default()
            },
            InspectionConfig {
                radius_range: (0.0, 0.3),
                ..InspectionConfig::default()
            },
            InspectionConfig {
                overlap: 1.0,
                ..InspectionConfig::default()
            },
            InspectionConfig {
                ambiguity_margin: f64::INFINITY,
                ..InspectionConfig::default()
            },
            InspectionConfig {
                max_normalized_rms: f64::NAN,
                ..InspectionConfig::default()
            },
            InspectionConfig {
                max_views: 0,
                ..InspectionConfig::default()
            },
            InspectionConfig {
                final_frames: 0,
                ..InspectionConfig::default()
            },
            InspectionConfig {
                verify_gate: f64::NAN,
                ..InspectionConfig::default()
            },
            InspectionConfig {
                fusion_spread: 0.9,
                ..InspectionConfig::default()
            },
        ] {
            let e = Scanner::new(cfg).unwrap_err();
            assert_eq!(e.kind(), ErrorKind::InvalidCommand, "{cfg:?}");
        }
        assert!(Scanner::new(InspectionConfig::default()).is_ok());
    }
}
