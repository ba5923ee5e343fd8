//! OpenEXR reading and writing through the `exr` crate.
//!
//! [`read_exr`] accepts every compression the `exr` crate decodes (none, RLE, ZIP, ZIPS, PIZ,
//! PXR24, B44, B44A, DWAA, DWAB), half, float and uint samples, scan-line and tiled parts (the
//! full-resolution level only), RGB and RGBA (alpha ignored) and luminance-only `Y` (read as
//! grey). It takes the first part that has `R`,`G`,`B` or `Y` channels, preferring channels
//! without a layer prefix and otherwise the first prefix (`diffuse.R`, …) in name order.
//!
//! The pixel blocks are decompressed with the `exr` crate's block API on rayon's global pool
//! rather than with its high-level reader: that reader spawns its decompression jobs on a
//! private thread pool, where a panic on malformed data aborts the process, out of reach of
//! [`std::panic::catch_unwind`]. Here every decoder call runs under `catch_unwind` (a panic in
//! a rayon job resurfaces on the calling thread), so a malformed file becomes
//! [`Error::InvalidFile`] naming the path. (The default panic hook still prints the panic
//! message to stderr before it is caught.) It also spares the high-level reader's thread pool,
//! built anew for every file. The chunks are read in file order, decompressed in parallel and
//! converted row by row, in parallel, straight into the frame (half samples with `half`'s
//! batched conversion, F16C-accelerated where the CPU has it).
//!
//! Like the Radiance reader ([`super::hdr`]), [`read_exr`] takes regular files only (a device
//! such as `/dev/zero`, a FIFO or a folder is refused before it is opened) and refuses images
//! with texels beyond [`crate::frame::MAX_RADIANCE`], naming the texel.
//!
//! [`write_exr`] writes RGB, half or float, atomically: into a temporary file in the target's
//! folder, renamed over the target only once complete ([`super::write_atomically`]). (Writing
//! uses the `exr` crate's own parallel compressor; its input is a valid frame, never user
//! bytes.)

use std::fmt;
use std::fs::File;
use std::io::BufReader;
use std::path::Path;
use std::str::FromStr;

use exr::block::UncompressedBlock;
use exr::block::chunk::Chunk;
use exr::block::reader::ChunksReader;
use exr::meta::MetaData;
use exr::meta::attribute::SampleType;
use exr::meta::header::Header;
use glam::Vec3;
use half::f16;
use rayon::prelude::*;

use super::{checked_size, guard, open_with_magic};
use crate::error::{Error, Result};
use crate::frame::EnvFrame;

/// The four bytes every OpenEXR file starts with.
pub(super) const EXR_MAGIC: [u8; 4] = [0x76, 0x2f, 0x31, 0x01];

/// An OpenEXR compression method, named as in OpenEXR's tools.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Compression {
    /// No compression.
    None,
    /// Run-length encoding, lossless.
    Rle,
    /// Deflate per single scan line (`ZIPS`), lossless.
    Zips,
    /// Deflate per block of 16 scan lines (`ZIP`), lossless.
    Zip,
    /// Wavelet + Huffman per 32 scan lines, lossless.
    Piz,
    /// Float rounded to 24 bits, then deflate: lossy for float, lossless for half and uint.
    Pxr24,
    /// 4×4 blocks of half samples packed into 14 bytes: lossy for half (float is stored as is).
    B44,
    /// B44 with flat blocks packed further: lossy for half (float is stored as is).
    B44a,
    /// DreamWorks' DCT compression per 32 scan lines, lossy.
    Dwaa,
    /// DreamWorks' DCT compression per 256 scan lines, lossy.
    Dwab,
}

impl Compression {
    /// Every compression, in the order of OpenEXR's enumeration.
    pub const ALL: [Compression; 10] = [
        Compression::None,
        Compression::Rle,
        Compression::Zips,
        Compression::Zip,
        Compression::Piz,
        Compression::Pxr24,
        Compression::B44,
        Compression::B44a,
        Compression::Dwaa,
        Compression::Dwab,
    ];

    /// The name used by OpenEXR's tools and by [`FromStr`].
    pub fn name(self) -> &'static str {
        match self {
            Compression::None => "none",
            Compression::Rle => "rle",
            Compression::Zips => "zips",
            Compression::Zip => "zip",
            Compression::Piz => "piz",
            Compression::Pxr24 => "pxr24",
            Compression::B44 => "b44",
            Compression::B44a => "b44a",
            Compression::Dwaa => "dwaa",
            Compression::Dwab => "dwab",
        }
    }

    /// Whether samples of `precision` come back bit for bit.
    pub fn is_lossless_for(self, precision: Precision) -> bool {
        self.to_exr().is_lossless_for(match precision {
            Precision::Half => SampleType::F16,
            Precision::Float => SampleType::F32,
        })
    }

    /// The `exr` crate's equivalent (DWA at its default quality, level 45).
    pub fn to_exr(self) -> exr::compression::Compression {
        use exr::compression::Compression as X;
        match self {
            Compression::None => X::Uncompressed,
            Compression::Rle => X::RLE,
            Compression::Zips => X::ZIP1,
            Compression::Zip => X::ZIP16,
            Compression::Piz => X::PIZ,
            Compression::Pxr24 => X::PXR24,
            Compression::B44 => X::B44,
            Compression::B44a => X::B44A,
            Compression::Dwaa => X::DWAA(None),
            Compression::Dwab => X::DWAB(None),
        }
    }

    /// Ours for the `exr` crate's compression; `None` for those we do not name (HTJ2K).
    pub fn from_exr(c: exr::compression::Compression) -> Option<Self> {
        use exr::compression::Compression as X;
        Some(match c {
            X::Uncompressed => Compression::None,
            X::RLE => Compression::Rle,
            X::ZIP1 => Compression::Zips,
            X::ZIP16 => Compression::Zip,
            X::PIZ => Compression::Piz,
            X::PXR24 => Compression::Pxr24,
            X::B44 => Compression::B44,
            X::B44A => Compression::B44a,
            X::DWAA(_) => Compression::Dwaa,
            X::DWAB(_) => Compression::Dwab,
            _ => return None,
        })
    }
}

impl fmt::Display for Compression {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(self.name())
    }
}

impl FromStr for Compression {
    type Err = Error;

    /// Parses a name of [`Compression::name`], case-insensitively (`uncompressed` is accepted
    /// for `none`).
    fn from_str(s: &str) -> Result<Self> {
        let lower = s.trim().to_ascii_lowercase();
        if lower == "uncompressed" {
            return Ok(Compression::None);
        }
        Compression::ALL
            .into_iter()
            .find(|c| c.name() == lower)
            .ok_or_else(|| {
                let names: Vec<&str> = Compression::ALL.iter().map(|c| c.name()).collect();
                Error::config(
                    "exr compression",
                    format!("`{s}` is not one of {}", names.join(", ")),
                )
            })
    }
}

/// The sample precision of written EXR channels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum Precision {
    /// 16-bit half floats (largest finite value 65504; larger values are clamped to it).
    Half,
    /// 32-bit floats.
    #[default]
    Float,
}

impl FromStr for Precision {
    type Err = Error;

    /// `half` (or `f16`) and `float` (or `f32`).
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "half" | "f16" => Ok(Precision::Half),
            "float" | "f32" => Ok(Precision::Float),
            _ => Err(Error::config(
                "exr precision",
                format!("`{s}` is neither `half` nor `float`"),
            )),
        }
    }
}

/// How [`write_exr`] writes a frame.
#[derive(Clone, Debug, PartialEq)]
pub struct ExrWriteOptions {
    /// The compression of the pixel blocks (default ZIP, lossless).
    pub compression: Compression,
    /// The sample precision (default float, lossless).
    pub precision: Precision,
    /// Extra text attributes `(name, value)` stored in the header; names and values must be
    /// Latin-1 and names must not be one of OpenEXR's required attribute names.
    pub attributes: Vec<(String, String)>,
}

impl Default for ExrWriteOptions {
    fn default() -> Self {
        ExrWriteOptions {
            compression: Compression::Zip,
            precision: Precision::Float,
            attributes: Vec::new(),
        }
    }
}

/// The sample type of an EXR channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SampleKind {
    /// 16-bit half float.
    Half,
    /// 32-bit float.
    Float,
    /// 32-bit unsigned integer.
    Uint,
}

impl SampleKind {
    fn from_exr(t: SampleType) -> Self {
        match t {
            SampleType::F16 => SampleKind::Half,
            SampleType::F32 => SampleKind::Float,
            SampleType::U32 => SampleKind::Uint,
        }
    }
}

impl fmt::Display for SampleKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(match self {
            SampleKind::Half => "half",
            SampleKind::Float => "float",
            SampleKind::Uint => "uint",
        })
    }
}

/// One channel of an EXR part.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ChannelInfo {
    /// The full channel name, layer prefix included (`diffuse.R`).
    pub name: String,
    /// Its sample type.
    pub sample: SampleKind,
}

/// What [`exr_info`] reports about a file: the part [`read_exr`] would read (the first part
/// when none is readable).
#[derive(Clone, Debug, PartialEq)]
pub struct ExrInfo {
    /// Width of the part's data window, in texels.
    pub width: u32,
    /// Height of the part's data window, in texels.
    pub height: u32,
    /// The part's compression, if it is one we name.
    pub compression: Option<Compression>,
    /// The compression's name as the `exr` crate spells it (also for unnamed ones).
    pub compression_name: String,
    /// All channels of the part, in file order (sorted by name).
    pub channels: Vec<ChannelInfo>,
    /// The channels [`read_exr`] would read: `[R, G, B]` or `[Y]`; empty when none fit.
    pub colour_channels: Vec<String>,
    /// Index of the part among the file's parts.
    pub part: usize,
    /// How many parts the file has.
    pub part_count: usize,
    /// The part's name, if it has one.
    pub part_name: Option<String>,
    /// Whether the part is tiled (else scan lines).
    pub tiled: bool,
    /// The part's text attributes beyond OpenEXR's standard ones, `(name, value)`.
    pub attributes: Vec<(String, String)>,
}

/// Which channels of which part become the frame's RGB.
#[derive(Clone, Debug)]
struct Selection {
    part: usize,
    /// Channel indices for R, G and B (all three the same for luminance-only `Y`).
    rgb: [usize; 3],
}

/// Splits `diffuse.R` into (`diffuse`, `R`) and `R` into (``, `R`).
fn split_channel_name(name: &str) -> (&str, &str) {
    match name.rfind('.') {
        Some(k) => (&name[..k], &name[k + 1..]),
        None => ("", name),
    }
}

/// The channel names of `header`.
fn channel_names(header: &Header) -> Vec<String> {
    header
        .channels
        .list
        .iter()
        .map(|c| c.name.to_string())
        .collect()
}

/// The distinct layer prefixes of `names`, sorted (the unprefixed group, "", first).
fn layer_prefixes(names: &[String]) -> Vec<&str> {
    let mut prefixes: Vec<&str> = names.iter().map(|n| split_channel_name(n).0).collect();
    prefixes.sort_unstable();
    prefixes.dedup();
    prefixes
}

/// The position in `names` of channel `base` (any case) of layer `prefix`.
fn find_in_layer(names: &[String], prefix: &str, base: &str) -> Option<usize> {
    names.iter().position(|n| {
        let (p, b) = split_channel_name(n);
        p == prefix && b.eq_ignore_ascii_case(base)
    })
}

/// The R,G,B (or Y) channel indices of a part, preferring unprefixed channels.
fn select_in_header(header: &Header) -> Option<[usize; 3]> {
    if header.deep {
        return None;
    }
    let names = channel_names(header);
    for prefix in layer_prefixes(&names) {
        let find = |base: &str| find_in_layer(&names, prefix, base);
        if let (Some(r), Some(g), Some(b)) = (find("R"), find("G"), find("B")) {
            return Some([r, g, b]);
        }
        // Luminance/chroma images (Y with RY, BY) are not read as grey.
        if let (Some(y), None, None) = (find("Y"), find("RY"), find("BY")) {
            return Some([y, y, y]);
        }
    }
    None
}

/// The colour channels missing from the most complete R, G, B group (same layer prefix) of
/// any part, as `G, B` or `diffuse.G`; `None` when no part has any of R, G or B.
fn missing_colour_channels(meta: &MetaData) -> Option<String> {
    let mut best: Option<(usize, Vec<String>)> = None;
    for header in &meta.headers {
        let names = channel_names(header);
        for prefix in layer_prefixes(&names) {
            let has = |base: &str| find_in_layer(&names, prefix, base).is_some();
            let present = ["R", "G", "B"].iter().filter(|b| has(b)).count();
            if present == 0 || best.as_ref().is_some_and(|(n, _)| *n >= present) {
                continue;
            }
            let missing = ["R", "G", "B"]
                .iter()
                .filter(|b| !has(b))
                .map(|b| {
                    if prefix.is_empty() {
                        (*b).to_owned()
                    } else {
                        format!("{prefix}.{b}")
                    }
                })
                .collect();
            best = Some((present, missing));
        }
    }
    best.map(|(_, missing)| missing.join(", "))
}

fn select(meta: &MetaData, path: &Path) -> Result<Selection> {
    for (part, header) in meta.headers.iter().enumerate() {
        if let Some(rgb) = select_in_header(header) {
            return Ok(Selection { part, rgb });
        }
    }
    let has_chroma = meta.headers.iter().any(|h| {
        h.channels.list.iter().any(|c| {
            let name = c.name.to_string();
            let (_, b) = split_channel_name(&name);
            b.eq_ignore_ascii_case("RY") || b.eq_ignore_ascii_case("BY")
        })
    });
    let found: Vec<String> = meta
        .headers
        .iter()
        .flat_map(|h| h.channels.list.iter().map(|c| c.name.to_string()))
        .collect();
    let reason = if meta.headers.iter().all(|h| h.deep) {
        "deep images are not supported".to_owned()
    } else if has_chroma {
        "luminance/chroma images (Y, RY, BY) are not supported; convert to RGB".to_owned()
    } else {
        let needed = "dynibl needs R, G and B channels (or Y alone for grey)";
        let has = if found.is_empty() {
            "it has no channels".to_owned()
        } else {
            format!("it has channels {}", found.join(", "))
        };
        match missing_colour_channels(meta) {
            Some(missing) => format!("{has} but no {missing}; {needed}"),
            None => format!("{has}, none of them R, G, B or Y; {needed}"),
        }
    };
    Err(Error::NotSupported {
        path: path.to_owned(),
        frame: None,
        reason,
    })
}

/// Converts an `exr` crate error into ours, naming `path`.
fn from_exr_error(path: &Path, e: exr::error::Error) -> Error {
    use exr::error::Error as X;
    match e {
        X::NotSupported(what) => Error::NotSupported {
            path: path.to_owned(),
            frame: None,
            reason: what.into_owned(),
        },
        // The exr crate reports every unexpected end of file with this text.
        X::Invalid(what) if what == "reference to missing bytes" => truncated(path),
        X::Invalid(what) => Error::invalid(path, format!("invalid OpenEXR data: {what}")),
        X::Io(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => truncated(path),
        // A seek to an offset no file can have (past 2⁶³): a corrupt offset table or header.
        X::Io(io) if io.kind() == std::io::ErrorKind::InvalidInput => Error::invalid(
            path,
            format!(
                "corrupt OpenEXR file: it points to data at an impossible position (the file \
                 has {}); re-export or copy it again",
                file_size(path)
            ),
        ),
        X::Io(io) => Error::io(path, io),
        X::Aborted => Error::invalid(path, "reading was aborted"),
    }
}

/// "N bytes" for the size of `path`, or "an unknown size".
fn file_size(path: &Path) -> String {
    std::fs::metadata(path).map_or_else(
        |_| "an unknown size".to_owned(),
        |m| format!("{} bytes", m.len()),
    )
}

/// The error for an EXR file that ends before the data its header and offset table describe.
fn truncated(path: &Path) -> Error {
    Error::invalid(
        path,
        format!(
            "truncated OpenEXR file: it ends ({}) before the data its header describes; it was \
             probably cut short while being written or copied, so write or copy it again",
            file_size(path)
        ),
    )
}

fn check_exr_magic(path: &Path, head: &[u8]) -> Result<()> {
    if head.len() < 4 {
        return Err(Error::invalid(
            path,
            format!("truncated: only {} bytes, not an OpenEXR file", head.len()),
        ));
    }
    if head[..4] != EXR_MAGIC {
        return Err(Error::invalid(
            path,
            "not an OpenEXR file (its magic number is missing)",
        ));
    }
    Ok(())
}

/// Reads the pixel part of an EXR file that has R,G,B (or Y) channels into a frame with index
/// 0 and time 0 (the caller sets both).
///
/// # Errors
/// [`Error::Io`] when the file cannot be opened; [`Error::InvalidFile`] for an empty,
/// truncated, non-EXR, malformed or non-regular file and for texels beyond
/// [`crate::frame::MAX_RADIANCE`]; [`Error::NotSupported`] for a file without R,G,B or Y
/// channels, with subsampled channels, deep data or more than [`MAX_TEXELS`](super::MAX_TEXELS) texels.
pub fn read_exr(path: impl AsRef<Path>) -> Result<EnvFrame> {
    let path = path.as_ref();
    let (reader, head) = open_with_magic(path)?;
    check_exr_magic(path, &head)?;
    let frame = guard(path, "OpenEXR decoder", || decode_exr(path, reader))?;
    crate::frame::check_radiance(&frame, path, None)?;
    Ok(frame)
}

/// Scratch buffers for converting half lines with `half`'s batched (F16C-accelerated where
/// the CPU has it) slice conversion.
#[derive(Default)]
struct LineScratch {
    halves: Vec<f16>,
    floats: Vec<f32>,
}

/// Reads one line of samples into component `k` of `out`.
fn read_line(
    bytes: &[u8],
    sample: SampleType,
    out: &mut [Vec3],
    k: usize,
    scratch: &mut LineScratch,
) {
    match sample {
        SampleType::F16 => {
            use half::slice::HalfFloatSliceExt;
            scratch.halves.clear();
            scratch.halves.extend(
                bytes
                    .chunks_exact(2)
                    .map(|b| f16::from_bits(u16::from_ne_bytes([b[0], b[1]]))),
            );
            scratch.floats.resize(scratch.halves.len(), 0.0);
            scratch.halves.convert_to_f32_slice(&mut scratch.floats);
            for (t, &v) in out.iter_mut().zip(&scratch.floats) {
                t[k] = v;
            }
        }
        SampleType::F32 => {
            for (t, b) in out.iter_mut().zip(bytes.chunks_exact(4)) {
                t[k] = f32::from_ne_bytes([b[0], b[1], b[2], b[3]]);
            }
        }
        SampleType::U32 => {
            for (t, b) in out.iter_mut().zip(bytes.chunks_exact(4)) {
                t[k] = u32::from_ne_bytes([b[0], b[1], b[2], b[3]]) as f32;
            }
        }
    }
}

/// Where the selected channels' samples lie in a decompressed block, which stores, for each
/// of its rows, every channel's `width` samples one channel after another.
struct BlockLayout {
    /// Bytes of one block row (all channels).
    row_bytes: usize,
    /// For R, G, B (or Y three times): the channel's byte offset within a block row, and its
    /// sample type.
    channels: [(usize, SampleType); 3],
}

impl BlockLayout {
    fn new(header: &Header, sel: &Selection, block_width: usize) -> Self {
        let mut offsets = Vec::with_capacity(header.channels.list.len());
        let mut offset = 0;
        for c in &header.channels.list {
            offsets.push((offset, c.sample_type));
            offset += c.sample_type.bytes_per_sample() * block_width;
        }
        BlockLayout {
            row_bytes: offset,
            channels: sel.rgb.map(|c| offsets[c]),
        }
    }
}

/// Decompresses one chunk, checking that its bytes match its rectangle.
fn decompress(path: &Path, chunk: Chunk, meta: &MetaData) -> Result<UncompressedBlock> {
    let block = UncompressedBlock::decompress_chunk(chunk, meta, false)
        .map_err(|e| from_exr_error(path, e))?;
    let header = &meta.headers[block.index.layer];
    let expected = block.index.pixel_size.area() * header.channels.bytes_per_pixel;
    if block.data.len() != expected || block.index.level != exr::math::Vec2(0, 0) {
        return Err(Error::invalid(path, "malformed pixel block"));
    }
    Ok(block)
}

/// Decodes the selected part (see the module docs).
fn decode_exr(path: &Path, reader: BufReader<File>) -> Result<EnvFrame> {
    let reader = exr::block::read(reader, false).map_err(|e| from_exr_error(path, e))?;
    let sel = select(reader.meta_data(), path)?;
    let header = &reader.meta_data().headers[sel.part];
    if let Some(c) = header
        .channels
        .list
        .iter()
        .find(|c| c.sampling.x() != 1 || c.sampling.y() != 1)
    {
        return Err(Error::NotSupported {
            path: path.to_owned(),
            frame: None,
            reason: format!("channel `{}` is subsampled", c.name),
        });
    }
    let (width, height) =
        checked_size(path, header.layer_size.width(), header.layer_size.height())?;
    let part = sel.part;
    let chunks = reader
        .filter_chunks(false, |_, tile, block| {
            block.layer == part && tile.is_largest_resolution_level()
        })
        .map_err(|e| from_exr_error(path, e))?;
    let meta = chunks.meta_data().clone();
    let chunks: Vec<Chunk> = chunks
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| from_exr_error(path, e))?;
    let blocks: Vec<UncompressedBlock> = chunks
        .into_par_iter()
        .map(|chunk| decompress(path, chunk, &meta))
        .collect::<Result<_>>()?;

    // For every row of the image, the blocks (and their rows) that hold a part of it; the
    // widths must add up to the image width, else blocks are missing or repeated.
    let (w, h) = (width as usize, height as usize);
    let mut row_parts: Vec<Vec<(usize, usize)>> = vec![Vec::new(); h];
    let mut covered = vec![0usize; h];
    for (b, block) in blocks.iter().enumerate() {
        let (x, y) = (
            block.index.pixel_position.x(),
            block.index.pixel_position.y(),
        );
        let (bw, bh) = (
            block.index.pixel_size.width(),
            block.index.pixel_size.height(),
        );
        if x + bw > w || y + bh > h {
            return Err(Error::invalid(
                path,
                "a pixel block lies outside the data window",
            ));
        }
        for r in 0..bh {
            row_parts[y + r].push((b, r));
            covered[y + r] += bw;
        }
    }
    if let Some(row) = covered.iter().position(|&c| c != w) {
        return Err(Error::invalid(
            path,
            format!("pixel blocks are missing or repeated (row {row} of {h})"),
        ));
    }
    let header = &meta.headers[part];
    let grey = sel.rgb[0] == sel.rgb[1];
    let components = if grey { 1 } else { 3 };
    let mut texels = vec![Vec3::ZERO; w * h];
    texels
        .par_chunks_mut(w)
        .zip(row_parts.par_iter())
        .for_each_init(LineScratch::default, |scratch, (row, parts)| {
            for &(b, r) in parts {
                let block = &blocks[b];
                let (x, bw) = (
                    block.index.pixel_position.x(),
                    block.index.pixel_size.width(),
                );
                let layout = BlockLayout::new(header, &sel, bw);
                let out = &mut row[x..x + bw];
                let line = &block.data[r * layout.row_bytes..(r + 1) * layout.row_bytes];
                for (k, &(offset, sample)) in layout.channels.iter().enumerate().take(components) {
                    read_line(
                        &line[offset..offset + bw * sample.bytes_per_sample()],
                        sample,
                        out,
                        k,
                        scratch,
                    );
                }
                if grey {
                    for t in out.iter_mut() {
                        *t = Vec3::splat(t.x);
                    }
                }
            }
        });
    Ok(EnvFrame::new(0, 0.0, width, height, texels))
}

/// Reads the header of an EXR file and describes the part [`read_exr`] would read.
///
/// # Errors
/// As [`read_exr`], for the header only.
pub fn exr_info(path: impl AsRef<Path>) -> Result<ExrInfo> {
    let path = path.as_ref();
    let (reader, head) = open_with_magic(path)?;
    check_exr_magic(path, &head)?;
    guard(path, "OpenEXR header reader", || {
        let meta =
            MetaData::read_from_buffered(reader, false).map_err(|e| from_exr_error(path, e))?;
        if meta.headers.is_empty() {
            return Err(Error::invalid(path, "no parts in the file"));
        }
        let selection = select(&meta, path).ok();
        let part = selection.as_ref().map_or(0, |s| s.part);
        let header = &meta.headers[part];
        let channels: Vec<ChannelInfo> = header
            .channels
            .list
            .iter()
            .map(|c| ChannelInfo {
                name: c.name.to_string(),
                sample: SampleKind::from_exr(c.sample_type),
            })
            .collect();
        let colour_channels = match &selection {
            Some(s) if s.rgb[0] == s.rgb[1] => vec![channels[s.rgb[0]].name.clone()],
            Some(s) => s.rgb.iter().map(|&c| channels[c].name.clone()).collect(),
            None => Vec::new(),
        };
        let mut attributes: Vec<(String, String)> = header
            .own_attributes
            .other
            .iter()
            .chain(header.shared_attributes.other.iter())
            .filter_map(|(k, v)| match v {
                exr::meta::attribute::AttributeValue::Text(t) => {
                    Some((k.to_string(), t.to_string()))
                }
                _ => None,
            })
            .collect();
        attributes.sort();
        let (width, height) =
            checked_size(path, header.layer_size.width(), header.layer_size.height())?;
        let compression_name = match header.compression {
            exr::compression::Compression::HTJ2K32 => "htj2k32".to_owned(),
            exr::compression::Compression::HTJ2K256 => "htj2k256".to_owned(),
            other => Compression::from_exr(other)
                .map_or_else(|| other.to_string(), |c| c.name().to_owned()),
        };
        Ok(ExrInfo {
            width,
            height,
            compression: Compression::from_exr(header.compression),
            compression_name,
            channels,
            colour_channels,
            part,
            part_count: meta.headers.len(),
            part_name: header
                .own_attributes
                .layer_name
                .as_ref()
                .map(|t| t.to_string()),
            tiled: matches!(header.blocks, exr::meta::BlockDescription::Tiles(_)),
            attributes,
        })
    })
}

/// Writes `frame` as an RGB EXR file with the given compression, precision and attributes.
/// The file appears complete or not at all: it is written to a temporary file in the same
/// folder and renamed over `path` once flushed to disk. With [`Precision::Half`], finite values
/// beyond ±65504 are clamped to it (with a warning) instead of becoming infinite.
///
/// # Errors
/// [`Error::Config`] for an attribute that is not Latin-1 or uses a reserved name;
/// [`Error::Io`] when the file cannot be written (no file is left behind).
pub fn write_exr(
    path: impl AsRef<Path>,
    frame: &EnvFrame,
    options: &ExrWriteOptions,
) -> Result<()> {
    use exr::meta::attribute::{AttributeValue, Text};
    use exr::prelude::{
        Blocks, Encoding, Image, Layer, LayerAttributes, LineOrder, SpecificChannels, WritableImage,
    };

    let path = path.as_ref();
    let mut attributes = LayerAttributes::default();
    for (name, value) in &options.attributes {
        let reserved = exr::meta::header::standard_names::ALL.contains(&name.as_bytes());
        if name.is_empty() || reserved {
            return Err(Error::config(
                "exr attribute",
                format!("`{name}` is empty or reserved by OpenEXR"),
            ));
        }
        let (Some(key), Some(text)) = (Text::new_or_none(name), Text::new_or_none(value)) else {
            return Err(Error::config(
                "exr attribute",
                format!("`{name}` = `{value}` is not Latin-1 text"),
            ));
        };
        attributes.other.insert(key, AttributeValue::Text(text));
    }
    let encoding = Encoding {
        compression: options.compression.to_exr(),
        blocks: Blocks::ScanLines,
        line_order: LineOrder::Increasing,
    };
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let texels = frame.texels();

    super::write_atomically(path, |writer| {
        let written = match options.precision {
            Precision::Half => {
                let clamped = texels
                    .iter()
                    .flat_map(|t| t.to_array())
                    .filter(|v| v.is_finite() && v.abs() > 65504.0)
                    .count();
                if clamped > 0 {
                    tracing::warn!(path = %path.display(), frame = frame.number, clamped, "values beyond the half range were clamped to ±65504");
                }
                let half = |v: f32| {
                    f16::from_f32(if v.is_finite() {
                        v.clamp(-65504.0, 65504.0)
                    } else {
                        v
                    })
                };
                let channels = SpecificChannels::rgb(|p: exr::math::Vec2<usize>| {
                    let t = texels[p.y() * w + p.x()];
                    (half(t.x), half(t.y), half(t.z))
                });
                Image::from_layer(Layer::new((w, h), attributes, encoding, channels))
                    .write()
                    .to_buffered(&mut *writer)
            }
            Precision::Float => {
                let channels = SpecificChannels::rgb(|p: exr::math::Vec2<usize>| {
                    let t = texels[p.y() * w + p.x()];
                    (t.x, t.y, t.z)
                });
                Image::from_layer(Layer::new((w, h), attributes, encoding, channels))
                    .write()
                    .to_buffered(&mut *writer)
            }
        };
        written.map_err(|e| match e {
            exr::error::Error::Io(io) => Error::io(path, io),
            other => Error::invalid(path, format!("the OpenEXR encoder failed: {other}")),
        })
    })
}
