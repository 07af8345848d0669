//! `quadctl`: the command line of the stack. Each subcommand lives in its own
//! module; this one only parses and dispatches.

use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

mod calibrate;
mod calibrate_mag;
mod estimate;
pub mod faults;
pub mod fly;
mod gcs_key;
mod identify;
pub mod launch;
pub mod link_session;
pub mod plot;
mod replay;
pub mod sweep;

/// `quadctl --version`: the crate version, the git commit it was built
/// from (build.rs) and the layout version of the shared-memory samples
/// (processes of different layouts refuse each other's samples).
pub fn long_version() -> &'static str {
    static V: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    V.get_or_init(|| {
        format!(
            "{}\ncommit {}\nsample layout version {}",
            env!("CARGO_PKG_VERSION"),
            env!("QUAD_GIT_COMMIT"),
            ipc_types::LAYOUT_VERSION
        )
    })
}

#[derive(Debug, Parser)]
#[command(
    name = "quadctl",
    version,
    long_version = long_version(),
    after_help = "Examples:\n  quadctl                         fly the default scenario (same as `quadctl fly`)\n  quadctl fly --lockstep --controller nested\n  quadctl <command> --help        options and an example of each command",
    about = "Quadrotor attitude estimation and control: fly, replay, calibrate, identify"
)]
pub struct Cli {
    /// Without a command: `fly` with the default scenario.
    #[command(subcommand)]
    pub command: Option<Command>,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Fly the scripted scenario on the simulated Pixhawk (the default command).
    #[command(
        after_help = "Example:\n  quadctl fly --lockstep --controller pid --set observer.k1=1.2"
    )]
    Fly(fly::FlyArgs),
    /// Fly the scenario with each controller and compare them (Table 6.1).
    #[command(after_help = "Example:\n  quadctl compare --sweep --controller pd")]
    Compare(sweep::CompareArgs),
    /// Run the simulated Pixhawk alone (prints its link; connect your own tools or the pipeline).
    #[command(after_help = "Example:\n  quadctl sim --lockstep")]
    Sim(flight_processes::sim::SimArgs),
    /// On the companion computer: preflight checks, then the pipeline against the real autopilot.
    #[command(after_help = "Example:\n  quadctl launch --config /etc/quadrotor/companion.toml")]
    Launch(launch::LaunchArgs),
    /// Calibrate on the vehicle over the live link (Section 4.2, Table 5.1); writes the config.
    #[command(
        after_help = "Example:\n  quadctl calibrate gyro --config /etc/quadrotor/companion.toml"
    )]
    Calibrate(calibrate::CalibrateArgs),
    /// The fault-injection campaign (docs/failsafe.md): kill, cut, corrupt; prints the table.
    #[command(
        after_help = "Examples:\n  quadctl faults --only kill --kill-trials 5\n  quadctl faults --soak 1800 --pyulog target/pyenv/bin/python"
    )]
    Faults(faults::FaultsArgs),
    /// Run one process of the stack (the launcher starts these).
    #[command(subcommand, hide = true)]
    Process(flight_processes::ProcessCommand),
    /// Run the nonlinear observer (4.7)/(4.8) over an IMU recording.
    #[command(
        after_help = "Example:\n  quadctl estimate --input imu.csv.gz --output attitude.csv"
    )]
    Estimate(estimate::EstimateArgs),
    /// Fit the magnetometer model (4.11) to a recording, (4.13)–(4.16).
    #[command(after_help = "Example:\n  quadctl calibrate-mag --input mag.csv")]
    CalibrateMag(calibrate_mag::CalibrateMagArgs),
    /// Moment of inertia from a bifilar-pendulum oscillation record, (3.18).
    #[command(
        after_help = "Example:\n  quadctl inertia --input pendulum.csv --axis roll --d 0.285 --l 0.540 --m 1.3913"
    )]
    Inertia(identify::InertiaArgs),
    /// Thrust and torque coefficients from propeller data, (3.16)/(3.17).
    #[command(
        after_help = "Example:\n  quadctl identify-prop --thrust-kg 0.527 --torque-nm 0.08 --rpm 6620"
    )]
    IdentifyProp(identify::IdentifyPropArgs),
    /// The rotor-drag coefficient μ (observer.drag_per_s) from a flight log
    /// with held roll or pitch sticks.
    #[command(after_help = "Example:\n  quadctl identify-drag runs/20261225-081500")]
    IdentifyDrag(identify::IdentifyDragArgs),
    /// PNGs like Figs. 4.2, 6.2, 6.3, 6.9–6.13 and a latency histogram from a flight log.
    #[command(after_help = "Example:\n  quadctl plot runs/20261212-111518/flight.ulg")]
    Plot(plot::PlotArgs),
    /// Re-run a flight log's IMU and RC samples through the estimator and
    /// controller with the configuration flown or another one (PX4 replay).
    #[command(
        after_help = "Examples:\n  quadctl replay runs/20261212-111518           # the flight's own config.toml: bit for bit\n  quadctl replay runs/20261212-111518 --set observer.k1=1.6 --out k1-1.6/"
    )]
    Replay(replay::ReplayArgs),
    /// Shell completions on stdout: `quadctl completions bash > /etc/bash_completion.d/quadctl`.
    #[command(after_help = "Example:\n  quadctl completions zsh > ~/.zfunc/_quadctl")]
    Completions(CompletionsArgs),
    /// A flight log (ULog) as one CSV file per topic.
    #[command(
        after_help = "Example:\n  quadctl export runs/20261212-111518/flight.ulg --csv out/"
    )]
    Export(plot::ExportArgs),
    /// The MAVLink 2 signing key of the ground-station link (`telemetry.signing`).
    #[command(
        subcommand,
        after_help = "Example:\n  quadctl gcs-key new --out /etc/quadrotor/gcs.key && quadctl gcs-key show /etc/quadrotor/gcs.key"
    )]
    GcsKey(gcs_key::GcsKeyCommand),
}

#[derive(Debug, Args)]
pub struct CompletionsArgs {
    /// The shell
    #[arg(value_enum)]
    pub shell: clap_complete::Shell,
}

/// Entry point of the `quadctl` binary.
pub fn main() -> ExitCode {
    flight_processes::logging::init();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            // clap prints help/version to stdout (exit 0) and errors to stderr (exit 2).
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    // No command: fly the default scenario.
    let cli = match cli.command {
        Some(_) => cli,
        None => Cli::parse_from(["quadctl", "fly"]),
    };
    let Some(command) = &cli.command else {
        return ExitCode::from(2);
    };
    let result = match command {
        Command::Fly(a) => fly::run(a),
        Command::Faults(a) => faults::run(a),
        Command::Compare(a) => sweep::run(a),
        Command::Process(p) => flight_processes::run(p),
        Command::Launch(a) => launch::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Sim(a) => flight_processes::sim::run(a),
        Command::Estimate(a) => estimate::run(a),
        Command::CalibrateMag(a) => calibrate_mag::run(a),
        Command::Inertia(a) => identify::inertia(a),
        Command::IdentifyProp(a) => identify::identify_prop(a),
        Command::IdentifyDrag(a) => identify::identify_drag(a),
        Command::Plot(a) => plot::plot(a),
        Command::Replay(a) => replay::run(a),
        Command::Export(a) => plot::export(a),
        Command::GcsKey(c) => gcs_key::run(c),
        Command::Completions(a) => {
            use clap::CommandFactory;
            clap_complete::generate(
                a.shell,
                &mut Cli::command(),
                "quadctl",
                &mut std::io::stdout(),
            );
            Ok(())
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("quadctl: error: {}", e.report());
            e.exit_code()
        }
    }
}
