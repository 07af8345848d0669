//! One check per reader of outside bytes — ULog logs, configuration files,
//! CSV recordings — shared by the `cargo fuzz` targets (fuzz/, nightly) and
//! the stable replay of their committed seed corpora (tests/readers.rs).
//!
//! Each reads arbitrary bytes and panics (what the fuzzer reports) only
//! when the reader breaks its contract: an answer that is inconsistent, or
//! an error that does not say where. Malformed input itself is an error
//! value, never a panic, and every allocation is bounded by the reader's
//! limits ([`ulog::MAX_COLUMNS`], [`flight_report::recording::MAX_ROWS`], ...).

use std::path::Path;

use flight_report::recording::{parse_columns, InputError};
use flight_report::rows::rows_from_ulog;
use flight_report::ulog::{self, UlogError};
use flight_settings::config::{Config, ConfigError};

/// Parses a ULog file and builds the plot rows from it.
pub fn check_ulog(data: &[u8]) {
    match ulog::parse(data) {
        Ok(log) => {
            let columns: usize = log.topics.iter().map(|t| t.columns.len()).sum();
            assert!(columns <= ulog::MAX_COLUMNS, "{columns} columns");
            for t in &log.topics {
                assert_eq!(t.columns.len(), t.data.len(), "topic {}", t.name);
                assert!(
                    t.data.iter().all(|c| c.len() == t.len()),
                    "ragged {}",
                    t.name
                );
            }
            assert!(log.truncated_bytes <= data.len());
            // Plotting reads any topic a log calls attitude/control.
            let _ = rows_from_ulog(&log);
        }
        Err(UlogError::Malformed { offset, message }) => {
            assert!(offset < data.len(), "offset {offset} past the end");
            assert!(!message.is_empty());
        }
        Err(UlogError::Magic) => assert!(data.len() < 16 || data[..7] != *b"ULog\x01\x12\x35"),
        Err(e) => panic!("parse from memory gave {e}"),
    }
}

/// Parses a configuration (a file's text, or one laid over the default).
pub fn check_config(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return; // load() reports non-UTF-8 as a read error before parsing
    };
    match Config::from_toml_str(text, "fuzz.toml") {
        Ok(c) => assert!(c.validate().is_empty(), "accepted an invalid configuration"),
        Err(ConfigError::Key { origin, key, .. }) => {
            assert_eq!(origin, "fuzz.toml");
            assert!(!key.is_empty(), "an error without its key");
        }
        Err(ConfigError::Invalid { problems, .. }) => assert!(!problems.is_empty()),
        Err(ConfigError::Syntax { message, .. }) => assert!(!message.is_empty()),
        Err(ConfigError::Read { .. }) => panic!("no file was read"),
    }
}

/// Reads a CSV recording the way `quadctl estimate` reads the IMU columns.
pub fn check_csv(data: &[u8]) {
    let origin = Path::new("fuzz.csv");
    let required = ["t_s", "gx"];
    let optional = ["gy", "qw"];
    match parse_columns(origin, data, &required, &optional, &["qw"]) {
        Ok(t) => {
            assert!(t.columns.len() >= 2 && t.columns.len() <= 4);
            assert_eq!(t.rows.len(), t.lines.len());
            assert!(!t.rows.is_empty());
            for r in &t.rows {
                assert_eq!(r.len(), t.columns.len());
                for (v, name) in r.iter().zip(&t.columns) {
                    assert!(
                        v.is_finite() || (v.is_nan() && name == "qw"),
                        "{name} = {v}"
                    );
                }
            }
        }
        Err(e) => {
            if let InputError::Cell { line, column, .. } = &e {
                assert!(*line >= 1 && *column >= 1);
            }
            assert!(e.to_string().starts_with("fuzz.csv: "), "{e}");
        }
    }
}
