//! Presets: named network sizes and sensor geometry, read from `models/presets/<name>.toml`.
//!
//! A preset says everything the runtime needs to shape a network of any variant: the sensor
//! geometry (BEV picture, LiDAR, pseudo-image), the convolution trunk of each modality, the fusion and
//! head sizes, the encoder/decoder population sizes and the spiking dynamics. The shipped presets are
//! embedded in the binary ([`Preset::by_name`]) so it works from any directory. Unknown keys are
//! rejected, and [`Preset::validate`] rejects sizes that do not fit together, naming the reason.
//! The optional `[train]` table belongs to the training crate: the runtime keeps it opaque.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::graph::{Geometry, check_sizes, tensor_specs};
use super::sizes::{NetworkSizes, NeuronParams, SensorGeometry};
use super::variant::Variant;

/// The presets shipped in `models/presets/`, embedded at build time: (name, TOML text).
const SHIPPED: &[(&str, &str)] = &[
    ("cpu", include_str!("../../../models/presets/cpu.toml")),
    ("paper", include_str!("../../../models/presets/paper.toml")),
    ("tiny", include_str!("../../../models/presets/tiny.toml")),
];

/// A parsed preset. Construct it with [`Preset::by_name`], [`Preset::load`] or [`Preset::from_toml`];
/// all three validate, so a `Preset` in hand always has sizes that fit together.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Preset {
    /// The preset's name: the file stem (`paper` for `paper.toml`). Not stored in the file.
    #[serde(skip)]
    pub name: String,
    /// One line saying what the preset is for.
    #[serde(default)]
    pub description: String,
    /// Decisions per second the policy is run at, in Hz.
    pub policy_frequency: f64,
    /// Sensor geometry.
    pub sensors: SensorGeometry,
    /// Network sizes.
    pub network: NetworkSizes,
    /// Spiking dynamics (ignored by the `ann` variant).
    pub spiking: NeuronParams,
    /// Training settings, owned and validated by `spikedrive-train`; opaque to the runtime.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train: Option<toml::Table>,
}

/// Why a preset could not be read or was rejected.
#[derive(Debug, thiserror::Error)]
pub enum PresetError {
    /// No shipped preset has this name.
    #[error("no preset named `{name}` (shipped: {known})")]
    UnknownName {
        /// The name asked for.
        name: String,
        /// The shipped names, comma separated.
        known: String,
    },
    /// The file could not be read.
    #[error("cannot read preset {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The TOML is malformed, has an unknown key or lacks one.
    #[error("preset `{name}` is not valid TOML for a preset: {source}")]
    Parse {
        /// The preset's name.
        name: String,
        /// The cause (with line and column).
        source: toml::de::Error,
    },
    /// The sizes do not fit together.
    #[error("preset `{name}` is inconsistent: {reason}")]
    Invalid {
        /// The preset's name.
        name: String,
        /// What does not fit.
        reason: String,
    },
}

impl Preset {
    /// The shipped preset `name` (embedded copy of `models/presets/<name>.toml`), validated.
    pub fn by_name(name: &str) -> Result<Preset, PresetError> {
        let (_, text) =
            SHIPPED
                .iter()
                .find(|(n, _)| *n == name)
                .ok_or_else(|| PresetError::UnknownName {
                    name: name.to_owned(),
                    known: Self::shipped_names().join(", "),
                })?;
        Self::from_toml(name, text)
    }

    /// The names of the shipped presets.
    pub fn shipped_names() -> Vec<&'static str> {
        SHIPPED.iter().map(|(n, _)| *n).collect()
    }

    /// Reads and validates the preset file at `path`; its name is the file stem.
    pub fn load(path: &Path) -> Result<Preset, PresetError> {
        let text = std::fs::read_to_string(path).map_err(|source| PresetError::Io {
            path: path.to_owned(),
            source,
        })?;
        let name = path
            .file_stem()
            .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
        Self::from_toml(&name, &text)
    }

    /// Parses and validates preset `name` from TOML text.
    pub fn from_toml(name: &str, text: &str) -> Result<Preset, PresetError> {
        let mut preset: Preset = toml::from_str(text).map_err(|source| PresetError::Parse {
            name: name.to_owned(),
            source,
        })?;
        preset.name = name.to_owned();
        preset.validate()?;
        Ok(preset)
    }

    /// Checks that every size is usable and that the layers fit together: every convolution's
    /// output is at least 1x1, `heads` divides `embed`, all counts are nonzero and all physical
    /// quantities positive and finite. The error names the offending field or layer.
    pub fn validate(&self) -> Result<(), PresetError> {
        validate_parts(
            self.policy_frequency,
            &self.sensors,
            &self.network,
            Some(&self.spiking),
        )
        .map_err(|reason| PresetError::Invalid {
            name: self.name.clone(),
            reason,
        })
    }
}

/// [`Preset::validate`] on the parts a manifest also holds (`spiking` is `None` for `ann`).
pub(crate) fn validate_parts(
    policy_frequency: f64,
    sensors: &SensorGeometry,
    network: &NetworkSizes,
    spiking: Option<&NeuronParams>,
) -> Result<(), String> {
    positive("policy_frequency", policy_frequency)?;
    sensors.validate()?;
    network.validate(sensors)?;
    spiking.map_or(Ok(()), NeuronParams::validate)
}

impl SensorGeometry {
    fn validate(&self) -> Result<(), String> {
        nonzero_size("sensors.bev.size", self.bev.size)?;
        positive("sensors.bev.scaling", self.bev.scaling)?;
        nonzero("sensors.bev.channels", self.bev.channels)?;
        nonzero("sensors.lidar.cells", self.lidar.cells)?;
        positive("sensors.lidar.range", self.lidar.range)?;
        nonzero_size("sensors.pseudo.size", self.pseudo.size)?;
        positive("sensors.pseudo.cell", self.pseudo.cell)?;
        nonzero("sensors.pseudo.channels", self.pseudo.channels)
    }
}

impl NetworkSizes {
    fn validate(&self, sensors: &SensorGeometry) -> Result<(), String> {
        for (field, value) in [
            ("network.embed", self.embed),
            ("network.heads", self.heads),
            ("network.ffn", self.ffn),
            ("network.hidden", self.hidden),
            ("network.actions", self.actions),
            ("network.mf_count", self.mf_count),
            ("network.population", self.population),
            ("network.decoder_hidden", self.decoder_hidden),
        ] {
            nonzero(field, value)?;
        }
        if !self.embed.is_multiple_of(self.heads) {
            return Err(format!(
                "network.embed {} is not divisible by network.heads {}",
                self.embed, self.heads
            ));
        }
        // Every variant must fit: they differ in channel counts and tensors, not in spatial sizes.
        for variant in Variant::ALL {
            let geometry = Geometry::derive(variant, self, sensors)?;
            check_sizes(&tensor_specs(variant, &geometry))?;
        }
        Ok(())
    }
}

impl NeuronParams {
    fn validate(&self) -> Result<(), String> {
        nonzero("spiking.time_steps", self.time_steps)?;
        // tau_m < 1 would overshoot the input in v <- v + (x - v) / tau_m.
        if !(self.tau_m.is_finite() && self.tau_m >= 1.0) {
            return Err(format!("spiking.tau_m must be >= 1, got {}", self.tau_m));
        }
        positive("spiking.threshold", self.threshold)?;
        if !(self.threshold_neg.is_finite() && self.threshold_neg < 0.0) {
            return Err(format!(
                "spiking.threshold_neg must be < 0, got {}",
                self.threshold_neg
            ));
        }
        positive("spiking.attention_scale", self.attention_scale)
    }
}

fn nonzero(field: &str, value: usize) -> Result<(), String> {
    if value == 0 {
        Err(format!("{field} must be at least 1"))
    } else {
        Ok(())
    }
}

fn nonzero_size(field: &str, size: [usize; 2]) -> Result<(), String> {
    if size.contains(&0) {
        Err(format!(
            "{field} must be at least 1x1, got {}x{}",
            size[0], size[1]
        ))
    } else {
        Ok(())
    }
}

fn positive(field: &str, value: f64) -> Result<(), String> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(format!("{field} must be positive and finite, got {value}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_geometry_has_the_papers_trunk_sizes() {
        let preset = Preset::by_name("paper").unwrap();
        let g = Geometry::derive(Variant::Fuzzy, &preset.network, &preset.sensors).unwrap();
        let outputs: Vec<_> = g.bev.convs.iter().map(|c| c.output).collect();
        assert_eq!(outputs, [[42, 42], [20, 20], [18, 18]]);
        let outputs: Vec<_> = g.lidar.convs.iter().map(|c| c.output).collect();
        assert_eq!(outputs, [[48, 48], [15, 15], [13, 13]]);
        assert_eq!(
            (g.bev.tokens, g.lidar.tokens, g.head_input),
            (324, 169, 5408)
        );
        assert_eq!(
            (g.bev.convs[0].in_channels, g.head_outputs, g.head_dim),
            (3, 25, 4)
        );
    }
}
