//! EDNet's cost volumes: the correlation volume, and the first 3-D convolution of the
//! concatenation volume computed without building that volume.

pub mod concatenation;
pub mod correlation;
