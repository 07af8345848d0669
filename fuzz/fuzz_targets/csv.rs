//! Fuzz target: arbitrary bytes through the csv reader; the contract it
//! checks lives in flight_faults::readers::check_csv (tests/readers.rs
//! replays fuzz/corpus/csv/ through the same check on stable).

#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| flight_faults::readers::check_csv(data));
