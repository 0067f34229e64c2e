//! What every binary that runs a network shares: its `main` and its command-line arguments
//! for the backend and the CPU worker threads.

use std::fmt::Display;
use std::process::ExitCode;

use ednet_cli::ThreadArgs;

use crate::cpu::configure_cpu_threads;
use crate::device::BackendKind;

ednet_cli::value_enum!(BackendKind);

/// The `main` of a binary that runs a network: first restarts it without glibc's per-thread
/// cache of freed blocks ([`crate::cpu::restart_without_thread_cache`]; a note on standard
/// error if that fails, and the run goes on), then [`ednet_cli::main_of`].
pub fn main_of<E: Display>(name: &str, run: impl FnOnce() -> Result<ExitCode, E>) -> ExitCode {
    if let Err(e) = crate::cpu::restart_without_thread_cache() {
        eprintln!("{name}: note: could not restart without glibc's thread cache: {e}");
    }
    ednet_cli::main_of(name, run)
}

/// `--backend` and `--threads`: where a network runs.
#[derive(clap::Args, Debug, Clone, Default, PartialEq, Eq)]
pub struct BackendArgs {
    /// Backend to run on: flex (CPU, the default), ndarray (CPU, inference only), wgpu,
    /// vulkan or cuda (GPU, when compiled in).
    #[arg(long, value_enum)]
    pub backend: Option<BackendKind>,
    /// `--threads`.
    #[command(flatten)]
    pub cpu: ThreadArgs,
}

impl BackendArgs {
    /// `--backend`, else `default`.
    pub fn backend_or(&self, default: BackendKind) -> BackendKind {
        self.backend.unwrap_or(default)
    }

    /// `--threads`, else `default`.
    pub fn threads_or(&self, default: usize) -> usize {
        self.cpu.or(default)
    }

    /// Starts the CPU runtime with `--threads` workers (else `default_threads`): see
    /// [`configure_cpu_threads`].
    pub fn configure_cpu(&self, default_threads: usize) -> Result<(), crate::cpu::CpuSetupError> {
        configure_cpu_threads(self.threads_or(default_threads))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser, Debug)]
    struct Cli {
        #[command(flatten)]
        backend: BackendArgs,
    }

    #[test]
    fn backend_and_threads_parse_and_unknown_backends_list_the_choices() {
        let cli = Cli::try_parse_from(["x", "--backend", "ndarray", "--threads", "3"]).unwrap();
        assert_eq!(cli.backend.backend, Some(BackendKind::Ndarray));
        assert_eq!(cli.backend.threads_or(0), 3);
        let cli = Cli::try_parse_from(["x"]).unwrap();
        assert_eq!(cli.backend.backend_or(BackendKind::Flex), BackendKind::Flex);
        let err = Cli::try_parse_from(["x", "--backend", "tpu"])
            .unwrap_err()
            .to_string();
        assert!(err.contains("'tpu'"), "{err}");
        assert!(
            err.contains("[possible values: flex, ndarray, wgpu, vulkan, cuda]"),
            "{err}"
        );
        let help = Cli::try_parse_from(["x", "--help"])
            .unwrap_err()
            .to_string();
        assert!(
            help.contains("[possible values: flex, ndarray, wgpu, vulkan, cuda]"),
            "{help}"
        );
    }
}
