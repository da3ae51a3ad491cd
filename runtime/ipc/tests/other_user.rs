//! iceoryx2 files that another OS user's process created cannot be used, and the error says so
//! (rather than iceoryx2's bare "InternalError"): a publisher started by another user than the
//! daemon's is the usual way to get there.
//!
//! The test runs as root (as CI does), opens a channel, then re-runs this test binary as user
//! `nobody` (uid 65534), whose attempt to join the channel must fail with
//! [`ServiceError::OtherUser`] naming root as the owner.

use std::os::unix::process::CommandExt;
use std::process::Command;

use spikedrive_ipc::services::{self, ServiceError, ServiceNames};

/// Set in the child process: the service prefix to join.
const CHILD_PREFIX: &str = "SPIKEDRIVE_IPC_OTHER_USER_PREFIX";
const NOBODY: u32 = 65534;
const TEST: &str = "joining_another_users_channel_names_the_owner";

#[test]
fn joining_another_users_channel_names_the_owner() {
    if let Ok(prefix) = std::env::var(CHILD_PREFIX) {
        join_as_child(&prefix);
        return;
    }
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("{TEST}: skipped, starting a process as another user needs root");
        return;
    }
    let prefix = format!("spikedrive-test/other-user-{}", std::process::id());
    let names = ServiceNames::new(&prefix).unwrap();
    let node = services::create_node("other-user-owner").unwrap();
    let _frames = services::frame_receiver(&node, &names).unwrap();
    // A copy of this binary in the temporary folder, which every user can reach (the build folder
    // may sit below one that only root may enter).
    let copy = std::env::temp_dir().join(format!("spikedrive-other-user-{}", std::process::id()));
    std::fs::copy(std::env::current_exe().unwrap(), &copy).unwrap();
    std::fs::set_permissions(&copy, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let out = Command::new(&copy)
        .args(["--exact", TEST, "--nocapture", "--test-threads=1"])
        .env(CHILD_PREFIX, &prefix)
        .current_dir(std::env::temp_dir())
        .uid(NOBODY)
        .gid(NOBODY)
        .output()
        .expect("the copy of the test binary runs as nobody");
    std::fs::remove_file(&copy).unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    // The harness prints the test's name on the same line before the child's own output.
    let line = stdout
        .lines()
        .find_map(|l| l.split_once("child: ").map(|(_, report)| report))
        .unwrap_or_else(|| {
            panic!(
                "no child report; stdout {stdout}\nstderr {}",
                String::from_utf8_lossy(&out.stderr)
            )
        });
    assert!(
        line.contains("belongs to user 0 but this process runs as user 65534"),
        "{line}"
    );
}

/// Tries to join the channel under `prefix` as the publisher would and prints the outcome.
fn join_as_child(prefix: &str) {
    let names = ServiceNames::new(prefix).unwrap();
    let joined = services::create_node("other-user-intruder")
        .and_then(|node| services::frame_sender(&node, &names).map(drop));
    match joined {
        Err(e @ ServiceError::OtherUser { .. }) => println!("child: {e}"),
        Err(e) => println!("child: unexpected error kind: {e} ({e:?})"),
        Ok(()) => println!("child: joined the other user's channel"),
    }
}
