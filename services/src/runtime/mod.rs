//! What every process shares: the iceoryx2 node ([`node`]), CPU pinning and
//! real-time priority ([`rt`]), clean shutdown on SIGINT/SIGTERM
//! ([`signals`]) and periodic loops on absolute deadlines ([`ticker`]).

pub mod node;
pub mod rt;
pub mod signals;
pub mod ticker;

pub use ipc_types::monotonic_ns;
