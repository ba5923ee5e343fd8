//! `dynibl info`: per-file facts about EXR and Radiance HDR images and sequences.

use super::{CliError, parse_frames};
use dynibl::frame::FrameStatistics;
use dynibl::io::exr::exr_info;
use dynibl::io::{ImageFormat, image_format, read_image};
use dynibl::source::pattern::{FrameRange, SequencePattern};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Describe EXR or Radiance HDR files: size, channels, compression, luminance statistics,
/// invalid texels and dynamic range.
///
/// Each INPUT is a file or a sequence pattern (`env.%04d.exr`, `env.####.exr`); a pattern lists
/// every frame found on disk, or the frames given by --frames. Luminance is Rec. 709
/// (0.2126 R + 0.7152 G + 0.0722 B); the mean is over texels, `sphere` the solid-angle-weighted
/// mean; dynamic range is log2(max / smallest positive) in stops.
#[derive(Debug, clap::Args)]
pub struct InfoArgs {
    /// Files or sequence patterns.
    #[arg(required = true, value_name = "INPUT")]
    inputs: Vec<String>,
    /// Frames of a sequence pattern to describe (oiiotool syntax); default: all on disk.
    #[arg(long, value_parser = parse_frames)]
    frames: Option<FrameRange>,
}

pub fn run(a: InfoArgs) -> Result<(), CliError> {
    let mut out = std::io::stdout().lock();
    for input in &a.inputs {
        for (path, frame) in expand(input, a.frames.as_ref())? {
            describe(&mut out, &path, frame)?;
        }
    }
    Ok(())
}

/// The files an input names, with their frame numbers for sequences.
fn expand(
    input: &str,
    frames: Option<&FrameRange>,
) -> Result<Vec<(PathBuf, Option<i64>)>, CliError> {
    if !SequencePattern::looks_like_pattern(input) {
        return Ok(vec![(PathBuf::from(input), None)]);
    }
    let pattern = SequencePattern::parse(input)?;
    let numbers = match frames {
        Some(r) => r.to_vec(),
        None => pattern.discover()?,
    };
    Ok(numbers
        .into_iter()
        .map(|n| (pattern.path(n), Some(n)))
        .collect())
}

fn describe(out: &mut impl Write, path: &Path, frame: Option<i64>) -> Result<(), CliError> {
    let with_frame = |e: dynibl::Error| match frame {
        Some(n) => e.in_frame(n),
        None => e,
    };
    // The label follows the contents (as the reader does), not the extension.
    let is_exr = image_format(path).map_err(with_frame)? == ImageFormat::Exr;
    let (format, channels) = if is_exr {
        let info = exr_info(path).map_err(with_frame)?;
        let channels: Vec<String> = info
            .channels
            .iter()
            .map(|c| format!("{}:{}", c.name, c.sample))
            .collect();
        let mut format = format!("OpenEXR, {} compression", info.compression_name);
        if info.part_count > 1 {
            format += &format!(", part {} of {}", info.part + 1, info.part_count);
        }
        if info.tiled {
            format += ", tiled";
        }
        (format, channels.join(" "))
    } else {
        ("Radiance RGBE".to_string(), "R G B".to_string())
    };
    let image = read_image(path).map_err(with_frame)?;
    let s = FrameStatistics::of(&image);
    writeln!(out, "{}", path.display())?;
    writeln!(
        out,
        "  size        {} x {}   {format}",
        image.width(),
        image.height()
    )?;
    writeln!(out, "  channels    {channels}")?;
    writeln!(
        out,
        "  luminance   min {:.4e}  max {:.4e}  mean {:.4e}  sphere {:.4e}",
        s.min_luminance, s.max_luminance, s.mean_luminance, s.mean_luminance_sphere
    )?;
    writeln!(
        out,
        "  invalid     {} non-finite, {} negative texels",
        s.non_finite, s.negative
    )?;
    writeln!(out, "  range       {:.1} stops", s.dynamic_range_stops())?;
    Ok(())
}
