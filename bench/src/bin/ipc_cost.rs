//! What one pipeline cycle's IPC calls cost, each on its own, warm (back to
//! back) and cold (after 1 ms idle, as at 1 kHz, where this VM's vCPU halts
//! between cycles and the caches and TLB come back cold). The per-hop gap
//! between the pipeline and the bare relay (`latency`, configuration (f))
//! is the sum of such calls; this says which ones.
//!
//! cargo run --release -p bench --bin ipc_cost

use std::time::Duration;

use bench::relay::{remove_slots, Slot};
use bench::source::histogram;
use clap::Parser;
use hdrhistogram::Histogram;
use ipc_types::monotonic_ns;
use ipc_types::{
    AttitudeSample, ImuSample, ParamSample, TopicPublisher, TopicSubscriber, WakeMode,
};

#[derive(Parser)]
struct Args {
    /// Timed calls per operation and mode
    #[arg(long, default_value_t = 2000)]
    iterations: usize,
    /// Pin to this core (the estimator's, by default 1; -1: no pinning)
    #[arg(long, default_value_t = 1)]
    core: i32,
}

/// Times `op` `n` times; `cold` sleeps 1 ms before each call.
fn time(n: usize, cold: bool, mut op: impl FnMut()) -> Histogram<u64> {
    let mut h = histogram();
    for _ in 0..n {
        if cold {
            std::thread::sleep(Duration::from_millis(1));
        }
        let t0 = monotonic_ns();
        op();
        let _ = h.record((monotonic_ns() - t0).max(1));
    }
    h
}

fn main() {
    let args = Args::parse();
    flight_processes::logging::init();
    flight_runtime::node::quiet_iceoryx_log();
    let _ = flight_runtime::rt::apply(&flight_settings::config::ProcessPlacement {
        core: args.core,
        priority: 0,
    });
    let instance = format!("ipccost{}", std::process::id());
    let (node, _) = flight_runtime::node::create(&format!("ipc-cost-{}", std::process::id()))
        .expect("iceoryx2 node");
    let n = args.iterations;
    let mut rows: Vec<(String, Histogram<u64>, Histogram<u64>)> = vec![];
    let mut row = |name: &str, op: &mut dyn FnMut()| {
        let warm = time(n, false, &mut *op);
        let cold = time(n, true, &mut *op);
        rows.push((name.to_string(), warm, cold));
    };

    row("clock_gettime (monotonic_ns)", &mut || {
        std::hint::black_box(monotonic_ns());
    });

    // A polled side topic with nothing new: the parameters each stage reads every cycle.
    let _param_pub = TopicPublisher::<ParamSample>::open_with(&node, &instance, WakeMode::Event)
        .expect("param publisher");
    let param_sub =
        TopicSubscriber::<ParamSample>::open_with_buffer(&node, &instance, 4).expect("param sub");
    row("latest() on an empty topic, iceoryx2 asked", &mut || {
        std::hint::black_box(param_sub.latest().ok());
    });
    let polled = TopicSubscriber::<ParamSample>::open_polled(&node, &instance, 4).expect("polled");
    row(
        "latest() on an unchanged polled topic (doorbell)",
        &mut || {
            std::hint::black_box(polled.latest().ok());
        },
    );
    row("has_samples() on an empty topic", &mut || {
        std::hint::black_box(param_sub.has_samples().ok());
    });
    // What the controller does each cycle for RC, a topic it never waits on.
    row("drain_events() with nothing pending, event", &mut || {
        std::hint::black_box(param_sub.drain_events().ok());
    });

    for (mode, label) in [(WakeMode::Event, "event"), (WakeMode::Futex, "futex")] {
        let inst = format!("{instance}{label}");
        // Dropped after p and s, at the end of each mode's rows.
        let _bells = ipc_types::doorbell::BellsGuard::new(&inst);
        let p = TopicPublisher::<ImuSample>::open_with(&node, &inst, mode).expect("publisher");
        let s = TopicSubscriber::<ImuSample>::open_with(&node, &inst, 32, mode).expect("sub");
        let sample = ImuSample::default();
        row(&format!("publish() + wake, {label}"), &mut || {
            let _ = p.publish(&sample);
            // keep the queue from filling (untimed would need two closures)
            let _ = s.drain_events();
            while let Ok(Some(_)) = s.receive() {}
        });
        let _ = p.publish(&sample);
        row(
            &format!("receive() of one queued sample, {label}"),
            &mut || {
                let _ = p.publish_silent(&sample);
                std::hint::black_box(s.receive().ok());
            },
        );
        row(
            &format!("wait(0) with a sample queued, {label}"),
            &mut || {
                let _ = p.publish_silent(&sample);
                let _ = s.wait(Duration::ZERO);
                while let Ok(Some(_)) = s.receive() {}
            },
        );
    }

    // The bare relay's slot: the floor of the same operations.
    let tag = format!("ipccost{}", std::process::id());
    let w = Slot::<AttitudeSample>::open(&tag, "attitude").expect("slot");
    let mut r = Slot::<AttitudeSample>::open(&tag, "attitude").expect("slot");
    let a = AttitudeSample::default();
    row(
        "relay slot: publish (seqlock + FUTEX_WAKE) + receive",
        &mut || {
            w.publish(&a);
            std::hint::black_box(r.receive());
        },
    );
    remove_slots(&tag);
    drop(node);
    ipc_types::doorbell::remove_bells(&instance);

    println!(
        "IPC call costs, {} calls each, pinned to core {} (ns; cold = after 1 ms idle)\n",
        n, args.core
    );
    println!("| operation | warm p50 | warm p99 | cold p50 | cold p99 |\n|---|---|---|---|---|");
    for (name, w, c) in &rows {
        println!(
            "| {name} | {} | {} | {} | {} |",
            w.value_at_quantile(0.5),
            w.value_at_quantile(0.99),
            c.value_at_quantile(0.5),
            c.value_at_quantile(0.99)
        );
    }
}
