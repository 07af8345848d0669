//! Fuzz target: arbitrary bytes, in arbitrary chunks, through the ingest
//! path — FrameParser (MAVLink 1/2 framing, CRC) and IngestStage
//! (validation, calibration). It must never panic, and every ImuSample it
//! publishes must be sane: finite values within the sensor limits for its
//! valid bits, no NaN anywhere, strictly increasing time, gapless sequence
//! numbers; every byte is accounted for in the parser's statistics.
//! tests/faults_parser.rs is the bounded, seeded CI twin.
//!
//! The first byte picks the chunk size (1–256) a read() would return.

#![no_main]

use libfuzzer_sys::fuzz_target;
use flight_settings::config::Config;
use flight_faults::campaign::bogus_imu;
use flight_link::frame::FrameParser;
use flight_link::messages::{self, MavMessage};
use flight_stages::ingest::IngestStage;

/// Parsed once: TOML parsing would dominate every run.
fn config() -> &'static Config {
    static C: std::sync::OnceLock<Config> = std::sync::OnceLock::new();
    C.get_or_init(Config::default_config)
}

fuzz_target!(|data: &[u8]| {
    let Some((&first, bytes)) = data.split_first() else {
        return;
    };
    let chunk = first as usize + 1;
    let config = config();
    let mut parser = FrameParser::new();
    let mut stage = IngestStage::new(config).expect("default calibration");
    let mut published = vec![];
    let mut rx_ns = 1u64;
    for c in bytes.chunks(chunk) {
        rx_ns += 1000;
        parser.push(c, |_, msg| {
            if let MavMessage::HIGHRES_IMU(d) = msg {
                if let Some(s) = stage.imu(&messages::read_highres_imu(&d), rx_ns, rx_ns) {
                    published.push(s);
                }
            } else if let MavMessage::RC_CHANNELS(d) = msg {
                let ch = messages::read_rc_channels(&d);
                let _ = stage.rc(&ch, d.chancount, d.rssi, d.time_boot_ms, rx_ns, rx_ns);
            }
        });
    }
    assert_eq!(
        bogus_imu(&published, config),
        0,
        "a bogus sample was published"
    );
    for w in published.windows(2) {
        assert_eq!(w[1].trace.imu_seq, w[0].trace.imu_seq + 1);
    }
    assert_eq!(parser.stats().bytes, bytes.len() as u64);
    let k = stage.counters;
    assert_eq!(k.imu_received, k.imu_published + k.imu_time_rejected);
});
