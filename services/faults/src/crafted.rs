//! Hand-made HIGHRES_IMU frames into ingest's link: what the simulated
//! Pixhawk cannot produce — ±Inf and huge values, timestamps going
//! backwards or repeating, forward time gaps, lost MAVLink sequence
//! numbers, corrupted frames, garbage, a stuck gyro — written into a
//! pseudo-terminal owned here and read by the real ingest and estimator
//! processes. Every frame's fate is known in advance ([`script`]), so every
//! counter must match exactly, and every published sample is checked.

use std::time::Duration;

use ipc_types::{connections, AttitudeSample, ImuSample, TopicSubscriber, QUEUE_DEEPEST};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use serde::Serialize;

use super::analysis::{Report, Trial};
use super::campaign::{bogus_imu, flight_config, non_finite_attitude, Options};
use super::flight::FlightError;
use flight_link::frame::FrameEncoder;
use flight_link::messages::{self, fields, ImuFields};
use flight_link::pty::Pty;
use flight_processes::common::read_status;
use flight_processes::supervisor::{ChildSpec, Role, Supervisor};
use flight_settings::config::Config;
use flight_stages::ingest::STUCK_SAMPLES;
use ipc_types::monotonic_ns;

/// What the frames must do to the counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Expected {
    /// HIGHRES_IMU frames that arrive intact (ingest `imu_received`).
    pub imu_received: u64,
    pub imu_time_rejected: u64,
    pub imu_time_gaps: u64,
    pub gyro_invalid: u64,
    pub accel_invalid: u64,
    pub mag_invalid: u64,
    pub gyro_stuck: u64,
    /// Frames never delivered: skipped sequence numbers and corrupted frames.
    pub sequence_gaps: u64,
    /// Frames with a flipped byte (each at least one CRC error).
    pub corrupted: u64,
    pub garbage_bytes: u64,
}

impl Expected {
    pub fn imu_published(&self) -> u64 {
        self.imu_received - self.imu_time_rejected
    }
}

/// The bytes to write, one frame (or one burst of garbage) per entry.
pub struct Script {
    pub writes: Vec<Vec<u8>>,
    /// IMU samples ingest has published once it has read `writes[..=i]`.
    pub published_after: Vec<u64>,
    pub expected: Expected,
}

struct Builder {
    rng: StdRng,
    noise: Normal<f64>,
    enc: FrameEncoder,
    w: Vec<Vec<u8>>,
    published_after: Vec<u64>,
    /// The newest sample time written that ingest accepts, and how many it accepts.
    accepted_us: u64,
    accepted: u64,
    e: Expected,
    t_us: u64,
    frames: u64,
}

impl Builder {
    /// Level, at rest, with sensor noise.
    fn good(&mut self, t_us: u64) -> ImuFields {
        let mut n = || self.noise.sample(&mut self.rng) as f32;
        ImuFields {
            time_usec: t_us,
            accel_m_s2: [n(), n(), -9.81 + n()],
            gyro_rad_s: [n(), n(), n()],
            mag_gauss: [0.12 + 0.1 * n(), -0.04 + 0.1 * n(), 0.49 + 0.1 * n()],
            temperature_c: 35.0,
            fields_updated: fields::ACCEL | fields::GYRO | fields::MAG,
        }
    }

    /// One HIGHRES_IMU that arrives; a HEARTBEAT every 200 keeps ingest connected.
    fn put(&mut self, f: &ImuFields) {
        if self.frames % 200 == 0 {
            let hb = self
                .enc
                .encode(&messages::heartbeat_autopilot(false))
                .to_vec();
            self.write(hb);
        }
        self.frames += 1;
        let frame = self.enc.encode(&messages::highres_imu(f)).to_vec();
        // Ingest publishes a sample whose time advances.
        if f.time_usec > self.accepted_us {
            self.accepted_us = f.time_usec;
            self.accepted += 1;
        }
        self.write(frame);
        self.e.imu_received += 1;
    }

    fn write(&mut self, bytes: Vec<u8>) {
        self.w.push(bytes);
        self.published_after.push(self.accepted);
    }

    fn goods(&mut self, n: usize) {
        for _ in 0..n {
            self.t_us += 1000;
            let f = self.good(self.t_us);
            self.put(&f);
        }
    }

    /// The next good sample with `change` applied.
    fn next_with(&mut self, change: impl FnOnce(&mut ImuFields)) -> ImuFields {
        self.t_us += 1000;
        let mut f = self.good(self.t_us);
        change(&mut f);
        f
    }
}

/// Builds the frames (pure, seeded): good level-at-rest samples with sensor
/// noise, and between them each kind of bad input, a known number of times.
pub fn script(seed: u64, c: &Config) -> Script {
    let mut b = Builder {
        rng: StdRng::seed_from_u64(seed),
        noise: Normal::new(0.0, 0.01).expect("σ > 0"),
        enc: FrameEncoder::new(1, 1),
        w: vec![],
        published_after: vec![],
        accepted_us: 0,
        accepted: 0,
        e: Expected::default(),
        t_us: 1_000_000,
        frames: 0,
    };
    b.goods(500);

    let lim = &c.estimator;
    let bad_values = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 1e30, -3.0e38];
    // Just beyond each sensor's range (BMI055 ±2000 °/s, ±16 g; IST8310).
    let over = [
        (lim.gyro_limit_rad_s * 1.2) as f32,
        (lim.accel_limit_m_s2 * 1.2) as f32,
        (lim.mag_limit_gauss * 1.2) as f32,
    ];
    // sensor 0 gyro, 1 accel, 2 mag, 3 all three at once
    for sensor in 0..4usize {
        let extra: &[f32] = if sensor < 3 {
            &over[sensor..sensor + 1]
        } else {
            &[]
        };
        for (k, v) in bad_values.iter().chain(extra).copied().enumerate() {
            for _ in 0..4 {
                let axis = k % 3;
                let f = b.next_with(|f| {
                    if sensor == 0 || sensor == 3 {
                        f.gyro_rad_s[axis] = v;
                    }
                    if sensor == 1 || sensor == 3 {
                        f.accel_m_s2[axis] = v;
                    }
                    if sensor == 2 || sensor == 3 {
                        f.mag_gauss[axis] = v;
                    }
                });
                b.put(&f);
                b.e.gyro_invalid += (sensor == 0 || sensor == 3) as u64;
                b.e.accel_invalid += (sensor == 1 || sensor == 3) as u64;
                b.e.mag_invalid += (sensor == 2 || sensor == 3) as u64;
                b.goods(3);
            }
        }
    }
    // Time going backwards, and repeating: refused whole.
    for k in 0..20 {
        let back = if k % 2 == 0 { 5000 } else { 0 };
        let f = b.good(b.t_us - back);
        b.put(&f);
        b.e.imu_time_rejected += 1;
        b.goods(5);
    }
    // Forward gaps of 50 ms (the autopilot skipped samples).
    for _ in 0..5 {
        b.t_us += 50_000;
        b.goods(10);
        b.e.imu_time_gaps += 1;
    }
    // Lost frames: encoded (the sequence number is spent) but never written.
    for _ in 0..10 {
        let f = b.next_with(|_| {});
        let _lost = b.enc.encode(&messages::highres_imu(&f));
        b.e.sequence_gaps += 1;
        b.goods(5);
    }
    // Corrupted frames: one byte after the header flipped, the CRC fails.
    for _ in 0..10 {
        let f = b.next_with(|_| {});
        let mut bytes = b.enc.encode(&messages::highres_imu(&f)).to_vec();
        let i = b.rng.random_range(10..bytes.len() - 2);
        bytes[i] ^= b.rng.random_range(1..=255u8);
        b.write(bytes);
        b.e.corrupted += 1;
        b.e.sequence_gaps += 1;
        b.goods(5);
    }
    // Garbage between frames.
    for _ in 0..3 {
        let mut g = vec![0u8; 100];
        b.rng.fill(&mut g[..]);
        b.e.garbage_bytes += g.len() as u64;
        b.write(g);
        b.goods(10);
    }
    // A stuck gyro: the same reading again and again.
    let stuck = b.good(0).gyro_rad_s;
    let repeats = STUCK_SAMPLES as u64 + 10;
    for _ in 0..repeats {
        let f = b.next_with(|f| f.gyro_rad_s = stuck);
        b.put(&f);
    }
    // The first of the run sets the reference; from the STUCK_SAMPLES-th
    // repeat on every one is stuck.
    b.e.gyro_stuck = repeats - STUCK_SAMPLES as u64;
    b.goods(300);
    Script {
        writes: b.w,
        published_after: b.published_after,
        expected: b.e,
    }
}

/// What the crafted frames did.
pub struct CraftedOutcome {
    pub expected: Expected,
    pub ingest: serde_json::Value,
    pub estimator: serde_json::Value,
    pub imu: Vec<ImuSample>,
    pub attitude: Vec<AttitudeSample>,
    /// Counters or samples that differ from the expectation, one line each.
    pub mismatches: Vec<String>,
    pub report: Report,
}

fn write_all(pty: &Pty, bytes: &[u8]) -> Result<(), FlightError> {
    let mut off = 0;
    let until = monotonic_ns() + 5_000_000_000;
    while off < bytes.len() {
        match pty.write(&bytes[off..]) {
            Ok(n) => off += n,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                if monotonic_ns() > until {
                    return Err(FlightError::Start("ingest does not read its link".into()));
                }
                std::thread::sleep(Duration::from_micros(200));
            }
            Err(e) => {
                return Err(FlightError::Io {
                    what: "pty write".into(),
                    source: e,
                })
            }
        }
    }
    Ok(())
}

/// Runs ingest and the estimator on a pty and feeds them [`script`].
pub fn run(o: &Options) -> Result<CraftedOutcome, FlightError> {
    let dir = o.dir.join("crafted");
    std::fs::create_dir_all(&dir).map_err(|e| FlightError::Io {
        what: dir.display().to_string(),
        source: e,
    })?;
    let mut c = flight_config(&o.base, "crafted", false, 10.0);
    // Every sample is processed (the frames come in bursts, not on a 1 kHz grid).
    c.estimator.watchdog = false;
    for p in [&mut c.processes.ingest, &mut c.processes.estimator] {
        p.priority = 0;
        p.core = -1;
    }
    let pty = Pty::open().map_err(|e| FlightError::Io {
        what: "pty".into(),
        source: e,
    })?;
    let cfg = dir.join("config.toml");
    std::fs::write(
        &cfg,
        toml::to_string(&c).map_err(|e| FlightError::Start(e.to_string()))?,
    )
    .map_err(|e| FlightError::Io {
        what: cfg.display().to_string(),
        source: e,
    })?;
    let url = format!("serial:{}:921600", pty.path().display());
    let mut sup = Supervisor::new().map_err(|e| FlightError::Io {
        what: "supervisor".into(),
        source: e,
    })?;
    for role in [Role::Ingest, Role::Estimator] {
        sup.spawn(ChildSpec {
            role,
            args: vec![
                "process".into(),
                role.name().into(),
                "--config".into(),
                cfg.display().to_string(),
                "--set".into(),
                format!("link.url={url:?}"),
                "--status-file".into(),
                dir.join(format!("{}.status.json", role.name()))
                    .display()
                    .to_string(),
            ],
            log: dir.join(format!("{}.log", role.name())),
            restart: false,
            program: Some(o.exe.clone()),
        })
        .map_err(|e| FlightError::Io {
            what: format!("spawn {}", role.name()),
            source: e,
        })?;
    }
    let inst = c.pipeline.instance.clone();
    let (node, _) = flight_runtime::node::create(&format!("faults-crafted-{}", std::process::id()))
        .map_err(|e| FlightError::Start(e.to_string()))?;
    let rt = |e: ipc_types::TopicError| FlightError::Start(e.to_string());
    let imu_sub =
        TopicSubscriber::<ImuSample>::open_polled(&node, &inst, QUEUE_DEEPEST).map_err(rt)?;
    let att_sub =
        TopicSubscriber::<AttitudeSample>::open_polled(&node, &inst, QUEUE_DEEPEST).map_err(rt)?;
    let until = monotonic_ns() + 20_000_000_000;
    loop {
        let wired = connections::<ImuSample>(&node, &inst).is_ok_and(|(p, s)| p >= 1 && s >= 2)
            && connections::<AttitudeSample>(&node, &inst).is_ok_and(|(p, _)| p >= 1);
        if wired {
            break;
        }
        sup.poll();
        if monotonic_ns() > until {
            return Err(FlightError::Start(format!(
                "ingest and estimator did not come up (see {})",
                dir.display()
            )));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    // Ingest opens its link after its topics: give it a moment.
    std::thread::sleep(Duration::from_millis(300));
    let s = script(o.seed, &c);
    let mut imu = vec![];
    let mut attitude = vec![];
    let mut sink = [0u8; 4096];
    let drain = |imu: &mut Vec<ImuSample>, att: &mut Vec<AttitudeSample>| {
        while let Ok(Some(x)) = imu_sub.receive() {
            imu.push(x);
        }
        while let Ok(Some(x)) = att_sub.receive() {
            att.push(x);
        }
    };
    // The estimator's own IMU queue holds ESTIMATOR_IMU_QUEUE samples:
    // bursts faster than real time must not outrun a loaded estimator (the
    // counters are compared exactly), so the writer waits while more than a
    // quarter queue of the samples it wrote are not yet estimated — written
    // but unread by ingest included: ingest and the estimator run
    // SCHED_OTHER here, and beside the suite's real-time flights an ingest
    // held off read a long backlog at once and published it as one burst
    // faster than the estimator on its core (37 samples overwritten).
    let in_flight = |written: u64, att: &[AttitudeSample]| {
        let estimated = att.last().map_or(0, |a| a.trace.imu_seq + 1);
        written.saturating_sub(estimated) as usize > ipc_types::topics::ESTIMATOR_IMU_QUEUE / 4
    };
    for (i, bytes) in s.writes.iter().enumerate() {
        write_all(&pty, bytes)?;
        if i % 4 == 3 {
            // ~1 frame per 250 µs on average; ingest's writes are read and dropped
            std::thread::sleep(Duration::from_millis(1));
            let _ = pty.read(&mut sink);
            drain(&mut imu, &mut attitude);
            let give_up = monotonic_ns() + 10_000_000_000;
            while in_flight(s.published_after[i], &attitude) && monotonic_ns() < give_up {
                std::thread::sleep(Duration::from_millis(1));
                let _ = pty.read(&mut sink);
                drain(&mut imu, &mut attitude);
            }
        }
    }
    let until = monotonic_ns() + 2_500_000_000;
    while monotonic_ns() < until {
        std::thread::sleep(Duration::from_millis(5));
        let _ = pty.read(&mut sink);
        drain(&mut imu, &mut attitude);
    }
    sup.stop_all(Duration::from_secs(3));
    ipc_types::doorbell::remove_bells(&inst);
    drain(&mut imu, &mut attitude);
    let ingest = read_status(&dir.join("ingest.status.json")).unwrap_or_default();
    let estimator = read_status(&dir.join("estimator.status.json")).unwrap_or_default();
    let mut out = CraftedOutcome {
        expected: s.expected,
        ingest,
        estimator,
        imu,
        attitude,
        mismatches: vec![],
        report: Report::default(),
    };
    judge(&mut out, &c, &dir);
    Ok(out)
}

fn judge(o: &mut CraftedOutcome, c: &Config, dir: &std::path::Path) {
    let e = o.expected;
    let ic = |k: &str| o.ingest["counters"][k].as_u64();
    let pc = |k: &str| o.ingest["parser"][k].as_u64();
    let ec = |k: &str| o.estimator["counters"][k].as_u64();
    let mut m = vec![];
    let mut exact = |what: &str, got: Option<u64>, want: u64| {
        if got != Some(want) {
            m.push(format!("{what}: {got:?}, expected {want}"));
        }
        got == Some(want)
    };
    let values = exact("ingest imu_received", ic("imu_received"), e.imu_received)
        & exact("ingest gyro_invalid", ic("gyro_invalid"), e.gyro_invalid)
        & exact("ingest accel_invalid", ic("accel_invalid"), e.accel_invalid)
        & exact("ingest mag_invalid", ic("mag_invalid"), e.mag_invalid);
    let time = exact(
        "ingest imu_time_rejected",
        ic("imu_time_rejected"),
        e.imu_time_rejected,
    ) & exact(
        "ingest imu_published",
        ic("imu_published"),
        e.imu_published(),
    );
    let gaps = exact("ingest imu_time_gaps", ic("imu_time_gaps"), e.imu_time_gaps)
        & exact("estimator long_gaps", ec("long_gaps"), e.imu_time_gaps);
    let seq = exact("parser sequence_gaps", pc("sequence_gaps"), e.sequence_gaps);
    let stuck = exact("ingest gyro_stuck", ic("gyro_stuck"), e.gyro_stuck)
        & exact(
            "estimator rejected",
            ec("rejected"),
            e.gyro_invalid + e.gyro_stuck,
        );
    let samples = exact("estimator samples", ec("samples"), e.imu_published());
    let received = exact(
        "ImuSamples received here",
        Some(o.imu.len() as u64),
        e.imu_published(),
    );
    let crc = pc("crc_errors").unwrap_or(0);
    let discarded = pc("discarded_bytes").unwrap_or(0);
    let corrupt_ok = crc >= e.corrupted && discarded >= e.garbage_bytes;
    if !corrupt_ok {
        m.push(format!(
            "parser crc_errors {crc} (≥ {}), discarded_bytes {discarded} (≥ {})",
            e.corrupted, e.garbage_bytes
        ));
    }
    let bogus = bogus_imu(&o.imu, c);
    let nonfinite = non_finite_attitude(&o.attitude);
    // At rest and level: roll and pitch stay near zero whatever came in.
    let tilt = o
        .attitude
        .iter()
        .map(|a| a.euler_rad[0].abs().max(a.euler_rad[1].abs()).to_degrees())
        .fold(0.0, f64::max);
    let sane = bogus == 0
        && nonfinite == 0
        && tilt < 3.0
        && o.attitude.len() as u64 + 10 >= e.imu_published();
    if !sane {
        m.push(format!(
            "{bogus} bogus IMU samples, {nonfinite} non-finite attitudes, max |roll|,|pitch| {tilt:.2}°, {} attitudes for {} samples",
            o.attitude.len(),
            e.imu_published()
        ));
    }
    let panics = super::flight::find_panics(dir);
    let mut r = Report {
        panics,
        ..Report::default()
    };
    let mut trial = |name: &str, lost: u64, counted: bool, detail: String| {
        let mut t = Trial::new(format!("crafted IMU: {name}"), 0);
        t.detected = counted;
        t.reported = counted;
        t.recovered = sane && received;
        t.lost = lost;
        t.lost_unit = "frames";
        t.detail = detail;
        r.trials.push(t);
    };
    trial(
        "NaN, ±Inf, huge, out of range",
        e.gyro_invalid + e.accel_invalid + e.mag_invalid,
        values,
        format!(
            "fields marked invalid: gyro {}, accel {}, mag {}",
            e.gyro_invalid, e.accel_invalid, e.mag_invalid
        ),
    );
    trial(
        "time backwards / repeated",
        e.imu_time_rejected,
        time,
        format!("{} samples refused whole", e.imu_time_rejected),
    );
    trial(
        "forward time gaps",
        0,
        gaps,
        format!(
            "{} gaps counted by ingest and the estimator",
            e.imu_time_gaps
        ),
    );
    trial(
        "lost sequence numbers",
        e.sequence_gaps,
        seq,
        format!("{} frames never delivered, all counted", e.sequence_gaps),
    );
    trial(
        "corrupted frames, garbage",
        e.corrupted,
        corrupt_ok && bogus == 0,
        format!("{crc} CRC errors, {discarded} bytes discarded, none published"),
    );
    trial(
        "stuck gyro",
        e.gyro_stuck,
        stuck && samples,
        format!(
            "{} samples refused after {STUCK_SAMPLES} equal readings",
            e.gyro_stuck
        ),
    );
    o.mismatches = m;
    o.report = r;
}

#[cfg(test)]
mod tests {
    use super::*;
    use flight_link::frame::FrameParser;
    use flight_stages::ingest::IngestStage;

    #[test]
    fn the_script_through_parser_and_ingest_stage_matches_its_expectation() {
        // In-process twin of the process-level run: the same bytes through
        // FrameParser + IngestStage give exactly the expected counters.
        let c = Config::default_config();
        let s = script(1, &c);
        let mut parser = FrameParser::new();
        let mut stage = IngestStage::new(&c).unwrap();
        let mut published = 0u64;
        for (i, w) in s.writes.iter().enumerate() {
            parser.push(w, |_, msg| {
                if let messages::MavMessage::HIGHRES_IMU(d) = msg {
                    if stage.imu(&messages::read_highres_imu(&d), 1, 1).is_some() {
                        published += 1;
                    }
                }
            });
            // The writer's back-pressure counts on this: never more, and at
            // most a frame behind (garbage may hold the parser on a false
            // start until the next write).
            let after = s.published_after[i];
            assert!(
                published <= after && published + 1 >= after,
                "write {i}: {published} vs {after}"
            );
        }
        assert_eq!(Some(&published), s.published_after.last());
        let e = s.expected;
        let k = stage.counters;
        assert_eq!(k.imu_received, e.imu_received);
        assert_eq!(k.imu_time_rejected, e.imu_time_rejected);
        assert_eq!(k.imu_time_gaps, e.imu_time_gaps);
        assert_eq!(
            (k.gyro_invalid, k.accel_invalid, k.mag_invalid),
            (e.gyro_invalid, e.accel_invalid, e.mag_invalid)
        );
        assert_eq!(k.gyro_stuck, e.gyro_stuck);
        assert_eq!(published, e.imu_published());
        let p = parser.stats();
        assert_eq!(p.sequence_gaps, e.sequence_gaps);
        assert!(p.crc_errors >= e.corrupted, "{p:?}");
        assert!(p.discarded_bytes >= e.garbage_bytes, "{p:?}");
    }
}
