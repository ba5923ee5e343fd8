//! Tonemapped 8-bit sRGB PNG output.

use super::tonemap::DisplayTransform;
use crate::frame::RenderedFrame;
use crate::{Error, Result};
use image::ImageEncoder;
use std::path::Path;

/// Writes `frame` as an 8-bit sRGB PNG through `transform`, atomically.
///
/// # Errors
/// [`Error::Io`] or [`Error::InvalidFile`] naming `path` when it cannot be written.
pub fn write_png(path: &Path, frame: &RenderedFrame, transform: &DisplayTransform) -> Result<()> {
    let bytes = transform.to_srgb8_image(&frame.pixels);
    crate::io::write_atomically(path, |w| {
        image::codecs::png::PngEncoder::new(w)
            .write_image(
                &bytes,
                frame.width,
                frame.height,
                image::ExtendedColorType::Rgb8,
            )
            .map_err(|e| Error::invalid(path, format!("cannot encode PNG: {e}")))
    })
}
