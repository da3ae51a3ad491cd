//! `spikedrive drive`: the one-command demo. The inference daemon (on a thread, on its own iceoryx2
//! node) and the sensor publisher in a closed loop on the shipped default model, with a live status line
//! and an episode summary. Until a trained model is shipped, it drives an untrained random `fuzzy` model
//! at the paper preset, created once under the cache folder, and says so.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;
use serde::Serialize;
use spikedrive_runtime::ipc::daemon::{Daemon, DaemonConfig, DaemonSummary};
use spikedrive_runtime::ipc::engine_policy::EnginePolicy;
use spikedrive_runtime::ipc::services::{self, ServiceNames};
use spikedrive_runtime::model::{Model, Preset, Variant};

use super::publish::{DriveArgs, build_publisher, print_summary, status_line};
use crate::publisher::{DriveSummary, Status};

/// Preset and seed of the untrained stand-in model.
const UNTRAINED_PRESET: &str = "paper";
const UNTRAINED_SEED: u64 = 0;
/// How long the publisher waits for the in-process daemon to subscribe.
const DAEMON_START: Duration = Duration::from_secs(10);

/// Arguments of `spikedrive drive`.
#[derive(clap::Args)]
pub struct Args {
    /// Model folder; default: the shipped model in models/default (or, while none is shipped, an
    /// untrained random model in the cache folder).
    #[arg(long)]
    pub model: Option<PathBuf>,
    #[command(flatten)]
    pub drive: DriveArgs,
}

/// Where the untrained stand-in lives: `$SPIKEDRIVE_CACHE` or `~/.cache/spikedrive`, then
/// `models/untrained-fuzzy-paper-seed0`.
pub fn untrained_model_dir() -> PathBuf {
    let cache = std::env::var_os("SPIKEDRIVE_CACHE")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            let home = std::env::var_os("HOME").map_or_else(|| PathBuf::from("."), PathBuf::from);
            home.join(".cache").join("spikedrive")
        });
    cache.join("models").join(format!(
        "untrained-fuzzy-{UNTRAINED_PRESET}-seed{UNTRAINED_SEED}"
    ))
}

/// The model to drive and whether it is the untrained stand-in.
pub fn resolve_model(arg: Option<&std::path::Path>) -> anyhow::Result<(Model, PathBuf, bool)> {
    let shipped = super::daemon::shipped_model_dir();
    if arg.is_some()
        || shipped
            .join(spikedrive_runtime::model::MANIFEST_FILE)
            .exists()
    {
        let (model, dir) = super::daemon::load_model(arg)?;
        return Ok((model, dir, false));
    }
    let dir = untrained_model_dir();
    if !dir.join(spikedrive_runtime::model::MANIFEST_FILE).exists() {
        let preset = Preset::by_name(UNTRAINED_PRESET)?;
        let model = Model::random(Variant::Fuzzy, &preset, UNTRAINED_SEED)?;
        model
            .save(&dir)
            .with_context(|| format!("cannot write the untrained model to {}", dir.display()))?;
    }
    let model = Model::load(&dir).with_context(|| format!("cannot load {}", dir.display()))?;
    Ok((model, dir, true))
}

/// `drive --json`: the publisher's summary plus the daemon's view and the model used.
#[derive(Serialize)]
struct JsonSummary<'a> {
    #[serde(flatten)]
    drive: &'a DriveSummary,
    model: String,
    untrained: bool,
    daemon: &'a DaemonSummary,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    super::daemon::quiet_iceoryx();
    let (model, dir, untrained) = resolve_model(args.model.as_deref())?;
    if untrained {
        eprintln!(
            "drive: no trained model is shipped in {} yet; driving an UNTRAINED random fuzzy model ({}): its decisions are arbitrary",
            super::daemon::shipped_model_dir().display(),
            dir.display()
        );
    }
    let json = args.drive.json;
    let (summary, daemon_summary) = closed_loop(&model, &dir, &args.drive, |s| {
        if !json {
            eprint!("{}", status_line(s));
        }
    })?;
    if !json {
        eprintln!();
    }
    if json {
        let out = JsonSummary {
            drive: &summary,
            model: dir.display().to_string(),
            untrained,
            daemon: &daemon_summary,
        };
        println!("{}", serde_json::to_string(&out)?);
    } else {
        print_summary(&summary);
        super::daemon::print_summary(&daemon_summary);
    }
    Ok(())
}

/// Runs the in-process daemon on `model` and the publisher against it until the drive ends; returns
/// both summaries. `status` sees every frame.
pub fn closed_loop(
    model: &Model,
    dir: &std::path::Path,
    args: &DriveArgs,
    status: impl FnMut(&Status),
) -> anyhow::Result<(DriveSummary, DaemonSummary)> {
    let names = ServiceNames::new(&args.service_prefix)?;
    let publisher = build_publisher(model, args, DAEMON_START)?;
    let policy = EnginePolicy::new(model)
        .with_context(|| format!("model {} cannot drive", dir.display()))?;
    let shutdown = Arc::new(AtomicBool::new(false));
    let config = DaemonConfig {
        names: names.clone(),
        node_name: "spikedrive-drive-daemon".into(),
        max_frames: None,
        log: true,
        shutdown: Some(shutdown.clone()),
    };
    let daemon = std::thread::spawn(move || Daemon::new(policy, config).run());
    let result = publisher.run(status);
    stop_daemon(&names, &shutdown)?;
    let daemon_summary = daemon
        .join()
        .map_err(|_| anyhow::anyhow!("the daemon thread panicked"))??;
    Ok((result?, daemon_summary))
}

/// Sets the daemon's shutdown flag and wakes it.
fn stop_daemon(names: &ServiceNames, shutdown: &AtomicBool) -> anyhow::Result<()> {
    shutdown.store(true, Ordering::Release);
    let node = services::create_node("spikedrive-drive-stop")?;
    services::frame_waker(&node, names)?
        .notify()
        .context("cannot wake the daemon")?;
    Ok(())
}
