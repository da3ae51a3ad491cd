//! One module per subcommand, and the file output they share.

pub(crate) mod compare;
pub(crate) mod daemon;
pub(crate) mod drive;
pub(crate) mod eval;
pub(crate) mod infer;
pub(crate) mod init_model;
pub(crate) mod publish;
pub(crate) mod report;
pub(crate) mod sim;
#[cfg(feature = "train")]
pub(crate) mod train;
