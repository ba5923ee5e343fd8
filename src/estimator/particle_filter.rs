//! (being written: placeholder so the crate builds; replaced by its author)

use super::{Estimator, EstimatorConfig, FrameInput, RenderStats, ShadingPoints};
use crate::frame::Frame;
use crate::scene::bvh::Bvh;

/// Options (being written).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PfOptions {}

/// (being written)
#[derive(Debug)]
pub struct ParticleFilter {
    config: EstimatorConfig,
}

impl ParticleFilter {
    /// (being written)
    pub fn new(config: EstimatorConfig) -> Self {
        ParticleFilter { config }
    }
}

impl Estimator for ParticleFilter {
    fn name(&self) -> &'static str {
        "particle_filter"
    }

    fn render(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> (Frame, RenderStats) {
        super::per_frame::PerFrame::new(super::Method::Mis, self.config).render(points, bvh, input)
    }
}
