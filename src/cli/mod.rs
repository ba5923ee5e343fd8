//! The command line in two layers: what the user typed (clap derive types, validated by clap
//! and by `resolve` functions), then one resolution into the library's configuration.

mod args;
mod assemble;
mod compare;
mod device;
mod evaluate;
mod info;
mod limits;
mod outputs;
mod plot;
mod progress;
mod render;
mod render_path;
mod signals;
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
///
/// Exit status: 0 on success, 1 on any error (the command line included), 130 or 143 when
/// SIGINT (Ctrl-C) or SIGTERM stopped a run after finishing its outputs; a second signal exits
/// at once. Log lines are coloured only on a terminal and never with NO_COLOR set.
#[derive(Debug, Parser)]
#[command(name = "dynibl", version, about, long_about, max_term_width = 100)]
pub struct Cli {
    /// More log output (-v: debug, -vv: trace). RUST_LOG overrides.
    #[arg(short, long, global = true, action = clap::ArgAction::Count, help_heading = "Logging", display_order = 1000)]
    pub verbose: u8,
    /// Only errors in the log.
    #[arg(
        short,
        long,
        global = true,
        help_heading = "Logging",
        display_order = 1001
    )]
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
    Assemble(assemble::AssembleArgs),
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
        Command::Assemble(a) => assemble::run(a),
    }
}

/// Whether log output may be coloured: only on a terminal, and not when `NO_COLOR` is set to
/// anything but the empty string (<https://no-color.org>).
fn colour_allowed(stderr_is_terminal: bool, no_color: Option<std::ffi::OsString>) -> bool {
    stderr_is_terminal && no_color.is_none_or(|v| v.is_empty())
}

/// Sets up `tracing` output on stderr: warnings by default, more with `-v`, `RUST_LOG` wins;
/// coloured only on a terminal without `NO_COLOR`.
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
        .with_ansi(colour_allowed(
            std::io::IsTerminal::is_terminal(&std::io::stderr()),
            std::env::var_os("NO_COLOR"),
        ))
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
    /// A signal stopped the run after `frames` frames, every output finished.
    Interrupted {
        /// The signal.
        signal: signals::Signal,
        /// Frames written to every output before it.
        frames: u64,
    },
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
            CliError::Interrupted { signal, frames } => write!(
                f,
                "interrupted by {}: stopped reading input; the {frames} frames rendered were \
                 written and every output was finished",
                signal.name()
            ),
        }
    }
}

impl CliError {
    /// Whether this is standard output closed by its reader.
    pub fn is_broken_pipe(&self) -> bool {
        matches!(self, CliError::Output(e) if e.kind() == std::io::ErrorKind::BrokenPipe)
    }

    /// The exit status the command ends with: 128 + the signal's number when a signal stopped
    /// it (130 for SIGINT, 143 for SIGTERM), else 1.
    pub fn exit_status(&self) -> u8 {
        match self {
            CliError::Interrupted { signal, .. } => signal.exit_status(),
            _ => 1,
        }
    }

    /// Prints the error and its whole `source()` chain to stderr.
    pub fn print(&self) {
        eprintln!("error: {self}");
        let mut source = match self {
            CliError::Dynibl(e) => e.source(),
            CliError::Output(e) => e.source(),
            CliError::Interrupted { .. } => None,
        };
        while let Some(s) = source {
            eprintln!("  caused by: {s}");
            source = s.source();
        }
    }
}

/// Parses `WxH` (e.g. `1024x512`), each side from 1 to 32768.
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

/// Parses the size of a rendered image: `WxH` with at most [`limits::MAX_IMAGE_PIXELS`] pixels.
pub fn parse_image_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = parse_size(s)?;
    let pixels = u64::from(w) * u64::from(h);
    if pixels > limits::MAX_IMAGE_PIXELS {
        return Err(format!(
            "`{s}` is {pixels} pixels, more than the limit of {} ({}); render a smaller image",
            limits::MAX_IMAGE_PIXELS,
            limits::MAX_IMAGE_PIXELS_EXAMPLE
        ));
    }
    Ok((w, h))
}

/// Parses a finite number (not NaN, not infinite).
pub fn parse_finite_f32(s: &str) -> Result<f32, String> {
    match s.trim().parse::<f32>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(v) => Err(format!("`{v}` is not a finite number")),
        Err(_) => Err(format!("`{s}` is not a number")),
    }
}

/// Parses a finite number (not NaN, not infinite), in double precision.
pub fn parse_finite_f64(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(v) => Err(format!("`{v}` is not a finite number")),
        Err(_) => Err(format!("`{s}` is not a number")),
    }
}

/// Parses a positive finite number (frames per second, say).
pub fn parse_positive_f64(s: &str) -> Result<f64, String> {
    match parse_finite_f64(s)? {
        v if v > 0.0 => Ok(v),
        v => Err(format!("`{v}` must be more than 0")),
    }
}

/// A clap parser of a finite `f32` within `[lo, hi]`, with the bounds in messages as written.
pub fn f32_in(lo: f32, hi: f32) -> impl Fn(&str) -> Result<f32, String> + Clone + Send + Sync {
    move |s| match parse_finite_f32(s)? {
        v if (lo..=hi).contains(&v) => Ok(v),
        v => Err(format!("`{v}` is outside [{lo}, {}]", readable(hi))),
    }
}

/// A clap parser of a finite `f32` more than 0 and at most `hi`.
pub fn f32_positive_up_to(hi: f32) -> impl Fn(&str) -> Result<f32, String> + Clone + Send + Sync {
    move |s| match parse_finite_f32(s)? {
        v if v > 0.0 && v <= hi => Ok(v),
        v => Err(format!(
            "`{v}` must be more than 0 and at most {}",
            readable(hi)
        )),
    }
}

/// A clap parser of a whole number from `lo` to `hi`.
pub fn u32_in(lo: u32, hi: u32) -> impl Fn(&str) -> Result<u32, String> + Clone + Send + Sync {
    move |s| match s.trim().parse::<u32>() {
        Ok(v) if (lo..=hi).contains(&v) => Ok(v),
        _ => Err(format!("`{s}` must be a whole number from {lo} to {hi}")),
    }
}

/// A clap parser of a count from `lo` to `hi`.
pub fn usize_in(
    lo: usize,
    hi: usize,
) -> impl Fn(&str) -> Result<usize, String> + Clone + Send + Sync {
    move |s| match s.trim().parse::<usize>() {
        Ok(v) if (lo..=hi).contains(&v) => Ok(v),
        _ => Err(format!("`{s}` must be a whole number from {lo} to {hi}")),
    }
}

/// A bound as a person writes it: `1e9` rather than `1000000000`.
fn readable(v: f32) -> String {
    if v.abs() >= 1.0e6 {
        format!("{v:e}")
    } else {
        format!("{v}")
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
    fn colour_only_on_a_terminal_without_no_color() {
        assert!(colour_allowed(true, None));
        assert!(colour_allowed(true, Some("".into())));
        assert!(!colour_allowed(true, Some("1".into())));
        assert!(!colour_allowed(false, None));
    }

    #[test]
    fn number_parsers_refuse_nan_and_infinity() {
        assert!(parse_finite_f32("NaN").is_err() && parse_finite_f32("inf").is_err());
        assert_eq!(parse_finite_f32("-1.5"), Ok(-1.5));
        let e = f32_positive_up_to(1.0e9)("inf").unwrap_err();
        assert!(e.contains("finite"), "{e}");
        let e = f32_positive_up_to(1.0e9)("0").unwrap_err();
        assert_eq!(e, "`0` must be more than 0 and at most 1e9");
        assert!(u32_in(1, 256)("0").is_err() && u32_in(1, 256)("4").is_ok());
    }

    #[test]
    fn sizes() {
        assert_eq!(parse_size("1024x512"), Ok((1024, 512)));
        assert!(
            parse_size("0x5").is_err() && parse_size("12").is_err() && parse_size("ax4").is_err()
        );
    }
}
