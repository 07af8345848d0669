//! Random, truncated and corrupted MAVLink bytes through the ingest path
//! (FrameParser + IngestStage), a bounded, seeded property run (the CI
//! twin of fuzz/fuzz_targets/parser.rs): no panic, no bogus sample — every
//! published ImuSample has finite values within the sensor limits for its
//! valid bits and a strictly increasing time — every byte accounted for,
//! and every frame left intact is still delivered whatever surrounds it.

use flight_faults::campaign::bogus_imu;
use flight_link::frame::{FrameEncoder, FrameParser};
use flight_link::messages::{self, fields, ImuFields, MavMessage};
use flight_settings::config::Config;
use flight_stages::ingest::IngestStage;
use proptest::prelude::*;
use proptest::test_runner::{Config as PtConfig, RngAlgorithm, TestRng, TestRunner};

/// One piece of the byte stream.
#[derive(Debug, Clone)]
enum Piece {
    Imu(ImuFields),
    Rc([u16; 18]),
    Heartbeat,
    Garbage(Vec<u8>),
}

/// What happens to a piece's frame on the way.
#[derive(Debug, Clone, Copy)]
enum Damage {
    None,
    /// Cut after this fraction of the frame.
    Truncate(f64),
    /// XOR one byte (position as a fraction of the frame).
    Flip(f64, u8),
    /// The frame never arrives (a lost frame: a sequence gap).
    Drop,
}

fn value() -> impl Strategy<Value = f32> {
    prop_oneof![
        6 => -20.0f32..20.0,
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
        1 => prop_oneof![Just(1e30f32), Just(-3.0e38f32), Just(1e-42f32), Just(200.0f32)],
    ]
}

fn imu() -> impl Strategy<Value = ImuFields> {
    (
        0u64..3_000_000,
        [value(), value(), value()],
        [value(), value(), value()],
        [value(), value(), value()],
        prop_oneof![
            Just(fields::ACCEL | fields::GYRO | fields::MAG),
            any::<u16>()
        ],
    )
        .prop_map(|(t, a, g, m, upd)| ImuFields {
            time_usec: t,
            accel_m_s2: a,
            gyro_rad_s: g,
            mag_gauss: m,
            temperature_c: 30.0,
            fields_updated: upd,
        })
}

fn piece() -> impl Strategy<Value = Piece> {
    prop_oneof![
        8 => imu().prop_map(Piece::Imu),
        1 => prop::array::uniform18(800u16..2200).prop_map(Piece::Rc),
        1 => Just(Piece::Heartbeat),
        1 => prop::collection::vec(any::<u8>(), 1..80).prop_map(Piece::Garbage),
    ]
}

fn damage() -> impl Strategy<Value = Damage> {
    prop_oneof![
        6 => Just(Damage::None),
        1 => (0.0f64..1.0).prop_map(Damage::Truncate),
        1 => (0.0f64..1.0, 1u8..=255).prop_map(|(p, x)| Damage::Flip(p, x)),
        1 => Just(Damage::Drop),
    ]
}

/// The bytes, and the times of the IMU frames that arrive intact.
fn stream(pieces: &[(Piece, Damage)]) -> (Vec<u8>, Vec<u64>) {
    let mut enc = FrameEncoder::new(1, 1);
    let mut bytes = vec![];
    let mut intact = vec![];
    for (p, d) in pieces {
        let frame = match p {
            Piece::Imu(f) => enc.encode(&messages::highres_imu(f)).to_vec(),
            Piece::Rc(ch) => enc.encode(&messages::rc_channels(1, ch, 8, 200)).to_vec(),
            Piece::Heartbeat => enc.encode(&messages::heartbeat_autopilot(true)).to_vec(),
            Piece::Garbage(g) => {
                bytes.extend_from_slice(g);
                continue;
            }
        };
        match *d {
            Damage::None => {
                if let Piece::Imu(f) = p {
                    intact.push(f.time_usec);
                }
                bytes.extend_from_slice(&frame);
            }
            Damage::Truncate(x) => {
                let n = ((frame.len() as f64 * x) as usize).clamp(1, frame.len() - 1);
                bytes.extend_from_slice(&frame[..n]);
            }
            Damage::Flip(x, v) => {
                let mut f = frame;
                let i = ((f.len() as f64 * x) as usize).min(f.len() - 1);
                f[i] ^= v;
                bytes.extend_from_slice(&f);
            }
            Damage::Drop => {}
        }
    }
    (bytes, intact)
}

#[test]
fn random_truncated_and_corrupted_bytes_never_publish_a_bogus_sample() {
    let config = Config::default_config();
    let mut runner = TestRunner::new_with_rng(
        PtConfig {
            cases: 300,
            failure_persistence: None,
            ..PtConfig::default()
        },
        // Seeded: the same cases on every run.
        TestRng::from_seed(RngAlgorithm::ChaCha, &[6u8; 32]),
    );
    let strategy = (
        prop::collection::vec((piece(), damage()), 1..60),
        prop::collection::vec(1usize..300, 1..20),
    );
    let result = runner.run(&strategy, |(pieces, chunks)| {
        let (mut bytes, intact) = stream(&pieces);
        // The link goes on: a bogus header just before a frame holds it back
        // only until more bytes arrive (a frame's length at most).
        bytes.extend_from_slice(&[0u8; 300]);
        let mut parser = FrameParser::new();
        let mut stage = IngestStage::new(&config).unwrap();
        let mut published = vec![];
        let mut decoded_times = vec![];
        let mut rest = &bytes[..];
        let mut k = 0;
        // Fed in the chunk sizes one read() might return.
        while !rest.is_empty() {
            let n = chunks[k % chunks.len()].min(rest.len());
            k += 1;
            parser.push(&rest[..n], |_, msg| {
                if let MavMessage::HIGHRES_IMU(d) = msg {
                    let f = messages::read_highres_imu(&d);
                    decoded_times.push(f.time_usec);
                    if let Some(s) = stage.imu(&f, 1, 2) {
                        published.push(s);
                    }
                }
            });
            rest = &rest[n..];
        }
        prop_assert_eq!(bogus_imu(&published, &config), 0);
        for w in published.windows(2) {
            prop_assert_eq!(w[1].trace.imu_seq, w[0].trace.imu_seq + 1);
        }
        let st = parser.stats();
        prop_assert_eq!(st.bytes, bytes.len() as u64);
        // Every intact IMU frame is delivered, in order, whatever came before it.
        let mut it = decoded_times.iter();
        for t in &intact {
            prop_assert!(it.any(|d| d == t), "intact frame at {} lost", t);
        }
        let c = stage.counters;
        prop_assert_eq!(c.imu_received, decoded_times.len() as u64);
        prop_assert_eq!(c.imu_published, published.len() as u64);
        prop_assert_eq!(c.imu_received, c.imu_published + c.imu_time_rejected);
        Ok(())
    });
    if let Err(e) = result {
        panic!("{e}");
    }
}

#[test]
fn a_byte_at_a_time_equals_one_push() {
    // The chunking is invisible: the same frames whatever read() returned.
    let mut enc = FrameEncoder::new(1, 1);
    let mut bytes = vec![0x55u8, 0xFD, 0x03];
    for k in 0..50u64 {
        let f = ImuFields {
            time_usec: 1000 * (k + 1),
            gyro_rad_s: [0.01 * k as f32, 0.0, 0.0],
            accel_m_s2: [0.0, 0.0, -9.81],
            fields_updated: fields::ACCEL | fields::GYRO,
            ..ImuFields::default()
        };
        bytes.extend_from_slice(enc.encode(&messages::highres_imu(&f)));
        if k % 7 == 3 {
            bytes.extend_from_slice(&[0xFE, 0x09, 0xFD, 0x00]);
        }
    }
    let collect = |chunk: usize| {
        let mut p = FrameParser::new();
        let mut out = vec![];
        for c in bytes.chunks(chunk) {
            p.push(c, |_, m| out.push(m));
        }
        (out, p.stats())
    };
    let (one, s1) = collect(bytes.len());
    let (each, s2) = collect(1);
    assert_eq!(one.len(), 50);
    assert_eq!(one, each);
    assert_eq!(s1, s2);
}
