//! A user's own rectified stereo camera: its [`calibration`] and what it turns a disparity
//! into ([`depth`]: depth maps and point clouds; [`outputs`]: the files `ednet-infer`
//! writes for them).

pub mod calibration;
pub mod depth;
pub mod outputs;

pub use calibration::{Calibration, CalibrationError, LengthUnit, read_calibration};
