//! The verdict's comparisons in alternating rounds: (f) the bare relay, (a)
//! the configuration, (c) the sockets and (a) with the flight log and the
//! ground-station link beside it, pinned and idle, one after the other,
//! several times. On this shared VM the machine drifts over tens of
//! seconds (the same relay measured twice, a minute apart: 11.3 then 7.6 µs
//! per hop; (a) first and last in one run: 17.8 then 10.9 µs), so a ratio
//! of two configurations measured minutes apart says more about when they
//! ran than about them. Each round's ratio compares neighbours; the verdict
//! takes the median over the rounds.

use std::fmt::Write;
use std::path::Path;

use flight_settings::config::Config;
use ipc_types::hop;

use crate::figures::{pass, us};
use crate::run::{run_variant, RunResult};
use crate::variant::{Transport, Variant};

/// One round: (f), (a), (c), (a) with the readers, measured back to back.
pub struct Round {
    pub relay: RunResult,
    pub pipeline: RunResult,
    pub sockets: RunResult,
    pub with_readers: RunResult,
}

/// Round names (a variant's name is static; each round needs its own key:
/// its services, slots and work folder).
const NAMES: [&str; 8] = [
    "paired-1", "paired-2", "paired-3", "paired-4", "paired-5", "paired-6", "paired-7", "paired-8",
];

/// `rounds` (at most 8) rounds of `seconds` per configuration.
pub fn run(base: &Config, rounds: usize, seconds: f64, dir: &Path) -> Vec<Round> {
    let variant = |transport, name| Variant {
        transport,
        realtime: true,
        hog: false,
        tweak: &[],
        name,
        readers: false,
    };
    NAMES
        .iter()
        .take(rounds)
        .enumerate()
        .map(|(k, &name)| {
            eprintln!(
                "paired round {} of {rounds}: (f), (a), (c), (a) + readers…",
                k + 1
            );
            let readers = Variant {
                readers: true,
                ..variant(Transport::Iox, name)
            };
            Round {
                relay: run_variant(base, variant(Transport::BareRelay, name), seconds, dir),
                pipeline: run_variant(base, variant(Transport::Iox, name), seconds, dir),
                sockets: run_variant(base, variant(Transport::Uds, name), seconds, dir),
                with_readers: run_variant(base, readers, seconds, dir),
            }
        })
        .collect()
}

fn p50_us(r: &RunResult, k: usize) -> f64 {
    us(&r.hops[k], 0.5)
}

fn ready_us(r: &RunResult, q: f64) -> f64 {
    us(&r.ready, q)
}

/// The median of `v` (NaN when empty).
pub fn median(mut v: Vec<f64>) -> f64 {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

const HOPS: [(&str, usize); 3] = [
    ("→ estimator", hop::ESTIMATOR),
    ("→ controller", hop::CONTROLLER),
    ("→ actuator sent", hop::ACTUATOR),
];

/// Per round: (a) ÷ (f) per hop, (a) ÷ (c) ready p50 and p99.
fn ratios(r: &Round) -> ([f64; 3], f64, f64) {
    let hops = HOPS.map(|(_, k)| p50_us(&r.pipeline, k) / p50_us(&r.relay, k));
    (
        hops,
        ready_us(&r.pipeline, 0.5) / ready_us(&r.sockets, 0.5),
        ready_us(&r.pipeline, 0.99) / ready_us(&r.sockets, 0.99),
    )
}

/// The rounds' table.
pub fn section(s: &mut String, rounds: &[Round]) {
    if rounds.is_empty() {
        return;
    }
    let _ = writeln!(
        s,
        "\n## Paired rounds: (f), (a), (c) back to back, pinned, idle\n\nThe machine drifts over tens of seconds, so the verdict's ratios come from neighbours: each round measures the bare relay, the configuration and the sockets one after the other; the verdict takes each ratio's median over the rounds.\n\n| round | (f) per hop p50 µs | (a) per hop p50 µs | (a) ÷ (f) | ready p50 (f) / (a) / (c) µs | (a) ÷ (c) ready p50 / p99 | (f) ÷ (c) ready p50 |\n|---|---|---|---|---|---|---|"
    );
    for (k, r) in rounds.iter().enumerate() {
        let (h, r50, r99) = ratios(r);
        let per_hop = |x: &RunResult| {
            HOPS.map(|(_, i)| format!("{:.1}", p50_us(x, i)))
                .join(" / ")
        };
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.2} / {:.2} / {:.2} | {:.1} / {:.1} / {:.1} | {:.2} / {:.2} | {:.2} |",
            k + 1,
            per_hop(&r.relay),
            per_hop(&r.pipeline),
            h[0],
            h[1],
            h[2],
            ready_us(&r.relay, 0.5),
            ready_us(&r.pipeline, 0.5),
            ready_us(&r.sockets, 0.5),
            r50,
            r99,
            ready_us(&r.relay, 0.5) / ready_us(&r.sockets, 0.5),
        );
    }
}

/// Per round: (a) with the readers ÷ (a), per hop p99.
fn readers_ratios(r: &Round) -> [f64; 3] {
    HOPS.map(|(_, k)| us(&r.with_readers.hops[k], 0.99) / us(&r.pipeline.hops[k], 0.99))
}

/// What the flight log and the ground-station link cost the pipeline.
pub fn readers_section(s: &mut String, rounds: &[Round]) {
    if rounds.is_empty() {
        return;
    }
    let _ = writeln!(
        s,
        "\n## With the flight log and the ground-station link\n\n(a) alone and (a) with the logger and telemetry processes beside it (as `quadctl launch` starts them: `[processes.logger]` / `[processes.telemetry]` placement and priority), in the same rounds.\n\n| round | (a) per hop p99 µs | (a) + readers per hop p99 µs | ratio | pipeline CPU % (a) / + readers | readers' CPU % of a core |\n|---|---|---|---|---|---|"
    );
    for (k, r) in rounds.iter().enumerate() {
        let p99 = |x: &RunResult| {
            HOPS.map(|(_, i)| format!("{:.1}", us(&x.hops[i], 0.99)))
                .join(" / ")
        };
        let q = readers_ratios(r);
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.2} / {:.2} / {:.2} | {:.1} / {:.1} | {:.1} |",
            k + 1,
            p99(&r.pipeline),
            p99(&r.with_readers),
            q[0],
            q[1],
            q[2],
            r.pipeline.cpu_pct,
            r.with_readers.cpu_pct,
            r.with_readers.readers_cpu_pct.unwrap_or(f64::NAN),
        );
    }
}

/// The verdict's per-hop and ready lines from the rounds' medians.
pub fn targets(s: &mut String, rounds: &[Round]) {
    let all: Vec<_> = rounds.iter().map(ratios).collect();
    let range = |v: &[f64]| {
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        format!("{lo:.2}–{hi:.2}")
    };
    let r50: Vec<f64> = all.iter().map(|x| x.1).collect();
    let r99: Vec<f64> = all.iter().map(|x| x.2).collect();
    let floor: Vec<f64> = rounds
        .iter()
        .map(|r| ready_us(&r.relay, 0.5) / ready_us(&r.sockets, 0.5))
        .collect();
    let (m50, m99) = (median(r50.clone()), median(r99.clone()));
    let _ = writeln!(
        s,
        "- ready p50 ≤ 0.6× the socket variant's (median of {} paired rounds): {m50:.2}× (rounds {}) — {}; ready p99 ≤ the socket variant's: {m99:.2}× (rounds {}) — {}\n  (the bare relay's own ready p50, the machine's IPC floor, is {:.2}× the sockets' in the same rounds)",
        rounds.len(),
        range(&r50),
        pass(m50 <= 0.6),
        range(&r99),
        pass(m99 <= 1.0),
        median(floor),
    );
    for (i, (name, _)) in HOPS.iter().enumerate() {
        let v: Vec<f64> = all.iter().map(|x| x.0[i]).collect();
        let m = median(v.clone());
        let _ = writeln!(
            s,
            "- per hop p50 ≤ 1.5× the bare relay's, {name} (median of {} paired rounds): {m:.2}× (rounds {}) — {}",
            rounds.len(),
            range(&v),
            pass(m <= 1.5)
        );
    }
    for (i, (name, _)) in HOPS.iter().enumerate() {
        let v: Vec<f64> = rounds.iter().map(|r| readers_ratios(r)[i]).collect();
        let m = median(v.clone());
        let _ = writeln!(
            s,
            "- per hop p99 with the flight log and ground-station link ≤ 1.10× without, {name} (median of {} paired rounds): {m:.2}× (rounds {}) — {}",
            rounds.len(),
            range(&v),
            pass(m <= 1.10)
        );
    }
    let cpu: Vec<f64> = rounds
        .iter()
        .filter_map(|r| r.with_readers.readers_cpu_pct)
        .collect();
    let _ = writeln!(
        s,
        "- the logger's and telemetry's CPU: {:.1} % of a core (median of the rounds)",
        median(cpu)
    );
}

#[cfg(test)]
mod tests {
    use super::median;

    #[test]
    fn the_median_of_odd_and_even_counts_skips_nan() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), 2.5);
        assert_eq!(median(vec![f64::NAN, 5.0]), 5.0);
        assert!(median(vec![]).is_nan());
    }
}
