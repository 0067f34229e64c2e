//! The vector-instruction level of the multiversioned kernels: detected, or asked for.

use std::sync::OnceLock;

/// A set of vector instructions a multiversioned kernel is compiled for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum SimdLevel {
    /// The plain body, as the build's target compiles it.
    Plain,
    /// AVX2 (x86-64).
    Avx2,
    /// AVX-512F (x86-64).
    Avx512,
}

/// Why `EDNET_SIMD` cannot be honoured.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SimdError {
    /// Not one of the level names.
    #[error("EDNET_SIMD={0:?}: expected plain, avx2 or avx512")]
    Unknown(String),
    /// A level this CPU does not have.
    #[error("EDNET_SIMD={}: this CPU has no {} (the widest it has is {})", .0.name(), .0.name(), SimdLevel::widest_available().name())]
    Unavailable(SimdLevel),
}

impl SimdLevel {
    /// Every level, narrowest first.
    pub const ALL: [SimdLevel; 3] = [SimdLevel::Plain, SimdLevel::Avx2, SimdLevel::Avx512];

    /// The name `EDNET_SIMD` takes.
    pub fn name(self) -> &'static str {
        match self {
            SimdLevel::Plain => "plain",
            SimdLevel::Avx2 => "avx2",
            SimdLevel::Avx512 => "avx512",
        }
    }

    /// Whether this CPU can run the level.
    pub fn is_available(self) -> bool {
        match self {
            SimdLevel::Plain => true,
            #[cfg(target_arch = "x86_64")]
            SimdLevel::Avx2 => std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            SimdLevel::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The widest level this CPU has.
    pub fn widest_available() -> SimdLevel {
        Self::ALL
            .into_iter()
            .rev()
            .find(|level| level.is_available())
            .unwrap_or(SimdLevel::Plain)
    }

    /// The level `request` names (`None`, or empty: the widest available), if this CPU has it.
    pub fn requested(request: Option<&str>) -> Result<SimdLevel, SimdError> {
        let Some(name) = request.map(str::trim).filter(|name| !name.is_empty()) else {
            return Ok(Self::widest_available());
        };
        let level = Self::ALL
            .into_iter()
            .find(|level| level.name().eq_ignore_ascii_case(name))
            .ok_or_else(|| SimdError::Unknown(name.to_string()))?;
        if level.is_available() {
            Ok(level)
        } else {
            Err(SimdError::Unavailable(level))
        }
    }

    /// The level `EDNET_SIMD` asks for ([`SimdLevel::requested`]).
    pub fn from_env() -> Result<SimdLevel, SimdError> {
        Self::requested(std::env::var("EDNET_SIMD").ok().as_deref())
    }
}

static LEVEL: OnceLock<SimdLevel> = OnceLock::new();

/// The level the multiversioned kernels run, fixed at the first call: `EDNET_SIMD`'s, or the
/// widest available. The binaries check `EDNET_SIMD` at start-up
/// ([`crate::cpu::configure_cpu_threads`]), so a bad value is reported there; a kernel that
/// meets one anyway runs the widest level the CPU has rather than fail.
pub fn simd_level() -> SimdLevel {
    *LEVEL.get_or_init(|| SimdLevel::from_env().unwrap_or_else(|_| SimdLevel::widest_available()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels_are_parsed_and_refused_when_unknown_or_missing() {
        let widest = SimdLevel::widest_available();
        assert_eq!(SimdLevel::requested(None), Ok(widest));
        assert_eq!(SimdLevel::requested(Some(" ")), Ok(widest));
        assert_eq!(SimdLevel::requested(Some("PLAIN")), Ok(SimdLevel::Plain));
        assert_eq!(
            SimdLevel::requested(Some("sse9")),
            Err(SimdError::Unknown("sse9".into()))
        );
        for level in SimdLevel::ALL {
            let got = SimdLevel::requested(Some(level.name()));
            if level <= widest {
                assert_eq!(got, Ok(level));
            } else {
                assert_eq!(got, Err(SimdError::Unavailable(level)));
                assert!(got.unwrap_err().to_string().contains(widest.name()));
            }
        }
    }

    #[test]
    fn the_kernels_run_the_requested_level() {
        assert_eq!(simd_level(), SimdLevel::from_env().unwrap());
    }
}
