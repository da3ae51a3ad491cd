//! A training run: its folder, the DQN loop, periodic evaluation, atomic checkpoints, metrics and
//! resumption. A run folder holds
//! - `run.json`: variant, seed, the full resolved preset (TOML) and the commit it started from;
//! - `checkpoint/`: `state.json` (counters, PRNG, the current episode's seed and actions), the online
//!   and target networks and Adam's moments (safetensors), and the replay buffer; replaced atomically
//!   (written as `checkpoint.tmp/`, then renamed) after every evaluation;
//! - `eval.jsonl` and `eval.csv` (one row per evaluation) and `train.jsonl` (one row per episode);
//! - `heldout.jsonl`: one row per evaluation on the held-out seeds (`heldout_seed`, `heldout_episodes`)
//!   with every episode's seed, return, mean speed, crash, length and action counts; its means are
//!   also columns of `eval.jsonl` and `eval.csv`, but `best/` is chosen on the test seeds alone;
//! - `curve.svg`, `curve.png`: the evaluations against the always-IDLE and random policies (see
//!   [`crate::curve`]);
//! - `last/` and `best/`: the latest and the best-evaluated networks in the runtime's model format;
//! - `status.json` ([`RunStatus`]): running, interrupted, finished or failed, the steps done, the latest
//!   and best evaluation, and the process; rewritten atomically at the start, after every checkpoint and
//!   at the end, for tools that watch runs (`spikedrive sweep status`) without reading a checkpoint.
//!
//! Resuming loads the checkpoint, drops metric rows written after it, and restores the simulator
//! exactly by resetting the current episode's seed and replaying its recorded actions, so a resumed
//! run continues as the uninterrupted run would have (same episodes, same replay contents, same
//! PRNG draws).

use std::collections::BTreeMap;
use std::fs;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use serde_json::json;
use spikedrive_highway::{Action, Env, HighwayConfig};
use spikedrive_model::{Preset, Provenance, Variant};
pub use tch::Device;
use tch::Tensor;

use crate::config::{ConfigError, TrainConfig, with_overrides};
use crate::curve::{self, Baseline, Point};
use crate::dqn::Dqn;
pub use crate::error::RunError;
use crate::eval::{EpisodeTable, EvalResult, drive, evaluate};
use crate::export::{initial_model, to_model};
use crate::nets::NetSpec;
use crate::observe::Observer;
use crate::replay::{Batch, Replay};
use crate::rng::Rng;

/// Training episodes use seeds from here on, so they never meet the test seeds (which start at
/// `eval_seed`, 0 by default, the seeds of the reference baselines).
pub const TRAIN_SEED_BASE: u64 = 1 << 32;

/// What starts a run: everything `run.json` records.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunSpec {
    /// Network variant.
    pub variant: Variant,
    /// Seed of the initialisation, exploration and training episodes.
    pub seed: u64,
    /// The resolved preset (with its `[train]` table) as TOML.
    pub preset_toml: String,
    /// Name of the preset.
    pub preset_name: String,
    /// `git describe` of the source tree the run started from, when known.
    pub commit: String,
}

impl RunSpec {
    /// The record of a run of `variant` on the resolved `preset`.
    pub fn new(variant: Variant, seed: u64, preset: &Preset, commit: String) -> RunSpec {
        let preset_toml = toml::to_string(preset).expect("a validated preset serialises to TOML");
        RunSpec {
            variant,
            seed,
            preset_toml,
            preset_name: preset.name.clone(),
            commit,
        }
    }
}

/// Parses a device name: `cpu`, `cuda` (GPU 0) or `cuda:N`; CUDA must be available to libtorch.
pub fn parse_device(name: &str) -> Result<Device, RunError> {
    let bad = |reason: String| RunError::Device {
        name: name.to_owned(),
        reason,
    };
    if name == "cpu" {
        return Ok(Device::Cpu);
    }
    let index = match name.strip_prefix("cuda") {
        Some("") => 0,
        Some(n) => n
            .strip_prefix(':')
            .and_then(|n| n.parse().ok())
            .ok_or_else(|| bad("expected cuda:N".into()))?,
        None => return Err(bad("expected cpu, cuda or cuda:N".into())),
    };
    if !tch::Cuda::is_available() {
        return Err(bad("libtorch sees no CUDA device on this machine".into()));
    }
    if index >= tch::Cuda::device_count() as usize {
        return Err(bad(format!(
            "only {} CUDA devices",
            tch::Cuda::device_count()
        )));
    }
    Ok(Device::Cuda(index))
}

/// How to run (not recorded: may differ between the start and a resume).
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Training device.
    pub device: Device,
    /// Show a progress bar on stderr.
    pub progress: bool,
    /// Stop (with a checkpoint) after this many environment steps in this process, for tests of
    /// interruption; `None` runs to the configured budget.
    pub stop_after: Option<u64>,
    /// On SIGINT/SIGTERM/SIGUSR1, finish the current step, checkpoint and return (see `signal`).
    pub handle_signals: bool,
    /// libtorch threads; `None`: one per core the simulator does not use.
    pub threads: Option<usize>,
}

/// Where a run ended.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// Environment steps done.
    pub steps: u64,
    /// Gradient steps done.
    pub gradient_steps: i64,
    /// Episodes finished.
    pub episodes: u64,
    /// Latest evaluation.
    pub last: Option<EvalRecord>,
    /// Best evaluation (by mean return).
    pub best: Option<EvalRecord>,
    /// A signal stopped the run (with a checkpoint) before its budget; resuming continues it.
    pub interrupted: bool,
}

/// Where a run stands (`status.json`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RunState {
    /// A process is training it (see `pid` and `host`).
    Running,
    /// Stopped with a checkpoint before its budget (a signal or `stop_after`); resumable.
    Interrupted,
    /// Trained to its budget.
    Finished,
    /// Stopped by an error (see `error`); the last checkpoint, if any, is intact.
    Failed,
}

/// `status.json` of a run folder.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunStatus {
    /// The state.
    pub state: RunState,
    /// Environment steps done (at the latest checkpoint unless running).
    pub step: u64,
    /// The budget in environment steps (0 when the run failed before its configuration was read).
    pub steps: u64,
    /// Process id of the trainer that wrote this.
    pub pid: u32,
    /// Host name of the machine it ran on.
    pub host: String,
    /// Latest evaluation.
    pub last: Option<EvalRecord>,
    /// Best evaluation (by mean return).
    pub best: Option<EvalRecord>,
    /// What went wrong, for a failed run.
    pub error: Option<String>,
}

/// One evaluation row of `eval.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalRecord {
    /// Environment steps when it was taken.
    pub step: u64,
    /// Gradient steps when it was taken.
    pub gradient_steps: i64,
    /// Epsilon at that step.
    pub epsilon: f64,
    /// Environment steps per second since the previous row (this process).
    pub env_steps_per_s: f64,
    /// Gradient steps per second since the previous row (this process).
    pub grad_steps_per_s: f64,
    /// The results.
    #[serde(flatten)]
    pub result: EvalResult,
    /// The means on the held-out seeds (absent when `heldout_episodes` is 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heldout: Option<HeldoutMeans>,
}

/// The aggregate columns of a held-out evaluation in `eval.jsonl` and `eval.csv`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeldoutMeans {
    /// Mean undiscounted return.
    pub mean_return: f64,
    /// Mean over episodes of the episode's mean ego speed [m/s].
    pub mean_speed: f64,
    /// Fraction of episodes that ended in a crash.
    pub crash_rate: f64,
}

/// One row of `heldout.jsonl`: a checkpoint evaluated on the held-out seeds, episode by episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeldoutRecord {
    /// Environment steps when it was taken.
    pub step: u64,
    /// Gradient steps when it was taken.
    pub gradient_steps: i64,
    /// The means and the return of each episode.
    #[serde(flatten)]
    pub result: EvalResult,
    /// Every other per-episode value.
    #[serde(flatten)]
    pub episodes: EpisodeTable,
}

/// The current episode, enough to rebuild the simulator state by replay.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct Episode {
    index: u64,
    actions: Vec<u8>,
    ret: f64,
    loss_sum: f64,
    losses: u64,
}

/// `checkpoint/state.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct State {
    step: u64,
    rng: Rng,
    episode: Episode,
    best: Option<EvalRecord>,
    last: Option<EvalRecord>,
}

const RUN_FILE: &str = "run.json";
const CHECKPOINT: &str = "checkpoint";
const EVAL_JSONL: &str = "eval.jsonl";
const EVAL_CSV: &str = "eval.csv";
const HELDOUT_JSONL: &str = "heldout.jsonl";
/// `curve.svg` and `curve.png`.
const CURVE: &str = "curve";
const TRAIN_JSONL: &str = "train.jsonl";
const STATUS_FILE: &str = "status.json";
const CSV_HEADER: &str = "step,gradient_steps,epsilon,mean_return,mean_speed,crash_rate,mean_length,env_steps_per_s,grad_steps_per_s,heldout_mean_return,heldout_mean_speed,heldout_crash_rate";

/// Starts a new run in `dir` (which must not hold a run yet) and trains it to its budget.
pub fn start(dir: &Path, spec: RunSpec, opts: &RunOptions) -> Result<Summary, RunError> {
    if dir.join(RUN_FILE).exists() {
        return Err(folder(
            dir,
            "already holds a run; use --resume to continue it",
        ));
    }
    mkdir(dir)?;
    let text = serde_json::to_vec_pretty(&spec).expect("RunSpec serialises");
    write_atomic(&dir.join(RUN_FILE), &text)?;
    train(dir, spec, opts, None)
}

/// Continues the run in `dir` from its last checkpoint (from the start if it has none yet).
/// `overrides` change the recorded preset first (e.g. `train.steps=40000` to extend the budget);
/// changes to the network sizes make the checkpoint unloadable and are reported as such.
pub fn resume(dir: &Path, overrides: &[String], opts: &RunOptions) -> Result<Summary, RunError> {
    let path = dir.join(RUN_FILE);
    let text = fs::read(&path).map_err(|e| io(&path, e))?;
    let mut spec: RunSpec =
        serde_json::from_slice(&text).map_err(|e| folder(dir, &format!("{RUN_FILE}: {e}")))?;
    if !overrides.is_empty() {
        let preset = with_overrides(&run_preset(&spec)?, overrides)?;
        spec = RunSpec::new(spec.variant, spec.seed, &preset, spec.commit);
        write_atomic(
            &path,
            &serde_json::to_vec_pretty(&spec).expect("RunSpec serialises"),
        )?;
    }
    let ckpt = find_checkpoint(dir);
    train(dir, spec, opts, ckpt)
}

/// Trains the run in `dir` from `ckpt` (or from the start), recording in `status.json` that it runs
/// (before the set-up, which takes a while) and, on an error, that it failed.
fn train(
    dir: &Path,
    spec: RunSpec,
    opts: &RunOptions,
    ckpt: Option<PathBuf>,
) -> Result<Summary, RunError> {
    mark(dir, RunState::Running, None)?;
    let result = Trainer::new(dir, spec, opts, ckpt).and_then(Trainer::run);
    if let Err(e) = &result {
        // Best effort: the error being recorded is the one reported.
        let _ = mark(dir, RunState::Failed, Some(e.to_string()));
    }
    result
}

/// Rewrites `status.json` of the run in `dir` with `state`, this process and `error`, keeping the
/// counters and evaluations it held.
fn mark(dir: &Path, state: RunState, error: Option<String>) -> Result<(), RunError> {
    let previous = fs::read(dir.join(STATUS_FILE))
        .ok()
        .and_then(|b| serde_json::from_slice::<RunStatus>(&b).ok());
    let (step, steps, last, best) =
        previous.map_or((0, 0, None, None), |p| (p.step, p.steps, p.last, p.best));
    write_status(
        dir,
        &RunStatus {
            state,
            step,
            steps,
            pid: std::process::id(),
            host: hostname(),
            last,
            best,
            error,
        },
    )
}

fn write_status(dir: &Path, status: &RunStatus) -> Result<(), RunError> {
    write_atomic(
        &dir.join(STATUS_FILE),
        &serde_json::to_vec_pretty(status).expect("RunStatus serialises"),
    )
}

/// The preset a run records.
pub fn run_preset(spec: &RunSpec) -> Result<Preset, RunError> {
    Ok(Preset::from_toml(&spec.preset_name, &spec.preset_toml).map_err(ConfigError::from)?)
}

/// The simulator configuration of a preset: highway-v0 at the preset's own policy frequency
/// ([`spikedrive_scene::highway_config`], the rule every component drives models by).
pub fn env_config(preset: &Preset) -> Result<HighwayConfig, RunError> {
    Ok(spikedrive_scene::highway_config(preset.policy_frequency)?)
}

struct Trainer<'a> {
    dir: PathBuf,
    spec: RunSpec,
    preset: Preset,
    hp: TrainConfig,
    opts: &'a RunOptions,
    dqn: Dqn,
    replay: Replay,
    state: State,
    env: Env,
    env_cfg: HighwayConfig,
    observer: Observer,
    bev: Vec<u8>,
    /// The current pseudo-image (exact, for acting) and its quantised copy (for the replay).
    pseudo: Vec<f32>,
    pseudo_q: Vec<u8>,
    batch: Batch,
    clock: (Instant, u64, i64),
    bar: indicatif::ProgressBar,
    /// The reference policies on the test seeds, drawn in the learning curve.
    baselines: Vec<Baseline>,
}

impl<'a> Trainer<'a> {
    fn new(
        dir: &Path,
        spec: RunSpec,
        opts: &'a RunOptions,
        ckpt: Option<PathBuf>,
    ) -> Result<Trainer<'a>, RunError> {
        let preset = run_preset(&spec)?;
        let hp = TrainConfig::from_preset(&preset)?;
        if hp.eval_seed + hp.eval_episodes > TRAIN_SEED_BASE
            || hp.heldout_seed.saturating_add(hp.heldout_episodes) > TRAIN_SEED_BASE
        {
            return Err(ConfigError::Invalid(
                "eval_seed",
                "test and held-out seeds must stay below 2^32".into(),
            )
            .into());
        }
        set_threads(opts.threads);
        let net = NetSpec::new(&preset, spec.variant);
        let init = initial_model(spec.variant, &preset, spec.seed, hp.init_gain)?;
        let mut dqn = Dqn::new(net, &init, opts.device, &hp)?;
        let env_cfg = env_config(&preset)?;
        let mut observer = Observer::new(&preset.sensors)?;
        let (bl, pl) = (observer.bev_len(), observer.pseudo_len());
        let mut replay = Replay::new(hp.replay, bl, pl);
        let mut state = State {
            step: 0,
            rng: Rng::new(spec.seed),
            episode: Episode::default(),
            best: None,
            last: None,
        };
        if let Some(ckpt) = &ckpt {
            state = load_checkpoint(ckpt, &mut dqn, &mut replay, hp.replay, bl, pl)?;
            truncate_metrics(dir, state.step)?;
        }
        let mut env = Env::new(env_cfg.clone())?;
        let (mut bev, mut pseudo, mut pseudo_q) = (vec![0; bl], vec![0.0; pl], vec![0; pl]);
        env.reset(Some(episode_seed(spec.seed, state.episode.index)));
        for &a in &state.episode.actions {
            env.step(Action::ALL[usize::from(a)]);
        }
        observer.observe_quantised(&env, &mut bev, &mut pseudo, &mut pseudo_q)?;
        if ckpt.is_none() {
            replay.push_start(&bev, &pseudo_q)?;
        }
        let bar = progress_bar(opts.progress, hp.steps, state.step);
        let clock = (Instant::now(), state.step, dqn.gradient_steps());
        let baselines = curve::baselines(&env_cfg, hp.eval_seed, hp.eval_episodes)?;
        Ok(Trainer {
            dir: dir.to_owned(),
            spec,
            preset,
            hp,
            opts,
            dqn,
            replay,
            state,
            env,
            env_cfg,
            observer,
            bev,
            pseudo,
            pseudo_q,
            batch: Batch::default(),
            clock,
            bar,
            baselines,
        })
    }

    fn run(mut self) -> Result<Summary, RunError> {
        let stop = self
            .opts
            .stop_after
            .map_or(self.hp.steps, |n| (self.state.step + n).min(self.hp.steps));
        if self.opts.handle_signals {
            crate::signal::install();
        }
        self.write_status(RunState::Running)?;
        let mut interrupted = false;
        while self.state.step < stop {
            self.env_step()?;
            let step = self.state.step;
            interrupted = self.opts.handle_signals && crate::signal::stop_requested();
            if step.is_multiple_of(self.hp.eval_every) || step == self.hp.steps {
                self.evaluate_and_checkpoint()?;
            } else if step == stop || interrupted {
                self.checkpoint()?;
            }
            if interrupted {
                self.say(format!(
                    "stopped by a signal at step {step}; checkpoint written"
                ));
                break;
            }
        }
        self.bar.finish_and_clear();
        // Also for a finished run resumed without new steps: its picture follows this build.
        self.write_curve()?;
        let done = self.state.step >= self.hp.steps;
        self.write_status(if done {
            RunState::Finished
        } else {
            RunState::Interrupted
        })?;
        Ok(Summary {
            steps: self.state.step,
            gradient_steps: self.dqn.gradient_steps(),
            episodes: self.state.episode.index,
            last: self.state.last.clone(),
            best: self.state.best.clone(),
            interrupted: interrupted && !done,
        })
    }

    /// Prints a line on stderr above the progress bar, also when the bar is hidden (`--no-progress`,
    /// or stderr not a terminal as under a batch system).
    fn say(&self, line: String) {
        self.bar.suspend(|| eprintln!("{line}"));
    }

    fn write_status(&self, state: RunState) -> Result<(), RunError> {
        let status = RunStatus {
            state,
            step: self.state.step,
            steps: self.hp.steps,
            pid: std::process::id(),
            host: hostname(),
            last: self.state.last.clone(),
            best: self.state.best.clone(),
            error: None,
        };
        write_status(&self.dir, &status)
    }

    /// One decision, its transition, possibly a gradient step and a target copy, episode bookkeeping.
    fn env_step(&mut self) -> Result<(), RunError> {
        let eps = self.hp.epsilon(self.state.step);
        let explore = self.state.rng.uniform() < eps;
        let action = if explore {
            self.state.rng.below(Action::ALL.len() as u64) as u8
        } else {
            let seed = self.state.rng.next_u64();
            self.dqn.greedy(&self.bev, &self.pseudo, &[seed])[0] as u8
        };
        let out = self.env.step(Action::ALL[usize::from(action)]);
        self.observer.observe_quantised(
            &self.env,
            &mut self.bev,
            &mut self.pseudo,
            &mut self.pseudo_q,
        )?;
        self.replay.push_step(
            action,
            out.reward as f32,
            out.terminated,
            &self.bev,
            &self.pseudo_q,
        )?;
        let ep = &mut self.state.episode;
        ep.actions.push(action);
        ep.ret += out.reward;
        self.state.step += 1;
        let step = self.state.step;
        if step > self.hp.learning_starts && step.is_multiple_of(self.hp.train_every) {
            self.replay
                .sample(&mut self.state.rng, self.hp.batch, &mut self.batch)?;
            let seeds: Vec<u64> = (0..2 * self.hp.batch)
                .map(|_| self.state.rng.next_u64())
                .collect();
            let loss = self.dqn.train_step(&self.batch, &seeds);
            self.state.episode.loss_sum += loss;
            self.state.episode.losses += 1;
        }
        if step.is_multiple_of(self.hp.target_update) {
            self.dqn.sync_target();
        }
        if out.terminated || out.truncated {
            self.end_episode(eps, out.info.crashed)?;
        }
        self.bar.set_position(step);
        Ok(())
    }

    fn end_episode(&mut self, eps: f64, crashed: bool) -> Result<(), RunError> {
        let ep = std::mem::take(&mut self.state.episode);
        let last_eval = self
            .state
            .last
            .as_ref()
            .map_or(f64::NAN, |r| r.result.mean_return);
        self.bar.set_message(format!(
            "episode {} return {:.1} ({}), epsilon {eps:.2}, last eval return {last_eval:.2}",
            ep.index,
            ep.ret,
            if crashed { "crash" } else { "no crash" }
        ));
        let row = json!({
            "step": self.state.step, "episode": ep.index, "return": ep.ret, "length": ep.actions.len(),
            "crashed": crashed, "epsilon": eps,
            "loss": if ep.losses > 0 { ep.loss_sum / ep.losses as f64 } else { f64::NAN },
        });
        append_line(&self.dir.join(TRAIN_JSONL), &row.to_string())?;
        self.replay.end_episode();
        self.state.episode.index = ep.index + 1;
        self.env
            .reset(Some(episode_seed(self.spec.seed, self.state.episode.index)));
        self.observer.observe_quantised(
            &self.env,
            &mut self.bev,
            &mut self.pseudo,
            &mut self.pseudo_q,
        )?;
        self.replay.push_start(&self.bev, &self.pseudo_q)?;
        Ok(())
    }

    /// Rewrites `curve.svg` and `curve.png` from every row of `eval.jsonl`.
    fn write_curve(&self) -> Result<(), RunError> {
        let points: Vec<Point> = read_evals(&self.dir)?
            .iter()
            .map(|r| Point {
                step: r.step,
                mean_return: r.result.mean_return,
                crash_rate: r.result.crash_rate,
            })
            .collect();
        let title = format!(
            "{} / {} preset / seed {}: evaluation on test seeds {}..{}",
            self.spec.variant,
            self.preset.name,
            self.spec.seed,
            self.hp.eval_seed,
            self.hp.eval_seed + self.hp.eval_episodes - 1
        );
        let picture = curve::figure(&title, self.hp.steps, &points, &self.baselines);
        for (extension, bytes) in picture.render()? {
            write_atomic(&self.dir.join(CURVE).with_extension(extension), &bytes)?;
        }
        Ok(())
    }

    fn evaluate_and_checkpoint(&mut self) -> Result<(), RunError> {
        let result = evaluate(
            &self.dqn,
            &self.env_cfg,
            &mut self.observer,
            self.hp.eval_seed,
            self.hp.eval_episodes,
        )?;
        let heldout = self.evaluate_heldout()?;
        let (t0, s0, g0) = self.clock;
        let secs = t0.elapsed().as_secs_f64().max(1e-9);
        let record = EvalRecord {
            step: self.state.step,
            gradient_steps: self.dqn.gradient_steps(),
            epsilon: self.hp.epsilon(self.state.step),
            env_steps_per_s: (self.state.step - s0) as f64 / secs,
            grad_steps_per_s: (self.dqn.gradient_steps() - g0) as f64 / secs,
            result,
            heldout: heldout.as_ref().map(|h| HeldoutMeans {
                mean_return: h.result.mean_return,
                mean_speed: h.result.mean_speed,
                crash_rate: h.result.crash_rate,
            }),
        };
        self.clock = (Instant::now(), self.state.step, self.dqn.gradient_steps());
        if let Some(h) = &heldout {
            let row = serde_json::to_string(h).expect("HeldoutRecord serialises");
            append_line(&self.dir.join(HELDOUT_JSONL), &row)?;
        }
        write_eval(&self.dir, &record)?;
        self.write_curve()?;
        let improved = self
            .state
            .best
            .as_ref()
            .is_none_or(|b| record.result.mean_return > b.result.mean_return);
        self.export("last", &record)?;
        if improved {
            self.export("best", &record)?;
            self.state.best = Some(record.clone());
        }
        self.say(format!(
            "step {}  return {:.2}  speed {:.1} m/s  crashes {:.0}%  ({:.1} env steps/s, {:.1} grad steps/s)",
            record.step,
            record.result.mean_return,
            record.result.mean_speed,
            100.0 * record.result.crash_rate,
            record.env_steps_per_s,
            record.grad_steps_per_s
        ));
        self.state.last = Some(record);
        self.checkpoint()
    }

    /// The current network on the held-out seeds, or `None` when they are disabled.
    fn evaluate_heldout(&mut self) -> Result<Option<HeldoutRecord>, RunError> {
        let (first, n) = (self.hp.heldout_seed, self.hp.heldout_episodes);
        if n == 0 {
            return Ok(None);
        }
        let stats = drive(&self.dqn, &self.env_cfg, &mut self.observer, first, n)?;
        Ok(Some(HeldoutRecord {
            step: self.state.step,
            gradient_steps: self.dqn.gradient_steps(),
            result: EvalResult::from_episodes(first, &stats),
            episodes: EpisodeTable::from_episodes(first, &stats),
        }))
    }

    fn export(&self, name: &str, record: &EvalRecord) -> Result<(), RunError> {
        let mut p = Provenance::new();
        p.insert(
            "trainer".into(),
            json!(concat!("spikedrive-train ", env!("CARGO_PKG_VERSION"))),
        );
        p.insert("variant".into(), json!(self.spec.variant));
        p.insert("preset".into(), json!(self.spec.preset_name));
        p.insert("seed".into(), json!(self.spec.seed));
        p.insert("commit".into(), json!(self.spec.commit));
        p.insert("steps".into(), json!(record.step));
        p.insert("gradient_steps".into(), json!(record.gradient_steps));
        p.insert("checkpoint".into(), json!(name));
        p.insert(
            "evaluation".into(),
            serde_json::to_value(&record.result).expect("EvalResult serialises"),
        );
        p.insert(
            "train".into(),
            serde_json::to_value(&self.hp).expect("TrainConfig serialises"),
        );
        let model = to_model(&self.dqn.online_vs, self.spec.variant, &self.preset, p)?;
        Ok(model.save(&self.dir.join(name))?)
    }

    fn checkpoint(&mut self) -> Result<(), RunError> {
        let tmp = self.dir.join("checkpoint.tmp");
        if tmp.exists() {
            fs::remove_dir_all(&tmp).map_err(|e| io(&tmp, e))?;
        }
        mkdir(&tmp)?;
        let mut nets = vec![];
        for (prefix, vs) in [
            ("online", &self.dqn.online_vs),
            ("target", &self.dqn.target_vs),
        ] {
            nets.extend(
                vs.variables()
                    .into_iter()
                    .map(|(n, t)| (format!("{prefix}.{n}"), t)),
            );
        }
        nets.extend(
            self.dqn
                .adam()
                .state()
                .into_iter()
                .map(|(n, t)| (format!("adam.{n}"), t)),
        );
        let named: Vec<(&str, Tensor)> = nets
            .iter()
            .map(|(n, t)| (n.as_str(), t.to_device(Device::Cpu)))
            .collect();
        Tensor::write_safetensors(&named, tmp.join("tensors.safetensors"))?;
        let replay_path = tmp.join("replay.bin");
        let f = fs::File::create(&replay_path).map_err(|e| io(&replay_path, e))?;
        let mut w = BufWriter::new(f);
        self.replay.write_to(&mut w)?;
        w.into_inner()
            .map_err(|e| io(&replay_path, e.into_error()))?
            .sync_all()
            .map_err(|e| io(&replay_path, e))?;
        let state = serde_json::to_vec(&self.state).expect("State serialises");
        write_atomic(&tmp.join("state.json"), &state)?;
        spikedrive_files::replace_dir(&tmp, &self.dir.join(CHECKPOINT))?;
        self.write_status(RunState::Running)
    }
}

/// Seed of training episode `index` of a run seeded with `seed`.
fn episode_seed(seed: u64, index: u64) -> u64 {
    TRAIN_SEED_BASE + seed.wrapping_mul(1 << 24).wrapping_add(index) % (u64::MAX - TRAIN_SEED_BASE)
}

/// libtorch gets `threads`, by default one thread per core the simulator does not use
/// (docs/training.md), so acting and learning do not contend for a core.
fn set_threads(threads: Option<usize>) {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let n = threads.unwrap_or(cores.saturating_sub(1)).max(1);
    tch::set_num_threads(i32::try_from(n).unwrap_or(i32::MAX));
}

/// This machine's host name, as `status.json` records it (empty if the OS does not tell).
pub fn hostname() -> String {
    fs::read_to_string("/proc/sys/kernel/hostname")
        .map_or_else(|_| String::new(), |h| h.trim().to_owned())
}

fn progress_bar(show: bool, total: u64, at: u64) -> indicatif::ProgressBar {
    if !show {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(total);
    let style = indicatif::ProgressStyle::with_template(
        "{elapsed_precise} [{bar:30}] {pos}/{len} steps ({per_sec}, eta {eta}) {msg}",
    )
    .expect("static template is valid");
    bar.set_style(style.progress_chars("=> "));
    bar.set_position(at);
    bar
}

/// The checkpoint to resume from: `checkpoint/`, or its displaced copy where a crash hit between the
/// two renames of [`spikedrive_files::replace_dir`].
fn find_checkpoint(dir: &Path) -> Option<PathBuf> {
    let current = dir.join(CHECKPOINT);
    let displaced = spikedrive_files::displaced(&current).ok();
    std::iter::once(current)
        .chain(displaced)
        .find(|p| p.join("state.json").is_file())
}

fn load_checkpoint(
    ckpt: &Path,
    dqn: &mut Dqn,
    replay: &mut Replay,
    capacity: usize,
    bev_len: usize,
    pseudo_len: usize,
) -> Result<State, RunError> {
    let bad = |reason: String| folder(ckpt, &reason);
    let state_path = ckpt.join("state.json");
    let bytes = fs::read(&state_path).map_err(|e| io(&state_path, e))?;
    let state: State =
        serde_json::from_slice(&bytes).map_err(|e| bad(format!("state.json: {e}")))?;
    let tensors: BTreeMap<String, Tensor> =
        Tensor::read_safetensors(ckpt.join("tensors.safetensors"))?
            .into_iter()
            .collect();
    for (prefix, vs) in [("online", &dqn.online_vs), ("target", &dqn.target_vs)] {
        for (name, mut var) in vs.variables() {
            let key = format!("{prefix}.{name}");
            let src = tensors
                .get(&key)
                .ok_or_else(|| bad(format!("checkpoint lacks `{key}`")))?;
            if src.size() != var.size() {
                return Err(bad(format!(
                    "`{key}` has shape {:?}, the network {:?}",
                    src.size(),
                    var.size()
                )));
            }
            tch::no_grad(|| var.copy_(src));
        }
    }
    let adam: BTreeMap<String, Tensor> = tensors
        .iter()
        .filter_map(|(k, t)| {
            k.strip_prefix("adam.")
                .map(|n| (n.to_owned(), t.shallow_clone()))
        })
        .collect();
    dqn.adam_mut().load_state(&adam).map_err(bad)?;
    let replay_path = ckpt.join("replay.bin");
    let f = fs::File::open(&replay_path).map_err(|e| io(&replay_path, e))?;
    *replay = Replay::read_from(
        &mut std::io::BufReader::new(f),
        capacity,
        bev_len,
        pseudo_len,
    )?;
    Ok(state)
}

/// Drops metric rows with `step > step` (written after the checkpoint being resumed).
fn truncate_metrics(dir: &Path, step: u64) -> Result<(), RunError> {
    for name in [EVAL_JSONL, HELDOUT_JSONL, TRAIN_JSONL] {
        let path = dir.join(name);
        let Ok(f) = fs::File::open(&path) else {
            continue;
        };
        let mut kept = String::new();
        for line in BufReader::new(f).lines() {
            let line = line.map_err(|e| io(&path, e))?;
            let row: serde_json::Value =
                serde_json::from_str(&line).map_err(|e| folder(dir, &format!("{name}: {e}")))?;
            if row["step"].as_u64().is_some_and(|s| s <= step) {
                kept.push_str(&line);
                kept.push('\n');
            }
        }
        write_atomic(&path, kept.as_bytes())?;
    }
    let mut csv = format!("{CSV_HEADER}\n");
    for r in read_evals(dir)? {
        csv.push_str(&csv_row(&r));
    }
    write_atomic(&dir.join(EVAL_CSV), csv.as_bytes())
}

/// Every row of the run's `eval.jsonl` (none if the file does not exist yet).
fn read_evals(dir: &Path) -> Result<Vec<EvalRecord>, RunError> {
    let rows = fs::read_to_string(dir.join(EVAL_JSONL)).unwrap_or_default();
    rows.lines()
        .map(|line| {
            serde_json::from_str(line).map_err(|e| folder(dir, &format!("{EVAL_JSONL}: {e}")))
        })
        .collect()
}

fn write_eval(dir: &Path, r: &EvalRecord) -> Result<(), RunError> {
    append_line(
        &dir.join(EVAL_JSONL),
        &serde_json::to_string(r).expect("EvalRecord serialises"),
    )?;
    let csv = dir.join(EVAL_CSV);
    if !csv.exists() {
        append_line(&csv, CSV_HEADER)?;
    }
    append_line(&csv, csv_row(r).trim_end())
}

fn csv_row(r: &EvalRecord) -> String {
    let e = &r.result;
    let heldout = r.heldout.as_ref().map_or_else(
        || ",,".to_owned(),
        |h| {
            format!(
                "{:.4},{:.4},{:.4}",
                h.mean_return, h.mean_speed, h.crash_rate
            )
        },
    );
    format!(
        "{},{},{:.4},{:.4},{:.4},{:.4},{:.2},{:.3},{:.3},{heldout}\n",
        r.step,
        r.gradient_steps,
        r.epsilon,
        e.mean_return,
        e.mean_speed,
        e.crash_rate,
        e.mean_length,
        r.env_steps_per_s,
        r.grad_steps_per_s
    )
}

fn append_line(path: &Path, line: &str) -> Result<(), RunError> {
    let mut f = fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| io(path, e))?;
    writeln!(f, "{line}").map_err(|e| io(path, e))
}

/// Writes `bytes` to `path` atomically ([`spikedrive_files::write_file`]).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), RunError> {
    Ok(spikedrive_files::write_file(path, bytes)?)
}

fn mkdir(dir: &Path) -> Result<(), RunError> {
    fs::create_dir_all(dir).map_err(|e| io(dir, e))
}

fn io(path: &Path, source: std::io::Error) -> RunError {
    RunError::Io {
        path: path.to_owned(),
        source,
    }
}

fn folder(dir: &Path, reason: &str) -> RunError {
    RunError::Folder {
        dir: dir.to_owned(),
        reason: reason.to_owned(),
    }
}
