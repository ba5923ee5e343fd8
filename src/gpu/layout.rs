//! The structs shared between host and GPU, `#[repr(C)]` and `Pod`, each with its size and field
//! offsets asserted at compile time to match its WGSL twin (WGSL's storage layout: `vec3<f32>`
//! is 16-byte aligned, so every `[f32; 3]` here is followed by a 4-byte field).

use bytemuck::{Pod, Zeroable};
use core::mem::{offset_of, size_of};

/// One query of the random-number known-answer kernel (`shaders/rng_test.wgsl`, `RngQuery`):
/// draw `dimension` of the stream keyed by `key = (seed, frame, point, sample)`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct RngQuery {
    /// `(seed, frame, point, sample)`.
    pub key: [u32; 4],
    /// The draw to return.
    pub dimension: u32,
    /// Padding to the 16-byte alignment of the struct.
    pub _pad: [u32; 3],
}
const _: () = assert!(size_of::<RngQuery>() == 32);
const _: () = assert!(offset_of!(RngQuery, key) == 0);
const _: () = assert!(offset_of!(RngQuery, dimension) == 16);

/// The answer to an [`RngQuery`] (`RngAnswer` in WGSL): the 32 bits and the unit float.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct RngAnswer {
    /// `next_u32` at the query's dimension.
    pub bits: u32,
    /// `next_f32` at the query's dimension.
    pub unit: f32,
}
const _: () = assert!(size_of::<RngAnswer>() == 8);
const _: () = assert!(offset_of!(RngAnswer, bits) == 0);
const _: () = assert!(offset_of!(RngAnswer, unit) == 4);
