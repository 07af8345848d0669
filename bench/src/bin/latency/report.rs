//! The report (`report.md`, also printed): the machine's floor, one table
//! per view of the configurations' latencies, the targets' verdicts, the
//! wait strategies and a note on the link.

use std::fmt::Write;
use std::path::Path;

use bench::floor::{self, Floor};
use flight_settings::config::Config;
use hdrhistogram::Histogram;
use ipc_types::hop;

use crate::figures::{pass, us};
use crate::paired::{self, Round};
use crate::run::RunResult;
use crate::variant::Transport;

/// The runs a report is made of: the matrix and the `--long` run.
struct Runs<'a> {
    results: &'a [RunResult],
    long: Option<&'a RunResult>,
    /// (f), (a), (c) back to back: the verdict's ratios where present.
    paired: &'a [Round],
}

impl<'a> Runs<'a> {
    /// The tables' rows: the matrix, then the long run.
    fn rows(&self) -> impl Iterator<Item = &'a RunResult> + 'a {
        self.results.iter().chain(self.long)
    }

    /// (f) under the same placement and load, else the pinned idle one.
    fn relay_for(&self, r: &RunResult) -> Option<&'a RunResult> {
        let same = |b: &&RunResult| {
            b.variant.transport == Transport::BareRelay
                && b.variant.realtime == r.variant.realtime
                && b.variant.hog == r.variant.hog
        };
        self.results.iter().find(same).or_else(|| {
            self.results.iter().find(|b| {
                b.variant.transport == Transport::BareRelay && b.variant.realtime && !b.variant.hog
            })
        })
    }

    /// (c) under the same placement and load.
    fn socket_baseline(&self, r: &RunResult) -> Option<&'a RunResult> {
        self.results.iter().find(|b| {
            b.variant.transport == Transport::Uds
                && b.variant.realtime == r.variant.realtime
                && b.variant.hog == r.variant.hog
        })
    }
}

/// Writes `report.md` into `dir` and returns its text.
pub fn report(
    results: &[RunResult],
    floor: &Floor,
    dir: &Path,
    seconds: f64,
    long: Option<&RunResult>,
    base: &Config,
    paired: &[Round],
) -> String {
    let runs = Runs {
        results,
        long,
        paired,
    };
    let mut s = String::new();
    header(&mut s, seconds, base);
    machine_floor(&mut s, floor, &runs);
    end_to_end(&mut s, &runs);
    without_link_write(&mut s, &runs);
    per_hop(&mut s, &runs);
    per_hop_vs_relay(&mut s, &runs);
    missed_deadlines(&mut s, &runs);
    paired::section(&mut s, paired);
    paired::readers_section(&mut s, paired);
    targets(&mut s, &runs, &floor.latency);
    wait_strategies(&mut s, results);
    the_link(&mut s);
    let _ = std::fs::write(dir.join("report.md"), &s);
    s
}

/// What (a) runs: the configuration's wake-up, wait and placement.
pub fn describe(c: &Config) -> String {
    let p = &c.processes;
    let stages = [&p.ingest, &p.estimator, &p.controller, &p.actuator];
    let cores: Vec<String> = stages.iter().map(|s| s.core.to_string()).collect();
    let prios: Vec<String> = stages.iter().map(|s| s.priority.to_string()).collect();
    format!(
        "wake = {}, wait = {}; ingest / estimator / controller / actuator on cores {} at SCHED_FIFO {}",
        format!("{:?}", c.pipeline.wake).to_lowercase(),
        format!("{:?}", c.pipeline.wait).to_lowercase(),
        cores.join(" / "),
        prios.join(" / "),
    )
}

fn header(s: &mut String, seconds: f64, base: &Config) {
    let _ = writeln!(s, "# Pipeline latency report\n");
    let _ = writeln!(
        s,
        "{} — {} vCPU ({}; cpuidle driver {}), {} s per configuration after 1 s of warm-up, 1 kHz IMU source on a pseudo-terminal.\n",
        humantime::format_rfc3339_seconds(std::time::SystemTime::now()),
        flight_runtime::rt::num_cpus_online(),
        cpu_model(),
        cpuidle_driver(),
        seconds
    );
    let _ = writeln!(s, "(a), the configuration measured: {}.\n", describe(base));
}

/// The CPU's model name (`/proc/cpuinfo`): runs on different hosts of the
/// same VM kind differ by 3× per hop, so a report names its host.
fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find_map(|l| l.strip_prefix("model name")?.split_once(':'))
                .map(|(_, m)| m.trim().to_string())
        })
        .unwrap_or_else(|| "CPU model unknown".into())
}

/// The guest's idle driver: the PM QoS row depends on it (slower with
/// `haltpoll` in the one run there, no effect without a driver).
fn cpuidle_driver() -> String {
    std::fs::read_to_string("/sys/devices/system/cpu/cpuidle/current_driver")
        .map(|d| d.trim().to_string())
        .unwrap_or_else(|_| "none".into())
}

/// The timer wake-up floor, then the bare relays: the machine's IPC floor.
fn machine_floor(s: &mut String, floor: &Floor, runs: &Runs) {
    let _ = writeln!(s, "## The machine's own floor (same run)\n");
    let fl = &floor.latency;
    let _ = writeln!(
        s,
        "{}: wake-up latency p50 {:.1} µs, p90 {:.1}, p99 {:.1}, p99.9 {:.1}, max {:.1} µs over {} cycles.\n",
        floor.describe(),
        us(fl, 0.5),
        us(fl, 0.9),
        us(fl, 0.99),
        us(fl, 0.999),
        fl.max() as f64 / 1e3,
        fl.len()
    );
    // The pipeline core's own detector, in the default configuration's windows.
    for r in runs.rows().filter(|r| {
        let v = &r.variant;
        v.transport == Transport::Iox && v.tweak.is_empty() && !v.hog
    }) {
        if let Some(c) = &r.core_floor {
            let l = &c.latency;
            let _ = writeln!(
                s,
                "{}: the pipeline core's detector (FIFO 99, every {} µs, a quarter of the IMU period off its grid): wake-up latency p50 {:.1} µs, p99 {:.1}, max {:.1} µs over {} cycles, {} stalls (a wake-up over {} µs late).\n",
                r.variant.label(),
                c.period_ns / 1000,
                us(l, 0.5),
                us(l, 0.99),
                l.max() as f64 / 1e3,
                l.len(),
                c.stalls.len(),
                floor::STALL_NS / 1000
            );
        }
    }
    for f in runs
        .results
        .iter()
        .filter(|r| r.variant.transport == Transport::BareRelay)
    {
        let _ = writeln!(
            s,
            "{}: per hop p50 → estimator {:.1} µs, → controller {:.1}, → actuator sent {:.1}; ready p50 {:.1} µs, p99 {:.1}, over {} samples.\n",
            f.variant.label(),
            us(&f.hops[hop::ESTIMATOR], 0.5),
            us(&f.hops[hop::CONTROLLER], 0.5),
            us(&f.hops[hop::ACTUATOR], 0.5),
            us(&f.ready, 0.5),
            us(&f.ready, 0.99),
            f.samples
        );
    }
}

fn end_to_end(s: &mut String, runs: &Runs) {
    let _ = writeln!(
        s,
        "## End to end: ingest receives the IMU sample → actuator has written the motor command\n"
    );
    let _ = writeln!(
        s,
        "| configuration | p50 µs | p90 | p99 | p99.9 | p99.99 | max | serial round trip p50 / p99 µs | 1 kHz jitter p99 µs | > 1 ms (during a machine stall) | machine stalls | estimator missed | CPU % | ctx sw/s | p50 ÷ (c) | p99 ÷ (c) |"
    );
    let _ = writeln!(
        s,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for r in runs.rows() {
        let h = &r.e2e;
        let (rp50, rp99) = match runs.socket_baseline(r) {
            Some(b) => (
                format!("{:.2}", us(h, 0.5) / us(&b.e2e, 0.5)),
                format!("{:.2}", us(h, 0.99) / us(&b.e2e, 0.99)),
            ),
            // the quick run has no socket baseline under this placement/load
            None => ("—".to_string(), "—".to_string()),
        };
        let _ = writeln!(
            s,
            "| {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.0} / {:.0} | {:.1} | {} ({}) | {} | {} | {:.1} | {:.0} | {} | {} |",
            r.variant.label(),
            us(h, 0.5),
            us(h, 0.9),
            us(h, 0.99),
            us(h, 0.999),
            us(h, 0.9999),
            h.max() as f64 / 1e3,
            us(&r.round_trip, 0.5),
            us(&r.round_trip, 0.99),
            us(&r.jitter, 0.99),
            r.over_deadline,
            r.over_deadline_in_stall,
            r.floor.stalls.len(),
            r.estimator_missed.map_or("—".into(), |m| m.to_string()),
            r.cpu_pct,
            r.switches_per_s,
            rp50,
            rp99
        );
    }
}

fn without_link_write(s: &mut String, runs: &Runs) {
    let _ = writeln!(
        s,
        "\n## Without the link write: ingest receives → command ready for the link\n"
    );
    let _ = writeln!(s, "The pty write of the command (the tty layer wakes the reader on the other core) is a cost of the pseudo-terminal; a UART driver on the vehicle queues 55 bytes in a few µs.\n");
    let _ = writeln!(
        s,
        "| configuration | ready p50 µs | p90 | p99 | p99.9 | max | link write p50 / p99 µs |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for r in runs.rows() {
        let h = &r.ready;
        let _ = writeln!(
            s,
            "| {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} / {:.1} |",
            r.variant.label(),
            us(h, 0.5),
            us(h, 0.9),
            us(h, 0.99),
            us(h, 0.999),
            h.max() as f64 / 1e3,
            us(&r.write, 0.5),
            us(&r.write, 0.99)
        );
    }
}

fn per_hop(s: &mut String, runs: &Runs) {
    let _ = writeln!(s, "\n## Per hop, p50 / p99 µs\n");
    let _ = writeln!(s, "| configuration | link → ingest published | → estimator | → controller | → actuator sent | samples / sent |");
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for r in runs.rows() {
        let f = |h: &Histogram<u64>| format!("{:.1} / {:.1}", us(h, 0.5), us(h, 0.99));
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} / {} |",
            r.variant.label(),
            f(&r.hops[0]),
            f(&r.hops[1]),
            f(&r.hops[2]),
            f(&r.hops[3]),
            r.samples,
            r.sent
        );
    }
}

fn per_hop_vs_relay(s: &mut String, runs: &Runs) {
    let _ = writeln!(
        s,
        "\n## Per hop ÷ the bare relay (f), p50 (same placement and load; else the pinned idle relay)\n"
    );
    let _ = writeln!(
        s,
        "| configuration | → estimator | → controller | → actuator sent | ready p50 | ready p99 |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for r in runs.rows() {
        let Some(f) = runs.relay_for(r) else { continue };
        let q =
            |a: &Histogram<u64>, b: &Histogram<u64>, p: f64| format!("{:.2}", us(a, p) / us(b, p));
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} |",
            r.variant.label(),
            q(&r.hops[hop::ESTIMATOR], &f.hops[hop::ESTIMATOR], 0.5),
            q(&r.hops[hop::CONTROLLER], &f.hops[hop::CONTROLLER], 0.5),
            q(&r.hops[hop::ACTUATOR], &f.hops[hop::ACTUATOR], 0.5),
            q(&r.ready, &f.ready, 0.5),
            q(&r.ready, &f.ready, 0.99)
        );
    }
}

/// Where the IMU sample was when each estimator deadline passed.
fn missed_deadlines(s: &mut String, runs: &Runs) {
    let _ = writeln!(
        s,
        "\n## Estimator deadlines passed without an IMU sample\n\nAt each, the estimator publishes a prediction carrying the last sample's trace; those outputs are not in the latency tables above. With the real processes they are counted from the estimator's outputs on the attitude topic (the controller answers only the newest of a burst, so a prediction or its late sample may have no command), with the baselines from the commands. Each is put where the next IMU sample was at the deadline (\"next sample missing\": not among them): not yet written by the stand-in autopilot (its tick late: a stall of its core, core 0, where the stall detector runs), written but not yet read by ingest (the pty's transit or ingest's wake-up), or read by ingest already (the pipeline's own delay).\n"
    );
    let _ = writeln!(
        s,
        "| configuration | estimator's count | predictions seen | source late (in a measured stall) | link late | pipeline | next sample missing |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for r in runs
        .rows()
        .filter(|r| r.gaps.total() > 0 || r.estimator_missed.unwrap_or(0) > 0)
    {
        let g = &r.gaps;
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} ({}) | {} | {} | {} |",
            r.variant.label(),
            r.estimator_missed.map_or("—".into(), |m| m.to_string()),
            g.total(),
            g.source_late,
            g.source_late_in_stall,
            g.link_late,
            g.pipeline,
            g.unknown
        );
    }
}

/// The verdicts, on the long run where there is one, else on (a) pinned
/// and idle; `fl` is the machine's floor.
fn targets(s: &mut String, runs: &Runs, fl: &Histogram<u64>) {
    let a = runs.results.iter().find(|r| {
        r.variant.transport == Transport::Iox
            && r.variant.realtime
            && !r.variant.hog
            && r.variant.name.is_empty()
    });
    let c = runs
        .results
        .iter()
        .find(|r| r.variant.transport == Transport::Uds && r.variant.realtime && !r.variant.hog);
    let _ = writeln!(s, "\n## Targets (2-vCPU machine)\n");
    let Some(a) = runs.long.or(a) else { return };
    floor_targets(s, a, fl);
    if let Some(c) = c {
        socket_targets(s, a, c);
    }
    if !runs.paired.is_empty() {
        paired::targets(s, runs.paired);
        return;
    }
    if let Some(c) = c {
        ready_targets(s, a, c, runs.relay_for(a));
    }
    if let Some(f) = runs.relay_for(a) {
        relay_targets(s, a, f);
    }
}

/// Latency against the floor, deadlines and CPU.
fn floor_targets(s: &mut String, a: &RunResult, fl: &Histogram<u64>) {
    let p50 = us(&a.e2e, 0.5);
    let _ = writeln!(
        s,
        "- end-to-end p50 ≤ 10 µs: {:.1} µs — {}",
        p50,
        pass(p50 <= 10.0)
    );
    let (p99, f99) = (us(&a.e2e, 0.99), us(fl, 0.99));
    let (p999, f999) = (us(&a.e2e, 0.999), us(fl, 0.999));
    let _ = writeln!(
        s,
        "- p99 within 1.2× the floor's: {p99:.1} vs {f99:.1} µs — {}; p99.9: {p999:.1} vs {f999:.1} µs — {}",
        pass(p99 <= 1.2 * f99),
        pass(p999 <= 1.2 * f999)
    );
    // A deadline passed because the IMU sample was late upstream is
    // explained by where it was (source: its own late tick; link: written,
    // not yet read), measured from the sample's timestamps.
    let g = &a.gaps;
    let unexplained = a.over_deadline - a.over_deadline_in_stall + g.pipeline + g.unknown;
    let _ = writeln!(
        s,
        "- no missed 1 kHz deadline not explained by a machine stall: {} commands over 1 ms, {} of them during a stall measured on core 0 or the pipeline's core; {} estimator deadlines passed without an IMU sample: the stand-in autopilot wrote it late {} ({} in a stall the detector measured), the pty delivered it late {}, the pipeline had it {}, next sample missing {} — {}",
        a.over_deadline,
        a.over_deadline_in_stall,
        g.total(),
        g.source_late,
        g.source_late_in_stall,
        g.link_late,
        g.pipeline,
        g.unknown,
        pass(unexplained == 0)
    );
    if !a.late_unexplained.is_empty() {
        let each: Vec<String> = a
            .late_unexplained
            .iter()
            .map(|h| {
                let hops_us: Vec<String> = h
                    .iter()
                    .map(|&v| format!("{:.0}", v as f64 / 1e3))
                    .collect();
                hops_us.join(" / ")
            })
            .collect();
        let _ = writeln!(
            s,
            "  (late commands no measured stall explains, hops link → ingest published / → estimator / → controller / → actuator sent, µs: {})",
            each.join("; ")
        );
    }
    let _ = writeln!(
        s,
        "- pipeline CPU ≤ 10 % of one core: {:.1} % — {}",
        a.cpu_pct,
        pass(a.cpu_pct <= 10.0)
    );
}

/// Against (c), the socket baseline pinned and idle.
fn socket_targets(s: &mut String, a: &RunResult, c: &RunResult) {
    let r = us(&c.e2e, 0.99) / us(&a.e2e, 0.99);
    let _ = writeln!(
        s,
        "- end-to-end p99 ≥ 2× lower than the socket baseline: {r:.2}× — {}",
        pass(r >= 2.0)
    );
}

/// Ready against (c) from single rows (without paired rounds), with the
/// relay's own ratio beside it.
fn ready_targets(s: &mut String, a: &RunResult, c: &RunResult, f: Option<&RunResult>) {
    let (r50, r99) = (
        us(&a.ready, 0.5) / us(&c.ready, 0.5),
        us(&a.ready, 0.99) / us(&c.ready, 0.99),
    );
    let _ = writeln!(
        s,
        "- ready p50 ≤ 0.6× the socket variant's: {r50:.2}× — {}; ready p99 ≤ the socket variant's: {r99:.2}× — {}",
        pass(r50 <= 0.6),
        pass(r99 <= 1.0)
    );
    // What the target asks of the pipeline, measured against the floor.
    if let Some(f) = f {
        let _ = writeln!(
            s,
            "  (the bare relay's own ready, the machine's IPC floor, is {:.2}× the sockets' at p50 and {:.2}× at p99 in this run)",
            us(&f.ready, 0.5) / us(&c.ready, 0.5),
            us(&f.ready, 0.99) / us(&c.ready, 0.99)
        );
    }
}

/// Per hop against (f), the bare relay.
fn relay_targets(s: &mut String, a: &RunResult, f: &RunResult) {
    for (name, k) in [
        ("→ estimator", hop::ESTIMATOR),
        ("→ controller", hop::CONTROLLER),
        ("→ actuator sent", hop::ACTUATOR),
    ] {
        let (p, b) = (us(&a.hops[k], 0.5), us(&f.hops[k], 0.5));
        let _ = writeln!(
            s,
            "- per hop p50 ≤ 1.5× the bare relay's, {name}: {p:.1} vs {b:.1} µs = {:.2}× — {}",
            p / b,
            pass(p <= 1.5 * b)
        );
    }
}

fn wait_strategies(s: &mut String, results: &[RunResult]) {
    let _ = writeln!(
        s,
        "\n## Wait strategies (`pipeline.wait`), pinned, idle\n\n| strategy | e2e p50 µs | p99 | per hop p50 (→ estimator / → controller / → actuator sent) | ready p50 | pipeline CPU % of a core |\n|---|---|---|---|---|---|"
    );
    for r in results
        .iter()
        .filter(|r| r.variant.transport == Transport::Iox && r.variant.realtime && !r.variant.hog)
    {
        let strategy = match r.variant.name {
            "" => "block (the configuration's priorities)",
            "equal-priorities" => "block, equal priorities",
            "chain-spin_then_block" => "spin_then_block, priorities falling along the chain",
            "spin-own-cores" => "spin, a core per stage",
            "cpu-wakeup-latency-0" => "block, each stage holding a 0 µs CPU wake-up latency request (`pipeline.cpu_wakeup_latency_us = 0`, the companion's)",
            other => other,
        };
        let _ = writeln!(
            s,
            "| {strategy} | {:.1} | {:.1} | {:.1} / {:.1} / {:.1} | {:.1} | {:.1} |",
            us(&r.e2e, 0.5),
            us(&r.e2e, 0.99),
            us(&r.hops[hop::ESTIMATOR], 0.5),
            us(&r.hops[hop::CONTROLLER], 0.5),
            us(&r.hops[hop::ACTUATOR], 0.5),
            us(&r.ready, 0.5),
            r.cpu_pct
        );
    }
    if flight_runtime::rt::num_cpus_online() < 5 {
        let _ = writeln!(
            s,
            "\n`spin` was not run: it needs a core per stage and one for the stand-in autopilot (5), this machine has {}.",
            flight_runtime::rt::num_cpus_online()
        );
    }
}

/// The pty against a real UART, and what the files and configurations are.
fn the_link(s: &mut String) {
    let _ = writeln!(
        s,
        "\n## The link\n\nThe serial round trip above (IMU frame written by the stand-in autopilot → its motor command read back, over the pseudo-terminal) has no byte time: a pty moves 200–400 k frames/s. A real 921600-baud UART carries 92 160 B/s: a 74-byte HIGHRES_IMU takes 0.80 ms and a 55-byte SET_ACTUATOR_CONTROL_TARGET 0.60 ms on the wire, so at most ~1245 IMU frames per second fit, and the round trip gains ≥ 1.4 ms.\n"
    );
    let _ = writeln!(
        s,
        "Files: `<configuration>.hgrm` (HdrHistogram percentile distributions, µs), `latency.png`. Configurations: (a) the real processes with iceoryx2 and the configuration as given (the header says which), (b) the same with iceoryx2's event service for the wake-ups (`pipeline.wake = \"event\"`, a UNIX datagram per listener) instead of the futex doorbell, (c) the same stages as four processes over UNIX datagram sockets, (d) the same stages as function calls in one process, (f) the bare relay: four processes with the pipeline's pinning and priorities passing samples of the pipeline's types (their traces only) through one shared-memory slot and a futex per hop, the machine's IPC floor."
    );
}
