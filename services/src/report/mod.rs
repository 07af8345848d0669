//! What a flight leaves behind: the summary ([`summary`]), the plots
//! ([`plots`]), the rows read back from a log ([`rows`]), the ULog flight log format ([`ulog`])
//! and the offline replay of a log through the stages ([`replay`]).

pub mod plots;
pub mod replay;
pub mod rows;
pub mod summary;
pub mod ulog;
