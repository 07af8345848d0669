//! The one start-up sequence of a simulated flight, shared by `quadctl fly`
//! and the fault campaign: the simulated Pixhawk first (it writes its link
//! URLs to a file), then the pipeline pointed at those URLs, then the topic
//! readers (logger, telemetry). Every child gets its log and status file in
//! the run folder. The caller opens its own subscribers, waits for the wiring
//! ([`super::supervisor::wait_until_wired`]) and then starts the simulation
//! (SIGUSR1 to the sim). [`readers`] is the reader set `quadctl launch`
//! starts too.

use std::path::{Path, PathBuf};
use std::time::Duration;

use super::supervisor::{wait_for_sim_urls, ChildSpec, Role, Supervisor};

/// Why a flight did not start.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    #[error("cannot start {role}")]
    Spawn {
        role: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("the simulated Pixhawk did not start (see {})", .0.display())]
    SimDidNotStart(PathBuf),
    #[error("--dedicated-binaries: {} not found (build them with `cargo build --release --bins`)", .0.display())]
    MissingBinary(PathBuf),
}

/// Where the pieces of one simulated flight go, and how its children run.
#[derive(Debug, Clone)]
pub struct FlightStart {
    /// The run folder: logs, status files, the link file, the control socket.
    pub dir: PathBuf,
    /// The configuration every child reads (written by the caller).
    pub config_path: PathBuf,
    pub truth_log: PathBuf,
    pub lockstep: bool,
    /// Stop the simulation after this long, s (None: the script's end).
    pub duration_s: Option<f64>,
    /// Run each role's dedicated binary (next to this executable) instead
    /// of `<supervisor's executable> process <role>`.
    pub dedicated_binaries: bool,
}

/// The topic readers `config` enables, in their start order, each with its
/// arguments beyond `--config` and `--status-file`: the logger writes
/// `flight.ulg` in the run folder `dir`; the ground-station link saves the
/// gains tuned in flight to `params.toml` there and reports the logger's
/// status. The one set `quadctl fly` and `quadctl launch` start.
pub fn readers(config: &flight_settings::config::Config, dir: &Path) -> Vec<(Role, Vec<String>)> {
    let path = |name: &str| dir.join(name).display().to_string();
    let mut v = vec![];
    if config.logger.enabled {
        v.push((Role::Logger, vec!["--output".into(), path("flight.ulg")]));
    }
    if config.telemetry.enabled {
        v.push((
            Role::Telemetry,
            vec![
                "--save-config".into(),
                path("params.toml"),
                "--logger-status".into(),
                path(&format!("{}.status.json", Role::Logger.name())),
            ],
        ));
    }
    v
}

fn toml_string(s: &str) -> String {
    format!("{s:?}")
}

impl FlightStart {
    pub fn status_path(&self, role: Role) -> PathBuf {
        self.dir.join(format!("{}.status.json", role.name()))
    }

    fn log_path(&self, role: Role) -> PathBuf {
        self.dir.join(format!("{}.log", role.name()))
    }

    fn child(
        &self,
        role: Role,
        args: Vec<String>,
        restart: bool,
    ) -> Result<ChildSpec, LaunchError> {
        let program = if self.dedicated_binaries {
            let exe = std::env::current_exe().map_err(|source| LaunchError::Spawn {
                role: role.name(),
                source,
            })?;
            let p = exe.with_file_name(role.binary());
            if !p.exists() {
                return Err(LaunchError::MissingBinary(p));
            }
            Some(p)
        } else {
            None
        };
        Ok(ChildSpec {
            role,
            args,
            log: self.log_path(role),
            restart,
            program,
        })
    }

    fn spawn(&self, sup: &mut Supervisor, spec: ChildSpec) -> Result<(), LaunchError> {
        let role = spec.role.name();
        sup.spawn(spec)
            .map(drop)
            .map_err(|source| LaunchError::Spawn { role, source })
    }

    /// Starts the simulated Pixhawk (waiting for SIGUSR1 before its first
    /// step) and returns its link URLs (`link.url`, `link.command_url`).
    pub fn start_sim(
        &self,
        sup: &mut Supervisor,
        timeout: Duration,
    ) -> Result<(String, String), LaunchError> {
        let link_file = self.dir.join("link.url");
        let _ = std::fs::remove_file(&link_file);
        let mut args = vec![
            "--config".to_string(),
            self.config_path.display().to_string(),
            "--link-file".into(),
            link_file.display().to_string(),
            "--truth-log".into(),
            self.truth_log.display().to_string(),
            "--control-socket".into(),
            self.dir.join("sim.sock").display().to_string(),
            "--status-file".into(),
            self.status_path(Role::Sim).display().to_string(),
            "--start-on-signal".into(),
        ];
        if self.lockstep {
            args.push("--lockstep".into());
        }
        if let Some(d) = self.duration_s {
            args.push("--duration-s".into());
            args.push(d.to_string());
        }
        let spec = self.child(Role::Sim, args, false)?;
        self.spawn(sup, spec)?;
        wait_for_sim_urls(&link_file, timeout)
            .ok_or_else(|| LaunchError::SimDidNotStart(self.log_path(Role::Sim)))
    }

    /// Starts the pipeline processes in `order`, pointed at the sim's link;
    /// the supervisor restarts them when they die.
    pub fn start_pipeline(
        &self,
        sup: &mut Supervisor,
        order: &[Role],
        url: &str,
        command_url: &str,
    ) -> Result<(), LaunchError> {
        for &role in order {
            let args = vec![
                "--config".into(),
                self.config_path.display().to_string(),
                "--set".into(),
                format!("link.url={}", toml_string(url)),
                "--set".into(),
                format!("link.command_url={}", toml_string(command_url)),
                "--status-file".into(),
                self.status_path(role).display().to_string(),
            ];
            let spec = self.child(role, args, true)?;
            self.spawn(sup, spec)?;
        }
        Ok(())
    }

    /// Starts a topic reader (logger, telemetry) with its own arguments.
    pub fn start_reader(
        &self,
        sup: &mut Supervisor,
        role: Role,
        extra: Vec<String>,
    ) -> Result<(), LaunchError> {
        let mut args = vec![
            "--config".to_string(),
            self.config_path.display().to_string(),
            "--status-file".into(),
            self.status_path(role).display().to_string(),
        ];
        args.extend(extra);
        let spec = self.child(role, args, true)?;
        self.spawn(sup, spec)
    }
}
