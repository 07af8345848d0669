//! The simulated Pixhawk process: the Chapter 3 vehicle ([`flight_sim`])
//! behind a MAVLink 2 endpoint that behaves like PX4 towards a companion
//! computer, over a pseudo-terminal (the real serial code path) or UDP.
//!
//! Streams HIGHRES_IMU at the IMU rate, RC_CHANNELS and SERVO_OUTPUT_RAW at
//! 50 Hz, HEARTBEAT at 1 Hz, STATUSTEXT for events; accepts motor commands as
//! SET_ACTUATOR_CONTROL_TARGET or RC_CHANNELS_OVERRIDE (`actuator.backend`),
//! COMMAND_LONG (SET_MESSAGE_INTERVAL, COMPONENT_ARM_DISARM) and TIMESYNC;
//! runs PX4's offboard-loss failsafe (COM_OF_LOSS_T → land or terminate).
//!
//! Real time (default): steps on absolute 1 kHz deadlines. Lockstep: after
//! sending IMU sample k it waits for the motor command that carries sample
//! k's `time_usec` before stepping, so a run is deterministic.
//!
//! Faults: the `[sim]` sensor/motor faults, plus link faults and run-time
//! injection through a UNIX datagram control socket (JSON, see [`SimControl`]):
//! among them a USB unplug (the pty disappears, and reappears behind the
//! stable `--device-link` symlink, like /dev/serial/by-id/…), outputs that
//! differ from the commands (for the read-back), and a calibration turntable.
//!
//! Like PX4, HIGHRES_IMU starts at `autopilot.imu_default_rate_hz` until the
//! companion asks for more; like ArduPilot, RC_CHANNELS_OVERRIDE counts only
//! from the system id `autopilot.gcs_system_id` (SYSID_MYGCS).
//!
//! `autopilot.firmware = "px4_v1_14"` plays PX4 v1.14+: SET_ACTUATOR_CONTROL_TARGET
//! is dropped without an answer (PX4 has no handler for it any more), the
//! vehicle starts in MANUAL and flies the companion's setpoints only in
//! OFFBOARD (MAV_CMD_DO_SET_MODE, accepted only while setpoints
//! stream, as PX4 requires), and SET_ATTITUDE_TARGET body rates go through a
//! PX4-like rate controller ([`flight_sim::px4_rate`]); armed in another mode
//! the outputs stay at PWM_MIN (this simulator has no manual flight mode).
//! Arming: the transmitter's switch (edges, as RC_MAP_ARM_SW;
//! `autopilot.rc_arm_switch`) and MAV_CMD_COMPONENT_ARM_DISARM, each ACKed.
//!
//! The pieces: `port` (the transport), `endpoint` and `commands` (the
//! MAVLink side of PX4), `control` (run-time injection), `truth` (ground
//! truth out), `failsafe` (COM_OF_LOSS_T), `setup` (bring-up) and
//! `main_loop` (the steps and the waits between them).

mod args;
mod commands;
mod control;
mod endpoint;
mod failsafe;
mod main_loop;
mod port;
mod setup;
mod truth;

pub use args::{SimArgs, SimStatus};
pub use control::SimControl;

use super::common::log;
use crate::error::CliError;
use main_loop::SimLoop;
use setup::Pixhawk;

/// The process: bring-up, the wait for the start, the steps, the shutdown.
pub fn run(args: &SimArgs) -> Result<(), CliError> {
    let config = args.common.load_config()?;
    flight_runtime::signals::install();
    setup::install_start_signal();
    let placement = config.processes.sim.clone();
    let mut pixhawk = Pixhawk::open(args, config)?;
    // Real time once open (see `runner::enter_real_time`).
    for w in &flight_runtime::rt::apply(&placement).warnings {
        log("sim", w);
    }
    pixhawk.wait_for_start(args);
    let mut sim = SimLoop::start(pixhawk, args);
    while sim.running() {
        let (sent_imu, time_usec) = sim.step();
        sim.wait_for_next_step(sent_imu, time_usec);
    }
    sim.finish();
    Ok(())
}
