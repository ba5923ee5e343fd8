//! The `dynibl` command: parses the command line, runs the command, and prints errors with
//! their whole cause chain.

mod cli;

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    let args = match cli::Cli::try_parse() {
        Ok(args) => args,
        // --help and --version print and succeed; a command line that cannot be used fails
        // with status 1, as every other error does.
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::FAILURE
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    cli::init_logging(args.verbose, args.quiet);
    // FFmpeg's encoders report statistics at info level on every file; keep them to warnings.
    ffmpeg_next::util::log::set_level(if args.verbose > 1 {
        ffmpeg_next::util::log::Level::Info
    } else {
        ffmpeg_next::util::log::Level::Warning
    });
    match cli::run(args) {
        Ok(()) => ExitCode::SUCCESS,
        // A closed stdout pipe (`dynibl info … | head`) is the reader's choice, not a failure.
        Err(e) if e.is_broken_pipe() => ExitCode::SUCCESS,
        Err(e) => {
            e.print();
            ExitCode::from(e.exit_status())
        }
    }
}
