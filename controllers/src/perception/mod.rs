//! Structured-light perception (issue 5, paper Section II.B): the projected
//! dot grid found in a camera frame, each dot matched to its projector ray
//! through the camera–projector epipolar geometry, triangulated into a range
//! map with covariances, and a work-piece model (cylinder, plane) fitted
//! with its covariance and the Cramér–Rao bound of the same noise model.
//!
//! The stages, each usable alone:
//! 1. [`detect::Detector`]: bright dots with sub-pixel centroids and their
//!    covariance from the pixel-noise model ([`detect::PixelNoise`]);
//! 2. [`correspond::correspond`]: detections to projector dots, ambiguous
//!    or inconsistent assignments rejected;
//! 3. [`triangulate`]: camera ray × projector ray → point in the camera
//!    frame, with covariance;
//! 4. [`cylinder::fit_cylinder`] / [`plane::fit_plane`]: robust start, then
//!    Levenberg–Marquardt on the geometric residual, weighted by the points'
//!    covariances; [`cylinder::cramer_rao`] for the bound.
//!
//! Beside the chain: [`extrinsic::estimate_hc_from_sl`], the online
//! estimate of the hand camera relative to the sensor (HC1toC1) from the
//! range points seen in the hand camera, with covariance; and
//! [`handeye::calibrate_hand_eye`], AX = XB for H1toHC1 (Park–Martin, then
//! Levenberg–Marquardt; compared with OpenCV in `tests/`);
//! [`calibrate::calibrate_projector`], the projector's intrinsics (as an
//! inverse camera) and the baseline from its dots on a flat board; and
//! [`grid::label_grid`], the dots' grid positions from the image layout
//! alone, for the calibrations.
//!
//! [`Perception::measure`] chains them into a [`CylinderMeasurement`] in the
//! robot base frame (`base_from_cam` is the paper's B1toC1 chain, composed
//! by the caller from the arm's forward kinematics and the calibrations);
//! [`Perception::measure_in_chain`] also takes the chain's covariance (a
//! pan/tilt unit's encoder quantisation), which [`fuse`] carries into the
//! base-frame covariance, and [`fuse::fuse`] combines several views'
//! models.
//!
//! # Why the image work is done directly on the HAL frame
//! The issue names OpenCV for the image work. Detection here is written
//! directly on the borrowed [`hotcell_hal::camera::Frame`] instead: it is
//! zero-copy on the driver's buffer (an mmap'd V4L2 buffer or the
//! simulator's render target, no `Mat` conversion), deterministic (no
//! thread pool, no SIMD dispatch that depends on the host), allocation-free
//! per frame once warm, and it keeps a 1.2 GB native dependency out of the
//! control loop. Calibration, which runs offline, is where OpenCV comes in
//! (a later step of the issue).

pub mod agents;
pub mod calibrate;
pub mod correspond;
pub mod cylinder;
pub mod detect;
pub mod extrinsic;
pub mod fuse;
pub mod grid;
pub mod handeye;
mod lm;
pub mod plane;
pub mod scan;
pub mod triangulate;

use hotcell_hal::camera::{CameraIntrinsics, Frame};
use hotcell_hal::projector::BeamPattern;
use hotcell_hal::{Error as HalError, ErrorKind};
use nalgebra::{Isometry3, Matrix3, Matrix5, Matrix6, Point3, Unit, Vector3};

use correspond::{CorrespondenceConfig, CorrespondenceStats};
use cylinder::{CylinderConfig, CylinderFit};
use detect::{DetectStats, Detector, DetectorConfig};
use triangulate::RangePoint;

/// Why a perception stage refused its input. Every error has a portable
/// [`ErrorKind`] ([`PerceptionError::kind`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PerceptionError {
    /// The frame cannot be read: unsupported pixel format, a buffer shorter
    /// than its layout, or a size different from the intrinsics'.
    #[error("invalid frame: {reason}")]
    InvalidFrame {
        /// What is wrong with it.
        reason: String,
    },
    /// A value that must be finite is NaN or infinite (a pixel coordinate,
    /// a covariance, a pose, an intrinsic parameter).
    #[error("non-finite {what}")]
    NonFinite {
        /// Which value.
        what: &'static str,
    },
    /// A configuration or calibration parameter was refused.
    #[error("invalid {what}: {reason}")]
    InvalidParameter {
        /// Which parameter.
        what: &'static str,
        /// Why.
        reason: &'static str,
    },
    /// A stage had fewer points than it needs.
    #[error("{stage}: too few points ({got}, need at least {needed})")]
    TooFewPoints {
        /// The stage that refused.
        stage: &'static str,
        /// Points it had.
        got: usize,
        /// Points it needs.
        needed: usize,
    },
    /// The points lie (nearly) on a line: neither a plane nor a cylinder is
    /// determined.
    #[error("{stage}: the points lie on a line (spread ratio {ratio:.2e})")]
    Collinear {
        /// The stage that refused.
        stage: &'static str,
        /// Second over first principal spread.
        ratio: f64,
    },
    /// The cylinder's radius is not observable from the points (a plane, or
    /// a patch too flat for its noise): the fit is refused rather than a
    /// huge or arbitrary radius reported.
    #[error("cylinder radius unobservable (r = {radius:.3e} m, σ = {sigma:.3e} m)")]
    RadiusUnobservable {
        /// The radius the fit reached (may be infinite).
        radius: f64,
        /// Its standard deviation.
        sigma: f64,
    },
    /// A calibration had fewer views (board poses) than it needs.
    #[error("{stage}: too few views ({got}, need at least {needed})")]
    TooFewViews {
        /// The stage that refused.
        stage: &'static str,
        /// Views it had.
        got: usize,
        /// Views it needs.
        needed: usize,
    },
    /// The parameters are not determined by the data (a direction of the
    /// information matrix carries no information, e.g. every point on one
    /// plane when the principal point is free).
    #[error("{stage}: parameters unobservable (information condition {ratio:.2e})")]
    Unobservable {
        /// The stage that refused.
        stage: &'static str,
        /// Smallest over largest eigenvalue of the scaled information.
        ratio: f64,
    },
    /// The dot grid's layout could not be labelled unambiguously.
    #[error("grid labelling: {reason}")]
    GridNotFound {
        /// Why.
        reason: String,
    },
    /// An iterative fit did not converge.
    #[error("{stage} did not converge")]
    NotConverged {
        /// The stage.
        stage: &'static str,
    },
}

impl PerceptionError {
    /// The portable classification: bad frames, non-finite and degenerate
    /// data are [`ErrorKind::InvalidData`], refused parameters
    /// [`ErrorKind::InvalidCommand`], a failed iteration
    /// [`ErrorKind::Other`].
    #[must_use]
    pub const fn kind(&self) -> ErrorKind {
        match self {
            Self::InvalidFrame { .. }
            | Self::NonFinite { .. }
            | Self::TooFewPoints { .. }
            | Self::Collinear { .. }
            | Self::RadiusUnobservable { .. }
            | Self::TooFewViews { .. }
            | Self::Unobservable { .. }
            | Self::GridNotFound { .. } => ErrorKind::InvalidData,
            Self::InvalidParameter { .. } => ErrorKind::InvalidCommand,
            Self::NotConverged { .. } => ErrorKind::Other,
        }
    }
}

impl HalError for PerceptionError {
    fn kind(&self) -> ErrorKind {
        Self::kind(self)
    }
}

/// Refuses non-finite intrinsics (the HAL type has public fields, so a
/// value may bypass [`CameraIntrinsics::try_new`]).
pub(crate) fn check_intrinsics(k: &CameraIntrinsics) -> Result<(), PerceptionError> {
    let d = &k.distortion;
    let all = [k.fx, k.fy, k.cx, k.cy, d.k1, d.k2, d.p1, d.p2, d.k3];
    if !all.iter().all(|v| v.is_finite()) {
        return Err(PerceptionError::NonFinite { what: "intrinsics" });
    }
    if k.fx <= 0.0 || k.fy <= 0.0 || k.width == 0 || k.height == 0 {
        return Err(PerceptionError::InvalidParameter {
            what: "intrinsics",
            reason: "focal lengths and image size must be positive",
        });
    }
    Ok(())
}

/// Refuses a non-finite pose.
pub(crate) fn check_pose(p: &Isometry3<f64>, what: &'static str) -> Result<(), PerceptionError> {
    let ok = p.translation.vector.iter().all(|v| v.is_finite())
        && p.rotation.coords.iter().all(|v| v.is_finite());
    if ok {
        Ok(())
    } else {
        Err(PerceptionError::NonFinite { what })
    }
}

/// The whole chain's configuration.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PerceptionConfig {
    /// Dot detection.
    pub detect: DetectorConfig,
    /// Correspondence.
    pub correspond: CorrespondenceConfig,
    /// Cylinder fit.
    pub cylinder: CylinderConfig,
}

/// What each stage of one measurement did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Diagnostics {
    /// Detection: blobs found and why some were rejected.
    pub detect: DetectStats,
    /// Correspondence: candidates, components, rejections.
    pub correspond: CorrespondenceStats,
    /// Points triangulated.
    pub triangulated: usize,
    /// Points the final cylinder fit kept (its inliers).
    pub inliers: usize,
    /// RMS of the fit's residuals normalised by their predicted σ (≈ 1
    /// when the noise model holds).
    pub normalized_rms: f64,
    /// Levenberg–Marquardt iterations of the final fit.
    pub iterations: usize,
}

/// A pipe measured by the structured-light sensor, in the robot base frame.
#[derive(Debug, Clone, PartialEq)]
pub struct CylinderMeasurement {
    /// The cylinder's frame in the base frame: origin on the axis at the
    /// middle of the measured extent, z along the axis.
    pub base_from_cylinder: Isometry3<f64>,
    /// A point on the axis (the frame's origin), base frame, m.
    pub axis_point: Point3<f64>,
    /// The axis direction, base frame.
    pub axis_dir: Unit<Vector3<f64>>,
    /// Radius, m.
    pub radius: f64,
    /// Radius standard deviation, m.
    pub radius_sigma: f64,
    /// Covariance of `axis_point` across the axis, base frame, m² (rank 2:
    /// the position along the axis is a convention, not a measurement).
    pub axis_point_covariance: Matrix3<f64>,
    /// Covariance of `axis_dir`, base frame, rad² (rank 2).
    pub axis_dir_covariance: Matrix3<f64>,
    /// The joint covariance of the local parameters `(u, v, α, β, r)` at
    /// `base_from_cylinder` ([`fuse`]), the chain's uncertainty included;
    /// the two blocks above are its position and direction parts.
    pub covariance: Matrix5<f64>,
    /// The covariance of the chain's right perturbation `(t, ω)` (camera
    /// frame, m and rad) the measurement was handed (zero: taken as exact).
    pub chain_covariance: Matrix6<f64>,
    /// How many views the model combines (1: one view's fit; more:
    /// [`fuse::fuse`]).
    pub views: usize,
    /// Length of the axis the points cover, m.
    pub extent: f64,
    /// The fit in the camera frame (local parameters and their covariance);
    /// its inliers index `points`.
    pub camera_fit: CylinderFit,
    /// The range map: every triangulated point, camera frame.
    pub points: Vec<RangePoint>,
    /// Points the fit used.
    pub points_used: usize,
    /// What each stage did.
    pub diagnostics: Diagnostics,
}

/// The perception chain with its reusable buffers: one per camera, so
/// that measuring frames of one size allocates only the small per-stage
/// lists.
#[derive(Debug, Clone, Default)]
pub struct Perception {
    config: PerceptionConfig,
    detector: Detector,
}

impl Perception {
    /// A chain with `config`.
    #[must_use]
    pub fn new(config: PerceptionConfig) -> Self {
        Self {
            config,
            detector: Detector::new(config.detect),
        }
    }

    /// The configuration.
    #[must_use]
    pub const fn config(&self) -> &PerceptionConfig {
        &self.config
    }

    /// One structured-light measurement of a cylinder: detect the dots in
    /// `frame` (taken by a camera with `intrinsics`), match them to
    /// `pattern`'s dots (the projector at `cam_from_projector`), triangulate
    /// and fit, and report the cylinder in the frame of `base_from_cam`
    /// (taken as exact: [`Perception::measure_in_chain`] with a zero chain
    /// covariance).
    ///
    /// # Errors
    /// [`PerceptionError`] from any stage: an unreadable frame, non-finite
    /// input, too few dots, points on a line, a radius that is not
    /// observable (a plane).
    pub fn measure(
        &mut self,
        frame: &Frame<'_>,
        intrinsics: &CameraIntrinsics,
        pattern: &BeamPattern,
        cam_from_projector: &Isometry3<f64>,
        base_from_cam: &Isometry3<f64>,
    ) -> Result<CylinderMeasurement, PerceptionError> {
        self.measure_in_chain(
            frame,
            intrinsics,
            pattern,
            cam_from_projector,
            base_from_cam,
            &Matrix6::zeros(),
        )
    }

    /// As [`Perception::measure`], with the chain `base_from_cam` known up
    /// to a right perturbation `(t, ω)` (camera frame) of covariance
    /// `chain` (e.g. a pan/tilt unit's encoder quantisation,
    /// `scan::SensorGeometry::chain_covariance`): the base-frame covariances
    /// include it ([`fuse::base_covariance`]).
    ///
    /// # Errors
    /// As [`Perception::measure`]; [`PerceptionError::NonFinite`] for a
    /// non-finite `chain`.
    pub fn measure_in_chain(
        &mut self,
        frame: &Frame<'_>,
        intrinsics: &CameraIntrinsics,
        pattern: &BeamPattern,
        cam_from_projector: &Isometry3<f64>,
        base_from_cam: &Isometry3<f64>,
        chain: &Matrix6<f64>,
    ) -> Result<CylinderMeasurement, PerceptionError> {
        check_pose(base_from_cam, "base_from_cam")?;
        check_chain(chain)?;
        let mut diag = Diagnostics::default();
        let detections = self.detector.detect(frame, intrinsics)?;
        let observations = triangulate::observe(detections, intrinsics)?;
        diag.detect = self.detector.stats();
        let (matches, stats) = correspond::correspond(
            &observations,
            pattern,
            cam_from_projector,
            &self.config.correspond,
        )?;
        diag.correspond = stats;
        let points: Vec<RangePoint> =
            triangulate::triangulate_all(&observations, &matches, pattern, cam_from_projector)?;
        diag.triangulated = points.len();
        let weighted: Vec<cylinder::WeightedPoint> = points
            .iter()
            .map(|p| cylinder::WeightedPoint {
                point: p.point,
                covariance: p.covariance,
            })
            .collect();
        let fit = cylinder::fit_cylinder(&weighted, &self.config.cylinder)?;
        diag.inliers = fit.inliers.len();
        diag.normalized_rms = fit.normalized_rms;
        diag.iterations = fit.iterations;
        Ok(to_base(fit, points, base_from_cam, chain, diag))
    }
}

/// Refuses a non-finite chain covariance.
pub(crate) fn check_chain(chain: &Matrix6<f64>) -> Result<(), PerceptionError> {
    if chain.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(PerceptionError::NonFinite {
            what: "chain covariance",
        })
    }
}

/// Expresses a camera-frame fit in the base frame through `base_from_cam`,
/// whose right perturbation has covariance `chain` (camera frame).
pub(crate) fn to_base(
    fit: CylinderFit,
    points: Vec<RangePoint>,
    base_from_cam: &Isometry3<f64>,
    chain: &Matrix6<f64>,
    diagnostics: Diagnostics,
) -> CylinderMeasurement {
    let c = &fit.cylinder;
    let mid = 0.5 * (fit.extent[0] + fit.extent[1]);
    let origin_cam = c.axis_point + c.axis_dir.into_inner() * mid;
    let axis_point = base_from_cam * origin_cam;
    let axis_dir = Unit::new_normalize(base_from_cam.rotation * c.axis_dir.into_inner());
    let base_from_cylinder = fuse::cylinder_frame(&axis_point, &axis_dir);
    let covariance = fuse::base_covariance(&fit, base_from_cam, chain, &base_from_cylinder);
    let (axis_point_covariance, axis_dir_covariance) =
        fuse::axis_covariances(&base_from_cylinder, &covariance);
    CylinderMeasurement {
        base_from_cylinder,
        axis_point,
        axis_dir,
        radius: c.radius,
        radius_sigma: covariance[(4, 4)].max(0.0).sqrt(),
        axis_point_covariance,
        axis_dir_covariance,
        covariance,
        chain_covariance: *chain,
        views: 1,
        extent: fit.extent[1] - fit.extent[0],
        points_used: fit.inliers.len(),
        camera_fit: fit,
        points,
        diagnostics,
    }
}
