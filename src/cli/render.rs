//! `dynibl render`: renders a scene under an environment stream, frame by frame on this
//! thread — the render path of `dynibl stream` ([`super::render_path`]) with its frames run one
//! by one instead of through the pipeline.

use super::CliError;
use super::args::RenderOptions;
use super::render_path::{Environment, OneByOne, Outputs, RenderPath, Schedule};
use dynibl::Error;
use dynibl::source::pattern::SequencePattern;

/// Render a scene lit by an environment stream.
///
/// Every shading point gets --spp light samples (shadow rays) per frame from the chosen
/// estimator: `env` samples the environment's luminance, `brdf` the BRDF, `mis` both with the
/// balance heuristic, `bir` resamples --spp of --candidates candidates drawn from both
/// (`bir-env`, `bir-brdf`: from one). Frames are written as EXR (linear radiance, with the
/// method, budget and seed as header attributes) and optionally as tonemapped PNG.
///
/// Example: dynibl render --scene builtin:sphere-plane --env synthetic --method mis --spp 8
///          -o 'out/render.%04d.exr' --png 'out/render.%04d.png'
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    #[command(flatten)]
    render: RenderOptions,
    /// Output EXR sequence pattern.
    #[arg(
        short,
        long,
        value_name = "PATTERN",
        display_order = OUTPUT_DISPLAY_ORDER,
        help_heading = None::<&str>
    )]
    output: Option<String>,
}

/// The display order of `-o`, which lists it where it always was: between --pixel-samples and
/// --png. clap numbers options in the order they are added, from 0, so --png, the eighth of
/// [`RenderOptions`], is 7; `-o` takes the same number and goes before it by name (checked by
/// the test below).
const OUTPUT_DISPLAY_ORDER: usize = 7;

pub fn run(a: RenderArgs) -> Result<(), CliError> {
    let r = &a.render;
    if a.output.is_none() && r.png.is_none() {
        return Err(Error::config("output", "give -o PATTERN (EXR) and/or --png PATTERN").into());
    }
    let exr = a
        .output
        .as_deref()
        .map(SequencePattern::parse)
        .transpose()?;
    let png = r.png.as_deref().map(SequencePattern::parse).transpose()?;
    r.estimator.validate()?;
    r.env.check_no_repeats()?;
    let path = RenderPath {
        options: r,
        outputs: Outputs {
            exr,
            png,
            ..Outputs::default()
        },
        schedule: Schedule::OneByOne,
    };
    let ran = path.run(|| Ok(Environment::open(&r.env)?), |run| run.one_by_one())?;
    let OneByOne {
        result,
        frames,
        stats,
        render_time,
        prepare_time,
    } = ran.value;
    result?;
    if let Some(signal) = ran.interrupt.received() {
        return Err(CliError::Interrupted {
            signal,
            frames: u64::from(frames),
        });
    }
    let secs = render_time.as_secs_f64().max(1e-9);
    eprintln!(
        "{} frames with {} at {} spp: {:.1} ms/frame reading and preparing, {:.1} ms/frame rendering, {:.2} M shadow rays/s, {:.2} M shading samples/s, {:.2?} in all",
        frames,
        ran.method,
        r.spp,
        1e3 * prepare_time.as_secs_f64() / frames.max(1) as f64,
        1e3 * secs / frames.max(1) as f64,
        stats.shadow_rays as f64 / secs / 1e6,
        stats.shading_samples as f64 / secs / 1e6,
        ran.started.elapsed()
    );
    if let Some(clock) = stats.kernel_clock {
        eprintln!(
            "render kernels: {:.3} ms/frame on the GPU ({})",
            stats.kernel_ns as f64 * 1e-6 / f64::from(frames.max(1)),
            clock.describe()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::Cli;
    use clap::CommandFactory;

    /// `-o` sits between --pixel-samples and --png in `render --help`, where it was before the
    /// options were shared with `stream`.
    #[test]
    fn the_output_option_is_listed_before_png() {
        let mut cli = Cli::command();
        let help = cli
            .find_subcommand_mut("render")
            .expect("the render command")
            .render_long_help()
            .to_string();
        let at = |flag: &str| {
            help.find(flag)
                .unwrap_or_else(|| panic!("{flag} in {help}"))
        };
        assert!(at("--pixel-samples <") < at("-o, --output <PATTERN>"));
        assert!(at("-o, --output <PATTERN>") < at("--png <PATTERN>"));
    }
}
