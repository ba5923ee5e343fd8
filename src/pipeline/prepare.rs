//! The work of the filter and render stages, as plain objects that also run outside a pipeline:
//! [`EnvPreparer`] turns a source frame into the environment the estimator sees and its sampling
//! distribution; [`RenderJob`] is the estimator with the scene it renders.

use crate::error::Result;
use crate::estimator::{Estimator, ShadingPoints};
use crate::filter::{FilterConfig, FrameFilter};
use crate::frame::EnvFrame;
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
#[derive(Clone, Debug)]
pub struct EnvPreparer {
    filter: FrameFilter,
    rotation_deg: f64,
    options: EnvDistributionOptions,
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
        })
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
        // Sanitise first, so that rotation's resampling never mixes invalid texels into good ones.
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

/// The render stage's work: an estimator (with whatever state it carries between frames) and
/// the shading points and geometry it renders.
pub struct RenderJob<'a> {
    /// The estimator.
    pub estimator: Box<dyn Estimator + 'a>,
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
