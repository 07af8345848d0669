//! What a flight leaves behind: the summary ([`summary`]) and the plots
//! ([`plots`]).

pub mod plots;
pub mod summary;
