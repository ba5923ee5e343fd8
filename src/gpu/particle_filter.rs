//! The particle filter (`pf`) on the GPU (`shaders/pf.wgsl`): each shading point's particles and
//! state live in storage buffers on the device for the whole run, and one thread per point runs
//! the frame's steps — normaliser, BIR initialisation, reweighting, births, resampling, moves and
//! the estimate — with the CPU filter's random numbers (`estimator::particle_filter`).
//!
//! What the CPU filter computes once per frame for every point, the host computes here with the
//! same code and uploads: the normaliser's shared directions and bright texels
//! ([`SharedDirections::rebuild`]), whether the bright texels are apart, the carried residual's
//! weight ([`Carry::between`]), the rest distribution `p'_e` (its CDFs and its density per texel)
//! and the previous frame's texels and bright mask. Only the environment frame and these tables
//! cross to the device each frame; the particles never come back.
//!
//! Limits: at most [`MAX_PARTICLES`] particles per point and a birth fraction of at most 1 (the
//! kernel keeps the births and the resampling's copies in fixed-size arrays per thread), and the
//! binary-search environment sampler (as the other GPU kernels).

use super::GpuContext;
use super::estimator::{assemble_frame, env_tables, texels4};
use super::kernels::{Kernel, output, storage, submit_and_read, uniform};
use super::layout::{GpuParticle, GpuPointState, PfParams, PointResult};
use super::scene::{GpuPoints, GpuScene};
use super::shaders::PF;
use crate::error::{Error, Result};
use crate::estimator::particle_filter::normaliser::{Carry, SharedDirections};
use crate::estimator::particle_filter::{PfOptions, ResamplingScheme, SPLIT_MIN_SHARE, sanitised};
use crate::estimator::{EstimatorConfig, FrameInput, Method, RenderStats};
use crate::frame::{EnvFrame, RenderedFrame};
use crate::scene::Scene;
use rayon::prelude::*;

/// The most particles per shading point the GPU filter runs (`MAX_N` in `shaders/pf.wgsl`).
pub const MAX_PARTICLES: u32 = 64;

/// What the filter did in the last frame, summed over the surface points.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GpuPfStats {
    /// Points initialised by BIR.
    pub initialised_points: u64,
    /// Points that resampled.
    pub resampled_points: u64,
}

/// The particle filter on the GPU, with the scene, its shading points and every point's
/// particles resident on the device.
#[derive(Debug)]
pub struct GpuParticleFilter {
    config: EstimatorConfig,
    options: PfOptions,
    scene: GpuScene,
    points: GpuPoints,
    kernel: Kernel,
    particles: wgpu::Buffer,
    states: wgpu::Buffer,
    results: wgpu::Buffer,
    /// The previous frame on the host (its change against this one sets the carry) and on the
    /// device (the births' `γ_{t−1}` and the carried residual read it).
    previous_env: Option<EnvFrame>,
    previous_texels: wgpu::Buffer,
    shared: SharedDirections,
    previous_shared: SharedDirections,
    previous_split: bool,
    last_position: Option<u32>,
    last_stats: GpuPfStats,
}

impl GpuParticleFilter {
    /// Uploads `scene`, traces its primary rays on the GPU (`per_pixel` per pixel) and builds the
    /// kernel, with `config.spp` particles per point and the options `config.pf`.
    ///
    /// # Errors
    /// [`Error::Gpu`] when the kernel cannot be built or run, or when the options are beyond the
    /// GPU filter's limits (more than [`MAX_PARTICLES`] particles, a birth fraction above 1).
    pub fn new(
        ctx: &GpuContext,
        config: EstimatorConfig,
        scene: &Scene,
        per_pixel: u32,
    ) -> Result<Self> {
        let gpu_scene = GpuScene::new(ctx, scene);
        let points = GpuPoints::trace(ctx, &gpu_scene, scene, per_pixel)?;
        Self::with_points(ctx, config, gpu_scene, points)
    }

    /// The filter over points already on the device (traced, or uploaded from the CPU's).
    ///
    /// # Errors
    /// As [`GpuParticleFilter::new`].
    pub fn with_points(
        ctx: &GpuContext,
        config: EstimatorConfig,
        scene: GpuScene,
        points: GpuPoints,
    ) -> Result<Self> {
        let options = sanitised(config.pf);
        if config.spp > MAX_PARTICLES {
            return Err(Error::gpu(
                None,
                format!(
                    "the GPU particle filter runs at most {MAX_PARTICLES} particles per point \
                     (--spp {}); use --device cpu",
                    config.spp
                ),
            ));
        }
        if options.birth_fraction > 1.0 {
            return Err(Error::gpu(
                None,
                format!(
                    "the GPU particle filter allows a birth fraction of at most 1 (got {}); use \
                     --device cpu",
                    options.birth_fraction
                ),
            ));
        }
        let count = points.points.len();
        let n = config.spp as usize;
        Ok(GpuParticleFilter {
            config,
            options,
            kernel: Kernel::new(ctx, &PF, "main")?,
            particles: output::<GpuParticle>(ctx, "particles", count * n),
            states: output::<GpuPointState>(ctx, "particle filter states", count),
            results: output::<PointResult>(ctx, "point results", count),
            previous_env: None,
            previous_texels: storage::<[f32; 4]>(ctx, "previous texels", &[]),
            shared: SharedDirections::default(),
            previous_shared: SharedDirections::default(),
            previous_split: false,
            last_position: None,
            last_stats: GpuPfStats::default(),
            scene,
            points,
        })
    }

    /// The method's name.
    pub fn name(&self) -> &'static str {
        Method::ParticleFilter.name()
    }

    /// Changes the seed of the random numbers and starts afresh (independent runs over the same
    /// points).
    pub fn set_seed(&mut self, seed: u32) {
        self.config.seed = seed;
        self.previous_env = None;
        self.last_position = None;
    }

    /// The shading points on the device.
    pub fn points(&self) -> &GpuPoints {
        &self.points
    }

    /// What the last frame did.
    pub fn last_stats(&self) -> GpuPfStats {
        self.last_stats
    }

    /// Advances every point by one frame and returns each point's result (zero for background
    /// points). Frames must come in sequence order; a position at or before the last one's
    /// starts the filter afresh, as on the CPU.
    ///
    /// # Errors
    /// [`Error::Gpu`] naming the frame when the distribution uses the alias sampler, or the
    /// device runs out of memory or is lost.
    pub fn point_results(
        &mut self,
        ctx: &GpuContext,
        input: &FrameInput<'_>,
    ) -> Result<Vec<PointResult>> {
        let env = input.env;
        let (w, h) = (env.width(), env.height());
        let (env_params, mut tables) = env_tables(input)?;
        let fresh = self.previous_env.is_none()
            || self.last_position.is_none_or(|last| input.position <= last);
        let options = self.options;
        let normaliser = options.normaliser;

        // The frame's shared tables, as `ParticleFilter::step` builds them.
        std::mem::swap(&mut self.shared, &mut self.previous_shared);
        self.shared.rebuild(env, self.config.seed, &normaliser);
        let split = options.bright_rays > 0 && self.shared.bright_share() >= SPLIT_MIN_SHARE;
        let previous_split = std::mem::replace(&mut self.previous_split, split);
        let previous_env = if fresh {
            None
        } else {
            self.previous_env.as_ref()
        };
        let same_size = previous_env.is_some_and(|p| (p.width(), p.height()) == (w, h));
        let carry = previous_env.and_then(|prev| {
            Carry::between(
                &self.shared,
                env,
                &self.previous_shared,
                prev,
                normaliser.memory,
            )
        });
        let carry_alpha = carry.map_or(0.0, |c| c.alpha);
        let residual_samples = normaliser.residual_samples(carry.is_some());
        let residual_frame = normaliser.residual_frame(input.position);

        // The rest distribution, its density per texel, the row scales and the bright masses
        // after the full distribution's tables.
        let shared = &self.shared;
        let rest = shared.rest_distribution();
        let rest_marginal = tables.len() as u32;
        if let Some(rest) = rest {
            tables.extend_from_slice(rest.marginal().cdf());
        }
        let rest_conditional = tables.len() as u32;
        if let Some(rest) = rest {
            for j in 0..h {
                tables.extend_from_slice(rest.conditional_cdf(j));
            }
        }
        let rest_pdf = tables.len() as u32;
        let mut densities = vec![0.0f32; (w * h) as usize];
        if rest.is_some() {
            densities
                .par_iter_mut()
                .enumerate()
                .for_each(|(t, d)| *d = shared.rest_pdf(t as u32));
        }
        tables.extend_from_slice(&densities);
        let pdf_scale = tables.len() as u32;
        tables.extend_from_slice(shared.pdf_scale());
        let bright_masses = tables.len() as u32;
        tables.extend(shared.bright_texels().iter().map(|&(_, m)| m));

        // Words: this frame's bright mask, the previous frame's, the bright texels.
        let mask_words = |mask: &[u64], len: usize| {
            let mut v: Vec<u32> = mask
                .iter()
                .flat_map(|&m| [m as u32, (m >> 32) as u32])
                .collect();
            v.resize(v.len().max(len), 0);
            v
        };
        let texel_words = (w as usize * h as usize).div_ceil(32);
        let mut words = mask_words(shared.bright_mask(), texel_words);
        let previous_mask = words.len() as u32;
        let (pw, ph) = previous_env.map_or((w, h), |p| (p.width(), p.height()));
        let previous_words = (pw as usize * ph as usize).div_ceil(32);
        words.extend(if previous_env.is_some() {
            mask_words(self.previous_shared.bright_mask(), previous_words)
        } else {
            vec![0; previous_words]
        });
        let bright_texels = words.len() as u32;
        words.extend(shared.bright_texels().iter().map(|&(t, _)| t));

        let dirs: Vec<[f32; 4]> = shared
            .directions()
            .flat_map(|(d, wt)| [d.extend(0.0).to_array(), wt.extend(0.0).to_array()])
            .collect();
        let probabilities = options.kernel.probabilities();
        let point_count = self.points.points.len() as u32;
        let params = PfParams {
            env: env_params,
            point_count,
            seed: self.config.seed,
            position: input.position,
            n: self.config.spp,
            candidates: self.config.candidates.max(1),
            initialise: u32::from(previous_env.is_none()),
            split: u32::from(split),
            same_size: u32::from(same_size),
            moves: options.moves,
            resampling: match options.resampling {
                ResamplingScheme::Systematic => 0,
                ResamplingScheme::Stratified => 1,
                ResamplingScheme::Residual => 2,
            },
            bright_rays: options.bright_rays,
            residual_samples,
            residual_frame,
            compensated: u32::from(input.distribution.is_compensated()),
            shared_count: shared.len() as u32,
            bright_count: shared.bright_count() as u32,
            rest_empty: u32::from(rest.is_none()),
            rest_marginal,
            rest_conditional,
            rest_pdf,
            pdf_scale,
            bright_masses,
            previous_mask,
            bright_texels,
            previous_width: pw,
            previous_height: ph,
            previous_split: u32::from(previous_split && previous_env.is_some()),
            carry: u32::from(carry.is_some()),
            move_fraction: options.move_fraction,
            p_walk: probabilities[0],
            p_env: probabilities[1],
            p_brdf: probabilities[2],
            target_acceptance: options.target_acceptance,
            ess_threshold: options.ess_threshold,
            birth_fraction: options.birth_fraction,
            carry_alpha,
            bright_mass: shared.bright_mass(),
            _pad: [0; 3],
        };

        let params = uniform(ctx, "pf params", &params);
        let tables = storage(ctx, "pf tables", &tables);
        let dist_texels = storage(
            ctx,
            "distribution texels",
            &texels4(input.distribution.frame().texels()),
        );
        let env_texels = storage(ctx, "environment texels", &texels4(env.texels()));
        let dirs = storage(ctx, "shared directions", &dirs);
        let words = storage(ctx, "pf words", &words);
        let kernel = &self.kernel;
        let g0 = kernel.bind(ctx, 0, &[&self.scene.nodes, &self.scene.triangles]);
        let g1 = kernel.bind(
            ctx,
            1,
            &[
                &params,
                &self.points.buffer,
                &tables,
                &dist_texels,
                &env_texels,
                &self.previous_texels,
                &dirs,
                &words,
                &self.particles,
                &self.states,
                &self.results,
            ],
        );
        let mut encoder = ctx
            .device()
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("pf") });
        kernel.dispatch(&mut encoder, &[&g0, &g1], point_count);
        let results: Vec<PointResult> = submit_and_read(
            ctx,
            encoder,
            &self.results,
            point_count as usize,
            Some(env.number),
        )?;

        // This frame becomes the previous one.
        self.previous_texels = env_texels;
        match &mut self.previous_env {
            Some(prev) if (prev.width(), prev.height()) == (w, h) => {
                prev.texels_mut()
                    .par_chunks_mut(1 << 14)
                    .zip(env.texels().par_chunks(1 << 14))
                    .for_each(|(to, from)| to.copy_from_slice(from));
                prev.number = env.number;
                prev.time = env.time;
            }
            _ => self.previous_env = Some(env.clone()),
        }
        self.last_position = Some(input.position);
        let mut stats = GpuPfStats::default();
        for r in &results {
            stats.initialised_points += u64::from(r._pad[0] & 1);
            stats.resampled_points += u64::from((r._pad[0] >> 1) & 1);
        }
        self.last_stats = stats;
        Ok(results)
    }

    /// Renders frame `input`: each pixel the mean of its points' estimates.
    ///
    /// # Errors
    /// As [`GpuParticleFilter::point_results`].
    pub fn render(
        &mut self,
        ctx: &GpuContext,
        input: &FrameInput<'_>,
    ) -> Result<(RenderedFrame, RenderStats)> {
        let results = self.point_results(ctx, input)?;
        Ok(assemble_frame(&self.points, &results, input))
    }
}
