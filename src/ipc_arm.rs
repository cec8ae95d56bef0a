//! An arm of `hotcell run` over iceoryx2 ([`IpcArm`]): [`Arm`],
//! [`ArmVelocity`] and [`ArmPosition`] over `<arm>/joint_states` and
//! `<arm>/command`, for a controller in its own process. (The other
//! devices over iceoryx2 are in `hotcell_runtime::hal_backend`; this one
//! needs the arm's kinematic model type.)
//!
//! Drive power belongs to the daemon's safety supervisor: it enables the
//! drives when a controller arms the cell and quick-stops them on every
//! trip. So [`Arm::enable`] and [`Arm::reset_faults`] only check that the
//! daemon is publishing fresh states; [`Arm::disable`] and
//! [`Arm::quick_stop`] command zero velocity (the drives hold); the real
//! stop is the supervisor's, whatever the client does.

use std::time::Duration;

use hotcell_hal::ErrorType;
use hotcell_hal::servo::{Arm, ArmPosition, ArmVelocity, JointLimits, JointState};
use hotcell_kinematics::chain::SerialChain;
use hotcell_runtime::hal_backend::{IpcDeviceError, Newest, check_finite, check_range};
use hotcell_runtime::ipc::{
    self, ARM_MODE_POSITION, ARM_MODE_VELOCITY, ArmCommandMsg, Ipc, IpcError, JointStatesMsg,
    MAX_JOINTS, Pub,
};

/// An arm published by the daemon.
#[derive(Debug)]
pub struct IpcArm {
    states: Newest<JointStatesMsg>,
    command_pub: Pub<ArmCommandMsg>,
    model: SerialChain,
    limits: Vec<JointLimits>,
    controller_id: u64,
    sequence: u64,
}

impl IpcArm {
    /// The arm `arm` of `cell`, commanded as `controller_id` (as in its
    /// heartbeat); `model` and `limits` from the cell config (at most
    /// [`MAX_JOINTS`] joints); states older than `stale_after` are stale.
    ///
    /// # Errors
    /// [`IpcError`] naming the service.
    pub fn open(
        ipc: &Ipc,
        cell: &str,
        arm: &str,
        controller_id: u64,
        model: SerialChain,
        limits: Vec<JointLimits>,
        stale_after: Duration,
    ) -> Result<Self, IpcError> {
        let sub = ipc.newest(&ipc::service_name(cell, arm, "joint_states")?)?;
        let command_pub = ipc.publisher(&ipc::service_name(cell, arm, "command")?)?;
        Ok(Self {
            states: Newest::new(sub, stale_after),
            command_pub,
            model,
            limits,
            controller_id,
            sequence: 0,
        })
    }

    fn send(&mut self, mode: u32, values: &[f64]) -> Result<(), IpcDeviceError> {
        self.sequence += 1;
        self.command_pub
            .publish(ArmCommandMsg::new(
                self.controller_id,
                self.sequence,
                mode,
                values,
            ))
            .map_err(IpcDeviceError::from)
    }

    fn check_len(&self, what: &'static str, got: usize) -> Result<(), IpcDeviceError> {
        let expected = self.limits.len();
        if got == expected && got <= MAX_JOINTS {
            Ok(())
        } else {
            Err(IpcDeviceError::WrongLength {
                what,
                got,
                expected,
            })
        }
    }
}

impl ErrorType for IpcArm {
    type Error = IpcDeviceError;
}

impl Arm for IpcArm {
    fn dof(&self) -> usize {
        self.limits.len()
    }

    fn model(&self) -> &SerialChain {
        &self.model
    }

    fn joint_limits(&self) -> Vec<JointLimits> {
        self.limits.clone()
    }

    fn enable(&mut self) -> Result<(), IpcDeviceError> {
        self.states.get().map(|_| ())
    }

    fn disable(&mut self) -> Result<(), IpcDeviceError> {
        self.quick_stop()
    }

    fn reset_faults(&mut self) -> Result<(), IpcDeviceError> {
        self.states.get().map(|_| ())
    }

    fn quick_stop(&mut self) -> Result<(), IpcDeviceError> {
        let zeros = vec![0.0; self.limits.len().min(MAX_JOINTS)];
        self.send(ARM_MODE_VELOCITY, &zeros)
    }

    fn joint_states(&mut self, out: &mut [JointState]) -> Result<(), IpcDeviceError> {
        self.check_len("joint state buffer", out.len())?;
        let n = self.states.get_ref()?.write_states(out);
        if n == out.len() {
            Ok(())
        } else {
            Err(IpcDeviceError::WrongLength {
                what: "published joint states",
                got: n,
                expected: out.len(),
            })
        }
    }
}

impl ArmVelocity for IpcArm {
    fn command_velocities(&mut self, velocities: &[f64]) -> Result<(), IpcDeviceError> {
        self.check_len("joint velocities", velocities.len())?;
        for (v, l) in velocities.iter().zip(&self.limits) {
            check_range("joint velocity", *v, -l.max_velocity, l.max_velocity)?;
        }
        self.send(ARM_MODE_VELOCITY, velocities)
    }
}

impl ArmPosition for IpcArm {
    fn command_positions(&mut self, positions: &[f64]) -> Result<(), IpcDeviceError> {
        self.check_len("joint positions", positions.len())?;
        for (p, l) in positions.iter().zip(&self.limits) {
            check_finite("joint position", *p)?;
            check_range("joint position", *p, l.position.min(), l.position.max())?;
        }
        self.send(ARM_MODE_POSITION, positions)
    }
}
