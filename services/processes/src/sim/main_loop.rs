//! The main loop: one step of the autopilot and the plant per IMU sample,
//! then the wait for the next one — on absolute 1 kHz deadlines in real
//! time, for the companion's motor command in lockstep.

use std::os::unix::net::UnixDatagram;
use std::time::Duration;

use iceoryx2::prelude::{ipc, Node};
use ipc_types::{TopicPublisher, TruthSample};
use mavlink::dialects::common::MavSeverity;

use super::args::SimArgs;
use super::control::handle_control;
use super::endpoint::Endpoint;
use super::failsafe::OffboardFailsafe;
use super::port::Port;
use super::setup::Pixhawk;
use super::truth::{truth_sample, TruthLog};
use crate::common::StatusFile;
use flight_link::messages::{self, fields, ImuFields};
use flight_link::pacing::UartPacer;
use flight_runtime::ticker::Ticker;
use flight_settings::config::{AutopilotFirmware, Config, OutputBackend};
use flight_sim::px4_rate::Px4RateController;
use flight_sim::{ImuReading, Simulator};
use ipc_types::monotonic_ns;

/// The loop's state. Fields drop in this order: the truth log and the link
/// close first, the publisher before its node.
pub(super) struct SimLoop {
    truth_log: TruthLog,
    status_file: StatusFile,
    ep: Endpoint,
    control: Option<UnixDatagram>,
    failsafe: OffboardFailsafe,
    sim: Simulator,
    truth_pub: TopicPublisher<TruthSample>,
    _node: Node<ipc::Service>,
    config: Config,
    /// The autopilot's rate loop (`px4_rates`).
    rate_ctl: Px4RateController,
    lockstep: bool,
    /// Stop at this simulated time, s.
    end_s: f64,
    /// Autopilot time (µs) of simulation time 0.
    clock_base_us: u64,
    /// The real-time step deadlines.
    ticker: Ticker,
    /// IMU samples stepped so far.
    seq: u64,
    next_rc_us: u64,
    next_servo_us: u64,
    next_velocity_us: u64,
    /// On the heartbeat's clock (see [`SimLoop::send_streams`]).
    next_hb_us: u64,
    last_step_ns: u64,
    /// One IMU period, s.
    dt: f64,
    was_armed: bool,
}

impl SimLoop {
    /// Starts the clocks once the pipeline is up.
    pub(super) fn start(p: Pixhawk, args: &SimArgs) -> Self {
        let Pixhawk {
            truth_log,
            status_file,
            mut ep,
            control,
            failsafe,
            sim,
            truth_pub,
            node,
            config,
        } = p;
        let end_s = args.duration_s.unwrap_or(sim.script().end_s());
        // Autopilot clock: real time = CLOCK_MONOTONIC (the companion can read
        // link latency off time_usec); lockstep = a virtual boot clock.
        let clock_base_us = if args.lockstep {
            1_000_000
        } else {
            monotonic_ns() / 1000
        };
        ep.status.clock_base_us = clock_base_us;
        let imu_period_us = (1e6 / sim.imu_rate_hz()).round() as u64;
        let period_ns = imu_period_us * 1000;
        let ticker = Ticker::new(period_ns);
        let last_step_ns = monotonic_ns();
        let dt = 1.0 / sim.imu_rate_hz();
        let rate_ctl = Px4RateController::new(&config);
        ep.status.px4_main_mode = ep.mode;
        Self {
            truth_log,
            status_file,
            ep,
            control,
            failsafe,
            sim,
            truth_pub,
            _node: node,
            config,
            rate_ctl,
            lockstep: args.lockstep,
            end_s,
            clock_base_us,
            ticker,
            seq: 0,
            next_rc_us: 0,
            next_servo_us: 0,
            next_velocity_us: 0,
            next_hb_us: 0,
            last_step_ns,
            dt,
            was_armed: false,
        }
    }

    /// Until a stop is requested or the end of the script (`--duration-s`).
    pub(super) fn running(&self) -> bool {
        !flight_runtime::signals::stop_requested() && self.sim.time_s() < self.end_s
    }

    /// One step: arming and the failsafe, the outputs, the plant to the next
    /// IMU sample, the streams and the truth. Returns whether HIGHRES_IMU
    /// went out, and the sample's `time_usec`.
    pub(super) fn step(&mut self) -> (bool, u64) {
        let now = monotonic_ns();
        let sim_us = self.sim.time_us();
        self.ep.sim_now_ns = sim_us * 1000;
        self.note_step_gap(now);
        let armed = self.update_arming(sim_us, now);
        self.failsafe
            .check(&mut self.ep, &self.sim, armed, sim_us, now);
        let applied_pwm = self.outputs(armed, now);
        self.sim.set_pwm(applied_pwm, armed);

        let reading = self.sim.step_to_next_imu();
        let time_usec = self.clock_base_us + reading.time_us;
        let imu = imu_fields(&reading, time_usec);
        let sent_imu = self.ep.imu_decimation > 0
            && self.seq % self.ep.imu_decimation as u64 == 0
            && !self.ep.faults.imu_starved(now);
        self.send_streams(&imu, sent_imu, &applied_pwm, armed, sim_us, now);
        self.record(time_usec, &applied_pwm, armed, now);
        (sent_imu, time_usec)
    }

    fn note_step_gap(&mut self, now: u64) {
        let gap_ms = now.saturating_sub(self.last_step_ns) as f64 / 1e6;
        if gap_ms > self.ep.status.longest_step_gap_ms {
            self.ep.status.longest_step_gap_ms = gap_ms;
            self.ep.status.longest_step_gap_at_s = self.sim.time_s();
        }
    }

    /// The arm state for this step, with its STATUSTEXT on a change.
    fn update_arming(&mut self, sim_us: u64, now: u64) -> bool {
        // RC_MAP_ARM_SW: the switch's edges arm and disarm (a command can
        // change the state in between).
        let switch = self.sim.sticks().armed;
        let ep = &mut self.ep;
        if self.config.autopilot.rc_arm_switch && ep.arm_switch_prev != Some(switch) {
            if ep.arm_switch_prev.is_some() || switch {
                ep.ap_armed = switch;
            }
            ep.arm_switch_prev = Some(switch);
        }
        let armed = ep.ap_armed;
        if armed != self.was_armed {
            self.rate_ctl.reset();
            let text = if armed { "Armed" } else { "Disarmed" };
            ep.statustext(MavSeverity::MAV_SEVERITY_INFO, text, now);
            self.was_armed = armed;
            if armed {
                // A fresh arm clears a previous failsafe, as on PX4.
                self.failsafe.lost = false;
                ep.last_cmd_sim_us = Some(sim_us);
                ep.last_cmd_ns = Some(now);
            }
        }
        armed
    }

    /// The PWM the autopilot applies this step.
    fn outputs(&mut self, armed: bool, now: u64) -> [u16; 4] {
        let pwm = &self.config.pwm;
        if !armed {
            [pwm.disarmed_us; 4]
        } else if let Some(out) = self.failsafe.outputs(&self.sim, self.dt, pwm.disarmed_us) {
            out
        } else if self.ep.firmware == AutopilotFirmware::Px4V1_14
            && self.ep.mode != messages::px4_mode::OFFBOARD
        {
            // Armed outside OFFBOARD: this simulator has no manual mode.
            [pwm.min_us; 4]
        } else if self.ep.backend == OutputBackend::Px4Rates {
            // The autopilot's own rate loop on its gyro (the true rate: PX4's
            // estimator removes the bias).
            let t = self.sim.truth();
            let out = self
                .rate_ctl
                .step(&self.ep.rate_sp, &t.omega_rad_s, self.dt, t.on_ground);
            self.ep.pwm_cmd = out;
            self.ep.faulty_outputs(now)
        } else {
            self.ep.faulty_outputs(now)
        }
    }

    /// HEARTBEAT, RC_CHANNELS, HIGHRES_IMU, SERVO_OUTPUT_RAW and
    /// LOCAL_POSITION_NED as they fall due.
    fn send_streams(
        &mut self,
        imu: &ImuFields,
        sent_imu: bool,
        applied_pwm: &[u16; 4],
        armed: bool,
        sim_us: u64,
        now: u64,
    ) {
        let ep = &mut self.ep;
        let time_usec = imu.time_usec;
        // HEARTBEAT at 1 Hz of the autopilot's clock: simulated time in
        // lockstep, the wall clock in real time (simulated time lags it when
        // the host skips steps, and a real autopilot's heartbeat does not).
        let hb_clock_us = if self.lockstep { sim_us } else { now / 1000 };
        if hb_clock_us >= self.next_hb_us {
            if now >= ep.faults.heartbeat_loss_until_ns {
                ep.send(&ep.heartbeat(armed), now);
            }
            self.next_hb_us = hb_clock_us + 1_000_000;
        }
        if ep.rc_period_us != u64::MAX && sim_us >= self.next_rc_us {
            let ch = self.sim.rc_channels();
            let count = self.config.sim.transmitter.channel_count;
            ep.send(
                &messages::rc_channels((time_usec / 1000) as u32, &ch, count, 200),
                now,
            );
            self.next_rc_us = sim_us + ep.rc_period_us;
        }
        if sent_imu {
            ep.cmd_since_step = false;
            ep.send(&messages::highres_imu(imu), now);
        }
        if ep.servo_period_us != u64::MAX && sim_us >= self.next_servo_us {
            let mut out = [0u16; 8];
            out[..4].copy_from_slice(applied_pwm);
            ep.send(&messages::servo_output_raw(time_usec as u32, &out), now);
            self.next_servo_us = sim_us + ep.servo_period_us;
        }
        if ep.velocity_period_us != u64::MAX && sim_us >= self.next_velocity_us {
            self.next_velocity_us = sim_us + ep.velocity_period_us;
            // a dropout stops the stream
            if let Some(v) = self.sim.velocity_reading() {
                let p = self.sim.truth().position_ned_m;
                let f = |x: flight_core::math::Vec3| [x.x as f32, x.y as f32, x.z as f32];
                ep.send(
                    &messages::local_position_ned((time_usec / 1000) as u32, f(p), f(v)),
                    now,
                );
            }
        }
    }

    /// The truth (topic and log), the counters and the status file.
    fn record(&mut self, time_usec: u64, applied_pwm: &[u16; 4], armed: bool, now: u64) {
        let lost = self.failsafe.lost;
        let _ = self
            .truth_pub
            .publish(&truth_sample(&self.sim, time_usec, self.seq, armed, lost));
        self.truth_log
            .row(&self.sim, time_usec, applied_pwm, armed, lost);
        self.seq += 1;
        let status = &mut self.ep.status;
        status.steps = self.seq;
        status.sim_time_s = self.sim.time_s();
        status.script_start_s = self.sim.script_start_s();
        status.armed = armed;
        status.offboard_lost = lost;
        status.truth_log_lost_rows = self.truth_log.lost;
        status.imu_stream_interval_us = status.imu_interval_us * u64::from(self.ep.imu_decimation);
        if let Port::Udp { peer_changes, .. } = &self.ep.port {
            status.udp_peer_changes = *peer_changes;
        }
        self.status_file.maybe_write(now, &self.ep.status);
        self.last_step_ns = now.max(self.last_step_ns);
    }

    /// Lockstep: the command for the sample just sent (if one was);
    /// real time: the next deadline.
    pub(super) fn wait_for_next_step(&mut self, sent_imu: bool, time_usec: u64) {
        if !self.lockstep {
            self.wait_for_deadline();
        } else if sent_imu {
            self.wait_for_command(time_usec);
        }
    }

    /// Serves the link until the command that answers the IMU sample
    /// `time_usec` arrives, or `autopilot.lockstep_timeout_ms`.
    fn wait_for_command(&mut self, time_usec: u64) {
        let wait_start = monotonic_ns();
        let limit = wait_start + (self.config.autopilot.lockstep_timeout_ms * 1e6) as u64;
        handle_control(&self.control, &mut self.sim, &mut self.ep, monotonic_ns());
        let mut readable = true;
        loop {
            let now = monotonic_ns();
            self.ep.serve_link(now, readable, self.sim.time_us());
            let ep = &mut self.ep;
            let done = match ep.backend {
                OutputBackend::Px4ActuatorTarget => ep.last_cmd_time_usec >= time_usec,
                // SET_ATTITUDE_TARGET's time_boot_ms is too coarse to match
                OutputBackend::ArdupilotRcOverride | OutputBackend::Px4Rates => ep.cmd_since_step,
            };
            if done {
                let waited = (now - wait_start) / 1000;
                ep.status.lockstep_wait_us_max = ep.status.lockstep_wait_us_max.max(waited);
                ep.status.command_latency_us_max = ep.status.command_latency_us_max.max(waited);
                break;
            }
            if now >= limit || flight_runtime::signals::stop_requested() {
                ep.status.lockstep_waits_timed_out += 1;
                break;
            }
            readable = ep.wait_link(now, limit);
        }
    }

    /// Serves the link until the next step's deadline.
    fn wait_for_deadline(&mut self) {
        // Run-time faults are read once per step: the control socket is
        // not worth a syscall per wake-up.
        handle_control(&self.control, &mut self.sim, &mut self.ep, monotonic_ns());
        let mut readable = true;
        loop {
            let now = monotonic_ns();
            self.ep.serve_link(now, readable, self.sim.time_us());
            if now >= self.ticker.next_ns() {
                break;
            }
            readable = self.ep.wait_link(now, self.ticker.next_ns());
        }
        let before = self.ticker.missed;
        self.ticker.advance(monotonic_ns());
        self.ep.status.deadline_misses += self.ticker.missed - before;
    }

    /// "Simulation finished", the last frames out of the simulated UART, the
    /// truth log flushed and the final status written.
    pub(super) fn finish(mut self) {
        let now = monotonic_ns();
        let ep = &mut self.ep;
        ep.statustext(MavSeverity::MAV_SEVERITY_INFO, "Simulation finished", now);
        // Let the last frames leave the simulated UART.
        let until = now + 50_000_000;
        while ep
            .pacer
            .as_ref()
            .and_then(UartPacer::next_release_ns)
            .is_some()
            && monotonic_ns() < until
        {
            ep.release(monotonic_ns());
            std::thread::sleep(Duration::from_micros(200));
        }
        self.truth_log.finish();
        self.ep.status.truth_log_lost_rows = self.truth_log.lost;
        self.status_file.write(monotonic_ns(), &self.ep.status);
    }
}

/// HIGHRES_IMU's fields for a sample.
fn imu_fields(reading: &ImuReading, time_usec: u64) -> ImuFields {
    let mut upd = 0u16;
    if reading.accel_fresh {
        upd |= fields::ACCEL;
    }
    if reading.gyro_fresh {
        upd |= fields::GYRO;
    }
    if reading.mag_fresh {
        upd |= fields::MAG;
    }
    upd |= fields::TEMPERATURE;
    let f32x3 = |v: [f64; 3]| v.map(|x| x as f32);
    ImuFields {
        time_usec,
        accel_m_s2: f32x3(reading.accel_m_s2),
        gyro_rad_s: f32x3(reading.gyro_rad_s),
        mag_gauss: f32x3(reading.mag_gauss),
        temperature_c: reading.temperature_c as f32,
        fields_updated: upd,
    }
}
