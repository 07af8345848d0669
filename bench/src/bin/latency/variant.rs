//! The configurations the harness measures: the transport of each pipeline
//! variant, its placement and load, and the matrix a run goes through.

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum Transport {
    /// (a) the real processes with the configuration as given (the
    /// default: futex doorbell wake-ups, priorities falling along the chain).
    Iox,
    /// (b) the same with iceoryx2's event service for the wake-ups
    /// (`pipeline.wake = "event"`).
    IoxEvent,
    /// (a) with the pipeline core kept busy by a SCHED_IDLE spinner.
    IoxKeepAlive,
    /// (c) UNIX domain sockets.
    Uds,
    /// (d) plain function calls in one process.
    InProcess,
    /// (f) the machine's IPC floor: four processes, one shared-memory slot
    /// and a futex per hop, no iceoryx2, no stage math.
    BareRelay,
}

impl Transport {
    fn label(self) -> &'static str {
        match self {
            Transport::Iox => "(a) iceoryx2, the configuration",
            Transport::IoxEvent => "(b) iceoryx2, event wake-ups",
            Transport::IoxKeepAlive => "(a) iceoryx2, core kept busy (SCHED_IDLE spinner)",
            Transport::Uds => "(c) UNIX domain sockets",
            Transport::InProcess => "(d) function calls, one process",
            Transport::BareRelay => "(f) bare relay: shared-memory slot + futex",
        }
    }
    fn key(self) -> &'static str {
        match self {
            Transport::Iox => "iox",
            Transport::IoxEvent => "iox-event",
            Transport::IoxKeepAlive => "iox-keepalive",
            Transport::Uds => "uds",
            Transport::InProcess => "inproc",
            Transport::BareRelay => "relay",
        }
    }
}

/// Equal priorities on the pipeline's core (the default before
/// 2026-12-22): a woken consumer waits until its producer blocks anyway, but
/// the order among the woken is the kernel's. With `block` (a `--config`
/// asking for `spin_then_block` would be refused under equal priorities).
const EQUAL_PRIORITIES: &[&str] = &[
    "processes.ingest.priority=80",
    "processes.estimator.priority=80",
    "processes.controller.priority=80",
    "processes.actuator.priority=80",
    "pipeline.wait=\"block\"",
];
/// Priorities falling along the chain (the default's; given again so the
/// variant holds under a `--config` without them): a spinning consumer
/// never holds off its producer.
const CHAIN_SPIN_THEN_BLOCK: &[&str] = &[
    "processes.ingest.priority=84",
    "processes.estimator.priority=83",
    "processes.controller.priority=82",
    "processes.actuator.priority=81",
    "pipeline.wait=\"spin_then_block\"",
];
/// The default with a PM QoS request of 0 µs held by each stage: what the
/// companion configuration asks for (on a machine without a cpuidle driver
/// it should change nothing).
const CPU_WAKEUP_0: &[&str] = &["pipeline.cpu_wakeup_latency_us=0"];
const SPIN_OWN_CORES: &[&str] = &[
    "processes.ingest.core=1",
    "processes.estimator.core=2",
    "processes.controller.core=3",
    "processes.actuator.core=4",
    "pipeline.wait=\"spin\"",
];

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub struct Variant {
    pub transport: Transport,
    /// Pinned cores + SCHED_FIFO from [processes.*] (else: OS placement, normal priority).
    pub realtime: bool,
    pub hog: bool,
    /// Extra config overrides defining a variant of the pipeline (e.g. (b)).
    pub tweak: &'static [&'static str],
    pub name: &'static str,
    /// (a) with the flight log and the ground-station link beside it (the
    /// logger and telemetry processes, as `quadctl launch` starts them).
    pub readers: bool,
}

impl Variant {
    pub fn key(&self) -> String {
        format!(
            "{}{}{}{}",
            self.transport.key(),
            if self.name.is_empty() {
                String::new()
            } else {
                // the key names files and iceoryx2 services: [A-Za-z0-9_-] only
                // ("600 s" was refused as an instance name)
                let name: String = self
                    .name
                    .chars()
                    .map(|c| {
                        if c.is_ascii_alphanumeric() || c == '_' {
                            c
                        } else {
                            '-'
                        }
                    })
                    .collect();
                format!("-{name}")
            },
            if self.realtime { "-rt" } else { "-os" },
            if self.hog { "-hog" } else { "-idle" },
        ) + if self.readers { "-readers" } else { "" }
    }
    pub fn label(&self) -> String {
        format!(
            "{}{}{}, {}, {}",
            self.transport.label(),
            if self.readers {
                " + flight log + ground-station link"
            } else {
                ""
            },
            if self.name.is_empty() {
                String::new()
            } else {
                format!(" [{}]", self.name)
            },
            if self.realtime {
                "pinned + FIFO"
            } else {
                "OS scheduling"
            },
            if self.hog { "CPU hog" } else { "idle" }
        )
    }

    /// The `--long` run: (a), pinned + FIFO, idle, for `--long-s` seconds.
    pub fn long_run() -> Variant {
        Variant {
            transport: Transport::Iox,
            realtime: true,
            hog: false,
            tweak: &[],
            name: "long",
            readers: false,
        }
    }
}

/// Every configuration of a run, in the order they are measured: each
/// transport pinned and unpinned, idle and under the hog, then the wait
/// strategies.
pub fn matrix(quick: bool) -> Vec<Variant> {
    let mut variants = vec![];
    for realtime in [true, false] {
        for hog in [false, true] {
            for transport in [
                Transport::Iox,
                Transport::IoxEvent,
                Transport::IoxKeepAlive,
                Transport::Uds,
                Transport::InProcess,
                Transport::BareRelay,
            ] {
                // The quick run keeps the baselines to the headline cases.
                if quick && transport != Transport::Iox && (hog || !realtime) {
                    continue;
                }
                variants.push(Variant {
                    transport,
                    realtime,
                    hog,
                    tweak: &[],
                    name: "",
                    readers: false,
                });
            }
        }
    }
    // pipeline.wait: the strategies need priorities that fall along the
    // chain on the shared core (the config refuses spin_then_block without);
    // "block" under equal priorities shows what the chain's order is worth.
    // "spin" needs a core per stage (five here with the stand-in
    // autopilot): it runs only where the machine has them.
    let spin_cores = flight_runtime::rt::num_cpus_online() >= 5;
    for (tweak, name) in [
        (EQUAL_PRIORITIES, "equal-priorities"),
        (CHAIN_SPIN_THEN_BLOCK, "chain-spin_then_block"),
        (CPU_WAKEUP_0, "cpu-wakeup-latency-0"),
    ]
    .into_iter()
    .chain(spin_cores.then_some((SPIN_OWN_CORES, "spin-own-cores")))
    {
        variants.push(Variant {
            transport: Transport::Iox,
            realtime: true,
            hog: false,
            tweak,
            name,
            readers: false,
        });
    }
    variants
}
