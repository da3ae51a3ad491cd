//! One module per subcommand.

pub mod infer;
pub mod init_model;
pub mod sim;
pub mod daemon;
pub mod drive;
pub mod publish;
pub mod report;
pub mod eval;
#[cfg(feature = "train")]
pub mod train;
