//! What a flight leaves behind: the summary ([`summary`]), the plots
//! ([`plots`]), the rows read back from a log ([`rows`]) and the ULog flight log format ([`ulog`]).

pub mod plots;
pub mod rows;
pub mod summary;
pub mod ulog;
