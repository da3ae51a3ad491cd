//! Training configuration: the `[train]` table of a preset (DQN hyper-parameters and budget), with the
//! paper's values as defaults, and command-line overrides (`--set key=value`) that reach every value
//! of a preset, network sizes included.

use serde::{Deserialize, Serialize};
use spikedrive_model::{Preset, PresetError};

/// The `cpu` preset, shipped with the training crate (the runtime embeds `paper` and `tiny`).
/// Why a configuration was rejected.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The preset itself is invalid or unknown.
    #[error(transparent)]
    Preset(#[from] PresetError),
    /// An override is not `key=value` or names a path that is not a table.
    #[error("override `{0}`: {1}")]
    Override(String, String),
    /// The `[train]` table has an unknown key or a wrong type.
    #[error("preset `{0}` [train]: {1}")]
    Train(String, String),
    /// A training value is out of range.
    #[error("train.{0}: {1}")]
    Invalid(&'static str, String),
}

/// DQN settings (docs/training.md; paper §VI-C and §VI-D unless marked ours).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Environment steps to train for.
    pub steps: u64,
    /// Discount factor (paper: 0.99).
    pub gamma: f64,
    /// Adam learning rate (paper: 1e-4).
    pub lr: f64,
    /// Minibatch size (paper: 64).
    pub batch: usize,
    /// Replay capacity in observations (paper: 5e4).
    pub replay: usize,
    /// Target network copied every this many environment steps (paper: 200).
    pub target_update: u64,
    /// Environment steps of pure exploration before the first gradient step (ours).
    pub learning_starts: u64,
    /// One gradient step every this many environment steps (ours: 1).
    pub train_every: u64,
    /// Epsilon at step 0 (ours: 1.0).
    pub epsilon_start: f64,
    /// Final epsilon (ours: 0.1).
    pub epsilon_end: f64,
    /// Steps over which epsilon decays linearly (ours).
    pub epsilon_steps: u64,
    /// Checkpoint and evaluation period in environment steps (paper §VI-D: 5000).
    pub eval_every: u64,
    /// Test episodes per evaluation (paper §VI-D: 20).
    pub eval_episodes: u64,
    /// First test seed; evaluation uses seeds eval_seed .. eval_seed + eval_episodes, training seeds
    /// never overlap them (ours: 0, the seeds of the reference baselines).
    pub eval_seed: u64,
    /// Held-out episodes per evaluation, on seeds heldout_seed .. heldout_seed + heldout_episodes: each
    /// checkpoint is also evaluated there and stored per episode (`heldout.jsonl`), but model selection
    /// (`best/`) never sees them; 0 disables it (ours: 50).
    pub heldout_episodes: u64,
    /// First held-out seed; the range must not overlap the test seeds (ours: 100).
    pub heldout_seed: u64,
    /// Global gradient-norm clip; 0 disables it (ours: 10, Stable-Baselines3's DQN default).
    pub grad_clip: f64,
    /// Gain of the runtime's seeded initialisation (`Model::random_with_gain`); absent: the
    /// runtime's default for the variant (`default_gain`).
    pub init_gain: Option<f64>,
    /// Huber loss transition point (ours: 1, i.e. smooth L1).
    pub huber_delta: f64,
}

impl Default for TrainConfig {
    fn default() -> TrainConfig {
        TrainConfig {
            steps: 100_000,
            gamma: 0.99,
            lr: 1e-4,
            batch: 64,
            replay: 50_000,
            target_update: 200,
            learning_starts: 1_000,
            train_every: 1,
            epsilon_start: 1.0,
            epsilon_end: 0.1,
            epsilon_steps: 50_000,
            eval_every: 5_000,
            eval_episodes: 20,
            eval_seed: 0,
            heldout_episodes: 50,
            heldout_seed: 100,
            grad_clip: 10.0,
            init_gain: None,
            huber_delta: 1.0,
        }
    }
}

impl TrainConfig {
    /// The `[train]` table of `preset` (defaults for absent keys), validated.
    pub fn from_preset(preset: &Preset) -> Result<TrainConfig, ConfigError> {
        let table = preset.train.clone().unwrap_or_default();
        let cfg: TrainConfig = toml::Value::Table(table)
            .try_into()
            .map_err(|e| ConfigError::Train(preset.name.clone(), format!("{e}")))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Epsilon at environment step `step`: linear from `epsilon_start` to `epsilon_end`.
    pub fn epsilon(&self, step: u64) -> f64 {
        let f = (step as f64 / self.epsilon_steps.max(1) as f64).min(1.0);
        self.epsilon_start + f * (self.epsilon_end - self.epsilon_start)
    }

    /// Checks ranges; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |k: &'static str, why: &str| Err(ConfigError::Invalid(k, why.to_owned()));
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad("gamma", "must be in [0, 1]");
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("lr", "must be positive");
        }
        for (k, v) in [
            ("batch", self.batch as u64),
            ("train_every", self.train_every),
            ("target_update", self.target_update),
        ] {
            if v == 0 {
                return bad(k, "must be at least 1");
            }
        }
        if self.replay < self.batch.max(2) {
            return bad("replay", "must hold at least one batch");
        }
        for (k, v) in [
            ("epsilon_start", self.epsilon_start),
            ("epsilon_end", self.epsilon_end),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(k, "must be in [0, 1]");
            }
        }
        if self.eval_every == 0 || self.eval_episodes == 0 {
            return bad(
                "eval_every",
                "eval_every and eval_episodes must be at least 1",
            );
        }
        let overlap =
            |a: u64, n: u64, b: u64, m: u64| a < b.saturating_add(m) && b < a.saturating_add(n);
        if self.heldout_episodes > 0
            && overlap(
                self.eval_seed,
                self.eval_episodes,
                self.heldout_seed,
                self.heldout_episodes,
            )
        {
            return bad(
                "heldout_seed",
                "held-out seeds must not overlap the test seeds eval_seed .. eval_seed + eval_episodes",
            );
        }
        if !(self.grad_clip.is_finite() && self.grad_clip >= 0.0) {
            return bad("grad_clip", "must be >= 0 (0 disables clipping)");
        }
        if self.init_gain.is_some_and(|g| !(g.is_finite() && g > 0.0)) {
            return bad("init_gain", "must be positive");
        }
        if !(self.huber_delta.is_finite() && self.huber_delta > 0.0) {
            return bad("huber_delta", "must be positive");
        }
        Ok(())
    }
}

/// Resolves a preset by name (one the runtime ships: `cpu`, `paper`, `tiny`) or as a path to a TOML file, then
/// applies `overrides` (`section.key=value`, the value a TOML literal, or a bare string) and validates.
pub fn resolve_preset(name_or_path: &str, overrides: &[String]) -> Result<Preset, ConfigError> {
    let path = std::path::Path::new(name_or_path);
    let base = if name_or_path.ends_with(".toml") || path.is_file() {
        Preset::load(path)?
    } else {
        Preset::by_name(name_or_path)?
    };
    with_overrides(&base, overrides)
}

/// `preset` with `overrides` applied (see [`resolve_preset`]), validated.
pub fn with_overrides(preset: &Preset, overrides: &[String]) -> Result<Preset, ConfigError> {
    if overrides.is_empty() {
        return Ok(preset.clone());
    }
    let mut table = toml::Table::try_from(preset)
        .map_err(|e| ConfigError::Override(String::new(), e.to_string()))?;
    for o in overrides {
        apply_override(&mut table, o)?;
    }
    let text =
        toml::to_string(&table).map_err(|e| ConfigError::Override(String::new(), e.to_string()))?;
    Ok(Preset::from_toml(&preset.name, &text)?)
}

/// Sets one dotted key in a TOML table, creating intermediate tables (`train.lr=3e-4`).
fn apply_override(table: &mut toml::Table, spec: &str) -> Result<(), ConfigError> {
    let err = |why: &str| ConfigError::Override(spec.to_owned(), why.to_owned());
    let (key, value) = spec
        .split_once('=')
        .ok_or_else(|| err("expected key=value"))?;
    let value = parse_value(value.trim());
    let mut parts: Vec<&str> = key.trim().split('.').collect();
    let last = parts
        .pop()
        .filter(|k| !k.is_empty())
        .ok_or_else(|| err("empty key"))?;
    let mut cur = table;
    for p in parts {
        let entry = cur
            .entry(p.to_owned())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = entry
            .as_table_mut()
            .ok_or_else(|| err(&format!("`{p}` is not a table")))?;
    }
    cur.insert(last.to_owned(), value);
    Ok(())
}

/// A TOML literal (`3`, `1e-4`, `true`, `[1, 2]`), else the text as a string.
fn parse_value(text: &str) -> toml::Value {
    toml::from_str::<toml::Table>(&format!("v = {text}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(text.to_owned()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn override_without_equals_is_rejected() {
        assert!(matches!(
            resolve_preset("tiny", &["train.lr".into()]),
            Err(ConfigError::Override(..))
        ));
    }

    #[test]
    fn unknown_train_key_is_rejected_by_name() {
        let p = resolve_preset("tiny", &["train.learning_rate=0.1".into()]).unwrap();
        let e = TrainConfig::from_preset(&p).unwrap_err().to_string();
        assert!(e.contains("learning_rate"), "{e}");
    }

    #[test]
    fn absent_table_gives_the_paper_values() {
        let mut p = resolve_preset("tiny", &[]).unwrap();
        p.train = None;
        let c = TrainConfig::from_preset(&p).unwrap();
        assert_eq!(
            (c.gamma, c.lr, c.batch, c.replay, c.target_update),
            (0.99, 1e-4, 64, 50_000, 200)
        );
    }

    #[test]
    fn overrides_reach_train_and_network_values() {
        let p = resolve_preset(
            "tiny",
            &["train.lr=0.5".into(), "spiking.time_steps=3".into()],
        )
        .unwrap();
        assert_eq!(TrainConfig::from_preset(&p).unwrap().lr, 0.5);
        assert_eq!(p.spiking.time_steps, 3);
    }

    #[test]
    fn invalid_override_values_are_rejected_by_the_validators() {
        let p = resolve_preset("tiny", &["train.gamma=2".into()]).unwrap();
        assert!(matches!(
            TrainConfig::from_preset(&p),
            Err(ConfigError::Invalid("gamma", _))
        ));
        assert!(resolve_preset("tiny", &["network.heads=0".into()]).is_err());
    }

    #[test]
    fn heldout_seeds_must_not_overlap_the_test_seeds() {
        let with = |heldout_seed, heldout_episodes| TrainConfig {
            eval_seed: 0,
            eval_episodes: 20,
            heldout_seed,
            heldout_episodes,
            ..TrainConfig::default()
        };
        assert!(with(20, 50).validate().is_ok());
        assert!(with(100, 50).validate().is_ok());
        assert!(with(19, 50).validate().is_err());
        assert!(matches!(
            with(0, 1).validate(),
            Err(ConfigError::Invalid("heldout_seed", _))
        ));
        // Disabled: no seeds, no overlap.
        assert!(with(0, 0).validate().is_ok());
    }

    #[test]
    fn epsilon_decays_linearly_then_stays() {
        let c = TrainConfig {
            epsilon_steps: 100,
            ..TrainConfig::default()
        };
        assert_eq!(c.epsilon(0), 1.0);
        assert!((c.epsilon(50) - 0.55).abs() < 1e-12);
        assert!((c.epsilon(1000) - 0.1).abs() < 1e-12);
    }

    #[test]
    fn cpu_preset_parses_with_its_train_table() {
        let p = resolve_preset("cpu", &[]).unwrap();
        assert!(TrainConfig::from_preset(&p).unwrap().steps > 0);
    }
}
