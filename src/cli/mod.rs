//! One module per subcommand, and the file output they share.

pub mod compare;
pub mod daemon;
pub mod drive;
pub mod eval;
pub mod infer;
pub mod init_model;
pub mod publish;
pub mod report;
pub mod sim;
#[cfg(feature = "train")]
pub mod train;
