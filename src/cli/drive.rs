//! `spikedrive drive`: the one-command demo. The inference daemon (on a thread, on its own iceoryx2
//! node) and the sensor publisher in a closed loop on the shipped default model, with a live status line
//! and an episode summary.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;
use serde::Serialize;
use spikedrive_daemon::EnginePolicy;
use spikedrive_daemon::{Daemon, DaemonConfig, DaemonSummary};
use spikedrive_ipc::services::{self, ServiceNames};
use spikedrive_model::Model;

use super::daemon::ServeArgs;
use super::publish::{DriveArgs, build_publisher, end_status, print_summary, show_status};
use spikedrive_drive::{DriveSummary, Status};

/// How long the publisher waits for the in-process daemon to subscribe.
const DAEMON_START: Duration = Duration::from_secs(10);

/// Arguments of `spikedrive drive`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// Model folder; default: the shipped model (models/default, embedded in the binary).
    #[arg(long)]
    pub(crate) model: Option<PathBuf>,
    #[command(flatten)]
    pub(crate) drive: DriveArgs,
    #[command(flatten)]
    pub(crate) serve: ServeArgs,
}

/// `drive --json`: the publisher's summary plus the daemon's view and the model used.
#[derive(Serialize)]
struct JsonSummary<'a> {
    #[serde(flatten)]
    drive: &'a DriveSummary,
    model: String,
    daemon: &'a DaemonSummary,
}

pub(crate) fn run(args: Args) -> anyhow::Result<()> {
    args.serve.check_cpu()?;
    super::daemon::quiet_iceoryx();
    let (model, dir) = super::daemon::load_model(args.model.as_deref())?;
    let json = args.drive.json;
    let (summary, daemon_summary) = closed_loop(&model, &dir, &args.drive, args.serve, |s| {
        if !json {
            show_status(s);
        }
    })?;
    if !json {
        end_status();
    }
    if json {
        let out = JsonSummary {
            drive: &summary,
            model: dir,
            daemon: &daemon_summary,
        };
        println!("{}", serde_json::to_string(&out)?);
    } else {
        print_summary(&summary);
        super::daemon::print_summary(&daemon_summary);
    }
    Ok(())
}

/// Runs the in-process daemon on `model` (serving as `serve` says) and the publisher against it
/// until the drive ends; returns both summaries. `status` sees every frame.
pub(crate) fn closed_loop(
    model: &Model,
    dir: &str,
    args: &DriveArgs,
    serve: ServeArgs,
    status: impl FnMut(&Status),
) -> anyhow::Result<(DriveSummary, DaemonSummary)> {
    let names = ServiceNames::new(&args.service_prefix)?;
    let publisher = build_publisher(model, args, DAEMON_START)?;
    let policy = EnginePolicy::new(model).with_context(|| format!("model {dir} cannot drive"))?;
    let shutdown = Arc::new(AtomicBool::new(false));
    let config = DaemonConfig {
        names: names.clone(),
        node_name: "spikedrive-drive-daemon".into(),
        max_frames: None,
        log: true,
        shutdown: Some(shutdown.clone()),
        realtime: args.realtime.realtime,
        anticipation: serve.anticipation.levers(),
        cpu: serve.cpu,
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
