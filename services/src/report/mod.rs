//! What a flight leaves behind: the summary ([`summary`]), the plots
//! ([`plots`]) and the ULog flight log format ([`ulog`]).

pub mod plots;
pub mod summary;
pub mod ulog;
