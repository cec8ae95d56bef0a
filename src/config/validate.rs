//! Checking a parsed cell and converting its parts to HAL, kinematics and
//! simulator values, with errors pointing at the offending value.
//!
//! Each conversion checks what it converts, so validation is running every
//! conversion once: what [`CellConfig::validate`] accepts, the builders in
//! [`crate::cell`] can convert.

use core::f64::consts::FRAC_PI_2;
use std::collections::BTreeMap;

use hotcell_controllers::cobot::admittance::AdmittanceConfig;
use hotcell_hal::camera::{CameraIntrinsics, Distortion};
use hotcell_hal::cylinder::CylinderLimits;
use hotcell_hal::pantilt::{PanTiltLimits, PanTiltPair};
use hotcell_hal::projector::BeamPattern;
use hotcell_hal::servo::JointLimits;
use hotcell_hal::wheel::SteeringLimits;
use hotcell_hal::{Bounds, DeviceClass};
use hotcell_kinematics::chain::{DhJoint, SerialChain};
use hotcell_kinematics::platform::{LEG_COUNT, PlatformGeometry, Rail};
use hotcell_sim::scene::{Primitive, Scene, SceneError, Shape};
use hotcell_sim::{FaultKind, FaultSpec, SawParams};
use nalgebra::{Isometry3, Point3, Unit, Vector2, Vector3};
use toml::Spanned;

use super::{
    ArmBackend, ArmConfig, BackendKind, CameraBackend, CameraConfig, CellConfig, CobotBackend,
    CobotConfig, ConfigErrorKind, FaultConfig, FaultName, ForceBackend, ForceSensorConfig,
    IntrinsicsConfig, JointConfig, JointKindConfig, MeasuresConfig, MountConfig, PanTiltBackend,
    PanTiltConfig, PelcoDBackend, Pose, ProjectorBackend, ProjectorConfig, ScenePrimitiveConfig,
    ShapeKind, ToolConfig, ValueError,
};
use super::{EvdevDeviceMap, OperatorInputBackend, OperatorInputConfig};
use core::time::Duration;
use hotcell_controllers::cobot::master::CobotMasterConfig;

/// How a number must be.
#[derive(Clone, Copy)]
enum Rule {
    Positive,
    NonNegative,
    Finite,
}

fn check_rule(v: f64, rule: Rule) -> bool {
    match rule {
        Rule::Positive => v.is_finite() && v > 0.0,
        Rule::NonNegative => v.is_finite() && v >= 0.0,
        Rule::Finite => v.is_finite(),
    }
}

const fn rule_text(rule: Rule) -> &'static str {
    match rule {
        Rule::Positive => "finite and > 0",
        Rule::NonNegative => "finite and >= 0",
        Rule::Finite => "finite",
    }
}

/// Checks named numbers of one table (whose span is `span`).
fn check_all(
    span: &core::ops::Range<usize>,
    owner: &str,
    fields: &[(&str, f64, Rule)],
) -> Result<(), ValueError> {
    for &(name, v, rule) in fields {
        if !check_rule(v, rule) {
            return Err(ValueError::invalid(
                span.clone(),
                format!("{owner}: `{name}` = {v} must be {}", rule_text(rule)),
            ));
        }
    }
    Ok(())
}

fn number(v: &Spanned<f64>, owner: &str, what: &str, rule: Rule) -> Result<f64, ValueError> {
    let x = *v.get_ref();
    if check_rule(x, rule) {
        Ok(x)
    } else {
        Err(ValueError::invalid(
            v.span(),
            format!("{owner}: {what} {x} must be {}", rule_text(rule)),
        ))
    }
}

fn interval(v: &Spanned<[f64; 2]>, owner: &str, what: &str) -> Result<Bounds, ValueError> {
    let [lo, hi] = *v.get_ref();
    Bounds::try_new(lo, hi).map_err(|_| {
        ValueError::invalid(
            v.span(),
            format!("{owner}: {what} [{lo}, {hi}] must be finite with lo <= hi"),
        )
    })
}

fn positive_pair(
    v: &Spanned<[f64; 2]>,
    owner: &str,
    what: &str,
) -> Result<PanTiltPair, ValueError> {
    let [pan, tilt] = *v.get_ref();
    if check_rule(pan, Rule::Positive) && check_rule(tilt, Rule::Positive) {
        Ok(PanTiltPair::new(pan, tilt))
    } else {
        Err(ValueError::invalid(
            v.span(),
            format!("{owner}: {what} [{pan}, {tilt}] must be finite and > 0 on both axes"),
        ))
    }
}

fn pose(p: &Spanned<Pose>, owner: &str, what: &str) -> Result<Isometry3<f64>, ValueError> {
    if p.get_ref().is_finite() {
        Ok(p.get_ref().to_isometry())
    } else {
        Err(ValueError::invalid(
            p.span(),
            format!("{owner}: {what} must be finite"),
        ))
    }
}

fn finite3(v: [f64; 3]) -> bool {
    v.iter().all(|c| c.is_finite())
}

/// A device name: non-empty, printable, no white space.
fn check_name(n: &Spanned<String>, what: &str) -> Result<(), ValueError> {
    let s = n.get_ref();
    if s.is_empty()
        || s.chars().any(|c| c.is_whitespace() || c.is_control())
        || s.chars().count() > 64
    {
        return Err(ValueError::invalid(
            n.span(),
            format!("{what} name {s:?} must be 1 to 64 characters without white space"),
        ));
    }
    Ok(())
}

fn intrinsics(
    k: &IntrinsicsConfig,
    span: &core::ops::Range<usize>,
    owner: &str,
) -> Result<CameraIntrinsics, ValueError> {
    let base = CameraIntrinsics::try_new(k.width, k.height, k.fx, k.fy, k.cx, k.cy)
        .map_err(|e| ValueError::invalid(span.clone(), format!("{owner}: intrinsics: {e}")))?;
    if !k.distortion.iter().all(|c| c.is_finite()) {
        return Err(ValueError::invalid(
            span.clone(),
            format!("{owner}: distortion must be finite"),
        ));
    }
    let [k1, k2, p1, p2, k3] = k.distortion;
    Ok(base.with_distortion(Distortion { k1, k2, p1, p2, k3 }))
}

const fn class_name(c: DeviceClass) -> &'static str {
    match c {
        DeviceClass::Arm => "arm",
        DeviceClass::Servo => "joint drive",
        DeviceClass::PanTilt => "pan/tilt unit",
        DeviceClass::Projector => "projector",
        DeviceClass::Camera => "camera",
        DeviceClass::ForceSensor => "force sensor",
        DeviceClass::SteeredWheel => "steered wheel",
        DeviceClass::PowerCylinder => "power cylinder",
        DeviceClass::OperatorInput => "operator input",
        _ => "device",
    }
}

/// The class name with its article: "an arm", "a camera".
fn a_class(c: DeviceClass) -> String {
    let name = class_name(c);
    if name.starts_with(['a', 'e', 'i', 'o', 'u']) {
        format!("an {name}")
    } else {
        format!("a {name}")
    }
}

impl JointConfig {
    /// The joint's limits.
    ///
    /// # Errors
    /// [`ValueError`] for an empty or non-finite travel or a rate, an
    /// acceleration or an effort that is not positive.
    pub fn limits(&self) -> Result<JointLimits, ValueError> {
        let owner = format!("joint `{}`", self.name.get_ref());
        let l = self.limits.get_ref();
        Ok(JointLimits {
            position: interval(&l.position, &owner, "position limits")?,
            max_velocity: number(&l.max_velocity, &owner, "max_velocity", Rule::Positive)?,
            max_acceleration: number(
                &l.max_acceleration,
                &owner,
                "max_acceleration",
                Rule::Positive,
            )?,
            max_effort: number(&l.max_effort, &owner, "max_effort", Rule::Positive)?,
        })
    }

    /// The position at start (checked against the limits).
    ///
    /// # Errors
    /// [`ValueError`] when it is outside the travel limits.
    pub fn initial_position(&self) -> Result<f64, ValueError> {
        let limits = self.limits()?;
        let (q, span) = match &self.initial {
            Some(q) => (*q.get_ref(), q.span()),
            None => (0.0, self.limits.get_ref().position.span()),
        };
        if limits.position.contains(q) {
            Ok(q)
        } else {
            Err(ValueError::invalid(
                span,
                format!(
                    "joint `{}`: initial position {q} outside its limits {}",
                    self.name.get_ref(),
                    limits.position
                ),
            ))
        }
    }

    /// The joint's DH parameters.
    #[must_use]
    pub fn dh(&self) -> DhJoint {
        match self.kind {
            JointKindConfig::Revolute => {
                DhJoint::revolute(self.a, self.alpha, self.d, self.theta_offset)
            }
            JointKindConfig::Prismatic => {
                DhJoint::prismatic(self.a, self.alpha, self.d, self.theta_offset)
            }
        }
    }
}

impl ArmConfig {
    /// The arm's name.
    #[must_use]
    pub fn name(&self) -> &str {
        self.name.get_ref()
    }

    fn owner(&self) -> String {
        format!("arm `{}`", self.name.get_ref())
    }

    /// `world_from_base`.
    ///
    /// # Errors
    /// [`ValueError`] for a non-finite pose.
    pub fn world_from_base(&self) -> Result<Isometry3<f64>, ValueError> {
        pose(&self.world_from_base, &self.owner(), "world_from_base")
    }

    /// The arm's kinematic model (DH frame 0 at the base frame, the tool
    /// at `flange_from_tool`).
    ///
    /// # Errors
    /// [`ValueError`] for no joints or non-finite parameters.
    pub fn chain(&self) -> Result<SerialChain, ValueError> {
        let owner = self.owner();
        let joints = self.joints.get_ref();
        if joints.is_empty() {
            return Err(ValueError::invalid(
                self.joints.span(),
                format!("{owner}: needs at least one joint"),
            ));
        }
        for j in joints {
            let g = j.get_ref();
            if ![g.a, g.alpha, g.d, g.theta_offset]
                .iter()
                .all(|v| v.is_finite())
            {
                return Err(ValueError::invalid(
                    j.span(),
                    format!("joint `{}`: DH parameters must be finite", g.name.get_ref()),
                ));
            }
        }
        let flange_from_tool = pose(&self.flange_from_tool, &owner, "flange_from_tool")?;
        SerialChain::try_new(
            joints.iter().map(|j| j.get_ref().dh()).collect(),
            Isometry3::identity(),
            flange_from_tool,
        )
        .map_err(|e| ValueError::invalid(self.joints.span(), format!("{owner}: {e}")))
    }

    /// The circular saw the arm carries, if any.
    ///
    /// # Errors
    /// [`ValueError`] for a blade radius or stiffness that is not positive
    /// or fewer than 3 rim points.
    pub fn saw(&self) -> Result<Option<SawParams>, ValueError> {
        let Some(tool) = &self.tool else {
            return Ok(None);
        };
        match tool.get_ref() {
            ToolConfig::CircularSaw(s) => {
                let owner = format!("{}: circular saw", self.owner());
                check_all(
                    &tool.span(),
                    &owner,
                    &[
                        ("blade_radius", s.blade_radius, Rule::Positive),
                        ("stiffness", s.stiffness, Rule::Positive),
                    ],
                )?;
                if s.rim_points < 3 {
                    return Err(ValueError::invalid(
                        tool.span(),
                        format!("{owner}: `rim_points` must be >= 3"),
                    ));
                }
                Ok(Some(*s))
            }
        }
    }

    fn check_backend(&self) -> Result<(), ValueError> {
        match self.backend.get_ref() {
            ArmBackend::Sim { joint: p } => check_all(
                &self.backend.span(),
                &format!("{}: sim backend joint", self.owner()),
                &[
                    ("inertia", p.inertia, Rule::Positive),
                    ("damping", p.damping, Rule::NonNegative),
                    ("timeout", p.timeout, Rule::Positive),
                    ("resolution", p.resolution, Rule::Positive),
                ],
            ),
            // Checked with the cell's other CAN nodes (`check_canopen`).
            ArmBackend::Canopen(_) => Ok(()),
        }
    }

    fn check(&self) -> Result<(), ValueError> {
        self.world_from_base()?;
        self.chain()?;
        for j in self.joints.get_ref() {
            j.get_ref().initial_position()?;
        }
        self.saw()?;
        self.check_backend()
    }
}

impl PanTiltConfig {
    /// The unit's name.
    #[must_use]
    pub fn name(&self) -> &str {
        self.name.get_ref()
    }

    /// The unit's limits.
    ///
    /// # Errors
    /// [`ValueError`] for an empty or non-finite travel, or a speed or
    /// acceleration that is not positive.
    pub fn limits(&self) -> Result<PanTiltLimits, ValueError> {
        let owner = format!("pan_tilt `{}`", self.name.get_ref());
        let l = self.limits.get_ref();
        Ok(PanTiltLimits {
            pan: interval(&l.pan, &owner, "pan travel")?,
            tilt: interval(&l.tilt, &owner, "tilt travel")?,
            max_speed: positive_pair(&l.max_speed, &owner, "max_speed")?,
            max_acceleration: positive_pair(&l.max_acceleration, &owner, "max_acceleration")?,
        })
    }

    /// `[pan, tilt]` at start, inside the travel limits.
    ///
    /// # Errors
    /// [`ValueError`] when it is outside the limits.
    pub fn initial(&self) -> Result<PanTiltPair, ValueError> {
        let limits = self.limits()?;
        let (p, span) = match &self.initial {
            Some(v) => (PanTiltPair::new(v.get_ref()[0], v.get_ref()[1]), v.span()),
            None => (PanTiltPair::default(), self.limits.span()),
        };
        if limits.contains(&p) {
            Ok(p)
        } else {
            Err(ValueError::invalid(
                span,
                format!(
                    "pan_tilt `{}`: initial [{}, {}] outside the travel limits pan {} tilt {}",
                    self.name.get_ref(),
                    p.pan,
                    p.tilt,
                    limits.pan,
                    limits.tilt
                ),
            ))
        }
    }

    fn check(&self) -> Result<(), ValueError> {
        self.initial()?;
        let name = self.name.get_ref();
        let span = self.backend.span();
        match self.backend.get_ref() {
            PanTiltBackend::Sim(p) => check_all(
                &span,
                &format!("pan_tilt `{name}`: sim backend"),
                &[
                    ("resolution", p.resolution, Rule::Positive),
                    ("head_height", p.head_height, Rule::Finite),
                    ("timeout", p.timeout, Rule::Positive),
                ],
            ),
            PanTiltBackend::PtuFlir(p) => {
                let owner = format!("pan_tilt `{name}`: ptu-flir backend");
                if p.port.trim().is_empty() {
                    return Err(ValueError::invalid(
                        span,
                        format!("{owner}: `port` must name a serial device"),
                    ));
                }
                if p.baud == 0 {
                    return Err(ValueError::invalid(
                        span,
                        format!("{owner}: `baud` must be > 0"),
                    ));
                }
                check_all(
                    &span,
                    &owner,
                    &[("reply_timeout", p.reply_timeout, Rule::Positive)],
                )?;
                if p.reply_timeout > 60.0 {
                    return Err(ValueError::invalid(
                        span,
                        format!(
                            "{owner}: `reply_timeout` = {} s must be at most 60",
                            p.reply_timeout
                        ),
                    ));
                }
                Ok(())
            }
            PanTiltBackend::PelcoD(p) => self.check_pelco(p),
        }
    }

    fn check_pelco(&self, p: &PelcoDBackend) -> Result<(), ValueError> {
        let name = self.name.get_ref();
        let span = self.backend.span();
        let owner = format!("pan_tilt `{name}`: pelco-d backend");
        if p.port.trim().is_empty() {
            return Err(ValueError::invalid(
                span,
                format!("{owner}: `port` must name a serial device"),
            ));
        }
        if !matches!(p.baud, 2400 | 9600) {
            return Err(ValueError::invalid(
                span,
                format!("{owner}: `baud` = {} must be 2400 or 9600", p.baud),
            ));
        }
        if p.address == 0 {
            return Err(ValueError::invalid(
                span,
                format!("{owner}: `address` must be 1 to 255"),
            ));
        }
        check_all(
            &span,
            &owner,
            &[("reply_timeout", p.reply_timeout, Rule::Positive)],
        )?;
        if p.reply_timeout > 60.0 {
            return Err(ValueError::invalid(
                span,
                format!(
                    "{owner}: `reply_timeout` = {} s must be at most 60",
                    p.reply_timeout
                ),
            ));
        }
        // Positions are angles modulo a turn: a longer travel is ambiguous.
        let limits = self.limits()?;
        let turn = 2.0 * core::f64::consts::PI;
        for (what, b) in [("pan", limits.pan), ("tilt", limits.tilt)] {
            if b.width() > turn {
                return Err(ValueError::invalid(
                    self.limits.span(),
                    format!(
                        "pan_tilt `{name}`: {what} travel {b} is longer than one turn, which a pelco-d unit cannot address"
                    ),
                ));
            }
        }
        Ok(())
    }
}

impl ProjectorConfig {
    /// The projector's name.
    #[must_use]
    pub fn name(&self) -> &str {
        self.name.get_ref()
    }

    /// The projected pattern.
    ///
    /// # Errors
    /// [`ValueError`] for invalid intrinsics, an empty grid, a pitch that
    /// is not positive or a grid that does not fit the virtual image.
    pub fn pattern(&self) -> Result<BeamPattern, ValueError> {
        let owner = format!("projector `{}`", self.name.get_ref());
        let p = self.pattern.get_ref();
        let span = self.pattern.span();
        let k = intrinsics(&p.intrinsics, &span, &owner)?;
        BeamPattern::grid(p.rows, p.cols, p.pitch_px, k)
            .map_err(|e| ValueError::invalid(span, format!("{owner}: pattern: {e}")))
    }

    fn check(&self) -> Result<(), ValueError> {
        self.pattern()?;
        match self.backend.get_ref() {
            ProjectorBackend::Sim {} | ProjectorBackend::Canopen(_) => Ok(()),
        }
    }
}

impl CameraConfig {
    /// The camera's name.
    #[must_use]
    pub fn name(&self) -> &str {
        self.name.get_ref()
    }

    /// The camera's native intrinsics.
    ///
    /// # Errors
    /// [`ValueError`] for an empty image, non-positive focal lengths or
    /// non-finite numbers.
    pub fn intrinsics(&self) -> Result<CameraIntrinsics, ValueError> {
        intrinsics(
            self.intrinsics.get_ref(),
            &self.intrinsics.span(),
            &format!("camera `{}`", self.name.get_ref()),
        )
    }

    fn check(&self) -> Result<(), ValueError> {
        self.intrinsics()?;
        let owner = format!("camera `{}`: sim backend", self.name.get_ref());
        match self.backend.get_ref() {
            CameraBackend::Sim(p) => {
                check_all(
                    &self.backend.span(),
                    &owner,
                    &[
                        ("exposure", p.exposure, Rule::Positive),
                        ("gain", p.gain, Rule::NonNegative),
                        ("spot_sigma_px", p.spot_sigma_px, Rule::Positive),
                        ("reference_distance", p.reference_distance, Rule::Positive),
                        ("peak_signal", p.peak_signal, Rule::NonNegative),
                        ("ambient", p.ambient, Rule::NonNegative),
                        ("read_noise", p.read_noise, Rule::NonNegative),
                        ("timeout", p.timeout, Rule::Positive),
                    ],
                )?;
                if !(p.frame_rate > 0.0 && p.frame_rate <= 1000.0) {
                    return Err(ValueError::invalid(
                        self.backend.span(),
                        format!(
                            "{owner}: `frame_rate` = {} must be in (0, 1000] Hz",
                            p.frame_rate
                        ),
                    ));
                }
                Ok(())
            }
            CameraBackend::V4l2(p) => self.check_v4l2(p),
            CameraBackend::File(p) => {
                let span = self.backend.span();
                let owner = format!("camera `{}`: file backend", self.name.get_ref());
                if p.path.trim().is_empty() {
                    return Err(ValueError::invalid(
                        span,
                        format!("{owner}: `path` must name a directory or index file"),
                    ));
                }
                check_fps(&span, &owner, p.fps)
            }
        }
    }

    fn check_v4l2(&self, p: &super::V4l2Backend) -> Result<(), ValueError> {
        let span = self.backend.span();
        let owner = format!("camera `{}`: v4l2 backend", self.name.get_ref());
        let invalid = |m: String| ValueError::invalid(span.clone(), format!("{owner}: {m}"));
        if p.device.trim().is_empty() {
            return Err(invalid("`device` must name a video device".into()));
        }
        p.pixel_format().map_err(invalid)?;
        if p.width == 0 || p.height == 0 {
            return Err(invalid(format!(
                "`width` x `height` = {}x{} must not be empty",
                p.width, p.height
            )));
        }
        check_fps(&span, &owner, p.fps)?;
        let mut fields = Vec::new();
        fields.extend(p.exposure.map(|v| ("exposure", v, Rule::Positive)));
        fields.extend(p.gain.map(|v| ("gain", v, Rule::NonNegative)));
        fields.extend(
            p.gain_db_per_step
                .map(|v| ("gain_db_per_step", v, Rule::Positive)),
        );
        check_all(&span, &owner, &fields)?;
        if p.exposure.is_some_and(|e| e > 10.0) {
            return Err(invalid("`exposure` must be at most 10 s".into()));
        }
        if p.gain.is_some() && p.gain_db_per_step.is_none() {
            return Err(invalid(
                "`gain` (dB) needs `gain_db_per_step`: V4L2 gain controls have no unit".into(),
            ));
        }
        Ok(())
    }
}

fn check_fps(span: &core::ops::Range<usize>, owner: &str, fps: f64) -> Result<(), ValueError> {
    if fps.is_finite() && fps > 0.0 && fps <= 1000.0 {
        Ok(())
    } else {
        Err(ValueError::invalid(
            span.clone(),
            format!("{owner}: `fps` = {fps} must be in (0, 1000] Hz"),
        ))
    }
}

impl ForceSensorConfig {
    /// The sensor's name.
    #[must_use]
    pub fn name(&self) -> &str {
        self.name.get_ref()
    }

    fn check(&self) -> Result<(), ValueError> {
        self.monitor.get_ref().detector()?;
        let name = self.name.get_ref();
        let span = self.backend.span();
        match self.backend.get_ref() {
            ForceBackend::Netft(p) => {
                let owner = format!("force_sensor `{name}`: netft backend");
                p.socket_addr()
                    .map_err(|m| ValueError::invalid(span.clone(), format!("{owner}: {m}")))?;
                let mut fields = vec![
                    ("counts_per_force", p.counts_per_force, Rule::Positive),
                    ("counts_per_torque", p.counts_per_torque, Rule::Positive),
                    ("rate", p.rate, Rule::Positive),
                    ("timeout", p.timeout, Rule::Positive),
                ];
                fields.extend(p.force_range.map(|v| ("force_range", v, Rule::Positive)));
                fields.extend(p.torque_range.map(|v| ("torque_range", v, Rule::Positive)));
                check_all(&span, &owner, &fields)?;
                if p.timeout > 60.0 {
                    return Err(ValueError::invalid(
                        span,
                        format!("{owner}: `timeout` = {} s must be at most 60", p.timeout),
                    ));
                }
                Ok(())
            }
            ForceBackend::Sim(p) => check_all(
                &span,
                &format!("force_sensor `{name}`: sim backend"),
                &[
                    ("rate", p.rate, Rule::Positive),
                    ("force_range", p.force_range, Rule::Positive),
                    ("torque_range", p.torque_range, Rule::Positive),
                    ("force_noise", p.force_noise, Rule::NonNegative),
                    ("torque_noise", p.torque_noise, Rule::NonNegative),
                    ("bias", p.bias, Rule::NonNegative),
                    ("drift", p.drift, Rule::NonNegative),
                    ("timeout", p.timeout, Rule::Positive),
                ],
            ),
        }
    }
}

impl CobotConfig {
    /// The platform geometry.
    ///
    /// # Errors
    /// [`ValueError`] for anything but six legs, or a geometry
    /// [`PlatformGeometry::try_new`] refuses.
    pub fn geometry(&self) -> Result<PlatformGeometry, ValueError> {
        let g = self.geometry.get_ref();
        fn six<T: Copy>(v: &Spanned<Vec<T>>, what: &str) -> Result<[T; LEG_COUNT], ValueError> {
            <[T; LEG_COUNT]>::try_from(v.get_ref().as_slice()).map_err(|_| {
                ValueError::invalid(
                    v.span(),
                    format!(
                        "cobot: {what} needs {LEG_COUNT} entries, got {}",
                        v.get_ref().len()
                    ),
                )
            })
        }
        let rails = six(&g.rails, "geometry.rails")?;
        let points = six(&g.platform_points, "geometry.platform_points")?;
        let lengths = six(&g.link_lengths, "geometry.link_lengths")?;
        let stroke = six(&g.stroke, "geometry.stroke")?;
        let mut out_rails = [Rail::new(Point3::origin(), Vector3::z_axis()); LEG_COUNT];
        for (leg, (r, out)) in rails.iter().zip(out_rails.iter_mut()).enumerate() {
            let dir = Vector3::from(r.direction);
            let unit =
                Unit::try_new(dir, 1e-12).filter(|_| finite3(r.origin) && finite3(r.direction));
            let Some(direction) = unit else {
                return Err(ValueError::invalid(
                    g.rails.span(),
                    format!(
                        "cobot: rail {leg} needs a finite origin and a finite, non-zero direction"
                    ),
                ));
            };
            *out = Rail::new(Point3::from(r.origin), direction);
        }
        PlatformGeometry::try_new(
            out_rails,
            points.map(Point3::from),
            lengths,
            stroke.map(|[lo, hi]| (lo, hi)),
        )
        .map_err(|e| ValueError::invalid(self.geometry.span(), format!("cobot: geometry: {e}")))
    }

    /// `base_from_platform` at start, reachable within the strokes.
    ///
    /// # Errors
    /// [`ValueError`] for a non-finite or unreachable pose.
    pub fn initial_pose(&self) -> Result<Isometry3<f64>, ValueError> {
        let p = pose(&self.initial_pose, "cobot", "initial_pose")?;
        self.geometry()?.inverse(&p).map_err(|e| {
            ValueError::invalid(
                self.initial_pose.span(),
                format!("cobot: initial_pose is not reachable: {e}"),
            )
        })?;
        Ok(p)
    }

    /// The six wheel names, leg order.
    ///
    /// # Errors
    /// [`ValueError`] unless there are exactly six.
    pub fn wheel_names(&self) -> Result<[String; LEG_COUNT], ValueError> {
        let w = self.wheels.get_ref();
        let names: Vec<String> = w.iter().map(|n| n.get_ref().clone()).collect();
        <[String; LEG_COUNT]>::try_from(names).map_err(|_| {
            ValueError::invalid(
                self.wheels.span(),
                format!(
                    "cobot: `wheels` needs {LEG_COUNT} wheel names (one per leg), got {}",
                    w.len()
                ),
            )
        })
    }

    /// The wheels' steering limits.
    ///
    /// # Errors
    /// [`ValueError`] for a range not inside (−π/2, π/2), not containing 0,
    /// or a rate that is not positive.
    pub fn steering_limits(&self) -> Result<SteeringLimits, ValueError> {
        let l = self.steering_limits.get_ref();
        let angle = interval(&l.angle, "cobot", "steering angle range")?;
        if angle.min() <= -FRAC_PI_2 || angle.max() >= FRAC_PI_2 || !angle.contains(0.0) {
            return Err(ValueError::invalid(
                l.angle.span(),
                format!(
                    "cobot: steering angle range {angle} must lie inside (-π/2, π/2) and contain 0"
                ),
            ));
        }
        Ok(SteeringLimits {
            angle,
            max_rate: number(&l.max_rate, "cobot", "steering max_rate", Rule::Positive)?,
        })
    }

    /// The power cylinder's limits.
    ///
    /// # Errors
    /// [`ValueError`] for a speed or acceleration that is not positive.
    pub fn cylinder_limits(&self) -> Result<CylinderLimits, ValueError> {
        let l = self.cylinder_limits.get_ref();
        Ok(CylinderLimits {
            max_velocity: number(
                &l.max_velocity,
                "cobot",
                "cylinder max_velocity",
                Rule::Positive,
            )?,
            max_acceleration: number(
                &l.max_acceleration,
                "cobot",
                "cylinder max_acceleration",
                Rule::Positive,
            )?,
        })
    }

    /// The free-mode admittance: [`AdmittanceConfig::default`] with the
    /// configured mass and damping.
    ///
    /// # Errors
    /// [`ValueError`] for a mass or inertia that is not positive, or a
    /// damping that is negative or not finite.
    pub fn admittance(&self) -> Result<AdmittanceConfig, ValueError> {
        let mut out = AdmittanceConfig::default();
        let Some(a) = &self.admittance else {
            return Ok(out);
        };
        let a = a.get_ref();
        let get = |v: &Option<Spanned<f64>>, what: &str, rule: Rule| {
            v.as_ref()
                .map(|v| number(v, "cobot", what, rule))
                .transpose()
        };
        let lin = [
            get(&a.mass, "admittance.mass", Rule::Positive)?,
            get(&a.damping, "admittance.damping", Rule::NonNegative)?,
        ];
        let ang = [
            get(&a.inertia, "admittance.inertia", Rule::Positive)?,
            get(
                &a.angular_damping,
                "admittance.angular_damping",
                Rule::NonNegative,
            )?,
        ];
        for (k, (l, r)) in lin.iter().zip(ang.iter()).enumerate() {
            let v = if k == 0 {
                &mut out.mass
            } else {
                &mut out.damping
            };
            for i in 0..3 {
                if let Some(x) = l {
                    v[i] = *x;
                }
                if let Some(x) = r {
                    v[3 + i] = *x;
                }
            }
        }
        Ok(out)
    }

    fn check(&self) -> Result<(), ValueError> {
        self.initial_pose()?;
        self.wheel_names()?;
        self.steering_limits()?;
        self.cylinder_limits()?;
        self.admittance()?;
        match self.backend.get_ref() {
            CobotBackend::Sim(p) => check_all(
                &self.backend.span(),
                "cobot: sim backend",
                &[
                    ("cylinder_radius", p.cylinder_radius, Rule::Positive),
                    ("cylinder_inertia", p.cylinder_inertia, Rule::Positive),
                    ("cylinder_damping", p.cylinder_damping, Rule::NonNegative),
                    ("cylinder_friction", p.cylinder_friction, Rule::NonNegative),
                    ("motor_max_torque", p.motor_max_torque, Rule::Positive),
                    ("velocity_kp", p.velocity_kp, Rule::NonNegative),
                    ("velocity_ki", p.velocity_ki, Rule::NonNegative),
                    (
                        "steering_time_constant",
                        p.steering_time_constant,
                        Rule::Positive,
                    ),
                    ("timeout", p.timeout, Rule::Positive),
                ],
            ),
            CobotBackend::Canopen(_) => Ok(()),
        }
    }
}

impl ScenePrimitiveConfig {
    /// The primitive.
    ///
    /// # Errors
    /// [`ValueError`] for a size the shape needs that is absent
    /// ([`ConfigErrorKind::MissingField`]), one it does not use, a size
    /// that is not positive, a non-finite pose or a reflectance outside
    /// [0, 1].
    pub fn primitive(&self) -> Result<Primitive, ValueError> {
        let name = self.name.get_ref();
        let owner = format!("scene `{name}`");
        let kind = *self.shape.get_ref();
        let shape_name = match kind {
            ShapeKind::Plane => "plane",
            ShapeKind::Box => "box",
            ShapeKind::Cylinder => "cylinder",
            ShapeKind::Sphere => "sphere",
        };
        let uses = |key: &str| match kind {
            ShapeKind::Plane => key == "half_size",
            ShapeKind::Box => key == "half_extents",
            ShapeKind::Cylinder => key == "radius" || key == "half_length",
            ShapeKind::Sphere => key == "radius",
        };
        let present = [
            ("half_size", self.half_size.as_ref().map(Spanned::span)),
            (
                "half_extents",
                self.half_extents.as_ref().map(Spanned::span),
            ),
            ("radius", self.radius.as_ref().map(Spanned::span)),
            ("half_length", self.half_length.as_ref().map(Spanned::span)),
        ];
        for (key, span) in present {
            if let Some(span) = span
                && !uses(key)
            {
                return Err(ValueError::invalid(
                    span,
                    format!("{owner}: `{key}` does not apply to a {shape_name}"),
                ));
            }
        }
        let need = |v: Option<&Spanned<f64>>, key: &str| -> Result<f64, ValueError> {
            let v = v.ok_or_else(|| {
                ValueError::new(
                    ConfigErrorKind::MissingField,
                    self.shape.span(),
                    format!("{owner}: a {shape_name} needs `{key}`"),
                )
            })?;
            number(v, &owner, key, Rule::Positive)
        };
        let positive_all =
            |v: &[f64], span: core::ops::Range<usize>, key: &str| -> Result<(), ValueError> {
                if v.iter().all(|&c| check_rule(c, Rule::Positive)) {
                    Ok(())
                } else {
                    Err(ValueError::invalid(
                        span,
                        format!("{owner}: every `{key}` must be finite and > 0"),
                    ))
                }
            };
        let shape = match kind {
            ShapeKind::Plane => match &self.half_size {
                None => Shape::Plane { half_size: None },
                Some(h) => {
                    positive_all(h.get_ref(), h.span(), "half_size")?;
                    Shape::Plane {
                        half_size: Some(Vector2::from(*h.get_ref())),
                    }
                }
            },
            ShapeKind::Box => {
                let h = self.half_extents.as_ref().ok_or_else(|| {
                    ValueError::new(
                        ConfigErrorKind::MissingField,
                        self.shape.span(),
                        format!("{owner}: a box needs `half_extents`"),
                    )
                })?;
                positive_all(h.get_ref(), h.span(), "half_extents")?;
                Shape::Box {
                    half_extents: Vector3::from(*h.get_ref()),
                }
            }
            ShapeKind::Cylinder => Shape::Cylinder {
                radius: need(self.radius.as_ref(), "radius")?,
                half_length: need(self.half_length.as_ref(), "half_length")?,
            },
            ShapeKind::Sphere => Shape::Sphere {
                radius: need(self.radius.as_ref(), "radius")?,
            },
        };
        let world_from_shape = pose(&self.pose, &owner, "pose")?;
        let (reflectance, r_span) = match &self.reflectance {
            Some(r) => (*r.get_ref(), r.span()),
            None => (0.5, self.name.span()),
        };
        if !(0.0..=1.0).contains(&reflectance) {
            return Err(ValueError::invalid(
                r_span,
                format!("{owner}: reflectance {reflectance} must lie in [0, 1]"),
            ));
        }
        Primitive::try_new(name.clone(), world_from_shape, shape, reflectance).map_err(|e| {
            let span = match &e {
                SceneError::NonFinitePose { .. } => self.pose.span(),
                _ => self.shape.span(),
            };
            ValueError::invalid(span, format!("{owner}: {e}"))
        })
    }
}

impl FaultConfig {
    /// The fault as the simulator takes it.
    ///
    /// # Errors
    /// [`ValueError`] for a parameter the kind needs that is absent
    /// ([`ConfigErrorKind::MissingField`]) or one it does not use, a
    /// negative start or a duration that is not positive.
    pub fn spec(&self) -> Result<FaultSpec, ValueError> {
        let owner = format!("fault on `{}`", self.device.get_ref());
        let kind_name = match self.kind.get_ref() {
            FaultName::Disconnect => "disconnect",
            FaultName::Timeout => "timeout",
            FaultName::Latency => "latency",
            FaultName::Stuck => "stuck",
            FaultName::NoiseBurst => "noise-burst",
            FaultName::Nan => "nan",
            FaultName::DeviceFault => "device-fault",
        };
        let wants = |key: &str| match self.kind.get_ref() {
            FaultName::Latency => key == "delay",
            FaultName::NoiseBurst => key == "sigma",
            FaultName::DeviceFault => key == "code",
            _ => false,
        };
        let params = [
            ("delay", self.delay.as_ref().map(Spanned::span)),
            ("sigma", self.sigma.as_ref().map(Spanned::span)),
            ("code", self.code.as_ref().map(Spanned::span)),
        ];
        for (key, span) in params {
            match span {
                Some(span) if !wants(key) => {
                    return Err(ValueError::invalid(
                        span,
                        format!("{owner}: `{key}` does not apply to a `{kind_name}` fault"),
                    ));
                }
                None if wants(key) => {
                    return Err(ValueError::new(
                        ConfigErrorKind::MissingField,
                        self.kind.span(),
                        format!("{owner}: a `{kind_name}` fault needs `{key}`"),
                    ));
                }
                _ => {}
            }
        }
        let positive = |v: &Option<Spanned<f64>>, key: &str| match v {
            Some(v) => number(v, &owner, key, Rule::Positive),
            None => Ok(0.0),
        };
        let kind = match self.kind.get_ref() {
            FaultName::Disconnect => FaultKind::Disconnect,
            FaultName::Timeout => FaultKind::Timeout,
            FaultName::Latency => FaultKind::Latency {
                delay: positive(&self.delay, "delay")?,
            },
            FaultName::Stuck => FaultKind::Stuck,
            FaultName::NoiseBurst => FaultKind::NoiseBurst {
                sigma: positive(&self.sigma, "sigma")?,
            },
            FaultName::Nan => FaultKind::Nan,
            FaultName::DeviceFault => FaultKind::DeviceFault {
                code: self.code.as_ref().map_or(0, |c| *c.get_ref()),
            },
        };
        let at = match &self.at {
            Some(at) => number(at, &owner, "start `at`", Rule::NonNegative)?,
            None => 0.0,
        };
        let duration = match &self.duration {
            Some(d) => Some(number(d, &owner, "duration", Rule::Positive)?),
            None => None,
        };
        let spec = FaultSpec { kind, at, duration };
        spec.validate()
            .map_err(|e| ValueError::invalid(self.kind.span(), format!("{owner}: {e}")))?;
        Ok(spec)
    }
}

impl CellConfig {
    /// The simulated scene.
    ///
    /// # Errors
    /// [`ValueError`] for an invalid primitive or two primitives of one
    /// name ([`ConfigErrorKind::DuplicateName`]).
    pub fn scene_geometry(&self) -> Result<Scene, ValueError> {
        let mut scene = Scene::new();
        for p in &self.scene {
            let cfg = p.get_ref();
            check_name(&cfg.name, "scene primitive")?;
            if let Some(first) = self
                .scene
                .iter()
                .map(|q| &q.get_ref().name)
                .find(|n| n.get_ref() == cfg.name.get_ref())
                && first.span() != cfg.name.span()
            {
                let at = self.location(first.span().start);
                return Err(ValueError::new(
                    ConfigErrorKind::DuplicateName,
                    cfg.name.span(),
                    format!(
                        "duplicate scene primitive name `{}` (first used at line {}, column {})",
                        cfg.name.get_ref(),
                        at.line,
                        at.column
                    ),
                ));
            }
            scene.push(cfg.primitive()?).map_err(|e| {
                ValueError::new(
                    ConfigErrorKind::DuplicateName,
                    cfg.name.span(),
                    e.to_string(),
                )
            })?;
        }
        Ok(scene)
    }

    /// Checks the whole cell; the error is the first problem in file order.
    pub(crate) fn validate(&self) -> Result<(), ValueError> {
        let mut errors: Vec<ValueError> = Vec::new();
        let mut note = |r: Result<(), ValueError>| {
            if let Err(e) = r {
                errors.push(e);
            }
        };
        note(self.check_cell());
        if let Some(i) = &self.inspection {
            note(i.get_ref().check(i.span()));
        }
        if let Some(r) = &self.recording {
            note(r.get_ref().check());
        }
        note(self.check_names());
        for a in &self.arm {
            note(a.get_ref().check());
        }
        for p in &self.pan_tilt {
            note(p.get_ref().check());
            note(self.check_mount(
                &format!("pan_tilt `{}`", p.get_ref().name()),
                &p.get_ref().mount,
            ));
        }
        note(self.check_pan_tilt_loops());
        for p in &self.projector {
            note(p.get_ref().check());
            note(self.check_mount(
                &format!("projector `{}`", p.get_ref().name()),
                &p.get_ref().mount,
            ));
        }
        for c in &self.camera {
            note(c.get_ref().check());
            note(self.check_mount(
                &format!("camera `{}`", c.get_ref().name()),
                &c.get_ref().mount,
            ));
        }
        for f in &self.force_sensor {
            note(f.get_ref().check());
            note(self.check_measures(f.get_ref()));
        }
        if let Some(c) = &self.cobot {
            note(c.get_ref().check());
        }
        note(self.check_canopen());
        note(self.scene_geometry().map(drop));
        note(self.check_operator());
        for o in &self.operator_input {
            note(o.get_ref().check());
            note(self.check_cobot_master(o));
        }
        for f in &self.fault {
            note(self.check_fault(f.get_ref()));
        }
        match errors.into_iter().min_by_key(|e| e.span.start) {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    fn check_cell(&self) -> Result<(), ValueError> {
        let c = self.cell.get_ref();
        if c.name.trim().is_empty() {
            return Err(ValueError::invalid(
                self.cell.span(),
                "[cell]: `name` must not be empty",
            ));
        }
        self.physics_step().map(drop)
    }

    fn check_names(&self) -> Result<(), ValueError> {
        let mut seen: BTreeMap<&str, &Spanned<String>> = BTreeMap::new();
        for d in self.devices() {
            check_name(d.name, class_name(d.class))?;
            if let Some(first) = seen.insert(d.name.get_ref(), d.name) {
                let at = self.location(first.span().start);
                return Err(ValueError::new(
                    ConfigErrorKind::DuplicateName,
                    d.name.span(),
                    format!(
                        "duplicate device name `{}` (first used at line {}, column {}); names must be unique in the cell",
                        d.name.get_ref(),
                        at.line,
                        at.column
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The class of the device named `name`.
    fn class_of(&self, name: &str) -> Option<DeviceClass> {
        self.device(name).map(|d| d.class)
    }

    fn names_of(&self, class: DeviceClass) -> String {
        let names: Vec<String> = self
            .devices()
            .iter()
            .filter(|d| d.class == class)
            .map(|d| format!("`{}`", d.name.get_ref()))
            .collect();
        if names.is_empty() {
            "none".to_owned()
        } else {
            names.join(", ")
        }
    }

    fn reference(
        &self,
        owner: &str,
        what: &str,
        name: &Spanned<String>,
        class: DeviceClass,
    ) -> Result<(), ValueError> {
        let n = name.get_ref();
        match self.class_of(n) {
            Some(c) if c == class => Ok(()),
            Some(c) => Err(ValueError::new(
                ConfigErrorKind::UnknownReference,
                name.span(),
                format!(
                    "{owner} is {what} `{n}`, which is {}, not {}",
                    a_class(c),
                    a_class(class)
                ),
            )),
            None => Err(ValueError::new(
                ConfigErrorKind::UnknownReference,
                name.span(),
                format!(
                    "{owner} is {what} unknown {} `{n}` (known: {})",
                    class_name(class),
                    self.names_of(class)
                ),
            )),
        }
    }

    fn check_mount(&self, owner: &str, mount: &Spanned<MountConfig>) -> Result<(), ValueError> {
        pose(mount.get_ref().pose(), owner, "mount pose")?;
        match mount.get_ref() {
            MountConfig::World(_) => Ok(()),
            MountConfig::ArmFlange { arm, .. } => {
                self.reference(owner, "mounted on the flange of", arm, DeviceClass::Arm)
            }
            MountConfig::ArmTool { arm, .. } => {
                self.reference(owner, "mounted on the tool of", arm, DeviceClass::Arm)
            }
            MountConfig::PanTilt { unit, .. } => {
                self.reference(owner, "mounted on", unit, DeviceClass::PanTilt)
            }
        }
    }

    fn check_pan_tilt_loops(&self) -> Result<(), ValueError> {
        let mount_of = |name: &str| {
            self.pan_tilt
                .iter()
                .map(Spanned::get_ref)
                .find(|p| p.name() == name)
                .map(|p| p.mount.get_ref())
        };
        for p in &self.pan_tilt {
            let p = p.get_ref();
            let mut cur = p.mount.get_ref();
            let mut hops = 0;
            while let MountConfig::PanTilt { unit, .. } = cur {
                hops += 1;
                if unit.get_ref() == p.name() || hops > self.pan_tilt.len() {
                    let MountConfig::PanTilt { unit, .. } = p.mount.get_ref() else {
                        break;
                    };
                    return Err(ValueError::new(
                        ConfigErrorKind::UnknownReference,
                        unit.span(),
                        format!(
                            "pan_tilt `{}` is mounted on itself (through `{}`)",
                            p.name(),
                            unit.get_ref()
                        ),
                    ));
                }
                match mount_of(unit.get_ref()) {
                    Some(m) => cur = m,
                    None => break,
                }
            }
        }
        Ok(())
    }

    fn check_measures(&self, f: &ForceSensorConfig) -> Result<(), ValueError> {
        let owner = format!("force_sensor `{}`", f.name());
        match f.measures.get_ref() {
            MeasuresConfig::Unloaded => Ok(()),
            MeasuresConfig::CobotHandle if self.cobot.is_some() => Ok(()),
            MeasuresConfig::CobotHandle => Err(ValueError::new(
                ConfigErrorKind::UnknownReference,
                f.measures.span(),
                format!("{owner} measures the cobot's handle, but the cell has no [cobot]"),
            )),
            MeasuresConfig::ArmWrist(arm) => self.reference(
                &owner,
                "on the wrist of",
                &Spanned::new(f.measures.span(), arm.clone()),
                DeviceClass::Arm,
            ),
        }
    }

    /// A `cobot` operator input needs the `[cobot]` and its handle sensor,
    /// and owns them: at most one per cell.
    fn check_cobot_master(&self, o: &Spanned<OperatorInputConfig>) -> Result<(), ValueError> {
        let is_cobot = |o: &Spanned<OperatorInputConfig>| {
            matches!(
                o.get_ref().backend.get_ref(),
                OperatorInputBackend::Cobot(_)
            )
        };
        if !is_cobot(o) {
            return Ok(());
        }
        let o = o.get_ref();
        let owner = format!("operator_input `{}`: cobot backend", o.name());
        let missing = |what: &str| {
            Err(ValueError::new(
                ConfigErrorKind::UnknownReference,
                o.backend.span(),
                format!("{owner} needs {what}"),
            ))
        };
        if self.cobot.is_none() {
            return missing("a [cobot]");
        }
        let handle = self
            .force_sensor
            .iter()
            .any(|f| *f.get_ref().measures.get_ref() == MeasuresConfig::CobotHandle);
        if !handle {
            return missing("a force sensor with measures = \"cobot-handle\"");
        }
        let first = self.operator_input.iter().find(|x| is_cobot(x));
        if first.is_some_and(|f| f.get_ref().name() != o.name()) {
            return Err(ValueError::invalid(
                o.backend.span(),
                format!("{owner}: the cobot is already the master of another operator input"),
            ));
        }
        Ok(())
    }

    fn check_operator(&self) -> Result<(), ValueError> {
        let Some(op) = &self.operator else {
            return Ok(());
        };
        let p = op.get_ref();
        let mut fields = vec![
            ("tremor_force", p.tremor_force, Rule::NonNegative),
            ("tremor_torque", p.tremor_torque, Rule::NonNegative),
            ("tremor_frequency", p.tremor_frequency, Rule::Positive),
            ("master_tremor", p.master_tremor, Rule::NonNegative),
            (
                "master_angular_ratio",
                p.master_angular_ratio,
                Rule::NonNegative,
            ),
            ("hand_stiffness", p.hand_stiffness, Rule::Positive),
            ("hand_rot_stiffness", p.hand_rot_stiffness, Rule::Positive),
            ("max_force", p.max_force, Rule::Positive),
        ];
        fields.extend(
            p.bias_force
                .iter()
                .map(|&v| ("bias_force", v, Rule::Finite)),
        );
        fields.extend(
            p.bias_torque
                .iter()
                .map(|&v| ("bias_torque", v, Rule::Finite)),
        );
        fields.extend(
            p.master_bias
                .iter()
                .map(|&v| ("master_bias", v, Rule::Finite)),
        );
        check_all(&op.span(), "[operator]", &fields)
    }

    fn check_fault(&self, f: &FaultConfig) -> Result<(), ValueError> {
        let spec = f.spec()?;
        let name = f.device.get_ref();
        let Some(decl) = self.device(name) else {
            return Err(ValueError::new(
                ConfigErrorKind::UnknownReference,
                f.device.span(),
                format!("fault on unknown device `{name}`"),
            ));
        };
        if decl.backend != BackendKind::Sim {
            return Err(ValueError::invalid(
                f.device.span(),
                format!(
                    "fault on `{name}`: faults can only be injected into simulated devices, `{name}` is {}",
                    decl.backend
                ),
            ));
        }
        if !hotcell_sim::applies(decl.class, &spec.kind) {
            return Err(ValueError::invalid(
                f.kind.span(),
                format!(
                    "fault on `{name}`: a `{}` fault does not apply to {}",
                    spec.kind.name(),
                    a_class(decl.class)
                ),
            ));
        }
        Ok(())
    }
}

impl OperatorInputConfig {
    /// The evdev driver's configuration (`None` for another backend):
    /// the layout's axis map with the backend's `deadband`, `scale`,
    /// `axes` and `unmapped` applied, and its timings.
    ///
    /// # Errors
    /// [`ValueError`] at the backend naming the device and the field: a
    /// deadband outside `[0, 1)`, a scale, full scale or time that is not
    /// positive, an unknown component, no component mapped, more than 32
    /// buttons, an empty path.
    pub fn evdev_config(&self) -> Result<Option<hotcell_drivers::evdev::EvdevConfig>, ValueError> {
        use hotcell_drivers::evdev::map::{AxisBinding, AxisMap, COMPONENTS, code};
        use hotcell_drivers::evdev::{DEFAULT_PATH, EvdevConfig, EvdevError};

        let OperatorInputBackend::Evdev(b) = self.backend.get_ref() else {
            return Ok(None);
        };
        let name = self.name.get_ref();
        let span = self.backend.span();
        let owner = format!("operator_input `{name}`: evdev backend");
        let bad = |m: String| ValueError::invalid(span.clone(), format!("{owner}: {m}"));
        let mut fields = Vec::new();
        fields.extend(b.deadband.map(|v| ("deadband", v, Rule::NonNegative)));
        fields.extend(b.scale.map(|v| ("scale", v, Rule::Positive)));
        fields.extend(
            b.rel_full_scale
                .map(|v| ("rel_full_scale", v, Rule::Positive)),
        );
        fields.extend(b.rel_hold.map(|v| ("rel_hold", v, Rule::Positive)));
        fields.extend(b.max_age.map(|v| ("max_age", v, Rule::NonNegative)));
        fields.extend(
            b.reopen_interval
                .map(|v| ("reopen_interval", v, Rule::Positive)),
        );
        for a in b.axes.values() {
            fields.extend(a.deadband.map(|v| ("axes deadband", v, Rule::NonNegative)));
            fields.extend(a.scale.map(|v| ("axes scale", v, Rule::Positive)));
        }
        check_all(&span, &owner, &fields)?;
        let fraction = |field: String, v: Option<f64>| match v {
            Some(v) if v >= 1.0 => Err(bad(format!("`{field}` = {v} must be in [0, 1)"))),
            _ => Ok(()),
        };
        fraction("deadband".into(), b.deadband)?;
        for (c, a) in &b.axes {
            fraction(format!("axes.{c}.deadband"), a.deadband)?;
        }
        for (field, v) in [
            ("rel_hold", b.rel_hold),
            ("max_age", b.max_age),
            ("reopen_interval", b.reopen_interval),
        ] {
            if let Some(v) = v
                && v > 3600.0
            {
                return Err(bad(format!("`{field}` = {v} s must be at most 3600")));
            }
        }
        let (mut axes, buttons) = match b.device {
            EvdevDeviceMap::Spacemouse => (AxisMap::spacemouse(), vec![code::BTN_0, code::BTN_1]),
            EvdevDeviceMap::Joystick => (
                AxisMap::joystick(),
                vec![code::BTN_TRIGGER, code::BTN_THUMB],
            ),
        };
        for binding in axes.0.iter_mut().flatten() {
            binding.deadband = b.deadband.unwrap_or(binding.deadband);
            binding.scale = b.scale.unwrap_or(binding.scale);
        }
        let component = |c: &str, field: &str| {
            COMPONENTS.iter().position(|k| *k == c).ok_or_else(|| {
                bad(format!(
                    "`{field}`: unknown component `{c}` (one of {})",
                    COMPONENTS.join(", ")
                ))
            })
        };
        for (c, a) in &b.axes {
            let i = component(c, "axes")?;
            let base = AxisBinding::new(a.code);
            axes.0[i] = Some(AxisBinding {
                code: a.code,
                invert: a.invert,
                deadband: a.deadband.or(b.deadband).unwrap_or(base.deadband),
                scale: a.scale.or(b.scale).unwrap_or(base.scale),
            });
        }
        for c in &b.unmapped {
            let i = component(c, "unmapped")?;
            if b.axes.contains_key(c) {
                return Err(bad(format!("`{c}` is both in `axes` and `unmapped`")));
            }
            axes.0[i] = None;
        }
        let path = b.path.clone().unwrap_or_else(|| DEFAULT_PATH.to_owned());
        if path.trim().is_empty() {
            return Err(bad("`path` must not be empty".into()));
        }
        let defaults = EvdevConfig::default();
        let secs = |v: Option<f64>, d: core::time::Duration| {
            v.map_or(d, core::time::Duration::from_secs_f64)
        };
        let config = EvdevConfig {
            name: name.clone(),
            path: path.into(),
            axes,
            buttons: b.buttons.clone().unwrap_or(buttons),
            rel_full_scale: b.rel_full_scale.unwrap_or(defaults.rel_full_scale),
            rel_hold: secs(b.rel_hold, defaults.rel_hold),
            max_age: match b.max_age {
                None => defaults.max_age,
                Some(0.0) => None,
                Some(v) => Some(core::time::Duration::from_secs_f64(v)),
            },
            reopen_interval: secs(b.reopen_interval, defaults.reopen_interval),
            grab: b.grab.unwrap_or(defaults.grab),
        };
        config.validate().map_err(|e| match e {
            EvdevError::Config { field, why, .. } => bad(format!("`{field}`: {why}")),
            other => bad(other.to_string()),
        })?;
        Ok(Some(config))
    }

    fn check(&self) -> Result<(), ValueError> {
        let name = self.name.get_ref();
        let span = self.backend.span();
        match self.backend.get_ref() {
            OperatorInputBackend::Sim(p) => {
                let owner = format!("operator_input `{name}`: sim backend");
                check_all(
                    &span,
                    &owner,
                    &[
                        ("rate", p.rate, Rule::Positive),
                        ("linear_full_scale", p.linear_full_scale, Rule::Positive),
                        ("angular_full_scale", p.angular_full_scale, Rule::Positive),
                        ("deadband", p.deadband, Rule::NonNegative),
                    ],
                )?;
                if p.deadband >= 1.0 {
                    return Err(ValueError::invalid(
                        span,
                        format!("{owner}: `deadband` = {} must be in [0, 1)", p.deadband),
                    ));
                }
                Ok(())
            }
            OperatorInputBackend::Evdev(_) => self.evdev_config().map(drop),
            OperatorInputBackend::Cobot(_) => self.cobot_master_config().map(drop),
        }
    }

    /// The cobot master's mapping (`None` for another backend): the
    /// backend's fields over [`CobotMasterConfig::default`].
    ///
    /// # Errors
    /// [`ValueError`] at the backend naming the device and the field: a
    /// full scale or period that is not positive, a deadband outside
    /// `[0, 1)`.
    pub fn cobot_master_config(&self) -> Result<Option<CobotMasterConfig>, ValueError> {
        let OperatorInputBackend::Cobot(b) = self.backend.get_ref() else {
            return Ok(None);
        };
        let span = self.backend.span();
        let owner = format!("operator_input `{}`: cobot backend", self.name.get_ref());
        let mut fields = Vec::new();
        fields.extend(
            b.linear_full_scale
                .map(|v| ("linear_full_scale", v, Rule::Positive)),
        );
        fields.extend(
            b.angular_full_scale
                .map(|v| ("angular_full_scale", v, Rule::Positive)),
        );
        fields.extend(b.deadband.map(|v| ("deadband", v, Rule::NonNegative)));
        fields.extend(b.max_period.map(|v| ("max_period", v, Rule::Positive)));
        check_all(&span, &owner, &fields)?;
        let d = CobotMasterConfig::default();
        let max_period = match b.max_period {
            None => d.max_period,
            Some(v) => Duration::try_from_secs_f64(v).map_err(|_| {
                ValueError::invalid(
                    span.clone(),
                    format!("{owner}: `max_period` = {v} is too long"),
                )
            })?,
        };
        let config = CobotMasterConfig {
            linear_full_scale: b.linear_full_scale.unwrap_or(d.linear_full_scale),
            angular_full_scale: b.angular_full_scale.unwrap_or(d.angular_full_scale),
            deadband: b.deadband.unwrap_or(d.deadband),
            first_period: d.first_period.min(max_period),
            max_period,
        };
        config.validate().map_err(|e| {
            ValueError::invalid(span, format!("{owner}: `{}` {}", e.field, e.reason))
        })?;
        Ok(Some(config))
    }
}
