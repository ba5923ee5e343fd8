//! Radiance RGBE (`.hdr`) reading and writing through the `image` crate.
//!
//! [`read_hdr`] takes regular files only (a device such as `/dev/zero`, a FIFO or a folder is
//! refused before it is opened) and refuses images with texels beyond
//! [`crate::frame::MAX_RADIANCE`], naming the texel. [`write_hdr`] writes atomically
//! ([`super::write_atomically`]), negative components clamped to 0.

use std::path::Path;

use glam::Vec3;

use super::{checked_size, guard, open_with_magic};
use crate::error::{Error, Result};
use crate::frame::EnvFrame;

/// Reads a Radiance RGBE (`.hdr`) image into a frame with index 0 and time 0.
///
/// # Errors
/// [`Error::Io`] when the file cannot be opened; [`Error::InvalidFile`] for an empty,
/// truncated or malformed file.
pub fn read_hdr(path: impl AsRef<Path>) -> Result<EnvFrame> {
    let path = path.as_ref();
    let (reader, head) = open_with_magic(path)?;
    if !head.starts_with(b"#?") {
        return Err(Error::invalid(
            path,
            "not a Radiance HDR file (it does not start with `#?`)",
        ));
    }
    guard(path, "Radiance HDR decoder", || {
        let mut decoder = image::ImageReader::with_format(reader, image::ImageFormat::Hdr);
        decoder.no_limits();
        let (w, h) = decoder
            .into_dimensions()
            .map_err(|e| Error::invalid(path, format!("invalid Radiance HDR header: {e}")))?;
        checked_size(path, w as usize, h as usize)?;
        let (reader, _) = open_with_magic(path)?;
        let mut decoder = image::ImageReader::with_format(reader, image::ImageFormat::Hdr);
        decoder.no_limits();
        let image = decoder
            .decode()
            .map_err(|e| Error::invalid(path, format!("invalid Radiance HDR data: {e}")))?;
        let rgb = image.into_rgb32f();
        let (w, h) = rgb.dimensions();
        let texels: Vec<Vec3> = rgb
            .pixels()
            .map(|p| Vec3::new(p.0[0], p.0[1], p.0[2]))
            .collect();
        let frame = EnvFrame::new(0, 0.0, w, h, texels);
        crate::frame::check_radiance(&frame, path, None)?;
        Ok(frame)
    })
}

/// The size `(width, height)` of a Radiance `.hdr` image, from its header (which
/// [`super::image_size`] reads once the contents or the extension named the format).
///
/// # Errors
/// As [`read_hdr`], for the header only.
pub(super) fn header_size(path: &Path) -> Result<(u32, u32)> {
    let (reader, _) = open_with_magic(path)?;
    guard(path, "Radiance HDR header reader", || {
        let (w, h) = image::ImageReader::with_format(reader, image::ImageFormat::Hdr)
            .into_dimensions()
            .map_err(|e| Error::invalid(path, format!("invalid Radiance HDR header: {e}")))?;
        checked_size(path, w as usize, h as usize)
    })
}

/// Writes `frame` as a Radiance RGBE `.hdr` file, atomically like [`write_exr`](super::exr::write_exr). Useful for
/// tests and for tools that do not read EXR.
///
/// # Errors
/// [`Error::Io`] when the file cannot be written (no file is left behind).
pub fn write_hdr(path: impl AsRef<Path>, frame: &EnvFrame) -> Result<()> {
    use image::ImageEncoder;
    let path = path.as_ref();
    let bytes: Vec<f32> = frame
        .texels()
        .iter()
        .flat_map(|t| t.max(Vec3::ZERO).to_array())
        .collect();
    super::write_atomically(path, |writer| {
        image::codecs::hdr::HdrEncoder::new(writer)
            .write_image(
                bytemuck::cast_slice(&bytes),
                frame.width(),
                frame.height(),
                image::ExtendedColorType::Rgb32F,
            )
            .map_err(|e| Error::invalid(path, format!("the Radiance HDR encoder failed: {e}")))
    })
}
