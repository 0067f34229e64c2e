//! The building blocks of EDNet, one per file.

pub mod attention;
pub mod batch_norm;
pub mod conv;
pub mod cost_volume;
pub mod hourglass;
pub mod init;
pub mod layers;
pub mod res_block;
pub mod residual;
pub mod running_stat;
pub mod warp;
