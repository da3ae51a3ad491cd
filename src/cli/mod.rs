//! One module per subcommand.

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
