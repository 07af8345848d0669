//! Fuzz target: arbitrary bytes through the config reader; the contract it
//! checks lives in flight_faults::readers::check_config (tests/readers.rs
//! replays fuzz/corpus/config/ through the same check on stable).

#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| flight_faults::readers::check_config(data));
