//! `dynibl synth`: writes the synthetic HDR sky as an EXR sequence.

use super::outputs::{self, Output};
use super::signals::Interrupt;
use super::{CliError, parse_frames, parse_positive_f64, parse_size, progress};
use dynibl::io::exr::{Compression, ExrWriteOptions, Precision, write_exr};
use dynibl::pipeline::StopOnFlag;
use dynibl::source::pattern::{FrameRange, SequencePattern};
use dynibl::source::{self, EnvSource, SourceOptions};

/// Write the built-in synthetic HDR sky as an EXR sequence.
///
/// The sky stands in for a multi-sensor HDR video camera: an analytic sky gradient, a small sun
/// disk 10⁴–10⁵ times brighter than the sky moving along an arc, clouds that drift over the sun
/// (sudden drops in its radiance), coloured area lights that switch on and off, and a dim
/// ground below the horizon. It is deterministic for a given seed.
///
/// Example: dynibl synth -o 'env.%04d.exr' --frames 1-120 --size 1024x512
#[derive(Debug, clap::Args)]
pub struct SynthArgs {
    /// Output sequence pattern, e.g. `env.%04d.exr` or `env.####.exr`.
    #[arg(short, long, value_name = "PATTERN")]
    output: String,
    /// Frame numbers to write (oiiotool syntax); time runs from the first at the frame rate.
    #[arg(long, value_parser = parse_frames, default_value = "1-120")]
    frames: FrameRange,
    /// Map size, WIDTHxHEIGHT (2:1 for a full lat-long map).
    #[arg(long, value_parser = parse_size, default_value = "1024x512")]
    size: (u32, u32),
    /// Seed of the clouds and the light schedule.
    #[arg(long, default_value_t = 0)]
    seed: u32,
    /// Frames per second.
    #[arg(long, default_value_t = 30.0, value_parser = parse_positive_f64)]
    fps: f64,
    /// EXR compression: none, rle, zip, zips, piz, pxr24, b44, b44a, dwaa, dwab.
    #[arg(long, default_value = "zip")]
    compression: Compression,
    /// Write 16-bit half floats instead of 32-bit floats.
    #[arg(long)]
    half: bool,
}

pub fn run(a: SynthArgs) -> Result<(), CliError> {
    let pattern = SequencePattern::parse(&a.output)?;
    if let Some(frame) = a.frames.first_repeat() {
        return Err(dynibl::Error::config(
            "--frames",
            format!(
                "`{}` lists frame {frame} more than once, and each frame is written to a file of \
                 its own; list every frame once",
                a.frames
            ),
        )
        .into());
    }
    let _locks = outputs::prepare(
        &[Output::sequence("-o", &pattern)],
        &[],
        Some(&a.frames.to_vec()),
    )?;
    let opts = SourceOptions {
        frames: Some(a.frames),
        frame_rate: a.fps,
        size: a.size,
        seed: a.seed,
        ..Default::default()
    };
    let sky = source::open(source::SYNTHETIC_SPEC, &opts)?;
    let write = ExrWriteOptions {
        compression: a.compression,
        precision: if a.half {
            Precision::Half
        } else {
            Precision::Float
        },
        attributes: vec![
            ("dynibl.source".into(), sky.describe()),
            ("dynibl.seed".into(), a.seed.to_string()),
        ],
    };
    let interrupt = Interrupt::install();
    let mut sky = StopOnFlag::new(sky, interrupt.flag());
    let bar = progress::frames(sky.len_hint(), "synth");
    while let Some(frame) = sky.next_frame()? {
        write_exr(pattern.path(frame.number), &frame, &write)?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    if let Some(signal) = interrupt.received() {
        return Err(CliError::Interrupted {
            signal,
            frames: bar.position(),
        });
    }
    tracing::info!("wrote {} frames to {}", bar.position(), a.output);
    Ok(())
}
