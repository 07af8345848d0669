//! Bringing the simulated Pixhawk up: the plant, the truth topic, the link
//! (its URLs in `--link-file`), the control socket, the status file and the
//! truth log; then the wait for the start (SIGUSR1, the companion's rate request).

use std::os::unix::net::UnixDatagram;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use iceoryx2::prelude::{ipc, Node};
use ipc_types::{TopicPublisher, TruthSample};

use super::args::SimArgs;
use super::endpoint::Endpoint;
use super::failsafe::OffboardFailsafe;
use super::port::Opened;
use super::truth::TruthLog;
use crate::common::{log, StatusFile};
use crate::error::CliError;
use flight_settings::config::Config;
use flight_sim::Simulator;
use ipc_types::monotonic_ns;

static GO: AtomicBool = AtomicBool::new(false);

extern "C" fn on_go(_: libc::c_int) {
    GO.store(true, Ordering::SeqCst);
}

/// SIGUSR1 starts the simulation (`--start-on-signal`).
pub(super) fn install_start_signal() {
    // SAFETY: installs a handler that only stores to an atomic.
    unsafe {
        let mut sa: libc::sigaction = core::mem::zeroed();
        sa.sa_sigaction = on_go as *const () as usize;
        libc::sigemptyset(&mut sa.sa_mask);
        libc::sigaction(libc::SIGUSR1, &sa, core::ptr::null_mut());
    }
}

/// Everything the process opened, before the first step. Fields drop in
/// this order: the truth log and the link close first, the publisher
/// before its node.
pub(super) struct Pixhawk {
    pub(super) truth_log: TruthLog,
    pub(super) status_file: StatusFile,
    pub(super) ep: Endpoint,
    pub(super) control: Option<UnixDatagram>,
    pub(super) failsafe: OffboardFailsafe,
    pub(super) sim: Simulator,
    pub(super) truth_pub: TopicPublisher<TruthSample>,
    pub(super) node: Node<ipc::Service>,
    pub(super) config: Config,
}

impl Pixhawk {
    pub(super) fn open(args: &SimArgs, config: Config) -> Result<Self, CliError> {
        let instance = config.instance();
        let (node, _) = flight_runtime::node::create(&format!("sim-{}", std::process::id()))
            .map_err(CliError::runtime)?;
        let truth_pub =
            TopicPublisher::<TruthSample>::open(&node, &instance).map_err(CliError::runtime)?;
        let sim = Simulator::new(&config).map_err(CliError::runtime)?;
        let failsafe = OffboardFailsafe::new(&config);

        let Opened {
            port,
            url,
            command_url,
        } = Opened::open(args, &config.autopilot)?;
        log(
            "sim",
            &format!("simulated Pixhawk on {url} (lockstep: {})", args.lockstep),
        );
        if let Some(path) = &args.link_file {
            std::fs::write(path, format!("{url}\n{command_url}\n"))
                .map_err(|e| CliError::context(path.display().to_string(), e))?;
        }
        let control = match &args.control_socket {
            None => None,
            Some(p) => Some(bind_control_socket(p)?),
        };
        let ep = Endpoint::new(port, url, args, &config, sim.imu_rate_hz());
        let status_file = StatusFile::new(args.common.status_file.as_deref());
        let truth_log = TruthLog::open(args.truth_log.as_ref())?;
        Ok(Self {
            truth_log,
            status_file,
            ep,
            control,
            failsafe,
            sim,
            truth_pub,
            node,
            config,
        })
    }

    /// Waits for the start: the launcher's SIGUSR1 (`--start-on-signal`),
    /// then in lockstep the companion's IMU rate request.
    pub(super) fn wait_for_start(&mut self, args: &SimArgs) {
        if args.start_on_signal {
            // Heartbeats only until the launcher says the pipeline is up.
            let mut next_hb = 0;
            while !GO.load(Ordering::SeqCst) && !flight_runtime::signals::stop_requested() {
                self.ep.idle(&mut next_hb);
            }
        }
        if args.lockstep {
            // The companion asks for the IMU rate right after connecting: wait
            // for it (bounded), so a lockstep run never starts with a few
            // default-rate samples and stays deterministic.
            let until = monotonic_ns() + 2_000_000_000;
            let mut next_hb = 0;
            while !self.ep.imu_interval_requested
                && monotonic_ns() < until
                && !flight_runtime::signals::stop_requested()
            {
                self.ep.idle(&mut next_hb);
            }
        }
    }
}

/// The control socket (non-blocking; a stale socket file is replaced).
fn bind_control_socket(p: &Path) -> Result<UnixDatagram, CliError> {
    let _ = std::fs::remove_file(p);
    let s = UnixDatagram::bind(p).map_err(|e| CliError::context(p.display().to_string(), e))?;
    s.set_nonblocking(true).map_err(CliError::runtime)?;
    Ok(s)
}
