//! What every process shares: the iceoryx2 node ([`node`]), CPU pinning and
//! real-time priority ([`rt`]), clean shutdown on SIGINT/SIGTERM
//! ([`signals`]) and periodic loops on absolute deadlines ([`ticker`]).

pub mod node;
pub mod rt;
pub mod sdnotify;
pub mod signals;
pub mod ticker;

/// The name of a run folder: UTC now as `20261212-072016`.
pub fn run_stamp() -> String {
    humantime::format_rfc3339_seconds(std::time::SystemTime::now())
        .to_string()
        .replace(['-', ':'], "")
        .replace('T', "-")
        .trim_end_matches('Z')
        .to_string()
}
