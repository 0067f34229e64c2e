//! The command-line arguments every binary that runs a network shares: the backend and the
//! CPU worker threads, plus a value parser for arguments with a fixed set of names.
//!
//! Library types stay free of clap: values are parsed through their `FromStr`, and `--help`
//! lists the names given here.

use std::ffi::OsStr;
use std::fmt::Display;
use std::marker::PhantomData;
use std::str::FromStr;

use clap::builder::{PossibleValue, TypedValueParser};
use clap::error::ErrorKind;

use crate::cpu::configure_cpu_threads;
use crate::device::BackendKind;

/// A value parser for a type with a fixed set of names: `--help` lists `names`, and a value
/// becomes a `T` through `T`'s own `FromStr` (so its aliases and its error message, which
/// names the accepted values, are the library's).
pub fn one_of<T>(names: &'static [&'static str]) -> NamedValues<T> {
    NamedValues {
        names,
        parsed: PhantomData,
    }
}

/// The value parser of [`one_of`].
pub struct NamedValues<T> {
    names: &'static [&'static str],
    parsed: PhantomData<fn() -> T>,
}

impl<T> Clone for NamedValues<T> {
    fn clone(&self) -> Self {
        one_of(self.names)
    }
}

impl<T> TypedValueParser for NamedValues<T>
where
    T: FromStr + Clone + Send + Sync + 'static,
    T::Err: Display,
{
    type Value = T;

    fn parse_ref(
        &self,
        cmd: &clap::Command,
        arg: Option<&clap::Arg>,
        value: &OsStr,
    ) -> Result<T, clap::Error> {
        let text = value.to_string_lossy();
        text.parse::<T>().map_err(|e| {
            let arg = arg.map_or_else(|| "a value".to_string(), |a| a.to_string());
            clap::Error::raw(ErrorKind::InvalidValue, format!("{arg}: {e}\n")).with_cmd(cmd)
        })
    }

    fn possible_values(&self) -> Option<Box<dyn Iterator<Item = PossibleValue> + '_>> {
        Some(Box::new(self.names.iter().map(|n| PossibleValue::new(*n))))
    }
}

/// The backend names, in the order of [`BackendKind::ALL`].
pub const BACKEND_NAMES: [&str; 5] = ["flex", "ndarray", "wgpu", "vulkan", "cuda"];

/// `--backend` and `--threads`: where a network runs.
#[derive(clap::Args, Debug, Clone, Default, PartialEq, Eq)]
pub struct BackendArgs {
    /// Backend to run on: flex (CPU, the default), ndarray (CPU, inference only), wgpu,
    /// vulkan or cuda (GPU, when compiled in).
    #[arg(long, value_parser = one_of::<BackendKind>(&BACKEND_NAMES))]
    pub backend: Option<BackendKind>,
    /// CPU worker threads (0 = one per core).
    #[arg(long)]
    pub threads: Option<usize>,
}

impl BackendArgs {
    /// `--backend`, else `default`.
    pub fn backend_or(&self, default: BackendKind) -> BackendKind {
        self.backend.unwrap_or(default)
    }

    /// `--threads`, else `default`.
    pub fn threads_or(&self, default: usize) -> usize {
        self.threads.unwrap_or(default)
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
    fn the_backend_names_are_every_backend_in_order() {
        let names: Vec<&str> = BackendKind::ALL.iter().map(|b| b.name()).collect();
        assert_eq!(names, BACKEND_NAMES);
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
        assert!(err.contains("unknown backend \"tpu\""), "{err}");
        assert!(err.contains("flex, ndarray, wgpu, vulkan, cuda"), "{err}");
        let help = Cli::try_parse_from(["x", "--help"])
            .unwrap_err()
            .to_string();
        assert!(
            help.contains("[possible values: flex, ndarray, wgpu, vulkan, cuda]"),
            "{help}"
        );
    }
}
