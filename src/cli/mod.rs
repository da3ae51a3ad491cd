//! One module per subcommand, and what they share: file output and the source's commit.

pub(crate) mod compare;
pub(crate) mod daemon;
pub(crate) mod drive;
pub(crate) mod eval;
pub(crate) mod infer;
pub(crate) mod init_model;
pub(crate) mod publish;
pub(crate) mod quantize;
pub(crate) mod report;
pub(crate) mod sim;
pub(crate) mod sweep;
#[cfg(feature = "train")]
pub(crate) mod train;

/// `git describe --always --dirty` of the working directory, or "unknown" outside a git checkout.
pub(crate) fn commit() -> String {
    std::process::Command::new("git")
        .args(["describe", "--always", "--dirty"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map_or_else(
            || "unknown".to_owned(),
            |o| String::from_utf8_lossy(&o.stdout).trim().to_owned(),
        )
}

/// Exit status of `spikedrive train` when a signal stopped the run with a checkpoint before its
/// budget (EX_TEMPFAIL): resuming continues it; sweeps and Slurm tasks requeue on it.
pub(crate) const EXIT_INTERRUPTED: i32 = 75;
