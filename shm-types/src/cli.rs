//! How every binary of the project starts: logging, then its command line, with one-line
//! errors.
//!
//! clap's own error for an unknown flag spans several lines (error, usage, hint); scripts and
//! supervisors read the first line of stderr, so every binary prints exactly one.

use std::collections::BTreeSet;
use std::process::ExitCode;

use clap::Args;

/// A configuration's command-line overrides: a clap [`Args`] struct of `Option`s (and flags),
/// flattened into a binary's command line and applied onto the configuration its file gave.
/// Every binary overrides its config this one way, so a flag cannot parse and do nothing
/// without [`apply_flags`] showing it in that crate's tests.
pub trait Overrides: Args {
    /// The configuration these flags override (the binary's serde config struct).
    type Config;
    /// Sets every field that was given on the command line; the others keep what `config` has.
    fn apply(self, config: &mut Self::Config);
}

/// Parses `flags` (no program name) as `O`'s flags and applies them onto `base`.
pub fn apply_flags<O: Overrides>(
    mut base: O::Config,
    flags: &[&str],
) -> Result<O::Config, clap::Error> {
    let command = O::augment_args(clap::Command::new("overrides").no_binary_name(true));
    let matches = command.try_get_matches_from(flags)?;
    O::from_arg_matches(&matches)?.apply(&mut base);
    Ok(base)
}

/// The long names of `O`'s flags (`--steps` is `"steps"`), without help and version.
pub fn flag_names<O: Overrides>() -> BTreeSet<String> {
    O::augment_args(clap::Command::new("overrides"))
        .get_arguments()
        .map(|a| {
            a.get_long()
                .map_or_else(|| a.get_id().to_string(), str::to_string)
        })
        .filter(|name| name != "help" && name != "version")
        .collect()
}

/// The flag-override test of a binary, for its crate's tests: each case's flags, applied onto
/// `base`, give exactly the case's config, which must differ from `base` (a flag that parses
/// and does nothing fails here, as does one that changes a second field); no flags give `base`;
/// and the cases name every flag of `O`, so a new flag fails the test until it has a case.
/// Panics with the failing case.
pub fn assert_each_flag_sets<O: Overrides>(base: &O::Config, cases: &[(&[&str], O::Config)])
where
    O::Config: Clone + PartialEq + std::fmt::Debug,
{
    for (flags, want) in cases {
        assert_ne!(
            want, base,
            "{flags:?}: a case must expect a change from the base"
        );
        assert_eq!(&applied::<O>(base, flags), want, "{flags:?}");
    }
    assert_eq!(
        &applied::<O>(base, &[]),
        base,
        "no flags must leave the base as it is"
    );
    assert_cases_name_every_flag::<O>(cases.iter().map(|(flags, _)| *flags));
}

/// [`assert_each_flag_sets`] for a configuration too nested to spell out each expected value:
/// each sample's flags, applied onto `base`, change it; no flags do not; the samples name every
/// flag of `O`.
pub fn assert_each_flag_changes<O: Overrides>(base: &O::Config, samples: &[&[&str]])
where
    O::Config: Clone + PartialEq + std::fmt::Debug,
{
    for flags in samples {
        assert_ne!(
            &applied::<O>(base, flags),
            base,
            "{flags:?} leaves the config as it is"
        );
    }
    assert_eq!(
        &applied::<O>(base, &[]),
        base,
        "no flags must leave the base as it is"
    );
    assert_cases_name_every_flag::<O>(samples.iter().copied());
}

fn applied<O: Overrides>(base: &O::Config, flags: &[&str]) -> O::Config
where
    O::Config: Clone,
{
    apply_flags::<O>(base.clone(), flags).unwrap_or_else(|e| panic!("{flags:?}: {e}"))
}

fn assert_cases_name_every_flag<'a, O: Overrides>(cases: impl Iterator<Item = &'a [&'a str]>) {
    let named: BTreeSet<String> = cases
        .flatten()
        .filter_map(|token| token.strip_prefix("--"))
        .map(str::to_string)
        .collect();
    let flags = flag_names::<O>();
    let missing: Vec<_> = flags.difference(&named).collect();
    assert!(missing.is_empty(), "flags without a case: {missing:?}");
    let unknown: Vec<_> = named.difference(&flags).collect();
    assert!(
        unknown.is_empty(),
        "cases name flags that do not exist: {unknown:?}"
    );
}

/// `*field = value` when a value was given: the one line every `apply` is made of.
pub fn set_if_given<T>(field: &mut T, value: Option<T>) {
    if let Some(value) = value {
        *field = value;
    }
}

/// Declares a configuration's command-line overrides once: each flag is one entry, its clap
/// attributes, its name and type, and what it does to the configuration; the macro writes the
/// [`Overrides`] struct and its `apply` (in entry order) from that one list.
///
/// What an entry does, after `=>`:
/// - `set (a.b)`: a given value replaces `config.a.b` (the field has the flag's inner type);
/// - `some (a.b)`: a given value becomes `config.a.b = Some(value)` (an optional setting);
/// - `call (a.method)`: a given value is passed to `config.a.method(value)` (a setter that
///   changes more than one field);
/// - `flag (a.b = value)`: a `bool` flag that, when present, sets `config.a.b = value`;
/// - `nested ()`: a `#[command(flatten)]` field of another [`Overrides`] on the same config.
///
/// ```
/// #[derive(Default)]
/// pub struct Config { steps: u64, record: Option<String>, eval: bool }
/// shm_types::overrides! {
///     /// The example's flags.
///     #[derive(Debug, Default, clap::Args)]
///     pub struct ExampleOverrides for Config {
///         /// Environment steps.
///         #[arg(long)]
///         steps: Option<u64> => set (steps),
///         /// Record to this file.
///         #[arg(long)]
///         record: Option<String> => some (record),
///         /// Skip the evaluation.
///         #[arg(long)]
///         no_eval: bool => flag (eval = false),
///     }
/// }
/// let config = shm_types::cli::apply_flags::<ExampleOverrides>(
///     Config { eval: true, ..Config::default() },
///     &["--steps", "7", "--no-eval"],
/// ).unwrap();
/// assert_eq!((config.steps, config.record, config.eval), (7, None, false));
/// ```
#[macro_export]
macro_rules! overrides {
    (
        $(#[$meta:meta])*
        $vis:vis struct $name:ident for $config:ty {
            $(
                $(#[$field_meta:meta])*
                $field:ident : $ty:ty => $how:ident $target:tt
            ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        $vis struct $name {
            $( $(#[$field_meta])* pub $field: $ty, )*
        }

        impl $crate::cli::Overrides for $name {
            type Config = $config;

            fn apply(self, config: &mut $config) {
                $( $crate::overrides!(@apply config, self.$field, $how $target); )*
            }
        }
    };
    (@apply $c:ident, $v:expr, set ($($path:ident).+)) => {
        $crate::cli::set_if_given(&mut $c.$($path).+, $v)
    };
    (@apply $c:ident, $v:expr, some ($($path:ident).+)) => {
        if let Some(value) = $v {
            $c.$($path).+ = Some(value);
        }
    };
    (@apply $c:ident, $v:expr, call ($($path:ident).+)) => {
        if let Some(value) = $v {
            $c.$($path).+(value);
        }
    };
    (@apply $c:ident, $v:expr, flag ($($path:ident).+ = $value:expr)) => {
        if $v {
            $c.$($path).+ = $value;
        }
    };
    (@apply $c:ident, $v:expr, nested ()) => {
        $crate::cli::Overrides::apply($v, $c)
    };
}

/// Sets up logging (`tracing` to stderr, level from `RUST_LOG`, default `info`; colours only
/// on a terminal and without `NO_COLOR`; iceoryx2's own log at `warn` unless `IOX2_LOG_LEVEL`
/// says otherwise), then parses the command line.
pub fn start<C: clap::Parser>(program: &str) -> Result<C, ExitCode> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_ansi(colour_wanted(
            std::io::IsTerminal::is_terminal(&std::io::stderr()),
            std::env::var_os("NO_COLOR").as_deref(),
        ))
        .with_writer(std::io::stderr)
        .init();
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
    parse(program)
}

/// Log colours: for a terminal only (a log file or a pipe gets plain text), and never when
/// `NO_COLOR` is set to anything non-empty (no-color.org).
fn colour_wanted(stderr_is_terminal: bool, no_color: Option<&std::ffi::OsStr>) -> bool {
    stderr_is_terminal && no_color.is_none_or(|v| v.is_empty())
}

/// Parses the command line; on a usage error prints one line and returns exit code 2
/// (`--help` and `--version` print as usual and exit 0).
pub fn parse<C: clap::Parser>(program: &str) -> Result<C, ExitCode> {
    match C::try_parse() {
        Ok(cli) => Ok(cli),
        Err(e) if !e.use_stderr() => e.exit(),
        Err(e) => {
            eprintln!("{}", one_line_error(program, &e.to_string()));
            Err(ExitCode::from(2))
        }
    }
}

/// Condenses a rendered command-line parse error to one line ending with what to do.
pub fn one_line_error(program: &str, rendered: &str) -> String {
    let first = rendered
        .lines()
        .map(str::trim)
        .find(|l| !l.is_empty())
        .unwrap_or("invalid arguments");
    let first = first.strip_prefix("error: ").unwrap_or(first);
    format!("{program}: error: {first} (see `{program} --help`)")
}

#[cfg(test)]
mod tests {
    #[derive(Debug, Clone, Default, PartialEq)]
    struct Config {
        steps: u64,
        seed: u64,
    }

    crate::overrides! {
        /// Two flags that work and one that parses and does nothing.
        #[derive(Debug, Default, clap::Args)]
        struct Flags for Config {
            /// Steps.
            #[arg(long)]
            steps: Option<u64> => set (steps),
            /// Both the seed and the steps, which a case expecting only the seed catches.
            #[arg(long)]
            seed: Option<u64> => call (set_seed_and_steps),
            /// Nothing.
            #[arg(long)]
            quiet: bool => flag (steps = 0),
        }
    }

    impl Config {
        fn set_seed_and_steps(&mut self, seed: u64) {
            self.seed = seed;
            self.steps = seed;
        }
    }

    fn fails(check: impl FnOnce() + std::panic::UnwindSafe) -> String {
        let e = std::panic::catch_unwind(check).expect_err("the check must fail");
        e.downcast_ref::<String>().cloned().unwrap_or_default()
    }

    #[test]
    fn the_flag_checks_catch_a_flag_that_does_nothing_or_too_much_or_has_no_case() {
        use super::{assert_each_flag_changes, assert_each_flag_sets};
        let base = Config::default();
        // `--quiet` sets steps to 0, which the default already is: it does nothing.
        let e = fails(|| {
            assert_each_flag_changes::<Flags>(
                &base,
                &[&["--steps", "3"], &["--seed", "4"], &["--quiet"]],
            )
        });
        assert!(e.contains("--quiet"), "{e}");
        let e = fails(|| assert_each_flag_changes::<Flags>(&base, &[&["--steps", "3"]]));
        assert!(
            e.contains("without a case") && e.contains("seed") && e.contains("quiet"),
            "{e}"
        );
        let e = fails(|| {
            assert_each_flag_changes::<Flags>(
                &base,
                &[&["--steps", "3"], &["--seed", "4"], &["--quiet", "--bogus"]],
            )
        });
        assert!(e.contains("bogus"), "{e}");
        // `--seed` also changes the steps: a case that expects only the seed catches it.
        let e = fails(|| {
            assert_each_flag_sets::<Flags>(
                &Config {
                    steps: 9,
                    ..base.clone()
                },
                &[
                    (&["--steps", "3"], Config { steps: 3, seed: 0 }),
                    (&["--seed", "4"], Config { steps: 9, seed: 4 }),
                    (&["--quiet"], Config { steps: 0, seed: 0 }),
                ],
            )
        });
        assert!(e.contains("--seed"), "{e}");
        // And a correct set of cases passes.
        assert_each_flag_sets::<Flags>(
            &Config { steps: 9, ..base },
            &[
                (&["--steps", "3"], Config { steps: 3, seed: 0 }),
                (&["--seed", "4"], Config { steps: 4, seed: 4 }),
                (&["--quiet"], Config { steps: 0, seed: 0 }),
            ],
        );
    }

    #[test]
    fn colours_only_on_a_terminal_without_no_color() {
        use std::ffi::OsStr;
        assert!(super::colour_wanted(true, None));
        assert!(!super::colour_wanted(false, None));
        assert!(!super::colour_wanted(true, Some(OsStr::new("1"))));
        assert!(super::colour_wanted(true, Some(OsStr::new(""))));
    }

    #[test]
    fn keeps_the_reason_and_adds_the_remedy() {
        let rendered = "error: unexpected argument '--bogus' found\n\nUsage: launcher [OPTIONS]\n\nFor more information, try '--help'.\n";
        assert_eq!(
            super::one_line_error("launcher", rendered),
            "launcher: error: unexpected argument '--bogus' found (see `launcher --help`)"
        );
    }
}
