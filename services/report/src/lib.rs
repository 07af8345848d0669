//! What a flight leaves behind and what the offline tools read: the summary
//! ([`summary`]), the plots ([`plots`]), the rows read back from a log
//! ([`rows`]), the ULog flight log format ([`ulog`]), the offline replay of a
//! log through the stages ([`replay`]), numeric CSV recordings
//! ([`recording`]) and the progress of the long commands ([`progress`]).

pub mod plots;
pub mod progress;
pub mod recording;
pub mod replay;
pub mod rows;
pub mod summary;
pub mod ulog;
