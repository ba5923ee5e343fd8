//! # dynibl — dynamic image-based lighting for HDR video streams
//!
//! dynibl renders scenes lit by an environment that changes over time: an HDR video from a
//! multi-sensor camera, an EXR sequence, or a synthetic moving-light source. The data flows one
//! way:
//!
//! ```text
//! source ──EnvFrame──▶ filter + CDF ──(EnvFrame, EnvDistribution)──▶ render ──RenderedFrame──▶ encode
//! ```
//!
//! The modules, one line each (`doc/ARCHITECTURE.md` gives a paragraph to each):
//!
//! * [`source`]: the first stage, [`EnvSource`](source::EnvSource)s yielding [`EnvFrame`]s —
//!   EXR sequences, one HDR image animated over time, recorded HDR video, frames on standard
//!   input, and the [`source::synthetic`] sky with a moving sun.
//! * [`io`]: the file formats — EXR and Radiance `.hdr` images, PFM and raw `gbrpf32le`
//!   frames — and atomic file writing.
//! * [`filter`]: sanitises frames (non-finite and negative texels are clamped and counted),
//!   smooths them over time and downsamples them to a sampling resolution.
//! * [`sampling`]: the lat-long mapping, the counter-based random numbers shared by every
//!   estimator, and the importance-sampling distributions over the lat-long map.
//! * [`frame`]: the environment frame [`EnvFrame`], the rendered [`RenderedFrame`](frame::RenderedFrame), and
//!   per-frame statistics.
//! * [`scene`]: glTF import, the built-in scenes, the camera and the BVH that answers
//!   visibility queries.
//! * [`brdf`]: the reflectance models — Lambert, GGX and the glTF metallic-roughness material.
//! * [`estimator`]: the shading points and every estimator of direct environment lighting, per
//!   frame (`env`, `brdf`, `mis`, `bir`) and temporal (`pf`, `restir`).
//! * [`pipeline`]: the pipelined streamer — source, filter + CDF rebuild, render and encode on
//!   threads of their own joined by bounded channels — with its profile and early stop.
//! * [`gpu`]: the wgpu backend — primary hits and estimators as compute kernels, the CPU path
//!   their reference.
//! * [`output`]: the last stage, [`FrameSink`](output::FrameSink)s writing rendered frames —
//!   EXR and tonemapped PNG sequences, PFM streams on standard output and encoded video.
//! * [`metrics`]: RMSE, relMSE, PSNR and the flicker metric tRMSE.
//! * [`evaluation`]: the equal-rays / equal-time benchmark behind `dynibl evaluate`.
//! * [`error`]: the crate's [`Error`], grouped by cause, naming the file and frame at fault.
//!
//! ## Conventions
//! World space is right-handed with +Y up. Environment maps are equirectangular with rows top to
//! bottom; direction `d = (x, y, z)` maps to `u = atan2(x, -z) / 2π`, `v = acos(y) / π` (the
//! convention of Mitsuba 3's `envmap` emitter). Radiance is piecewise constant over a texel, for
//! lookup and for sampling alike, so a sampled pdf and the radiance looked up for the same
//! direction always agree. See [`sampling::latlong`].
//!
//! ## Example
//! ```
//! use dynibl::prelude::*;
//!
//! let mut sky = SyntheticSource::new(SyntheticConfig { width: 64, height: 32, ..Default::default() }).unwrap();
//! let frame = sky.next_frame().unwrap().unwrap();
//! let dist = EnvDistribution::new(&frame);
//! let s = dist.sample(glam::Vec2::new(0.3, 0.7));
//! assert!((dist.pdf(s.direction) - s.pdf).abs() <= 1e-4 * s.pdf);
//! ```

pub mod brdf;
pub mod error;
pub mod estimator;
pub mod evaluation;
pub mod filter;
pub mod frame;
pub mod gpu;
pub mod io;
pub mod metrics;
pub mod output;
pub mod pipeline;
pub mod sampling;
pub mod scene;
pub mod source;
pub mod tile;

pub use error::{Error, Result};
pub use frame::EnvFrame;

/// The types most programs need, in one import.
pub mod prelude {
    pub use crate::error::{Error, Result};
    pub use crate::filter::{FilterConfig, FrameFilter};
    pub use crate::frame::EnvFrame;
    pub use crate::sampling::env::{EnvDistribution, EnvSample};
    pub use crate::sampling::rng::SampleRng;
    pub use crate::source::EnvSource;
    pub use crate::source::synthetic::{SyntheticConfig, SyntheticSource};
}
