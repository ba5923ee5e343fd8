//! Writing rendered frames: tonemapped PNG ([`png`], with the display transforms of
//! [`tonemap`]), PFM streams on standard output ([`stream`]) and encoded video through FFmpeg
//! ([`video`]: H.264 SDR, HEVC Main10 HDR10, FFV1); EXR frames are written by
//! [`crate::io::exr`]. Every file is written atomically ([`crate::io::write_atomically`]) —
//! into a temporary file in the destination folder, then renamed over the destination — so an
//! interrupted or failed write never leaves a truncated file behind and never damages a file
//! written earlier.

pub mod png;
pub mod stream;
pub mod tonemap;
pub mod video;
