//! Which vector instructions the multiversioned kernels run: the widest the CPU has, or the
//! level that `EDNET_SIMD` names (`plain`, `avx2` or `avx512`), so that every body of a
//! multiversioned kernel can be tested on one host. The matrix products of the `gemm` crate
//! choose their own instructions and are not affected.

pub(in crate::kernels) mod level;
mod multiversion;
pub(in crate::kernels) mod short_copy;

pub use level::{SimdError, SimdLevel, simd_level};
pub(in crate::kernels) use multiversion::multiversioned;
