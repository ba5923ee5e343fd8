//! The command line in two layers: what the user typed (clap derive types, validated by clap
//! and by `resolve` functions), then one resolution into the library's configuration.

mod args;
mod compare;
mod evaluate;
mod info;
mod plot;
mod progress;
mod render;
mod stream;
mod synth;

use clap::{Parser, Subcommand};
use std::error::Error as _;
use std::fmt;

/// dynibl renders scenes lit by HDR environment video — an EXR sequence, a single HDR image
/// animated over time, or a built-in synthetic sky with a moving sun — and inspects and makes
/// such environment streams.
///
/// Environment maps are equirectangular (lat-long), +Y up, linear scene-referred Rec. 709
/// radiance. Sequence patterns use `%04d` or `####` for the frame number; frame ranges use
/// oiiotool syntax (`1-100`, `1-100x2`, `3,4,10-20`).
#[derive(Debug, Parser)]
#[command(name = "dynibl", version, about, long_about, max_term_width = 100)]
pub struct Cli {
    /// More log output (-v: debug, -vv: trace). RUST_LOG overrides.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    /// Only errors in the log.
    #[arg(short, long, global = true)]
    pub quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    Synth(synth::SynthArgs),
    Info(info::InfoArgs),
    Render(render::RenderArgs),
    Stream(stream::StreamArgs),
    Compare(compare::CompareArgs),
    Evaluate(evaluate::EvaluateArgs),
}

/// Runs the parsed command.
pub fn run(cli: Cli) -> Result<(), CliError> {
    match cli.command {
        Command::Synth(a) => synth::run(a),
        Command::Info(a) => info::run(a),
        Command::Render(a) => render::run(a),
        Command::Stream(a) => stream::run(a),
        Command::Compare(a) => compare::run(a),
        Command::Evaluate(a) => evaluate::run(a),
    }
}

/// Sets up `tracing` output on stderr: warnings by default, more with `-v`, `RUST_LOG` wins.
pub fn init_logging(verbose: u8, quiet: bool) {
    let level = match (quiet, verbose) {
        (true, _) => "error",
        (false, 0) => "warn",
        (false, 1) => "info",
        (false, 2) => "debug",
        _ => "trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(format!("dynibl={level}")));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();
}

/// What a command can fail with.
#[derive(Debug)]
pub enum CliError {
    /// An error from the library.
    Dynibl(dynibl::Error),
    /// Writing the command's output failed.
    Output(std::io::Error),
}

impl From<dynibl::Error> for CliError {
    fn from(e: dynibl::Error) -> Self {
        CliError::Dynibl(e)
    }
}

impl From<std::io::Error> for CliError {
    fn from(e: std::io::Error) -> Self {
        CliError::Output(e)
    }
}

impl fmt::Display for CliError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CliError::Dynibl(e) => e.fmt(f),
            CliError::Output(e) => write!(f, "writing output: {e}"),
        }
    }
}

impl CliError {
    /// Whether this is standard output closed by its reader.
    pub fn is_broken_pipe(&self) -> bool {
        matches!(self, CliError::Output(e) if e.kind() == std::io::ErrorKind::BrokenPipe)
    }

    /// Prints the error and its whole `source()` chain to stderr.
    pub fn print(&self) {
        eprintln!("error: {self}");
        let mut source = match self {
            CliError::Dynibl(e) => e.source(),
            CliError::Output(e) => e.source(),
        };
        while let Some(s) = source {
            eprintln!("  caused by: {s}");
            source = s.source();
        }
    }
}

/// Parses `WxH` (e.g. `1024x512`).
pub fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("`{s}` is not WIDTHxHEIGHT (e.g. 1024x512)"))?;
    let parse = |v: &str| v.trim().parse::<u32>().ok().filter(|&n| n > 0);
    match (parse(w), parse(h)) {
        (Some(w), Some(h)) if w <= 32768 && h <= 32768 => Ok((w, h)),
        _ => Err(format!(
            "`{s}`: width and height must be whole numbers from 1 to 32768"
        )),
    }
}

/// Parses a frame range in oiiotool syntax for clap.
pub fn parse_frames(s: &str) -> Result<dynibl::source::pattern::FrameRange, String> {
    s.parse().map_err(|e: dynibl::Error| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn cli_definition_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn sizes() {
        assert_eq!(parse_size("1024x512"), Ok((1024, 512)));
        assert!(
            parse_size("0x5").is_err() && parse_size("12").is_err() && parse_size("ax4").is_err()
        );
    }
}
