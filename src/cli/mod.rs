//! One module per subcommand, and what they share: file output and the source's commit.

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
#[cfg(feature = "train")]
pub mod train;

/// `git describe --always --dirty` of the working directory, or "unknown" outside a git checkout.
pub fn commit() -> String {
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
