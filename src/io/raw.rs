//! Headerless planar `gbrpf32le` frames, ffmpeg's `-pix_fmt gbrpf32le -f rawvideo`: per frame
//! the planes G, B, R, each `W·H` little-endian `f32`, rows top to bottom. Nothing in the bytes
//! gives the size, so the reader must be told it; the stream adapter is
//! [`crate::source::stream::RawStream`].

use glam::Vec3;

/// Bytes of one `width`×`height` frame: three planes of `W·H` floats.
pub fn frame_bytes(width: u32, height: u32) -> usize {
    width as usize * height as usize * 12
}

/// The texels of one `width`×`height` frame whose bytes are `bytes` ([`frame_bytes`] of them).
pub(crate) fn decode_gbrpf32le(bytes: &[u8], width: u32, height: u32) -> Vec<Vec3> {
    let n = width as usize * height as usize;
    let plane = |p: usize, k: usize| {
        let o = 4 * (p * n + k);
        f32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]])
    };
    // Planes in ffmpeg's gbrp order: G (0), B (1), R (2).
    (0..n)
        .map(|k| Vec3::new(plane(2, k), plane(0, k), plane(1, k)))
        .collect()
}
