//! `dynibl compare`: error of one image or sequence against a reference.

use super::{CliError, parse_frames};
use dynibl::Error;
use dynibl::io::read_image;
use dynibl::metrics::{FlickerAccumulator, image_error};
use dynibl::source::pattern::{FrameRange, SequencePattern};
use std::io::Write;
use std::path::PathBuf;

/// Compare an image or sequence with a reference: RMSE, relMSE and PSNR per frame and overall,
/// and the flicker metric tRMSE over a sequence.
///
/// relMSE = mean((a − b)² / (b² + 0.01²)); PSNR uses the reference's largest value as the peak;
/// tRMSE = sqrt(mean over frames t ≥ 1 of ((A_t − A_{t−1}) − (B_t − B_{t−1}))²), the temporal
/// noise that the reference does not have. Means run over pixels and colour channels; the
/// overall row averages the per-frame MSE and relMSE, and its PSNR takes that MSE against the
/// sequence's largest reference value. A and B are EXR/.hdr files or sequence
/// patterns; for patterns the frames are those of --frames, else those of A found on disk.
#[derive(Debug, clap::Args)]
pub struct CompareArgs {
    /// The image or sequence being judged.
    a: String,
    /// The reference image or sequence.
    b: String,
    /// Frames to compare (oiiotool syntax).
    #[arg(long, value_parser = parse_frames)]
    frames: Option<FrameRange>,
    /// Also check that every pixel is bit for bit the same (the same 32-bit float per channel);
    /// exit with status 1, naming the first pixel that differs, when one is not.
    #[arg(long)]
    exact: bool,
}

/// The pixels of two images of one size whose bits differ: how many, and the first (its index
/// and both values).
fn bit_differences(
    a: &[glam::Vec3],
    b: &[glam::Vec3],
) -> (u64, Option<(usize, glam::Vec3, glam::Vec3)>) {
    let bits = |v: &glam::Vec3| v.to_array().map(f32::to_bits);
    let mut differing = a
        .iter()
        .zip(b)
        .enumerate()
        .filter(|(_, (x, y))| bits(x) != bits(y));
    let first = differing.next().map(|(i, (x, y))| (i, *x, *y));
    let count = u64::from(first.is_some()) + differing.count() as u64;
    (count, first)
}

fn files(spec: &str, numbers: &[i64]) -> Result<Vec<PathBuf>, CliError> {
    if SequencePattern::looks_like_pattern(spec) {
        let p = SequencePattern::parse(spec)?;
        Ok(numbers.iter().map(|&n| p.path(n)).collect())
    } else {
        Ok(vec![PathBuf::from(spec)])
    }
}

pub fn run(a: CompareArgs) -> Result<(), CliError> {
    if SequencePattern::looks_like_pattern(&a.a) != SequencePattern::looks_like_pattern(&a.b) {
        return Err(
            Error::config("compare", "give two single images or two sequence patterns").into(),
        );
    }
    let numbers = match (&a.frames, SequencePattern::looks_like_pattern(&a.a)) {
        (Some(r), _) => r.to_vec(),
        (None, true) => SequencePattern::parse(&a.a)?.discover()?,
        (None, false) => vec![0],
    };
    let (fa, fb) = (files(&a.a, &numbers)?, files(&a.b, &numbers)?);
    if fa.len() != fb.len() {
        return Err(
            Error::config("compare", "give two single images or two sequence patterns").into(),
        );
    }
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "{:>8}  {:>12}  {:>12}  {:>9}",
        "frame", "RMSE", "relMSE", "PSNR dB"
    )?;
    let mut flicker = FlickerAccumulator::default();
    let mut first_size = None;
    let (mut mse, mut rel, mut peak) = (0.0, 0.0, 0.0f64);
    let (mut differing_frames, mut differing_pixels) = (0u64, 0u64);
    let mut first_difference: Option<String> = None;
    for ((pa, pb), &n) in fa.iter().zip(&fb).zip(&numbers) {
        let in_frame = |e: Error| if fa.len() > 1 { e.in_frame(n) } else { e };
        let ia = read_image(pa).map_err(in_frame)?;
        let ib = read_image(pb).map_err(in_frame)?;
        if (ia.width(), ia.height()) != (ib.width(), ib.height()) {
            return Err(Error::InvalidFile {
                path: pa.clone(),
                frame: (fa.len() > 1).then_some(n),
                reason: format!(
                    "image sizes differ: A is {}x{}, B ({}) is {}x{}; compare needs images of \
                     one size",
                    ia.width(),
                    ia.height(),
                    pb.display(),
                    ib.width(),
                    ib.height()
                ),
            }
            .into());
        }
        // tRMSE needs one size for the whole sequence.
        let size = (ia.width(), ia.height());
        let first = *first_size.get_or_insert(size);
        if size != first {
            return Err(Error::InvalidFile {
                path: pa.clone(),
                frame: Some(n),
                reason: format!(
                    "image size {}x{} differs from the sequence's first frame ({}x{}); every \
                     frame of a sequence must have one size",
                    size.0, size.1, first.0, first.1
                ),
            }
            .into());
        }
        if a.exact {
            let (count, first) = bit_differences(ia.texels(), ib.texels());
            if let Some((i, va, vb)) = first {
                differing_frames += 1;
                differing_pixels += count;
                first_difference.get_or_insert_with(|| {
                    let w = ia.width() as usize;
                    format!(
                        "first in frame {n}, pixel ({}, {}): A {va} ≠ B {vb}",
                        i % w,
                        i / w
                    )
                });
            }
        }
        let e = image_error(ia.texels(), ib.texels());
        flicker.push(ia.texels(), ib.texels());
        mse += e.mse;
        rel += e.rel_mse;
        peak = peak.max(e.peak);
        writeln!(
            out,
            "{n:>8}  {:>12.6e}  {:>12.6e}  {:>9.3}",
            e.rmse(),
            e.rel_mse,
            e.psnr()
        )?;
    }
    let k = fa.len() as f64;
    // The overall PSNR: the mean MSE against the largest reference value of the sequence.
    let overall_psnr = if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (peak * peak / (mse / k)).log10()
    };
    writeln!(
        out,
        "{:>8}  {:>12.6e}  {:>12.6e}  {:>9.3}",
        "overall",
        (mse / k).sqrt(),
        rel / k,
        overall_psnr
    )?;
    if let Some(t) = flicker.trmse() {
        writeln!(out, "tRMSE {t:.6e}")?;
    }
    if a.exact {
        match first_difference {
            None => writeln!(out, "bit-identical: every pixel of {} frames", fa.len())?,
            Some(first) => {
                return Err(Error::config(
                    "--exact",
                    format!(
                        "not bit-identical: {differing_pixels} pixels differ in {differing_frames} of {} frames; {first}",
                        fa.len()
                    ),
                )
                .into());
            }
        }
    }
    Ok(())
}
