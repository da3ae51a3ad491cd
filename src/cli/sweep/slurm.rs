//! `spikedrive sweep slurm`: the sweep as a Slurm job array. Task `i` trains run `i` of the plan
//! through `spikedrive sweep task` (a new run, or `--resume`). The batch shell passes the warning
//! Slurm sends before the time limit (`--signal=B:USR1@SECONDS`, to the shell only) and a preemption's
//! SIGTERM on to the trainer, which checkpoints and exits with status 75; on that status the task
//! requeues itself (`scontrol requeue`), and the requeued task resumes the run. A run that finished
//! makes its task exit at once, so resubmitting a partly done sweep only trains what is left.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail, ensure};

use super::launch::this_binary;
use super::spec::Sweep;
use crate::cli::EXIT_INTERRUPTED;
use spikedrive_files::write_file;

/// Arguments of `spikedrive sweep slurm`.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// The sweep file.
    file: PathBuf,
    /// Partition (default: the cluster's default partition).
    #[arg(long)]
    partition: Option<String>,
    /// Time limit of each task, in sbatch's format (e.g. 12:00:00 or 2-00:00:00); a task stopped
    /// by it is requeued and resumes its run.
    #[arg(long)]
    time: Option<String>,
    /// GPUs per task; with any, the runs train on `cuda`.
    #[arg(long, default_value_t = 0)]
    gpus: u32,
    /// CPU cores per task (the trainer's libtorch threads).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..))]
    cpus_per_task: u32,
    /// Seconds before the time limit at which the trainer is told to checkpoint and stop.
    #[arg(long, default_value_t = 120)]
    signal_before: u32,
    /// Where to write the script (default: <output>/<name>.sbatch).
    #[arg(long, value_name = "FILE")]
    script: Option<PathBuf>,
    /// Submit the script with sbatch and print the job id.
    #[arg(long)]
    submit: bool,
}

/// Runs `spikedrive sweep slurm`.
pub(crate) fn run(args: Args) -> Result<()> {
    let sweep = Sweep::load(&args.file)?;
    for (what, v) in [("partition", &args.partition), ("time", &args.time)] {
        if let Some(v) = v {
            ensure!(
                !v.is_empty() && !v.chars().any(|c| c.is_whitespace() || c == '\''),
                "--{what} `{v}`: no spaces or quotes"
            );
        }
    }
    let bin = this_binary()?;
    let text = script(&sweep, &args, &bin);
    let path = args
        .script
        .clone()
        .unwrap_or_else(|| sweep.output.join(format!("{}.sbatch", sweep.name)));
    let logs = sweep.output.join("slurm");
    for dir in [path.parent().unwrap_or(Path::new(".")), logs.as_path()] {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    write_file(&path, text.as_bytes())?;
    eprintln!(
        "{}: job array of {} tasks, output in {}",
        path.display(),
        sweep.runs.len(),
        logs.display()
    );
    if !cfg!(feature = "train") {
        eprintln!(
            "warning: {} was built without --features train; the tasks need a binary that trains",
            bin.display()
        );
    }
    if args.submit {
        println!("{}", submit(&path)?);
    } else {
        println!("{}", path.display());
    }
    Ok(())
}

/// Submits `script` with `sbatch --parsable`; returns the job id.
fn submit(script: &Path) -> Result<String> {
    let out = Command::new("sbatch")
        .arg("--parsable")
        .arg(script)
        .output()
        .context("running sbatch (is this a Slurm submit host?)")?;
    if !out.status.success() {
        bail!(
            "sbatch {} failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    // `--parsable` prints `jobid` or `jobid;cluster`.
    let text = String::from_utf8_lossy(&out.stdout);
    let id = text.trim().split(';').next().unwrap_or_default();
    ensure!(!id.is_empty(), "sbatch printed no job id");
    Ok(id.to_owned())
}

/// Quotes `s` for bash (single quotes).
fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// The sbatch script of `sweep`.
fn script(sweep: &Sweep, args: &Args, bin: &Path) -> String {
    let logs = sweep.output.join("slurm");
    let mut s = format!(
        "#!/bin/bash\n\
# Sweep {name}: one array task per run (task i trains run i of `spikedrive sweep plan`).\n\
# Written by `spikedrive sweep slurm`; submit with `sbatch {{this file}}`.\n\
#SBATCH --job-name={name}\n\
#SBATCH --array=0-{last}\n\
#SBATCH --output={out}\n\
#SBATCH --open-mode=append\n\
#SBATCH --requeue\n\
#SBATCH --signal=B:USR1@{before}\n\
#SBATCH --cpus-per-task={cpus}\n",
        name = sweep.name,
        last = sweep.runs.len() - 1,
        out = quote(&logs.join("%a.out").to_string_lossy()),
        before = args.signal_before,
        cpus = args.cpus_per_task,
    );
    if let Some(p) = &args.partition {
        let _ = writeln!(s, "#SBATCH --partition={p}");
    }
    if let Some(t) = &args.time {
        let _ = writeln!(s, "#SBATCH --time={t}");
    }
    if args.gpus > 0 {
        let _ = writeln!(s, "#SBATCH --gpus={}", args.gpus);
    }
    let device = if args.gpus > 0 { "cuda" } else { "cpu" };
    let _ = write!(
        s,
        r#"
echo "$(date -u +%FT%TZ) task $SLURM_ARRAY_TASK_ID of job $SLURM_ARRAY_JOB_ID, restart ${{SLURM_RESTART_COUNT:-0}}, on $(hostname)"
{bin} sweep task {file} --index "$SLURM_ARRAY_TASK_ID" --threads {cpus} --device {device} &
trainer=$!
# The warning before the time limit and a preemption or scancel reach this shell: pass them on; the
# trainer checkpoints and exits with {code}. A trapped signal ends `wait` early: wait again.
forwarded=0
trap 'forwarded=1; kill -USR1 "$trainer" 2>/dev/null' USR1
trap 'forwarded=1; kill -TERM "$trainer" 2>/dev/null' TERM
rc=0
wait "$trainer" || rc=$?
while [ "$forwarded" = 1 ]; do
    forwarded=0
    rc=0
    wait "$trainer" || rc=$?
done
if [ "$rc" = {code} ]; then
    echo "$(date -u +%FT%TZ) interrupted with a checkpoint: requeueing"
    scontrol requeue "${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}}"
fi
exit "$rc"
"#,
        bin = quote(&bin.to_string_lossy()),
        file = quote(&sweep.file.to_string_lossy()),
        cpus = args.cpus_per_task,
        code = EXIT_INTERRUPTED,
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: Args,
    }

    fn args(extra: &[&str]) -> Args {
        let mut argv = vec!["x", "s.toml"];
        argv.extend_from_slice(extra);
        Cli::parse_from(argv).args
    }

    fn sweep() -> Sweep {
        let text = "name = \"st\"\npreset = \"tiny\"\nvariants = [\"fuzzy\", \"rate\"]\nseeds = [0, 1]\noutput = \"o d\"\n";
        Sweep::parse(text, Path::new("/w/s.toml")).unwrap()
    }

    #[test]
    fn script_is_an_array_with_requeue_signal_and_options() {
        let a = args(&[
            "--partition",
            "gpu",
            "--time",
            "1:00:00",
            "--gpus",
            "1",
            "--cpus-per-task",
            "4",
        ]);
        let s = script(&sweep(), &a, Path::new("/bin/spike drive"));
        for line in [
            "#SBATCH --job-name=st\n",
            "#SBATCH --array=0-3\n",
            "#SBATCH --output='/w/o d/slurm/%a.out'\n",
            "#SBATCH --requeue\n",
            "#SBATCH --signal=B:USR1@120\n",
            "#SBATCH --partition=gpu\n",
            "#SBATCH --time=1:00:00\n",
            "#SBATCH --gpus=1\n",
            "#SBATCH --cpus-per-task=4\n",
            "'/bin/spike drive' sweep task '/w/s.toml' --index \"$SLURM_ARRAY_TASK_ID\" --threads 4 --device cuda &\n",
            "if [ \"$rc\" = 75 ]; then\n",
        ] {
            assert!(s.contains(line), "missing {line:?} in\n{s}");
        }
        let plain = script(&sweep(), &args(&[]), Path::new("/b"));
        assert!(!plain.contains("--partition") && !plain.contains("--gpus"));
        assert!(plain.contains("--device cpu"));
        // bash parses it.
        let path =
            std::env::temp_dir().join(format!("spikedrive-sbatch-{}.sh", std::process::id()));
        std::fs::write(&path, &s).unwrap();
        let check = Command::new("bash").arg("-n").arg(&path).output().unwrap();
        std::fs::remove_file(&path).unwrap();
        assert!(
            check.status.success(),
            "{}",
            String::from_utf8_lossy(&check.stderr)
        );
    }

    #[test]
    fn quoting_survives_single_quotes() {
        assert_eq!(quote("a'b"), r"'a'\''b'");
    }
}
