//! (being written: placeholder so the crate builds; replaced by its author)

use super::{Estimator, EstimatorConfig, FrameInput, RenderStats, ShadingPoints};
use crate::frame::Frame;
use crate::scene::bvh::Bvh;

/// Options (being written).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RestirOptions {}

/// (being written)
#[derive(Debug)]
pub struct Restir {
    config: EstimatorConfig,
}

impl Restir {
    /// (being written)
    pub fn new(_unbiased: bool, config: EstimatorConfig) -> Self {
        Restir { config }
    }
}

impl Estimator for Restir {
    fn name(&self) -> &'static str {
        "restir"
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
