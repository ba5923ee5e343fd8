//! The work of the filter and render stages, as plain objects that also run outside a pipeline:
//! [`EnvPreparer`] turns a source frame into the environment the estimator sees and its sampling
//! distribution; [`RenderJob`] is the estimator with the scene it renders.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::Result;
use crate::estimator::{Estimator, FrameInput, RenderStats, ShadingPoints};
use crate::filter::{FilterConfig, FilterStats, FrameFilter, sanitise};
use crate::frame::{EnvFrame, RenderedFrame};
use crate::sampling::env::{EnvDistribution, EnvDistributionOptions};
use crate::scene::bvh::Bvh;
use crate::source::animated::rotate_about_y;

/// The filter stage's work: one source frame in, the environment to render with and its
/// importance-sampling distribution out. Implementations may keep state between frames (a moving
/// average); frames come in stream order.
pub trait Prepare: Send {
    /// Prepares `frame`. `reuse` is a distribution the render stage has finished with, whose
    /// memory may be reused (with [`EnvDistribution::rebuild`]) for the new one.
    ///
    /// # Errors
    /// Whatever filtering or building the distribution fails with, naming the frame.
    fn prepare(
        &mut self,
        frame: EnvFrame,
        reuse: Option<EnvDistribution>,
    ) -> Result<(EnvFrame, EnvDistribution)>;
}

/// The standard filter stage, as `dynibl render` does it frame by frame: sanitise and smooth
/// with a [`FrameFilter`], rotate about +Y, reduce to the sampling resolution and build the
/// luminance distribution there.
///
/// Invalid texels (non-finite or negative) are clamped without a message per frame; they are
/// counted in the preparer's [`InvalidTexels`] tally, for one summary per run.
#[derive(Clone, Debug)]
pub struct EnvPreparer {
    filter: FrameFilter,
    rotation_deg: f64,
    options: EnvDistributionOptions,
    invalid: InvalidTexels,
}

/// The invalid texels a preparer clamped, over every frame it prepared: a handle that stays
/// readable after the preparer has moved into a pipeline (clones share the counts).
#[derive(Clone, Debug, Default)]
pub struct InvalidTexels(Arc<Tally>);

#[derive(Debug, Default)]
struct Tally {
    frames: AtomicU64,
    affected_frames: AtomicU64,
    non_finite: AtomicU64,
    negative: AtomicU64,
    first_frame: std::sync::Mutex<Option<i64>>,
}

impl InvalidTexels {
    fn record(&self, frame: i64, stats: FilterStats) {
        let t = &self.0;
        t.frames.fetch_add(1, Ordering::Relaxed);
        if stats.is_clean() {
            return;
        }
        t.affected_frames.fetch_add(1, Ordering::Relaxed);
        t.non_finite
            .fetch_add(stats.non_finite as u64, Ordering::Relaxed);
        t.negative
            .fetch_add(stats.negative as u64, Ordering::Relaxed);
        if let Ok(mut first) = t.first_frame.lock() {
            first.get_or_insert(frame);
        }
    }

    /// Frames that had at least one invalid texel.
    pub fn affected_frames(&self) -> u64 {
        self.0.affected_frames.load(Ordering::Relaxed)
    }

    /// Texels with a non-finite component, set to black, over all frames.
    pub fn non_finite(&self) -> u64 {
        self.0.non_finite.load(Ordering::Relaxed)
    }

    /// Other texels with a negative component, clamped to 0, over all frames.
    pub fn negative(&self) -> u64 {
        self.0.negative.load(Ordering::Relaxed)
    }

    /// One line for the whole run, `None` when every frame was clean: how many frames were
    /// affected, how many texels of each kind were clamped, and the first frame affected.
    pub fn summary(&self) -> Option<String> {
        let affected = self.affected_frames();
        if affected == 0 {
            return None;
        }
        let frames = self.0.frames.load(Ordering::Relaxed);
        let first = self
            .0
            .first_frame
            .lock()
            .ok()
            .and_then(|f| *f)
            .map(|f| format!(", first at frame {f}"))
            .unwrap_or_default();
        Some(format!(
            "{affected} of {frames} environment frames had invalid texels{first}: {} non-finite \
             set to black and {} negative clamped to 0 in all",
            self.non_finite(),
            self.negative()
        ))
    }
}

impl EnvPreparer {
    /// A preparer with filter settings `filter`, a fixed rotation of `rotation_deg` degrees
    /// about +Y and distributions built with `options`.
    ///
    /// # Errors
    /// [`crate::Error::Config`] for invalid filter settings (see [`FrameFilter::new`]) or a
    /// non-finite rotation.
    pub fn new(
        filter: FilterConfig,
        rotation_deg: f64,
        options: EnvDistributionOptions,
    ) -> Result<Self> {
        if !rotation_deg.is_finite() {
            return Err(crate::Error::config(
                "environment rotation",
                format!("{rotation_deg} degrees is not a finite angle"),
            ));
        }
        Ok(EnvPreparer {
            filter: FrameFilter::new(filter)?,
            rotation_deg,
            options,
            invalid: InvalidTexels::default(),
        })
    }

    /// The tally of invalid texels clamped so far (shared with the preparer: read it after
    /// the run).
    pub fn invalid_texels(&self) -> InvalidTexels {
        self.invalid.clone()
    }

    /// The distribution options.
    pub fn options(&self) -> EnvDistributionOptions {
        self.options
    }
}

impl Prepare for EnvPreparer {
    fn prepare(
        &mut self,
        frame: EnvFrame,
        reuse: Option<EnvDistribution>,
    ) -> Result<(EnvFrame, EnvDistribution)> {
        // Sanitise first, so that rotation's resampling never mixes invalid texels into good ones
        // (here rather than in the filter, which would warn once per frame).
        let mut frame = frame;
        let stats = sanitise(&mut frame);
        self.invalid.record(frame.number, stats);
        let (env, _) = self.filter.process(frame);
        let env = if self.rotation_deg != 0.0 {
            rotate_about_y(&env, self.rotation_deg.to_radians())
        } else {
            env
        };
        let sampling = self.filter.sampling_frame(&env)?;
        let distribution = match reuse {
            // Rebuilding in place reuses the tables' memory from frame to frame.
            Some(mut d) if d.options() == self.options => {
                d.rebuild(&sampling);
                d
            }
            _ => EnvDistribution::with_options(&sampling, self.options),
        };
        Ok((env, distribution))
    }
}

/// What the render stage runs: a CPU [`Estimator`] (boxed; it cannot fail), or a backend whose
/// frames can fail, such as the GPU's (out of memory, device lost), with an error naming the
/// frame.
pub trait FrameRenderer: Send {
    /// The method's name.
    fn name(&self) -> &'static str;

    /// Renders one frame at `points` (see [`Estimator::render`]).
    ///
    /// # Errors
    /// Whatever the backend fails with; never for a CPU estimator.
    fn render_frame(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> Result<(RenderedFrame, RenderStats)>;

    /// Takes one frame and returns the frames now complete, in order (see
    /// [`Estimator::submit`]): by default this frame's image.
    ///
    /// # Errors
    /// As [`Self::render_frame`].
    fn render_frames(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> Result<Vec<(RenderedFrame, RenderStats)>> {
        Ok(vec![self.render_frame(points, bvh, input)?])
    }

    /// At the end of the stream: the frames still held back, in order (see
    /// [`Estimator::drain`]; none by default).
    ///
    /// # Errors
    /// As [`Self::render_frame`].
    fn finish_frames(
        &mut self,
        _points: &ShadingPoints,
        _bvh: &Bvh,
    ) -> Result<Vec<(RenderedFrame, RenderStats)>> {
        Ok(Vec::new())
    }
}

impl<E: Estimator + ?Sized> FrameRenderer for Box<E> {
    fn name(&self) -> &'static str {
        (**self).name()
    }

    fn render_frame(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> Result<(RenderedFrame, RenderStats)> {
        Ok(self.render(points, bvh, input))
    }

    fn render_frames(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> Result<Vec<(RenderedFrame, RenderStats)>> {
        Ok(self.submit(points, bvh, input))
    }

    fn finish_frames(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
    ) -> Result<Vec<(RenderedFrame, RenderStats)>> {
        Ok(self.drain(points, bvh))
    }
}

/// The render stage's work: an estimator (with whatever state it carries between frames) and
/// the shading points and geometry it renders.
pub struct RenderJob<'a> {
    /// The estimator: `Box::new(estimator::estimator(..))` on the CPU, or another
    /// [`FrameRenderer`].
    pub estimator: Box<dyn FrameRenderer + 'a>,
    /// The shading points of the image.
    pub points: &'a ShadingPoints,
    /// The scene's geometry, for shadow rays.
    pub bvh: &'a Bvh,
}

impl std::fmt::Debug for RenderJob<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RenderJob")
            .field("estimator", &self.estimator.name())
            .field("size", &(self.points.width(), self.points.height()))
            .finish_non_exhaustive()
    }
}
