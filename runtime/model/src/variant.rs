//! The network variants (docs/architecture.md §3) and the properties that decide their tensors.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// One member of the MM-(D)SQN family. The serde/CLI names are kebab-case (`fuzzy-nodec`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// MM-DQN: analog pixels / 255, ReLU, LayerNorm, softmax attention, Linear -> Q.
    Ann,
    /// MM-DSQN: Bernoulli rate code over T steps, LIF, spiking attention, weighted-sum output.
    Rate,
    /// The paper: N triangular MFs per channel -> IF encoder, LIF, population output + decoder MLP.
    Fuzzy,
    /// As `fuzzy` with the decoder removed: summed weighted spikes.
    FuzzyNodec,
    /// No encoder: analog pixels as current into conv1, weighted-sum output.
    AnalogIn,
    /// As `fuzzy` with Gaussian MFs.
    Gauss,
}

/// How a variant turns pixels into the first layer's input.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EncoderKind {
    /// Analog values (the `ann` input and the `analog-in` current).
    Analog,
    /// Bernoulli rate code.
    Rate,
    /// Triangular membership functions (a, b, c) -> IF neurons.
    Triangular,
    /// Gaussian membership functions (mean, sigma, 0) -> IF neurons.
    Gaussian,
}

impl Variant {
    /// Every variant, in the order of the table in docs/architecture.md §3.
    pub const ALL: [Variant; 6] = [
        Variant::Ann,
        Variant::Rate,
        Variant::Fuzzy,
        Variant::FuzzyNodec,
        Variant::AnalogIn,
        Variant::Gauss,
    ];

    /// The kebab-case name used in manifests, presets and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Variant::Ann => "ann",
            Variant::Rate => "rate",
            Variant::Fuzzy => "fuzzy",
            Variant::FuzzyNodec => "fuzzy-nodec",
            Variant::AnalogIn => "analog-in",
            Variant::Gauss => "gauss",
        }
    }

    /// The input encoding of this variant.
    pub fn encoder(self) -> EncoderKind {
        match self {
            Variant::Ann | Variant::AnalogIn => EncoderKind::Analog,
            Variant::Rate => EncoderKind::Rate,
            Variant::Fuzzy | Variant::FuzzyNodec => EncoderKind::Triangular,
            Variant::Gauss => EncoderKind::Gaussian,
        }
    }

    /// True for every variant but `ann`.
    pub fn is_spiking(self) -> bool {
        self != Variant::Ann
    }

    /// True where the head emits M neurons per action and a decoder MLP makes the Q-values.
    pub fn has_decoder(self) -> bool {
        matches!(self, Variant::Fuzzy | Variant::Gauss)
    }
}

impl EncoderKind {
    /// True for the membership-function encoders, which have `enc.*.mf` tensors and expand every
    /// input channel into N channels.
    pub fn has_membership(self) -> bool {
        matches!(self, EncoderKind::Triangular | EncoderKind::Gaussian)
    }
}

impl fmt::Display for Variant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The name is not one of [`Variant::ALL`].
#[derive(Debug, thiserror::Error)]
#[error("unknown variant `{0}` (known: ann, rate, fuzzy, fuzzy-nodec, analog-in, gauss)")]
pub struct UnknownVariant(pub String);

impl FromStr for Variant {
    type Err = UnknownVariant;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Variant::ALL
            .into_iter()
            .find(|v| v.name() == s)
            .ok_or_else(|| UnknownVariant(s.to_owned()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_name_is_rejected() {
        assert!("fuzzy_nodec".parse::<Variant>().is_err());
        assert!("".parse::<Variant>().is_err());
    }

    #[test]
    fn names_round_trip_through_str_and_serde() {
        for v in Variant::ALL {
            assert_eq!(v.name().parse::<Variant>().unwrap(), v);
            assert_eq!(
                serde_json::to_string(&v).unwrap(),
                format!("\"{}\"", v.name())
            );
        }
    }

    #[test]
    fn only_population_variants_decode_and_only_mf_variants_have_membership() {
        let decoded: Vec<_> = Variant::ALL
            .into_iter()
            .filter(|v| v.has_decoder())
            .collect();
        assert_eq!(decoded, [Variant::Fuzzy, Variant::Gauss]);
        let mf: Vec<_> = Variant::ALL
            .into_iter()
            .filter(|v| v.encoder().has_membership())
            .collect();
        assert_eq!(mf, [Variant::Fuzzy, Variant::FuzzyNodec, Variant::Gauss]);
    }
}
