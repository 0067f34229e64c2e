//! `EdNetConfig`: the network and every ablation switch of the paper's Table I.

use serde::{Deserialize, Serialize};

/// The variants of the paper's Table I.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Variant {
    /// Correlation only, no residual module.
    #[serde(rename = "NRS")]
    Nrs,
    /// Squeezed concatenation only, no residual module.
    #[serde(rename = "NRCo")]
    NrCo,
    /// Both volumes, no residual module.
    #[serde(rename = "NR")]
    Nr,
    /// Both volumes, the authors' normal residual module (no attention).
    #[serde(rename = "NA")]
    Na,
    /// Correlation only, residual module with attention.
    #[serde(rename = "NS")]
    Ns,
    /// The full network: both volumes, attention-based residual module.
    #[default]
    #[serde(rename = "F")]
    F,
}

ednet_cli::value_enum!(Variant, aliases = |v| [v.paper_name()]);

impl Variant {
    /// Every variant.
    pub const ALL: [Variant; 6] = [
        Variant::Nrs,
        Variant::NrCo,
        Variant::Nr,
        Variant::Na,
        Variant::Ns,
        Variant::F,
    ];

    /// The paper's name (`EDNet-F` is `F`).
    pub fn name(self) -> &'static str {
        match self {
            Variant::Nrs => "NRS",
            Variant::NrCo => "NRCo",
            Variant::Nr => "NR",
            Variant::Na => "NA",
            Variant::Ns => "NS",
            Variant::F => "F",
        }
    }

    /// The name with the network's (`EDNet-F`), which command lines accept too.
    pub fn paper_name(self) -> &'static str {
        match self {
            Variant::Nrs => "EDNet-NRS",
            Variant::NrCo => "EDNet-NRCo",
            Variant::Nr => "EDNet-NR",
            Variant::Na => "EDNet-NA",
            Variant::Ns => "EDNet-NS",
            Variant::F => "EDNet-F",
        }
    }

    /// Whether the correlation volume is used.
    pub fn correlation(self) -> bool {
        !matches!(self, Variant::NrCo)
    }

    /// Whether the squeezed concatenation volume is used.
    pub fn squeezed_concatenation(self) -> bool {
        !matches!(self, Variant::Nrs | Variant::Ns)
    }

    /// Whether the residual modules are used.
    pub fn residual(self) -> bool {
        matches!(self, Variant::Na | Variant::Ns | Variant::F)
    }

    /// Whether the residual modules use spatial attention (else they are the normal module,
    /// or there are none).
    pub fn attention(self) -> bool {
        matches!(self, Variant::Ns | Variant::F)
    }

    /// Whether each finer scale has a direct disparity head (`disp2`, `disp1`, `disp0`):
    /// the variants without residual modules.
    pub fn direct_heads(self) -> bool {
        !self.residual()
    }
}

impl std::str::FromStr for Variant {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bare = s.strip_prefix("EDNet-").unwrap_or(s);
        Variant::ALL
            .into_iter()
            .find(|v| v.name().eq_ignore_ascii_case(bare))
            .ok_or_else(|| {
                format!("unknown EDNet variant {s:?}: expected one of NRS, NRCo, NR, NA, NS, F")
            })
    }
}

/// The largest disparity of the paper's networks (full-resolution pixels), the default of
/// `max_disp` wherever a network or an evaluation needs one.
pub const DEFAULT_MAX_DISP: usize = 192;

/// Configuration of an EDNet network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EdNetConfig {
    /// Table I variant (default `F`).
    pub variant: Variant,
    /// Largest disparity in full-resolution pixels, a multiple of 8 (default 192); the cost
    /// volumes have `max_disp / 8` levels.
    pub max_disp: usize,
    /// Scales (0 = full, 1 = 1/2, 2 = 1/4) whose residual module computes the photometric
    /// error map (default all three); elsewhere the error channels are zero.
    pub error_maps_at: Vec<usize>,
}

impl Default for EdNetConfig {
    fn default() -> Self {
        EdNetConfig {
            variant: Variant::F,
            max_disp: DEFAULT_MAX_DISP,
            error_maps_at: vec![0, 1, 2],
        }
    }
}

impl EdNetConfig {
    /// The default configuration with another variant.
    pub fn with_variant(variant: Variant) -> Self {
        EdNetConfig {
            variant,
            ..Self::default()
        }
    }

    /// Disparity levels of the cost volumes at 1/8 resolution.
    pub fn levels(&self) -> usize {
        self.max_disp / 8
    }

    /// Checks the configuration, naming the offending key.
    pub fn validate(&self) -> Result<(), String> {
        if self.max_disp == 0 || !self.max_disp.is_multiple_of(8) {
            return Err(format!(
                "model.max_disp = {} must be a positive multiple of 8",
                self.max_disp
            ));
        }
        if let Some(s) = self.error_maps_at.iter().find(|&&s| s > 2) {
            return Err(format!(
                "model.error_maps_at contains {s}: scales are 0, 1 and 2"
            ));
        }
        Ok(())
    }

    /// Channels entering conv3_1: redir (32) + correlation (levels) + squeezed (levels).
    pub fn combined_channels(&self) -> usize {
        32 + self.levels()
            * (usize::from(self.variant.correlation())
                + usize::from(self.variant.squeezed_concatenation()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_the_variants_names_in_order_and_parse_back() {
        for (variant, name) in Variant::ALL
            .into_iter()
            .zip(["NRS", "NRCo", "NR", "NA", "NS", "F"])
        {
            assert_eq!(variant.name(), name);
            assert_eq!(name.parse::<Variant>(), Ok(variant));
            assert_eq!(format!("EDNet-{name}").parse::<Variant>(), Ok(variant));
        }
    }
}
