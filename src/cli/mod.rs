//! One module per subcommand, and the file output they share.

pub mod atomic;
pub mod compare;
pub mod daemon;
pub mod drive;
pub mod eval;
pub mod infer;
pub mod init_model;
pub mod publish;
pub mod report;
pub mod sim;
pub mod sweep;
#[cfg(feature = "train")]
pub mod train;

/// Exit status of `spikedrive train` when a signal stopped the run with a checkpoint before its
/// budget (EX_TEMPFAIL): resuming continues it; sweeps and Slurm tasks requeue on it.
pub const EXIT_INTERRUPTED: i32 = 75;
