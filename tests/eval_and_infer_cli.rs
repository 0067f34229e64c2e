//! The command-line tests of `ednet-eval` and `ednet-infer`, one test binary.

#[path = "eval_cli.rs"]
mod eval_cli;
#[path = "infer_camera_cli.rs"]
mod infer_camera_cli;
#[path = "infer_cli.rs"]
mod infer_cli;
