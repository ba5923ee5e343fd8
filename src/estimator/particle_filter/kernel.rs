//! Particles and the Metropolis-Hastings moves that rejuvenate them: a random walk on the sphere
//! and independent proposals from the environment distribution and from the BRDF.
//!
//! A particle is a world direction `ω` at one shading point with the values the filter keeps
//! for it. The target of frame `t` is
//!
//! ```text
//! γ_t(ω) = lum( f_r(ω → wo) cos θ · L_t(ω) ) · [V(ω)]        π_t = γ_t / Z_t
//! ```
//!
//! where `f_r cos θ` includes the geometric horizon (0 below either the shading or the geometric
//! normal) and the factor `V` (binary visibility) is present only in the visibility-aware mode.
//! The particle filter targets the unshadowed `γ_t` (its estimate needs the particles' blocked
//! share, which a `V`-weighted target cannot show); the visibility-aware kernels serve targets
//! that include `V` and are tested for invariance like the others.
//!
//! Each move kind is on its own a valid Metropolis-Hastings kernel for `π_t` (detailed balance
//! with the acceptance `α = min(1, γ(y) q(x | y) / (γ(x) q(y | x)))`, densities in solid
//! angle):
//!
//! * [`MoveKind::RandomWalk`]: `y` uniform in the spherical cap of half-angle `θ_max` about `x`;
//!   `q(y | x) = 1 / (2π (1 − cos θ_max))` on the cap is symmetric, so `α = min(1, γ(y)/γ(x))`;
//! * [`MoveKind::Environment`]: `y ~ p_env`, independent of `x`;
//!   `α = min(1, γ(y) p_env(x) / (γ(x) p_env(y)))`;
//! * [`MoveKind::Brdf`]: `y ~ p_brdf(· | wo)`; `α = min(1, γ(y) p_brdf(x) / (γ(x) p_brdf(y)))`
//!   (a failed BRDF draw, the density's missing mass, keeps `x`).
//!
//! In the visibility-aware mode the current particle has `V(x) = 1` whenever `γ(x) > 0`, so
//! `α = V(y) · min(1, a)` with `a` the unshadowed ratio: the shadow ray towards `y` is traced
//! only when the uniform `u` falls below `min(1, a)` — delayed acceptance, which saves the rays
//! of proposals that would be rejected anyway. For the independent proposals the ray is traced
//! with probability `P = max(min(1, a), floor)` instead (the decision still accepts iff
//! `u < min(1, a)` and `V(y) = 1`), so that the proposal's visibility, weighted by `1/P`, gives
//! an unbiased (Russian-roulette) term of the frame's normalising constant.
//!
//! ## References
//! A. Ghosh, A. Doucet, W. Heidrich, "Sequential Sampling for Dynamic Environment Map
//! Illumination", EGSR 2006. N. Metropolis et al. 1953; W. K. Hastings, "Monte Carlo sampling
//! methods using Markov chains and their applications", Biometrika 57, 1970. J. A. Christen,
//! C. Fox, "Markov chain Monte Carlo using an approximation", JCGS 14(4), 2005 (delayed
//! acceptance).

use super::normaliser::SharedDirections;
use crate::brdf::{Brdf, BrdfSample, ShadingBasis};
use crate::estimator::{FrameInput, SurfacePoint, visible};
use crate::frame::{EnvFrame, luminance};
use crate::sampling::env::{BATCH, EnvDistribution, EnvSample};
use crate::sampling::latlong::direction_to_texel;
use crate::sampling::rng::SampleRng;
use crate::scene::bvh::Bvh;
use glam::{Vec2, Vec3};

/// Which Metropolis-Hastings kernel moves a particle.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MoveKind {
    /// Symmetric uniform-cap perturbation about the current direction.
    RandomWalk,
    /// Independent proposal from the environment distribution of the frame.
    Environment,
    /// Independent proposal from the BRDF.
    Brdf,
}

impl MoveKind {
    /// The three kinds, in the order of [`super::KernelMix`]'s fields.
    pub const ALL: [MoveKind; 3] = [MoveKind::RandomWalk, MoveKind::Environment, MoveKind::Brdf];

    /// The position of this kind in [`Self::ALL`].
    #[inline]
    pub fn index(self) -> usize {
        match self {
            MoveKind::RandomWalk => 0,
            MoveKind::Environment => 1,
            MoveKind::Brdf => 2,
        }
    }
}

/// What is known of a particle's visibility `V(ω)`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Visibility {
    /// Not traced since the particle last moved.
    #[default]
    Unknown,
    /// The environment is visible in the particle's direction.
    Visible,
    /// The direction is blocked.
    Blocked,
}

impl Visibility {
    /// From a traced result.
    #[inline]
    pub fn from_visible(v: bool) -> Self {
        if v {
            Visibility::Visible
        } else {
            Visibility::Blocked
        }
    }

    /// `V` as a factor: 1 for visible, 0 otherwise (unknown counts as 0).
    #[inline]
    pub fn factor(self) -> f32 {
        if self == Visibility::Visible {
            1.0
        } else {
            0.0
        }
    }
}

/// One direction particle of a shading point, with the values of the current frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Particle {
    /// The world direction `ω` towards the environment (unit length).
    pub wi: Vec3,
    /// `f_r(ω → wo) cos θ` (RGB), 0 below either horizon. Static while the point is.
    pub f_cos: Vec3,
    /// `f_r cos θ · L_t(ω)` (RGB) under the frame the particle was last evaluated in.
    pub unshadowed: Vec3,
    /// `γ_t(ω)` without visibility: the luminance of `unshadowed`.
    pub target: f32,
    /// The logarithm of the particle's (normalised) importance weight.
    pub log_weight: f32,
    /// The linear index `j W + i` of the texel `wi` falls in, for the map size it was last
    /// evaluated at (saves the trigonometry of the lookup while the size does not change).
    pub texel: u32,
    /// The particle's cached visibility.
    pub visibility: Visibility,
}

impl Particle {
    /// The particle at `wi` evaluated under `input`'s environment, weight 1, visibility unknown.
    pub fn at(point: &SurfacePoint, input: &FrameInput<'_>, wi: Vec3) -> Self {
        let texels = Texels::new(input);
        let texel = texels.index(wi);
        Self::from_parts(wi, f_cos(point, wi), texels.radiance(texel), texel)
    }

    /// The particle at `wi` with `f_r cos θ = f_cos`, radiance `radiance` in texel `texel`,
    /// weight 1, visibility unknown.
    #[inline]
    pub fn from_parts(wi: Vec3, f_cos: Vec3, radiance: Vec3, texel: u32) -> Self {
        let unshadowed = f_cos * radiance;
        Particle {
            wi,
            f_cos,
            unshadowed,
            target: luminance(unshadowed),
            log_weight: 0.0,
            texel,
            visibility: Visibility::Unknown,
        }
    }

    /// The target `γ(ω)` of the given mode: unshadowed, or times the cached `V` when
    /// `visibility_aware`.
    #[inline]
    pub fn mode_target(&self, visibility_aware: bool) -> f32 {
        if visibility_aware {
            self.target * self.visibility.factor()
        } else {
            self.target
        }
    }
}

/// `f_r(wi → wo) cos θi` (RGB) at `point` for world direction `wi`, 0 below the shading or the
/// geometric horizon (the surface itself blocks those directions).
#[inline]
pub fn f_cos(point: &SurfacePoint, wi: Vec3) -> Vec3 {
    if wi.dot(point.geometric_normal) <= 0.0 {
        return Vec3::ZERO;
    }
    let local = point.basis.to_local(wi);
    if local.z <= 0.0 {
        return Vec3::ZERO;
    }
    point.material.eval(point.wo, local) * local.z
}

/// The world direction of a BRDF sample at `point` and `f_r cos θ` there (RGB), 0 below the
/// geometric horizon (the sample's own local direction is above the shading one).
#[inline]
pub fn brdf_sample_f_cos(point: &SurfacePoint, s: &BrdfSample) -> (Vec3, Vec3) {
    let wi = point.basis.to_world(s.wi);
    let f = if wi.dot(point.geometric_normal) > 0.0 {
        s.f * s.wi.z
    } else {
        Vec3::ZERO
    };
    (wi, f)
}

/// Texel lookups in one frame's map and sampling distribution by linear texel index `j W + i`.
///
/// Two kinds: the whole map with the frame's [`EnvDistribution`] ([`Texels::new`]), or the map
/// without the bright texels that the normaliser takes apart, with their radiance read as 0 and
/// the rest distribution `p'_e` ([`Texels::rest`]).
///
/// When the distribution has the map's size it was built from the map itself (the renderer
/// only resamples the sampling frame when the sizes differ), so radiance is read from the
/// distribution's own copy of the frame: a pdf lookup of the same texel then hits the same
/// cache line.
#[derive(Clone, Copy, Debug)]
pub struct Texels<'a> {
    env: &'a EnvFrame,
    width: u32,
    height: u32,
    source: Source<'a>,
}

/// Where a [`Texels`]' density comes from.
#[derive(Clone, Copy, Debug)]
enum Source<'a> {
    /// The frame's distribution; `same_size` when it has the map's size, so texel indices agree.
    Full {
        distribution: &'a EnvDistribution,
        same_size: bool,
    },
    /// The map without its bright texels.
    Rest(&'a SharedDirections),
}

/// A direction drawn from a [`Texels`]' distribution.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TexelSample {
    /// The unit direction.
    pub direction: Vec3,
    /// Its linear texel.
    pub texel: u32,
    /// Its density in solid angle.
    pub pdf: f32,
    /// The texel's radiance as the lookups read it.
    pub radiance: Vec3,
}

impl<'a> Texels<'a> {
    /// The lookups of `input`: the whole map and its distribution.
    #[inline]
    pub fn new(input: &FrameInput<'a>) -> Self {
        let distribution = input.distribution;
        let same_size = (input.env.width(), input.env.height())
            == (distribution.width(), distribution.height());
        let env = if same_size {
            distribution.frame()
        } else {
            input.env
        };
        Texels {
            env,
            width: env.width(),
            height: env.height(),
            source: Source::Full {
                distribution,
                same_size,
            },
        }
    }

    /// The lookups of `env` without the bright texels of `shared`, which must have been built
    /// from `env`.
    #[inline]
    pub fn rest(env: &'a EnvFrame, shared: &'a SharedDirections) -> Self {
        debug_assert_eq!(shared.size(), (env.width(), env.height()));
        Texels {
            env,
            width: env.width(),
            height: env.height(),
            source: Source::Rest(shared),
        }
    }

    /// The linear index of the texel that unit direction `wi` falls in.
    #[inline]
    pub fn index(&self, wi: Vec3) -> u32 {
        let (i, j) = direction_to_texel(wi, self.width, self.height);
        j * self.width + i
    }

    /// The radiance of texel `texel` (0 for a bright texel of the rest lookups).
    #[inline]
    pub fn radiance(&self, texel: u32) -> Vec3 {
        if let Source::Rest(shared) = self.source
            && shared.is_bright(texel)
        {
            return Vec3::ZERO;
        }
        self.env.texels()[texel as usize]
    }

    /// The density (solid angle) of the distribution at `wi`, which lies in texel `texel`.
    #[inline]
    pub fn pdf(&self, texel: u32, wi: Vec3) -> f32 {
        match self.source {
            Source::Full {
                distribution,
                same_size: true,
            } => distribution.texel_pdf(texel % self.width, texel / self.width),
            Source::Full { distribution, .. } => distribution.pdf(wi),
            Source::Rest(shared) => shared.rest_pdf(texel),
        }
    }

    /// A direction from the distribution for `u ∈ [0,1)²`; `None` when it is empty (the rest
    /// of a map that is all bright texels or black).
    #[inline]
    pub fn sample(&self, u: Vec2) -> Option<TexelSample> {
        match self.source {
            Source::Full {
                distribution,
                same_size,
            } => Some(self.full_sample(&distribution.sample(u), same_size)),
            Source::Rest(shared) => {
                let (direction, texel, pdf) = shared.sample_rest(u)?;
                Some(TexelSample {
                    direction,
                    texel,
                    pdf,
                    // The map's own radiance, as every particle's.
                    radiance: self.radiance(texel),
                })
            }
        }
    }

    /// A sample of the whole map's distribution as the lookups see it: its linear texel
    /// (`same_size`: the distribution's own), and the map's radiance there (the sample's when
    /// the sizes agree).
    #[inline]
    fn full_sample(&self, s: &EnvSample, same_size: bool) -> TexelSample {
        let texel = if same_size {
            s.texel.1 * self.width + s.texel.0
        } else {
            self.index(s.direction)
        };
        TexelSample {
            direction: s.direction,
            texel,
            pdf: s.pdf,
            radiance: self.radiance(texel),
        }
    }

    /// [`Self::sample`] for each of `us` (at most [`BATCH`]), into `out`: the same samples bit
    /// for bit, the whole map's table lookups and radiance loads overlapped
    /// ([`crate::sampling::env::EnvDistribution::sample_batch`]).
    #[inline]
    pub fn sample_batch(&self, us: &[Vec2], out: &mut [Option<TexelSample>]) {
        match self.source {
            Source::Full {
                distribution,
                same_size,
            } => {
                let mut drawn = [EnvSample::default(); BATCH];
                distribution.sample_batch(us, &mut drawn);
                for (o, s) in out.iter_mut().zip(&drawn[..us.len()]) {
                    *o = Some(self.full_sample(s, same_size));
                }
            }
            Source::Rest(_) => {
                for (o, &u) in out.iter_mut().zip(us) {
                    *o = self.sample(u);
                }
            }
        }
    }

    /// Whether the density is MIS-compensated (valid only together with a BRDF technique).
    #[inline]
    pub fn is_compensated(&self) -> bool {
        match self.source {
            Source::Full { distribution, .. } => distribution.is_compensated(),
            Source::Rest(_) => false,
        }
    }

    /// The map's size.
    #[inline]
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }
}

/// A direction uniform in solid angle in the spherical cap about unit `axis` whose half-angle
/// `θ_max` has `1 − cos θ_max = one_minus_cos_max`, from `u ∈ [0,1)²`:
/// `1 − cos α = u.x (1 − cos θ_max)`, `φ = 2π u.y`. The density, `1 / (2π (1 − cos θ_max))` on
/// the cap, depends only on the angle between `axis` and the result, so it is symmetric.
#[inline]
pub fn sample_cone(axis: Vec3, one_minus_cos_max: f32, u: Vec2) -> Vec3 {
    let d = u.x * one_minus_cos_max.clamp(0.0, 2.0);
    // sin²α = (1 − cos α)(1 + cos α) = d (2 − d), exact for small angles.
    let sin_a = (d * (2.0 - d)).max(0.0).sqrt();
    let (sin_p, cos_p) = (std::f32::consts::TAU * u.y).sin_cos();
    let frame = ShadingBasis::new(axis);
    frame
        .to_world(Vec3::new(sin_a * cos_p, sin_a * sin_p, 1.0 - d))
        .normalize()
}

/// What a move needs besides the particle.
#[derive(Clone, Copy, Debug)]
pub struct MoveContext<'a> {
    /// The shading point.
    pub point: &'a SurfacePoint,
    /// The frame's environment and its distribution.
    pub input: &'a FrameInput<'a>,
    /// Texel lookups of `input`.
    pub texels: Texels<'a>,
    /// The scene, for shadow rays.
    pub bvh: &'a Bvh,
    /// Whether the target includes visibility.
    pub visibility_aware: bool,
    /// `1 − cos θ_max` of the random walk's cap.
    pub walk_one_minus_cos: f32,
    /// The least probability with which an independent proposal's shadow ray is traced in the
    /// visibility-aware mode (see the module documentation).
    pub trace_floor: f32,
}

impl<'a> MoveContext<'a> {
    /// The context of moves at `point` under `input`, with a random walk of half-angle
    /// `walk_angle` radians.
    pub fn new(
        point: &'a SurfacePoint,
        input: &'a FrameInput<'a>,
        bvh: &'a Bvh,
        visibility_aware: bool,
        walk_angle: f32,
        trace_floor: f32,
    ) -> Self {
        MoveContext {
            point,
            input,
            texels: Texels::new(input),
            bvh,
            visibility_aware,
            walk_one_minus_cos: 2.0 * (0.5 * walk_angle).sin().powi(2),
            trace_floor,
        }
    }

    /// The same context with other texel lookups (the rest of the map, [`Texels::rest`]).
    pub fn with_texels(self, texels: Texels<'a>) -> Self {
        MoveContext { texels, ..self }
    }
}

/// A shadow ray traced towards a proposal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trace {
    /// Whether the environment was visible.
    pub visible: bool,
    /// The probability with which the ray was traced, given the current particle.
    pub probability: f32,
}

/// What one move proposed and decided.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MoveRecord {
    /// The kernel used.
    pub kind: MoveKind,
    /// Whether a direction was proposed at all (a BRDF draw can fail).
    pub proposed: bool,
    /// The proposed direction.
    pub wi: Vec3,
    /// The texel the proposal falls in.
    pub texel: u32,
    /// `f_r cos θ` at the proposal.
    pub f_cos: Vec3,
    /// The unshadowed target `γ_t` at the proposal.
    pub target: f32,
    /// The environment pdf of the proposal (independent kinds only, else 0).
    pub pdf_env: f32,
    /// The BRDF pdf of the proposal (independent kinds only, else 0).
    pub pdf_brdf: f32,
    /// The shadow ray traced towards the proposal, if any.
    pub trace: Option<Trace>,
    /// Whether the particle moved to the proposal.
    pub accepted: bool,
}

/// Applies one Metropolis-Hastings move of `kind` to `x` under the frame of `ctx`, drawing its
/// uniforms from `rng`, and reports what happened. `x` must carry the current frame's values
/// (its `target`, and in the visibility-aware mode a known visibility).
pub fn mh_move(
    kind: MoveKind,
    ctx: &MoveContext<'_>,
    x: &mut Particle,
    rng: &mut SampleRng,
) -> MoveRecord {
    let p = ctx.point;
    let texels = &ctx.texels;
    let mut record = MoveRecord {
        kind,
        proposed: false,
        wi: Vec3::ZERO,
        texel: 0,
        f_cos: Vec3::ZERO,
        target: 0.0,
        pdf_env: 0.0,
        pdf_brdf: 0.0,
        trace: None,
        accepted: false,
    };
    // The proposal y, its texel, f cos at y, L(y), and the ratio q(x | y) / q(y | x).
    let (y, texel_y, f_y, radiance_y, q_ratio) = match kind {
        MoveKind::RandomWalk => {
            let y = sample_cone(x.wi, ctx.walk_one_minus_cos, rng.next_vec2());
            let f = f_cos(p, y);
            let (t, l) = if f == Vec3::ZERO {
                (0, Vec3::ZERO)
            } else {
                let t = texels.index(y);
                (t, texels.radiance(t))
            };
            (y, t, f, l, 1.0)
        }
        MoveKind::Environment => {
            let Some(s) = texels.sample(rng.next_vec2()) else {
                // Nothing to propose from: the chain stays at x.
                rng.next_f32();
                return record;
            };
            let f = f_cos(p, s.direction);
            record.pdf_env = s.pdf;
            record.pdf_brdf = if f == Vec3::ZERO {
                0.0
            } else {
                p.material.pdf(p.wo, p.basis.to_local(s.direction))
            };
            let pdf_env_x = texels.pdf(x.texel, x.wi);
            (s.direction, s.texel, f, s.radiance, pdf_env_x / s.pdf)
        }
        MoveKind::Brdf => {
            let u = rng.next_vec2();
            let u_lobe = rng.next_f32();
            let Some(s) = p.material.sample(p.wo, u, u_lobe) else {
                // The draw fell into the density's missing mass: the chain stays at x.
                rng.next_f32();
                return record;
            };
            let (y, f) = brdf_sample_f_cos(p, &s);
            let t = texels.index(y);
            record.pdf_env = texels.pdf(t, y);
            record.pdf_brdf = s.pdf;
            let pdf_brdf_x = p.material.pdf(p.wo, p.basis.to_local(x.wi));
            (y, t, f, texels.radiance(t), pdf_brdf_x / s.pdf)
        }
    };
    let unshadowed = f_y * radiance_y;
    let target_y = luminance(unshadowed);
    record.proposed = true;
    record.wi = y;
    record.texel = texel_y;
    record.f_cos = f_y;
    record.target = target_y;
    let u = rng.next_f32();
    let lit = target_y > 0.0;
    if !lit {
        return record;
    }
    // The unshadowed acceptance ratio a = γ(y) q(x|y) / (γ(x) q(y|x)); +∞ from a dead state.
    let current = x.mode_target(ctx.visibility_aware);
    let ratio = if current > 0.0 {
        target_y * q_ratio / current
    } else {
        f32::INFINITY
    };
    let accept_unshadowed = u < ratio;
    let mut visibility = Visibility::Unknown;
    let accepted = if ctx.visibility_aware {
        let probability = match kind {
            MoveKind::RandomWalk => ratio.min(1.0),
            _ => ratio.min(1.0).max(ctx.trace_floor),
        };
        if u < probability {
            let v = visible(p, ctx.bvh, y);
            record.trace = Some(Trace {
                visible: v,
                probability,
            });
            visibility = Visibility::from_visible(v);
            accept_unshadowed && v
        } else {
            false
        }
    } else {
        accept_unshadowed
    };
    if accepted {
        *x = Particle {
            wi: y,
            f_cos: f_y,
            unshadowed,
            target: target_y,
            log_weight: x.log_weight,
            texel: texel_y,
            visibility,
        };
        record.accepted = true;
    }
    record
}
