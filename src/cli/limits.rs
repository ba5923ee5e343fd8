//! The limits on sizes that the command line accepts, and the check that the memory a run will
//! need can be had before anything is allocated.
//!
//! * `--size`: each side 1 to 32768 and at most [`MAX_IMAGE_PIXELS`] pixels;
//! * `--pixel-samples`: 1 to [`MAX_PIXEL_SAMPLES`], and at most [`MAX_SHADING_POINTS`] shading
//!   points (pixels × pixel samples);
//! * `--spp`: 1 to [`MAX_SPP`]; `--candidates`: 1 to [`MAX_CANDIDATES`];
//! * environment frames: at most 2²⁸ texels (the EXR reader's limit);
//! * `--queue`: at most [`dynibl::pipeline::MAX_CAPACITY`] frames per queue;
//! * `--stage-threads`: at most [`dynibl::pipeline::MAX_STAGE_THREADS`].
//!
//! Within the limits a large run can still need more memory than the system grants (a
//! `ulimit -v`, a container's cap): [`ensure_memory`] asks for the whole estimate at once, with
//! [`Vec::try_reserve_exact`], and turns a refusal into an error naming the sizes, instead of
//! an abort at the first allocation that fails.

use dynibl::Error;
use dynibl::estimator::particle_filter::Particle;
use dynibl::estimator::restir::Reservoir;
use dynibl::estimator::{Method, PointEstimate, ShadingPoint};
use glam::Vec3;

/// The most pixels of a rendered image.
pub const MAX_IMAGE_PIXELS: u64 = 1 << 26;
/// A size with [`MAX_IMAGE_PIXELS`] pixels, for messages.
pub const MAX_IMAGE_PIXELS_EXAMPLE: &str = "e.g. 8192x8192 or 16384x4096";
/// The most shading points (pixels × `--pixel-samples`) of a render.
pub const MAX_SHADING_POINTS: u64 = 1 << 26;
/// The most fixed shading points per pixel.
pub const MAX_PIXEL_SAMPLES: u32 = 256;
/// The most light samples per shading point and frame.
pub const MAX_SPP: u32 = 1 << 16;
/// The most resampling candidates per shading point and frame.
pub const MAX_CANDIDATES: u32 = 1 << 20;

/// What a render holds in memory, for [`RenderMemory::bytes`].
#[derive(Clone, Copy, Debug)]
pub struct RenderMemory {
    /// Image width and height.
    pub size: (u32, u32),
    /// Shading points per pixel.
    pub pixel_samples: u32,
    /// Light samples per point (particles or reservoirs of the stateful estimators).
    pub spp: u32,
    /// The estimator.
    pub method: Method,
    /// Texels of an environment frame, if known before the first frame.
    pub env_texels: Option<u64>,
    /// Whether the distribution also builds the cosine-bounded tables (`--env-cosine`).
    pub env_cosine: bool,
    /// Frames alive at once (in queues and stages).
    pub frames_in_flight: u64,
    /// Frames the smoother holds for its window (0 for other methods).
    pub held_frames: u64,
}

impl RenderMemory {
    /// Shading points.
    pub fn points(&self) -> u64 {
        u64::from(self.size.0) * u64::from(self.size.1) * u64::from(self.pixel_samples)
    }

    /// An estimate of the bytes the run holds at its peak (an upper bound in practice: every
    /// buffer counted at its largest, every frame in flight counted twice).
    pub fn bytes(&self) -> u64 {
        let size = |n: usize| n as u64;
        let points = self.points();
        let pixels = u64::from(self.size.0) * u64::from(self.size.1);
        let spp = u64::from(self.spp.max(1));
        let per_point = size(size_of::<ShadingPoint>()) + 2 * size(size_of::<PointEstimate>());
        let state = match self.method {
            // Particles, their copy for resampling, candidates and per-point state (the
            // smoother's remembered bright texels are within the bound).
            Method::ParticleFilter | Method::PfFresh | Method::Smoother => {
                points.saturating_mul(spp.saturating_mul(3 * size(size_of::<Particle>())) + 64)
            }
            // Reservoirs of this frame and the last, and the spatial pass's copy.
            Method::Restir { .. } => {
                points.saturating_mul(spp.saturating_mul(3 * size(size_of::<Reservoir>())))
            }
            // The normaliser's carried residual per point.
            Method::MisCv | Method::Ratio => points.saturating_mul(size(size_of::<Vec3>())),
            _ => 0,
        };
        let frames = self.frames_in_flight.max(1) + 2;
        let image = pixels * size(size_of::<Vec3>()) * 2;
        // The frame, its filtered and rotated copies and the distribution's tables.
        let cosine = if self.env_cosine {
            dynibl::sampling::cosine::CosineTables::bytes(self.env_texels.unwrap_or(0))
        } else {
            0
        };
        let env = self.env_texels.unwrap_or(0) * (3 * size(size_of::<Vec3>()) + 32) + cosine;
        // The smoother's held frames: their observations, maps and local estimates (a bound,
        // at the default residual count), and the image each becomes.
        let held = if self.held_frames == 0 {
            0
        } else {
            let residual =
                dynibl::estimator::particle_filter::NormaliserOptions::default().residual;
            let per_frame = dynibl::estimator::smoother::Smoother::bytes_per_window_frame(
                points,
                self.env_texels.unwrap_or(0),
                self.spp,
                residual,
            )
            .saturating_add(image / 2);
            self.held_frames.saturating_mul(per_frame)
        };
        points
            .saturating_mul(per_point)
            .saturating_add(state)
            .saturating_add(frames.saturating_mul(image + env))
            .saturating_add(held)
    }
}

/// Checks the limits of a render's sizes.
///
/// # Errors
/// [`Error::Config`] naming `--size` or `--pixel-samples`.
pub fn check_render_size(size: (u32, u32), pixel_samples: u32) -> Result<(), Error> {
    let pixels = u64::from(size.0) * u64::from(size.1);
    if pixels > MAX_IMAGE_PIXELS {
        return Err(Error::config(
            "--size",
            format!(
                "{}x{} is {pixels} pixels, more than the limit of {MAX_IMAGE_PIXELS} \
                 ({MAX_IMAGE_PIXELS_EXAMPLE}); render a smaller image",
                size.0, size.1
            ),
        ));
    }
    let points = pixels * u64::from(pixel_samples);
    if points > MAX_SHADING_POINTS {
        return Err(Error::config(
            "--pixel-samples",
            format!(
                "{pixel_samples} per pixel at {}x{} is {points} shading points, more than the \
                 limit of {MAX_SHADING_POINTS}; give fewer pixel samples or a smaller --size",
                size.0, size.1
            ),
        ));
    }
    Ok(())
}

/// Asks for `bytes` at once and gives them back: an error naming `what` when the system
/// refuses, before the run allocates anything of that size.
///
/// # Errors
/// [`Error::OutOfMemory`] naming `what` and the size, saying what to do.
pub fn ensure_memory(what: &str, bytes: u64) -> Result<(), Error> {
    let refused = || Error::OutOfMemory {
        what: what.to_owned(),
        bytes,
        advice: "give a smaller --size, fewer --pixel-samples, a smaller --spp or --queue, or \
                 allow the process more memory"
            .into(),
    };
    let n = usize::try_from(bytes).map_err(|_| refused())?;
    let mut probe: Vec<u8> = Vec::new();
    probe.try_reserve_exact(n).map_err(|_| refused())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_over_the_limits_are_refused() {
        assert!(check_render_size((8192, 8192), 1).is_ok());
        let e = check_render_size((32768, 32768), 1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("--size") && e.contains("67108864"), "{e}");
        let e = check_render_size((4096, 4096), 16).unwrap_err().to_string();
        assert!(e.contains("--pixel-samples"), "{e}");
    }

    #[test]
    fn an_impossible_reservation_is_an_error() {
        let e = ensure_memory("a test", u64::MAX / 2)
            .unwrap_err()
            .to_string();
        assert!(e.contains("a test") && e.contains("MiB"), "{e}");
        ensure_memory("a small test", 1 << 20).unwrap();
    }

    #[test]
    fn the_estimate_grows_with_the_state() {
        let base = RenderMemory {
            size: (256, 128),
            pixel_samples: 1,
            spp: 4,
            method: Method::Mis,
            env_texels: Some(1024 * 512),
            env_cosine: false,
            frames_in_flight: 1,
            held_frames: 0,
        };
        let pf = RenderMemory {
            method: Method::ParticleFilter,
            ..base
        };
        assert!(pf.bytes() > base.bytes());
        let cosine = RenderMemory {
            env_cosine: true,
            ..base
        };
        assert!(cosine.bytes() > base.bytes() + 4 * 1024 * 512);
        // Each frame the smoother holds costs at least its points' and texels' state.
        let smoother = |held| RenderMemory {
            method: Method::Smoother,
            held_frames: held,
            ..base
        };
        use dynibl::estimator::smoother::Smoother;
        let per_frame =
            256 * 128 * Smoother::BYTES_PER_POINT + 1024 * 512 * Smoother::BYTES_PER_TEXEL;
        assert!(smoother(9).bytes() >= smoother(0).bytes() + 9 * per_frame);
        assert!(base.bytes() > 256 * 128 * size_of::<ShadingPoint>() as u64);
    }
}
