//! `dynibl assemble`: puts EXR sequences of tiles (`render --tile i/n` or `--region`) back
//! together into whole frames, after checking that the tiles belong to one render and cover
//! the image exactly once.

use super::args::{IMAGE_SIZE_ATTRIBUTE, REGION_ATTRIBUTE};
use super::outputs::{self, Output};
use super::{CliError, parse_frames};
use dynibl::Error;
use dynibl::frame::EnvFrame;
use dynibl::io::exr::{
    Compression, ExrInfo, ExrWriteOptions, Precision, SampleKind, exr_info, read_exr,
};
use dynibl::source::pattern::{FrameRange, SequencePattern};
use dynibl::tile::{Region, check_cover};
use glam::Vec3;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// Assemble tiles rendered apart into whole frames.
///
/// Each TILES argument is the EXR sequence of one tile or region, as `dynibl render --tile I/N`
/// or `--region` wrote it. For every frame the tiles must agree on every `dynibl.*` attribute
/// but their region — the whole image's size, method, budget, seed, scene, environment, frames,
/// filtering and the method's options — and cover the image exactly once; a tile missing a
/// frame, a tile that disagrees, an overlap or a gap is an error naming the tiles. Each whole
/// frame is written atomically with the tiles' compression, precision and attributes.
///
/// Example: dynibl assemble -o 'out/pf.%04d.exr' 'out/tiles/0/pf.%04d.exr'
///          'out/tiles/1/pf.%04d.exr' 'out/tiles/2/pf.%04d.exr' 'out/tiles/3/pf.%04d.exr'
#[derive(Debug, clap::Args)]
pub struct AssembleArgs {
    /// The tiles' EXR sequence patterns, one per tile.
    #[arg(required = true, value_name = "TILES")]
    tiles: Vec<String>,
    /// The whole frames' EXR sequence pattern.
    #[arg(short, long, value_name = "PATTERN")]
    output: String,
    /// Frames to assemble (oiiotool syntax). Default: every frame found of any tile; each tile
    /// must have every one.
    #[arg(long, value_parser = parse_frames)]
    frames: Option<FrameRange>,
}

/// One tile's file of one frame, read.
struct TileFrame {
    path: PathBuf,
    info: ExrInfo,
    region: Region,
    image: (u32, u32),
    /// The `dynibl.*` attributes that every tile of the render shares (all but the region).
    shared: Vec<(String, String)>,
}

fn attribute<'a>(info: &'a ExrInfo, name: &str) -> Option<&'a str> {
    info.attributes
        .iter()
        .find(|(n, _)| n == name)
        .map(|(_, v)| v.as_str())
}

fn parse_size(text: &str) -> Option<(u32, u32)> {
    let (w, h) = text.split_once('x')?;
    Some((w.parse().ok()?, h.parse().ok()?))
}

impl TileFrame {
    fn read(path: &Path, frame: i64) -> Result<Self, Error> {
        let info = exr_info(path).map_err(|e| e.in_frame(frame))?;
        let not_a_tile = |what: &str| Error::InvalidFile {
            path: path.to_path_buf(),
            frame: Some(frame),
            reason: format!(
                "{what}: not a frame written by `dynibl render` (which stamps {REGION_ATTRIBUTE} \
                 and {IMAGE_SIZE_ATTRIBUTE})"
            ),
        };
        let region: Region = attribute(&info, REGION_ATTRIBUTE)
            .ok_or_else(|| not_a_tile(&format!("no {REGION_ATTRIBUTE} attribute")))?
            .parse()
            .map_err(|e: String| not_a_tile(&e))?;
        let image = attribute(&info, IMAGE_SIZE_ATTRIBUTE)
            .and_then(parse_size)
            .ok_or_else(|| not_a_tile(&format!("no valid {IMAGE_SIZE_ATTRIBUTE} attribute")))?;
        if (info.width, info.height) != (region.width(), region.height()) {
            return Err(Error::InvalidFile {
                path: path.to_path_buf(),
                frame: Some(frame),
                reason: format!(
                    "its pixels are {}x{} but its region {region} is {}x{}",
                    info.width,
                    info.height,
                    region.width(),
                    region.height()
                ),
            });
        }
        let shared = info
            .attributes
            .iter()
            .filter(|(n, _)| n.starts_with("dynibl.") && n != REGION_ATTRIBUTE)
            .cloned()
            .collect();
        Ok(TileFrame {
            path: path.to_path_buf(),
            info,
            region,
            image,
            shared,
        })
    }

    /// Checks that this tile was rendered as `first` was: the same shared attributes.
    fn check_agrees(&self, first: &TileFrame, frame: i64) -> Result<(), Error> {
        let value = |t: &TileFrame, name: &str| {
            t.shared
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, v)| v.clone())
        };
        let names: BTreeSet<&String> = self
            .shared
            .iter()
            .chain(&first.shared)
            .map(|(n, _)| n)
            .collect();
        for name in names {
            let (mine, theirs) = (value(self, name), value(first, name));
            if mine != theirs {
                let show = |v: Option<String>| v.map_or("(none)".into(), |v| format!("`{v}`"));
                return Err(Error::InvalidFile {
                    path: self.path.clone(),
                    frame: Some(frame),
                    reason: format!(
                        "does not belong with {}: {name} is {} here and {} there",
                        first.path.display(),
                        show(mine),
                        show(theirs)
                    ),
                });
            }
        }
        Ok(())
    }
}

/// The frames to assemble: `--frames`, else every frame any tile has; each tile must have each.
fn frames(patterns: &[SequencePattern], range: Option<&FrameRange>) -> Result<Vec<i64>, Error> {
    if let Some(r) = range {
        let wanted = r.to_vec();
        for p in patterns {
            if let Some(&n) = wanted.iter().find(|&&n| !p.path(n).is_file()) {
                return Err(missing(p, &[n]));
            }
        }
        return Ok(wanted);
    }
    let found: Vec<BTreeSet<i64>> = patterns
        .iter()
        .map(|p| p.discover().map(|v| v.into_iter().collect()))
        .collect::<Result<_, _>>()?;
    let all: BTreeSet<i64> = found.iter().flatten().copied().collect();
    if all.is_empty() {
        return Err(Error::config(
            "assemble",
            format!(
                "no frames found for any of the tiles (first: {})",
                patterns[0]
            ),
        ));
    }
    for (p, have) in patterns.iter().zip(&found) {
        let absent: Vec<i64> = all.difference(have).copied().collect();
        if !absent.is_empty() {
            return Err(missing(p, &absent));
        }
    }
    Ok(all.into_iter().collect())
}

fn missing(pattern: &SequencePattern, frames: &[i64]) -> Error {
    let list: Vec<String> = frames.iter().take(8).map(i64::to_string).collect();
    let more = if frames.len() > 8 { ", …" } else { "" };
    Error::config(
        "tiles",
        format!(
            "tile {pattern} lacks {} frame(s) that are asked for or that other tiles have: \
             {}{more} ({} is missing); render that tile again, all its frames (its temporal \
             state starts at the first)",
            frames.len(),
            list.join(", "),
            pattern.path(frames[0]).display()
        ),
    )
}

pub fn run(a: AssembleArgs) -> Result<(), CliError> {
    let patterns: Vec<SequencePattern> = a
        .tiles
        .iter()
        .map(|t| SequencePattern::parse(t))
        .collect::<Result<_, _>>()?;
    let output = SequencePattern::parse(&a.output)?;
    let numbers = frames(&patterns, a.frames.as_ref())?;
    let inputs: Vec<PathBuf> = patterns
        .iter()
        .flat_map(|p| numbers.iter().map(|&n| p.path(n)))
        .collect();
    let _locks = outputs::prepare(&[Output::sequence("-o", &output)], &inputs, Some(&numbers))?;
    let names: Vec<String> = patterns.iter().map(|p| p.to_string()).collect();
    let mut reference: Option<TileFrame> = None;
    let mut image = (0, 0);
    for &n in &numbers {
        let tiles: Vec<TileFrame> = patterns
            .iter()
            .map(|p| TileFrame::read(&p.path(n), n))
            .collect::<Result<_, _>>()?;
        let first = reference.get_or_insert_with(|| {
            let t = &tiles[0];
            TileFrame {
                path: t.path.clone(),
                info: t.info.clone(),
                region: t.region,
                image: t.image,
                shared: t.shared.clone(),
            }
        });
        for t in &tiles {
            t.check_agrees(first, n)?;
        }
        image = first.image;
        let regions: Vec<Region> = tiles.iter().map(|t| t.region).collect();
        check_cover(&regions, &names, image.0, image.1).map_err(|e| e.in_frame(n))?;
        let (w, h) = image;
        let mut pixels = vec![Vec3::ZERO; w as usize * h as usize];
        for t in &tiles {
            let part = read_exr(&t.path).map_err(|e| e.in_frame(n))?;
            let r = t.region;
            for (row, src) in part.texels().chunks(r.width() as usize).enumerate() {
                let start = (r.y0 as usize + row) * w as usize + r.x0 as usize;
                pixels[start..start + src.len()].copy_from_slice(src);
            }
        }
        let options = whole_options(first);
        let frame = EnvFrame::new(n, 0.0, w, h, pixels);
        dynibl::io::exr::write_exr(output.path(n), &frame, &options).map_err(|e| e.in_frame(n))?;
    }
    eprintln!(
        "assembled {} frames of {}x{} from {} tiles into {output}",
        numbers.len(),
        image.0,
        image.1,
        patterns.len()
    );
    Ok(())
}

/// The whole frame's encoding: the tiles' compression, precision and shared attributes, and
/// the whole image as its region.
fn whole_options(tile: &TileFrame) -> ExrWriteOptions {
    let half = tile
        .info
        .channels
        .iter()
        .any(|c| c.sample == SampleKind::Half);
    let mut attributes = tile.shared.clone();
    attributes.push((
        REGION_ATTRIBUTE.into(),
        Region::full(tile.image.0, tile.image.1).to_string(),
    ));
    ExrWriteOptions {
        compression: tile.info.compression.unwrap_or(Compression::Zip),
        precision: if half {
            Precision::Half
        } else {
            Precision::Float
        },
        attributes,
    }
}
