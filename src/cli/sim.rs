//! `spikedrive sim`.

/// Arguments of `spikedrive sim`.
#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`spikedrive sim` is being built (issue: native highway-v0 simulator)")
}
