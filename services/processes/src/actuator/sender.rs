//! The actuator's output to the autopilot: one MAVLink message per motor
//! command in the configured backend's form, over a link that is reopened
//! (at most once a second) when its device goes away.

use crate::error::CliError;
use flight_link::frame::FrameEncoder;
use flight_link::messages;
use flight_link::{Link, LinkUrl};
use flight_settings::config::{Config, OutputBackend};
use flight_stages::actuator::{ActuatorCounters, MotorCommand};
use flight_stages::rate_target::RateTarget;
use ipc_types::monotonic_ns;
use ipc_types::{hop, ActuatorSample, ControlSample};
use serde::Serialize;

use super::super::common::log;

/// The actuator process's status file.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ActuatorStatus {
    pub link: String,
    pub backend: String,
    pub safe_state: u32,
    #[serde(flatten)]
    pub sent: SendCounters,
    pub counters: ActuatorCounters,
    /// Read-back failsafes latched, and whether one holds now.
    pub readback_failsafes: u64,
    pub readback_failsafe_active: bool,
}

/// What the sender has done (top-level keys of the actuator's status file).
#[derive(Debug, Clone, Serialize)]
pub struct SendCounters {
    pub commands_sent: u64,
    pub send_failures: u64,
    pub link_reopens: u64,
    /// Lowest and highest pulse ever sent (the fault tests check the range).
    pub pwm_min_sent: u16,
    pub pwm_max_sent: u16,
}

impl Default for SendCounters {
    fn default() -> Self {
        Self {
            commands_sent: 0,
            send_failures: 0,
            link_reopens: 0,
            pwm_min_sent: u16::MAX,
            pwm_max_sent: 0,
        }
    }
}

pub struct Sender {
    pub url: LinkUrl,
    pub link: Option<Link>,
    pub encoder: FrameEncoder,
    pub backend: OutputBackend,
    pub pwm_min: u16,
    pub pwm_max: u16,
    pub target: (u8, u8),
    pub next_reopen_ns: u64,
    /// `px4_rates`: body rates and thrust from the stage's decision.
    pub rates: RateTarget,
    /// When the last command went out (the failsafe deadline runs from it).
    pub last_sent_ns: u64,
}

impl Sender {
    /// The command link (`link.command_url`, else `link.url`), opened now if
    /// the device is there (else at the first send).
    pub fn open(config: &Config) -> Result<Self, CliError> {
        let url_text = if config.link.command_url.is_empty() {
            &config.link.url
        } else {
            &config.link.command_url
        };
        let url: LinkUrl = url_text.parse().map_err(|e: flight_link::LinkError| {
            CliError::Usage(format!("link.command_url / link.url: {e}"))
        })?;
        Ok(Self {
            link: Link::open_sender(&url).ok(),
            url,
            encoder: FrameEncoder::new(config.link.system_id, config.link.component_id),
            backend: config.actuator.backend,
            pwm_min: config.pwm.min_us,
            pwm_max: config.pwm.max_us,
            target: (config.link.target_system, config.link.target_component),
            next_reopen_ns: 0,
            rates: RateTarget::new(config),
            last_sent_ns: monotonic_ns(),
        })
    }

    /// Sends `cmd` (answering `ctl`, if any) and returns the sample of
    /// what was commanded, stamped with the send's end as the actuator's hop
    /// time and the write's duration.
    pub fn command(
        &mut self,
        cmd: MotorCommand,
        ctl: Option<&ControlSample>,
        counters: &mut SendCounters,
    ) -> ActuatorSample {
        let before_send = monotonic_ns();
        let sent = self.send(&cmd, ctl, &mut counters.link_reopens);
        let sent_ns = monotonic_ns();
        self.last_sent_ns = sent_ns;
        let mut sample = cmd.sample;
        if sent {
            counters.commands_sent += 1;
            let (lo, hi) = cmd
                .pwm_us
                .iter()
                .fold((u16::MAX, 0), |(a, b), &p| (a.min(p), b.max(p)));
            counters.pwm_min_sent = counters.pwm_min_sent.min(lo);
            counters.pwm_max_sent = counters.pwm_max_sent.max(hi);
        } else {
            counters.send_failures += 1;
            sample.flags |= ipc_types::actuator_flags::SEND_FAILED;
        }
        sample.commands_sent = counters.commands_sent;
        sample.send_failures = counters.send_failures;
        sample.trace.hop_ns[hop::ACTUATOR] = sent_ns;
        sample.write_ns = (sent_ns - before_send).min(u32::MAX as u64) as u32;
        sample
    }

    /// Sends one command (`ctl`: the control sample it answers, if any);
    /// reopens the link (at most once a second) after a failure.
    fn send(
        &mut self,
        cmd: &MotorCommand,
        ctl: Option<&ControlSample>,
        link_reopens: &mut u64,
    ) -> bool {
        let now = monotonic_ns();
        if self.link.is_none() && now >= self.next_reopen_ns {
            self.next_reopen_ns = now + 1_000_000_000;
            match Link::open_sender(&self.url) {
                Ok(l) => {
                    self.link = Some(l);
                    *link_reopens += 1;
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
