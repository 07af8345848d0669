//! The actuator process: woken by each control sample, it mixes, maps to
//! PWM and sends the motor command to the autopilot over the configured
//! backend, then publishes what it sent. With no input for
//! `actuator.input_deadline_ms` it wakes anyway and drives the failsafe of
//! the [`ActuatorStage`], so the autopilot keeps receiving a bounded, safe
//! command (and PX4's offboard proof of life). A read-back FAILSAFE from
//! ingest (the autopilot's outputs persistently off the commands) is latched:
//! the stage's failsafe runs until it has disarmed, the pilot has disarmed
//! too and the outputs no longer call for the failsafe.

use std::time::Duration;

use clap::Args;
use ipc_types::{
    control_flags, hop, readback_flags, safe_state, ActuatorSample, ControlSample, ReadbackSample,
    TopicPublisher, TopicSubscriber,
};
use serde::Serialize;

use super::common::{log, ProcessArgs, StatusFile};
use crate::cli::CliError;
use crate::config::OutputBackend;
use crate::link::frame::FrameEncoder;
use crate::link::messages;
use crate::link::{Link, LinkUrl};
use crate::runtime::{self, monotonic_ns};
use crate::stages::actuator::{ActuatorCounters, ActuatorStage, MotorCommand};
use crate::stages::rate_target::RateTarget;

#[derive(Debug, Clone, Args)]
pub struct ActuatorArgs {
    #[command(flatten)]
    pub common: ProcessArgs,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct ActuatorStatus {
    pub role: &'static str,
    pub link: String,
    pub backend: String,
    pub safe_state: u32,
    pub commands_sent: u64,
    pub send_failures: u64,
    pub link_reopens: u64,
    /// Lowest and highest pulse ever sent (the fault tests check the range).
    pub pwm_min_sent: u16,
    pub pwm_max_sent: u16,
    pub counters: ActuatorCounters,
    pub receive_errors: u64,
    pub publish_errors: u64,
    /// Read-back failsafes latched, and whether one holds now.
    pub readback_failsafes: u64,
    pub readback_failsafe_active: bool,
}

struct Sender {
    url: LinkUrl,
    link: Option<Link>,
    encoder: FrameEncoder,
    backend: OutputBackend,
    pwm_min: u16,
    pwm_max: u16,
    target: (u8, u8),
    next_reopen_ns: u64,
    /// `px4_rates`: body rates and thrust from the stage's decision.
    rates: RateTarget,
}

impl Sender {
    /// Sends one command (`ctl`: the control sample it answers, if any);
    /// reopens the link (at most once a second) after a failure.
    fn send(
        &mut self,
        cmd: &MotorCommand,
        ctl: Option<&ControlSample>,
        status: &mut ActuatorStatus,
    ) -> bool {
        let now = monotonic_ns();
        if self.link.is_none() && now >= self.next_reopen_ns {
            self.next_reopen_ns = now + 1_000_000_000;
            match Link::open_sender(&self.url) {
                Ok(l) => {
                    self.link = Some(l);
                    status.link_reopens += 1;
                }
                Err(e) => log("actuator", &e.to_string()),
            }
        }
        let Some(link) = &mut self.link else {
            return false;
        };
        let msg = match self.backend {
            OutputBackend::Px4ActuatorTarget => messages::set_actuator_control_target(
                cmd.sensor_time_us,
                &cmd.pwm_us,
                self.pwm_min,
                self.pwm_max,
                self.target.0,
                self.target.1,
            ),
            OutputBackend::ArdupilotRcOverride => {
                messages::rc_channels_override(&cmd.pwm_us, self.target.0, self.target.1)
            }
            OutputBackend::Px4Rates => {
                let r = self.rates.command(&cmd.sample, ctl);
                messages::set_attitude_target_rates(
                    (cmd.sensor_time_us / 1000) as u32,
                    r.rate_rad_s,
                    r.thrust,
                    self.target.0,
                    self.target.1,
                )
            }
        };
        match link.send(self.encoder.encode(&msg)) {
            Ok(()) => true,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => false,
            Err(_) => {
                // The device went away (unplugged): reopen later.
                self.link = None;
                false
            }
        }
    }
}

pub fn run(args: &ActuatorArgs) -> Result<(), CliError> {
    let config = args.common.load_config()?;
    let url_text = if config.link.command_url.is_empty() {
        &config.link.url
    } else {
        &config.link.command_url
    };
    let url: LinkUrl = url_text.parse().map_err(|e: crate::link::LinkError| {
        CliError::Usage(format!("link.command_url / link.url: {e}"))
    })?;
    runtime::signals::install();
    for w in runtime::rt::apply(&config.processes.actuator).warnings {
        log("actuator", &w);
    }
    let instance = config.instance();
    let (node, _) = runtime::node::create(&format!("actuator-{}", std::process::id()))
        .map_err(|e| CliError::Runtime(e.to_string()))?;
    let rt = |e: ipc_types::TopicError| CliError::Runtime(e.to_string());
    let ctl_sub = TopicSubscriber::<ControlSample>::open_with(
        &node,
        &instance,
        4,
        config.pipeline.wake.into(),
    )
    .map_err(rt)?;
    let act_pub =
        TopicPublisher::<ActuatorSample>::open_with(&node, &instance, config.pipeline.wake.into())
            .map_err(rt)?;
    let readback_sub =
        TopicSubscriber::<ReadbackSample>::open_with_buffer(&node, &instance, 4).map_err(rt)?;
    let mut stage = ActuatorStage::new(&config);
    let mut sender = Sender {
        link: Link::open_sender(&url).ok(),
        url: url.clone(),
        encoder: FrameEncoder::new(config.link.system_id, config.link.component_id),
        backend: config.actuator.backend,
        pwm_min: config.pwm.min_us,
        pwm_max: config.pwm.max_us,
        target: (config.link.target_system, config.link.target_component),
        next_reopen_ns: 0,
        rates: RateTarget::new(&config),
    };
    let mut status_file = StatusFile::new(args.common.status_file.as_deref());
    let mut status = ActuatorStatus {
        role: "actuator",
        link: url.to_string(),
        backend: format!("{:?}", config.actuator.backend),
        pwm_min_sent: u16::MAX,
        ..ActuatorStatus::default()
    };
    let deadline_ns = stage.deadline_ns();
    let mut last_sent_ns = monotonic_ns();
    let mut readback_now = 0u32;
    // Reception (at ingest) of the newest input applied.
    let mut input_rx_ns = 0u64;

    while !runtime::signals::stop_requested() {
        let now = monotonic_ns();
        // The deadline also runs from the newest input's reception: one
        // that arrived 19 ms old (its controller died between send and
        // notify) must not buy another 20 ms.
        let stale_at = input_rx_ns + deadline_ns;
        let until = if stale_at > last_sent_ns {
            (last_sent_ns + deadline_ns).min(stale_at)
        } else {
            last_sent_ns + deadline_ns
        };
        ctl_sub
            .wait(Duration::from_nanos(until.saturating_sub(now)))
            .map_err(rt)?;
        if let Ok(Some((r, _))) = readback_sub.latest() {
            readback_now = r.flags;
            if r.flags & readback_flags::FAILSAFE != 0 && !status.readback_failsafe_active {
                status.readback_failsafe_active = true;
                status.readback_failsafes += 1;
                log("actuator", "read-back failsafe: the autopilot's outputs do not follow the commands; ramping down");
            }
        }
        let latest = ctl_sub.latest();
        let ctl = match &latest {
            Ok(Some((c, _))) => Some(*c),
            _ => None,
        };
        let cmd = match latest {
            Ok(Some((c, _))) if status.readback_failsafe_active => {
                let cmd = stage.forced_failsafe(&c, monotonic_ns());
                if stage.state() == safe_state::DISARMED
                    && c.flags & control_flags::ARMED == 0
                    && readback_now & readback_flags::FAILSAFE == 0
                {
                    status.readback_failsafe_active = false;
                    log("actuator", "read-back failsafe released: disarmed");
                }
                Some(cmd)
            }
            Ok(Some((c, _))) => Some(stage.process(&c, monotonic_ns())),
            Ok(None) => None,
            Err(e) => {
                status.receive_errors += 1;
                if status.receive_errors < 10 {
                    log("actuator", &e.to_string());
                }
                None
            }
        };
        let now = monotonic_ns();
        let cmd = match cmd {
            Some(c) => {
                input_rx_ns = c.sample.trace.rx_ns;
                c
            }
            None if now >= until => stage.on_timeout(now),
            None => continue,
        };
        let before_send = monotonic_ns();
        let sent = sender.send(&cmd, ctl.as_ref(), &mut status);
        last_sent_ns = monotonic_ns();
        if sent {
            status.commands_sent += 1;
            status.pwm_min_sent = status
                .pwm_min_sent
                .min(*cmd.pwm_us.iter().min().unwrap_or(&0));
            status.pwm_max_sent = status
                .pwm_max_sent
                .max(*cmd.pwm_us.iter().max().unwrap_or(&0));
        } else {
            status.send_failures += 1;
        }
        let mut sample = cmd.sample;
        if !sent {
            sample.flags |= ipc_types::actuator_flags::SEND_FAILED;
        }
        sample.commands_sent = status.commands_sent;
        sample.send_failures = status.send_failures;
        sample.trace.hop_ns[hop::ACTUATOR] = last_sent_ns;
        sample.write_ns = (last_sent_ns - before_send).min(u32::MAX as u64) as u32;
        if act_pub.publish(&sample).is_err() {
            status.publish_errors += 1;
        }
        status.safe_state = stage.state();
        status.counters = stage.counters;
        status_file.maybe_write(last_sent_ns, &status);
    }
    status.counters = stage.counters;
    status_file.write(monotonic_ns(), &status);
    Ok(())
}
