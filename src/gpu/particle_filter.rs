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
//! The particles, states and results are split into tiles of points within the adapter's
//! storage-binding limits (at 16 particles a point's particles take 768 bytes: lavapipe's
//! 128 MiB binding holds 174,762 points, so 1920×1080 runs in 12 tiles), each its own
//! dispatch, the random numbers keyed by the point's index in the image. The frame's tables go
//! into two persistent sets of buffers that alternate by frame (written with `write_buffer`,
//! re-created only when a size changes); the previous frame's texels are the other set's.
//!
//! Limits: at most [`MAX_PARTICLES`] particles per point and a birth fraction of at most 1 (the
//! kernel keeps the births and the resampling's copies in fixed-size arrays per thread), and the
//! binary-search environment sampler (as the other GPU kernels).

use super::GpuContext;
use super::estimator::{EnvHost, assemble_frame, check_binding, collected_frame, flatten};
use super::kernels::{
    FramesInFlight, Kernel, ReadBack, output, staging, submit_reads, write_storage, write_uniform,
};
use super::layout::{GpuParticle, GpuPointState, PfParams, PointResult};
use super::scene::{GpuPoints, GpuScene};
use super::shaders::PF;
use crate::error::{Error, Result};
use crate::estimator::particle_filter::normaliser::{Appearing, Carry, SharedDirections};
use crate::estimator::particle_filter::{PfOptions, ResamplingScheme, SPLIT_MIN_SHARE, sanitised};
use crate::estimator::{EstimatorConfig, FrameInput, KernelClock, Method, RenderStats};
use crate::frame::{EnvFrame, RenderedFrame};
use crate::sampling::distribution::Distribution2D;
use crate::scene::Scene;
use rayon::prelude::*;
use std::mem::size_of;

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

/// One tile of points and its resident state: particles, point states and results.
#[derive(Debug)]
struct FilterTile {
    /// Which tile of [`GpuPoints::tiles`] holds the points, and the first point's offset in it.
    points_tile: usize,
    offset: u32,
    /// The first point's index in the image, and the points in this tile.
    first_point: u32,
    count: u32,
    particles: wgpu::Buffer,
    states: wgpu::Buffer,
    /// The results and their read-back, one per set of per-frame buffers (a frame's may
    /// still be in flight while the next one renders).
    results: [wgpu::Buffer; 2],
    staging: [wgpu::Buffer; 2],
    params: Option<wgpu::Buffer>,
}

/// One of the two alternating sets of per-frame buffers.
#[derive(Debug, Default)]
struct FrameSet {
    host: EnvHost,
    tables: Option<wgpu::Buffer>,
    dist_texels: Option<wgpu::Buffer>,
    env_texels: Option<wgpu::Buffer>,
    dirs: Option<wgpu::Buffer>,
    words: Option<wgpu::Buffer>,
}

/// The particle filter on the GPU, with the scene, its shading points and every point's
/// particles resident on the device.
#[derive(Debug)]
pub struct GpuParticleFilter {
    config: EstimatorConfig,
    options: PfOptions,
    /// The scene's buffers, which `scene_group` binds.
    _scene: GpuScene,
    points: GpuPoints,
    kernel: Kernel,
    scene_group: wgpu::BindGroup,
    tiles: Vec<FilterTile>,
    sets: [FrameSet; 2],
    next_set: usize,
    /// The previous frame on the host (its change against this one sets the carry); on the
    /// device it is the other set's texels.
    previous_env: Option<EnvFrame>,
    shared: SharedDirections,
    previous_shared: SharedDirections,
    previous_split: bool,
    /// Where the map gained light since the last frame (the births' own technique).
    appearing: Appearing,
    last_position: Option<u32>,
    last_stats: GpuPfStats,
    results: Vec<PointResult>,
    /// The frames submitted and not yet read back, and the sets' pass timers.
    in_flight: FramesInFlight,
    kernel_time: (u64, KernelClock),
}

/// The read-backs of set `set`'s results, one per filter tile.
fn tile_reads(tiles: &[FilterTile], set: usize) -> Vec<ReadBack<'_>> {
    tiles
        .iter()
        .map(|t| ReadBack {
            src: &t.results[set],
            staging: &t.staging[set],
            count: t.count as usize,
        })
        .collect()
}

/// The options' limits on the GPU.
fn check_options(config: &EstimatorConfig, options: &PfOptions) -> Result<()> {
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
    Ok(())
}

/// The tiles of the filter's state over `points` with `n` particles per point: each tile of
/// points split further so that its particles fit the adapter's limits.
fn filter_tiles(ctx: &GpuContext, points: &GpuPoints, n: u32) -> Vec<FilterTile> {
    let bytes_per_point = (size_of::<GpuParticle>() as u64 * u64::from(n.max(1)))
        .max(size_of::<GpuPointState>() as u64)
        .max(size_of::<PointResult>() as u64);
    let mut tiles = Vec::new();
    for (k, t) in points.tiles.iter().enumerate() {
        for (offset, count) in ctx.tiles(t.count as usize, bytes_per_point) {
            let c = count as usize;
            tiles.push(FilterTile {
                points_tile: k,
                offset,
                first_point: t.start + offset,
                count,
                particles: output::<GpuParticle>(ctx, "particles", c * n as usize),
                states: output::<GpuPointState>(ctx, "particle filter states", c),
                results: [0, 1].map(|_| output::<PointResult>(ctx, "point results", c)),
                staging: [0, 1].map(|_| {
                    staging(
                        ctx,
                        "point results read-back",
                        (size_of::<PointResult>() * c.max(1)) as u64,
                    )
                }),
                params: None,
            });
        }
    }
    tiles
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
        check_options(&config, &options)?;
        let kernel = Kernel::new(ctx, &PF, "main")?;
        let scene_group = kernel.bind(ctx, 0, &[&scene.nodes, &scene.triangles]);
        Ok(GpuParticleFilter {
            config,
            options,
            tiles: filter_tiles(ctx, &points, config.spp),
            kernel,
            scene_group,
            sets: Default::default(),
            next_set: 0,
            previous_env: None,
            shared: SharedDirections::default(),
            previous_shared: SharedDirections::default(),
            previous_split: false,
            appearing: Appearing::default(),
            last_position: None,
            last_stats: GpuPfStats::default(),
            results: Vec::new(),
            in_flight: FramesInFlight::default(),
            kernel_time: (0, KernelClock::HostSubmit),
            _scene: scene,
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

    /// Changes the budget, seed and options (`config`) and starts afresh, as a new filter with
    /// `config` would; frames still in flight are collected and dropped.
    ///
    /// # Errors
    /// As [`GpuParticleFilter::new`], for options beyond the GPU filter's limits.
    pub fn configure(&mut self, ctx: &GpuContext, config: EstimatorConfig) -> Result<()> {
        let options = sanitised(config.pf);
        check_options(&config, &options)?;
        // Frames in flight read buffers that new tiles would replace: read them back (and
        // drop them) first.
        while !self.in_flight.is_empty() {
            self.collect(ctx)?;
        }
        if config.spp != self.config.spp {
            self.tiles = filter_tiles(ctx, &self.points, config.spp);
        }
        self.config = config;
        self.options = options;
        self.previous_env = None;
        self.last_position = None;
        Ok(())
    }

    /// The shading points on the device.
    pub fn points(&self) -> &GpuPoints {
        &self.points
    }

    /// The tiles the filter's state is split into (each its own dispatch).
    pub fn tiles(&self) -> usize {
        self.tiles.len()
    }

    /// What the last frame did.
    pub fn last_stats(&self) -> GpuPfStats {
        self.last_stats
    }

    /// The last frame's kernel time in nanoseconds (all its tiles) and how it was measured.
    pub fn kernel_time(&self) -> (u64, KernelClock) {
        self.kernel_time
    }

    /// Advances every point by one frame and returns each point's result (zero for background
    /// points). Frames must come in sequence order; a position at or before the last one's
    /// starts the filter afresh, as on the CPU.
    ///
    /// Frames still in flight are collected first (and dropped).
    ///
    /// # Errors
    /// [`Error::Gpu`] naming the frame when the distribution uses the alias sampler, a table
    /// exceeds the adapter's limits, or the device runs out of memory or is lost.
    pub fn point_results(
        &mut self,
        ctx: &GpuContext,
        input: &FrameInput<'_>,
    ) -> Result<&[PointResult]> {
        while !self.in_flight.is_empty() {
            self.collect(ctx)?;
        }
        self.dispatch(ctx, input)?;
        self.collect(ctx)?;
        Ok(&self.results)
    }

    /// Advances every point by one frame on the device without waiting for it: the frame's
    /// tables are written into the next set of buffers and its kernel submitted, so that the
    /// host can prepare the next frame (or read back the previous one) while the device
    /// renders this one. At most two frames are in flight, one per set: [`Self::collect`] the
    /// oldest first.
    ///
    /// # Errors
    /// As [`Self::point_results`], and when the set this frame needs still holds a frame not
    /// collected. After an error the next frame starts the filter afresh.
    pub fn dispatch(&mut self, ctx: &GpuContext, input: &FrameInput<'_>) -> Result<()> {
        let set = self.next_set;
        let result = self.dispatch_frame(ctx, input);
        if result.is_err() {
            // Nothing of this frame is in flight: its set is free again, and the next frame
            // starts the filter afresh (its state on the device may be half-written).
            self.next_set = set;
            self.previous_env = None;
            self.last_position = None;
        }
        result
    }

    fn dispatch_frame(&mut self, ctx: &GpuContext, input: &FrameInput<'_>) -> Result<()> {
        let env = input.env;
        let frame = env.number;
        if self.in_flight.busy(self.next_set) {
            return Err(Error::gpu(
                Some(frame),
                "two frames are already in flight: collect one first",
            ));
        }
        let (w, h) = (env.width(), env.height());
        let index = self.next_set;
        let mut set = std::mem::take(&mut self.sets[index]);
        let mut host = std::mem::take(&mut set.host);
        let env_params = flatten(input, &mut host.tables, &mut host.dist, &mut host.env);
        set.host = host;
        let env_params = match env_params {
            Ok(p) => p,
            Err(e) => {
                self.sets[index] = set;
                return Err(e);
            }
        };
        let fresh = self.previous_env.is_none()
            || self.last_position.is_none_or(|last| input.position <= last);
        let options = self.options;
        let normaliser = options.normaliser;

        // The frame's shared tables, as `ParticleFilter::step` builds them.
        std::mem::swap(&mut self.shared, &mut self.previous_shared);
        // The kernel inverts the rest distribution's CDFs, as the CPU filter does over a
        // binary-search distribution.
        self.shared.rebuild(
            env,
            self.config.seed,
            &normaliser,
            crate::sampling::env::SamplerKind::BinarySearch,
        );
        let split = options.bright_rays > 0 && self.shared.bright_share() >= SPLIT_MIN_SHARE;
        let previous_split = std::mem::replace(&mut self.previous_split, split);
        let previous_env = if fresh {
            None
        } else {
            self.previous_env.as_ref()
        };
        let same_size = previous_env.is_some_and(|p| (p.width(), p.height()) == (w, h));
        let carry = previous_env.and_then(|prev| {
            Carry::between(&self.shared, &self.previous_shared, prev, normaliser.memory)
        });
        let carry_alpha = carry.map_or(0.0, |c| c.alpha);
        if previous_env.is_some() {
            self.appearing.rebuild(&self.shared, &self.previous_shared);
        } else {
            self.appearing.clear();
        }
        let residual_samples = normaliser.residual_samples(carry.is_some());
        let residual_frame = normaliser.residual_frame(input.position);

        // After the full distribution's tables: the rest distribution's CDFs and density per
        // texel, the row scales and the bright masses.
        let shared = &self.shared;
        let tables = &mut set.host.tables;
        let rest = shared.rest_distribution();
        // Its blocks are the texels of a `w/b × h/b` map.
        let rest_block = shared.rest_block();
        // A distribution's marginal CDF, then its conditional CDFs (one per block row); returns
        // their offsets (nothing appended without it).
        let push_cdfs = |tables: &mut Vec<f32>, dist: Option<&Distribution2D>| {
            let marginal = tables.len() as u32;
            if let Some(d) = dist {
                tables.extend_from_slice(d.marginal().cdf());
            }
            let conditional = tables.len() as u32;
            if let Some(d) = dist {
                for j in 0..h / rest_block {
                    tables.extend_from_slice(d.conditional_cdf(j));
                }
            }
            (marginal, conditional)
        };
        let (rest_marginal, rest_conditional) = push_cdfs(tables, rest);
        let rest_pdf = tables.len() as u32;
        let start = tables.len();
        tables.resize(start + (w * h) as usize, 0.0);
        if rest.is_some() {
            tables[start..]
                .par_iter_mut()
                .enumerate()
                .for_each(|(t, d)| *d = shared.rest_pdf(t as u32));
        }
        // Where the map gained light: its CDFs over the rest's blocks and density per block.
        let appearing = self.appearing.distribution();
        let (appearing_marginal, appearing_conditional) = push_cdfs(tables, appearing);
        let appearing_density = tables.len() as u32;
        if appearing.is_some() {
            tables.extend_from_slice(self.appearing.densities());
        }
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
        let mut words = mask_words(shared.bright_mask(), (w as usize * h as usize).div_ceil(32));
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
        let params = PfParams {
            env: env_params,
            point_count: 0,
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
            shared_count: shared.set_len() as u32,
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
            first_point: 0,
            point_offset: 0,
            bright_directions: shared.bright_direction_count() as u32,
            rest_block,
            appearing: u32::from(appearing.is_some()),
            appearing_marginal,
            appearing_conditional,
            appearing_density,
            lattice_sets: shared.sets(),
            lattice_seed: self.config.seed,
            _pad: 0,
        };

        // Into this frame's set of buffers; the other set holds the previous frame's texels.
        let checked = [
            ("sampling tables", 4 * set.host.tables.len()),
            ("distribution texels", 16 * set.host.dist.len()),
            ("environment texels", 16 * set.host.env.len()),
            ("shared directions", 16 * dirs.len()),
            ("bright masks", 4 * words.len()),
        ]
        .into_iter()
        .try_for_each(|(what, bytes)| check_binding(ctx, frame, what, bytes));
        if let Err(e) = checked {
            self.sets[index] = set;
            return Err(e);
        }
        let oom = ctx
            .device()
            .push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        write_storage(ctx, &mut set.tables, "pf tables", &set.host.tables);
        write_storage(
            ctx,
            &mut set.dist_texels,
            "distribution texels",
            &set.host.dist,
        );
        write_storage(
            ctx,
            &mut set.env_texels,
            "environment texels",
            &set.host.env,
        );
        write_storage(ctx, &mut set.dirs, "shared directions", &dirs);
        write_storage(ctx, &mut set.words, "pf words", &words);
        for tile in &mut self.tiles {
            let p = PfParams {
                point_count: tile.count,
                first_point: tile.first_point,
                point_offset: tile.offset,
                ..params
            };
            write_uniform(ctx, &mut tile.params, "pf params", &p);
        }
        self.sets[index] = set;
        self.next_set = 1 - index;
        let set = &self.sets[index];
        let other = &self.sets[1 - index];
        let previous_texels = if previous_env.is_some() {
            other.env_texels.as_ref()
        } else {
            None
        }
        .unwrap_or(set.env_texels.as_ref().expect("written above"));
        let groups: Vec<wgpu::BindGroup> = self
            .tiles
            .iter()
            .map(|tile| {
                self.kernel.bind(
                    ctx,
                    1,
                    &[
                        tile.params.as_ref().expect("written above"),
                        &self.points.tiles[tile.points_tile].buffer,
                        set.tables.as_ref().expect("written above"),
                        set.dist_texels.as_ref().expect("written above"),
                        set.env_texels.as_ref().expect("written above"),
                        previous_texels,
                        set.dirs.as_ref().expect("written above"),
                        set.words.as_ref().expect("written above"),
                        &tile.particles,
                        &tile.states,
                        &tile.results[index],
                    ],
                )
            })
            .collect();
        if let Some(e) = pollster::block_on(oom.pop()) {
            return Err(Error::gpu(Some(frame), format!("out of GPU memory: {e}")));
        }
        let mut encoder = ctx
            .device()
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("pf") });
        let timer = self.in_flight.timer(index);
        timer.start(ctx, self.tiles.len() as u32);
        for (k, (tile, group)) in self.tiles.iter().zip(&groups).enumerate() {
            self.kernel.dispatch_timed(
                &mut encoder,
                &[&self.scene_group, group],
                tile.count,
                timer.pass(k as u32),
            );
        }
        timer.resolve(&mut encoder);
        let reads = tile_reads(&self.tiles, index);
        let in_flight = submit_reads::<PointResult>(ctx, encoder, &reads, Some(frame))?;
        self.in_flight.push(index, in_flight);

        // This frame becomes the previous one.
        // A clone shares the frame's texels: no copy.
        self.previous_env = Some(env.clone());
        self.last_position = Some(input.position);
        Ok(())
    }

    /// Waits for the oldest frame in flight and reads its results back into
    /// [`Self::results`] (with its kernel time and [`Self::last_stats`]); returns its number,
    /// or `None` when no frame is in flight.
    ///
    /// # Errors
    /// [`Error::Gpu`] naming the frame when the device is lost or the read-back fails.
    pub fn collect(&mut self, ctx: &GpuContext) -> Result<Option<i64>> {
        let tiles = &self.tiles;
        let Some(collected) =
            self.in_flight
                .collect(ctx, |set| tile_reads(tiles, set), &mut self.results)?
        else {
            return Ok(None);
        };
        self.kernel_time = collected.kernel_time;
        let mut stats = GpuPfStats::default();
        for r in &self.results {
            stats.initialised_points += u64::from(r._pad[0] & 1);
            stats.resampled_points += u64::from((r._pad[0] >> 1) & 1);
        }
        self.last_stats = stats;
        Ok(Some(collected.frame.unwrap_or_default()))
    }

    /// The last collected frame's results, one per shading point.
    pub fn results(&self) -> &[PointResult] {
        &self.results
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
        self.point_results(ctx, input)?;
        Ok(assemble_frame(
            &self.points,
            &self.results,
            input.env,
            self.kernel_time,
        ))
    }

    /// [`Self::collect`], and the collected frame's image over `env` (the frame that was
    /// dispatched, whose background the image shows); `None` when no frame is in flight.
    ///
    /// # Errors
    /// As [`Self::collect`].
    pub fn collect_frame(
        &mut self,
        ctx: &GpuContext,
        env: &EnvFrame,
    ) -> Result<Option<(RenderedFrame, RenderStats)>> {
        let Some(frame) = self.collect(ctx)? else {
            return Ok(None);
        };
        collected_frame(frame, env, &self.points, &self.results, self.kernel_time).map(Some)
    }
}
