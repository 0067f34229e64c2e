//! The command-line conventions every EDNet binary shares, so that the binaries stay thin
//! and behave alike:
//!
//! - [`value_enum!`]: a library type with a fixed set of names (`ALL` and `name()`) becomes a
//!   clap [`ValueEnum`](clap::ValueEnum) argument, the one style of every fixed-choice
//!   argument: `--help` lists the names and clap refuses any other, listing them.
//! - [`ThreadArgs`]: `--threads N`, 0 (the default) meaning one per core.
//! - [`main_of`]: what each binary's `main` does: logs through `RUST_LOG`, then its `run`, an
//!   error printed as `NAME: error: ...` with its causes and a failure exit status.
//!
//! This crate knows nothing of EDNet and depends on clap and env_logger alone, so that the
//! data crate can use it without the backends.

use std::fmt::Display;
use std::process::ExitCode;

pub use clap;

/// Implements [`clap::ValueEnum`] for types with `const ALL: [Self; N]` (every value, in
/// order) and `fn name(self) -> &'static str` (the name in configs and on command lines):
/// one list of names, used by `--help`, by clap's parsing and by its error message.
/// `value_enum!(T, aliases = F)` also accepts the names `F(value)` gives (an array of
/// `&'static str`), which `--help` does not list.
#[macro_export]
macro_rules! value_enum {
    ($ty:ty, aliases = $aliases:expr) => {
        impl $crate::clap::ValueEnum for $ty {
            fn value_variants<'a>() -> &'a [Self] {
                &<$ty>::ALL
            }

            fn to_possible_value(&self) -> Option<$crate::clap::builder::PossibleValue> {
                let aliases: fn($ty) -> _ = $aliases;
                Some(
                    $crate::clap::builder::PossibleValue::new(<$ty>::name(*self))
                        .aliases(aliases(*self)),
                )
            }
        }
    };
    ($($ty:ty),+ $(,)?) => {$(
        impl $crate::clap::ValueEnum for $ty {
            fn value_variants<'a>() -> &'a [Self] {
                &<$ty>::ALL
            }

            fn to_possible_value(&self) -> Option<$crate::clap::builder::PossibleValue> {
                Some($crate::clap::builder::PossibleValue::new(<$ty>::name(*self)))
            }
        }
    )+};
}

/// `--threads`: the CPU worker threads.
#[derive(clap::Args, Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ThreadArgs {
    /// CPU worker threads (0 or absent: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
}

impl ThreadArgs {
    /// `--threads`, else `default` (0 meaning one per core, unresolved).
    pub fn or(&self, default: usize) -> usize {
        self.threads.unwrap_or(default)
    }

    /// The number of threads to start: `--threads`, one per core when it is 0 or absent.
    pub fn count(&self) -> usize {
        match self.or(0) {
            0 => one_per_core(),
            n => n,
        }
    }
}

/// The number of cores this process may use (1 when the system cannot say).
pub fn one_per_core() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// A binary's `main`: starts the logger (`RUST_LOG=info`, `debug`, or e.g. `wgpu_core=warn`
/// shows Burn's, wgpu's and CubeCL's logs), runs `run`, and turns its error into
/// `NAME: error: MESSAGE: CAUSE: ...` on standard error and a failure exit status.
pub fn main_of<E: Display>(name: &str, run: impl FnOnce() -> Result<ExitCode, E>) -> ExitCode {
    env_logger::init();
    report(name, run())
}

/// The exit status of a run's result, with its error (alternate form: anyhow's chain of
/// causes) printed after `NAME: error: `.
pub fn report<E: Display>(name: &str, result: Result<ExitCode, E>) -> ExitCode {
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("{name}: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    enum Colour {
        Red,
        DeepBlue,
    }

    impl Colour {
        const ALL: [Colour; 2] = [Colour::Red, Colour::DeepBlue];
        fn name(self) -> &'static str {
            match self {
                Colour::Red => "red",
                Colour::DeepBlue => "deep_blue",
            }
        }
    }

    value_enum!(Colour);

    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    struct Size(u8);

    impl Size {
        const ALL: [Size; 2] = [Size(1), Size(2)];
        fn name(self) -> &'static str {
            ["small", "large"][usize::from(self.0 - 1)]
        }
    }

    value_enum!(Size, aliases = |s| [["s", "l"][usize::from(s.0 - 1)]]);

    #[derive(Parser, Debug)]
    struct Cli {
        #[arg(long, value_enum)]
        colour: Option<Colour>,
        #[arg(long, value_enum, ignore_case = true)]
        size: Option<Size>,
        #[command(flatten)]
        cpu: ThreadArgs,
    }

    #[test]
    fn a_value_enum_parses_its_names_and_refuses_others_listing_them() {
        let cli = Cli::try_parse_from(["x", "--colour", "deep_blue"]).unwrap();
        assert_eq!(cli.colour, Some(Colour::DeepBlue));
        let err = Cli::try_parse_from(["x", "--colour", "green"])
            .unwrap_err()
            .to_string();
        assert!(err.contains("'green'"), "{err}");
        assert!(err.contains("[possible values: red, deep_blue]"), "{err}");
        let help = Cli::try_parse_from(["x", "--help"])
            .unwrap_err()
            .to_string();
        assert!(help.contains("[possible values: red, deep_blue]"), "{help}");
    }

    #[test]
    fn aliases_parse_but_help_lists_the_names() {
        let cli = Cli::try_parse_from(["x", "--size", "L"]).unwrap();
        assert_eq!(cli.size, Some(Size(2)));
        let cli = Cli::try_parse_from(["x", "--size", "Small"]).unwrap();
        assert_eq!(cli.size, Some(Size(1)));
        let help = Cli::try_parse_from(["x", "--help"])
            .unwrap_err()
            .to_string();
        assert!(help.contains("[possible values: small, large]"), "{help}");
    }

    #[test]
    fn threads_default_to_one_per_core() {
        let cli = Cli::try_parse_from(["x"]).unwrap();
        assert_eq!(cli.cpu.threads, None);
        assert_eq!(cli.cpu.count(), one_per_core());
        assert_eq!(cli.cpu.or(2), 2);
        let cli = Cli::try_parse_from(["x", "--threads", "3"]).unwrap();
        assert_eq!((cli.cpu.count(), cli.cpu.or(2)), (3, 3));
        let cli = Cli::try_parse_from(["x", "--threads", "0"]).unwrap();
        assert_eq!(cli.cpu.count(), one_per_core());
    }

    #[test]
    fn an_error_becomes_a_failure_and_success_keeps_its_code() {
        assert_eq!(
            report::<String>("x", Ok(ExitCode::from(130))),
            ExitCode::from(130)
        );
        assert_eq!(report("x", Err("bad")), ExitCode::FAILURE);
    }
}
