//! One iceoryx2 topic of the pipeline, as the processes use it: a
//! publisher of [`ImuSample`] in one thread, a subscriber woken by the
//! topic's event in another, the sample read in place from shared memory
//! and its trace (sequence number, stamps) carried with it.
//!
//! ```sh
//! cargo run -p services --example one_topic_pubsub [samples]
//! ```

use std::time::Duration;

use flight_runtime::node;
use ipc_types::{monotonic_ns, ImuSample, TopicPublisher, TopicSubscriber, LAYOUT_VERSION};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let n: u64 = match std::env::args().nth(1).map(|s| s.parse()) {
        None => 1000,
        Some(Ok(n)) if (1..=1_000_000).contains(&n) => n,
        Some(_) => return Err("usage: one_topic_pubsub [samples in 1..=1000000]".into()),
    };
    // Its own service names, so this never meets a running flight.
    let instance = format!("example-{}", std::process::id());
    // Dropped last: removes the topic's doorbell from /dev/shm.
    let _bells = ipc_types::doorbell::BellsGuard::new(&instance);
    let (sub_node, _) = node::create("example-subscriber")?;
    let sub = TopicSubscriber::<ImuSample>::open(&sub_node, &instance)?;

    let publisher = {
        let instance = instance.clone();
        std::thread::spawn(move || -> Result<(), String> {
            let (node, _) = node::create("example-publisher").map_err(|e| e.to_string())?;
            let publ =
                TopicPublisher::<ImuSample>::open(&node, &instance).map_err(|e| e.to_string())?;
            for seq in 0..n {
                let mut s = ImuSample {
                    layout_version: LAYOUT_VERSION,
                    accel_m_s2: [0.0, 0.0, -9.81],
                    ..ImuSample::default()
                };
                s.trace.imu_seq = seq;
                s.trace.rx_ns = monotonic_ns();
                publ.publish(&s).map_err(|e| e.to_string())?;
                std::thread::sleep(Duration::from_micros(500));
            }
            Ok(())
        })
    };

    let (mut received, mut worst_ns, mut next_seq) = (0u64, 0u64, 0u64);
    let deadline = monotonic_ns() + 10_000_000_000;
    while received < n && monotonic_ns() < deadline {
        sub.wait(Duration::from_millis(100))?;
        while let Some(s) = sub.receive()? {
            worst_ns = worst_ns.max(monotonic_ns() - s.trace.rx_ns);
            if s.trace.imu_seq != next_seq {
                println!("gap: expected sample {next_seq}, got {}", s.trace.imu_seq);
            }
            next_seq = s.trace.imu_seq + 1;
            received += 1;
        }
    }
    publisher.join().map_err(|_| "the publisher panicked")??;
    println!(
        "received {received} of {n} samples on {}, slowest publish → read {:.1} µs",
        sub.service(),
        worst_ns as f64 / 1e3
    );
    if received == n {
        Ok(())
    } else {
        Err(format!("{} samples lost", n - received).into())
    }
}
