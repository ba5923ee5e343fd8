//! A synthetic HDR environment video: the built-in stand-in for a live HDR camera.
//!
//! Each frame is an analytic lat-long environment at time `t = index / frame_rate`:
//!
//! * a clear sky, blue at the zenith and paler at the horizon, whose luminance at the zenith is
//!   the unit of radiance, brightened by an aureole around the sun;
//! * a sun disk of radius `sun_radius_deg` and luminance `sun_intensity` (10⁴–10⁵ × the
//!   zenith), moving at `sun_speed` degrees per second along a great-circle arc from its rising
//!   point; texels on the disk's rim are 16×16 supersampled, so the sun's power stays smooth as
//!   it moves;
//! * clouds: fractal value noise (five octaves over a lattice of counter-based hashes,
//!   [`crate::sampling::rng::pcg4d`]) on a plane above the camera, precomputed once as a
//!   periodic tile of 16×16 cloud sizes and drifting with the wind at `cloud_speed`; a cloud
//!   in front of the sun attenuates it by `exp(-τ·density)`, so the sun's radiance drops
//!   within a few frames when one passes;
//! * three coloured rectangular area lights near the horizon, switching on and off on fixed
//!   periods with seed-dependent phases and positions;
//! * a dim brownish ground below the horizon.
//!
//! Everything is a pure function of the configuration, the seed and the frame number, so
//! [`SyntheticSource::frame_at`] gives random access and two sources with the same
//! configuration produce identical frames. Rows are generated in parallel with rayon; nothing
//! is allocated per texel, and the static ground is computed once. A 1024×512 frame takes
//! about 8 ms on two cores (13 ms on one), against 33 ms of real time at 30 fps.

use glam::{UVec4, Vec3};
use rayon::prelude::*;
use std::f32::consts::PI;

use crate::error::{Error, Result};
use crate::frame::{EnvFrame, luminance};
use crate::sampling::rng::{pcg4d, u32_to_unit_f32};

use super::EnvSource;
use super::pattern::FrameRange;
use crate::io::MAX_TEXELS;

/// The parameters of the synthetic sky.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticConfig {
    /// Width of each frame in texels (default 1024).
    pub width: u32,
    /// Height of each frame in texels (default 512).
    pub height: u32,
    /// Frames per second (default 30).
    pub frame_rate: f64,
    /// Number of frames of [`SyntheticSource::new`] (default 120).
    pub frames: usize,
    /// Seed of the clouds and of the lights' positions and phases (default 0).
    pub seed: u32,
    /// Speed of the sun along its arc, degrees per second (default 3).
    pub sun_speed: f32,
    /// Where the sun is on its arc at `t = 0`, degrees from its rising point; 90 is the
    /// highest point, 180 the setting point (default 20).
    pub sun_start_deg: f32,
    /// Elevation of the highest point of the arc, degrees (default 60).
    pub sun_max_elevation_deg: f32,
    /// Azimuth of the rising point, degrees (0 is −Z, 90 is +X; default 100).
    pub sun_azimuth_deg: f32,
    /// Luminance of the sun disk relative to the clear sky at the zenith (default 3·10⁴).
    pub sun_intensity: f32,
    /// Angular radius of the sun disk, degrees (default 0.75).
    pub sun_radius_deg: f32,
    /// Wind speed of the cloud layer, in cloud sizes per second (default 0.3).
    pub cloud_speed: f32,
    /// Roughly the fraction of the sky covered by cloud, in `[0, 1]` (default 0.45).
    pub cloud_cover: f32,
    /// Optical depth `τ` of a full cloud for the sun: transmittance `exp(-τ·density)`
    /// (default 6).
    pub cloud_optical_depth: f32,
    /// Whether the switching area lights are present (default true).
    pub lights: bool,
    /// Luminance of a lit area light relative to the clear zenith (default 400).
    pub light_intensity: f32,
}

impl Default for SyntheticConfig {
    fn default() -> Self {
        SyntheticConfig {
            width: 1024,
            height: 512,
            frame_rate: 30.0,
            frames: 120,
            seed: 0,
            sun_speed: 3.0,
            sun_start_deg: 20.0,
            sun_max_elevation_deg: 60.0,
            sun_azimuth_deg: 100.0,
            sun_intensity: 3.0e4,
            sun_radius_deg: 0.75,
            cloud_speed: 0.3,
            cloud_cover: 0.45,
            cloud_optical_depth: 6.0,
            lights: true,
            light_intensity: 400.0,
        }
    }
}

impl SyntheticConfig {
    /// Checks every parameter's range.
    ///
    /// # Errors
    /// [`Error::Config`] naming the first parameter out of range.
    pub fn validate(&self) -> Result<()> {
        if self.width == 0
            || self.height == 0
            || self.width as u64 * self.height as u64 > MAX_TEXELS
        {
            return Err(Error::config(
                "synthetic size",
                format!(
                    "{}x{} must be at least 1x1 and at most {MAX_TEXELS} texels",
                    self.width, self.height
                ),
            ));
        }
        if !(self.frame_rate.is_finite() && self.frame_rate > 0.0) {
            return Err(Error::config(
                "frame rate",
                format!("{} must be a positive number", self.frame_rate),
            ));
        }
        if self.frames == 0 {
            return Err(Error::config("frame count", "must be at least 1"));
        }
        let finite = [
            ("sun speed", self.sun_speed),
            ("sun start", self.sun_start_deg),
            ("sun azimuth", self.sun_azimuth_deg),
            ("cloud speed", self.cloud_speed),
        ];
        for (name, v) in finite {
            if !v.is_finite() {
                return Err(Error::config(name, format!("{v} is not finite")));
            }
        }
        let ranges = [
            (
                "sun maximum elevation",
                self.sun_max_elevation_deg,
                0.0,
                90.0,
            ),
            (
                "sun intensity",
                self.sun_intensity,
                f32::MIN_POSITIVE,
                1.0e9,
            ),
            ("sun radius", self.sun_radius_deg, 1.0e-3, 45.0),
            ("cloud cover", self.cloud_cover, 0.0, 1.0),
            ("cloud optical depth", self.cloud_optical_depth, 0.0, 1.0e3),
            ("light intensity", self.light_intensity, 0.0, 1.0e9),
        ];
        for (name, v, lo, hi) in ranges {
            if !(lo..=hi).contains(&v) {
                return Err(Error::config(name, format!("{v} is outside [{lo}, {hi}]")));
            }
        }
        Ok(())
    }
}

/// Side of the value-noise lattice of hashed values.
const NOISE_SIZE: usize = 256;
/// The cloud layer is periodic: a tile of `CLOUD_TILE`² cloud sizes (lattice cells of the
/// first octave), precomputed at construction.
const CLOUD_TILE: usize = 16;
/// Samples of the precomputed cloud tile per cloud size (bilinearly interpolated).
const CLOUD_SAMPLES: usize = 64;
/// Octaves of the cloud noise.
const OCTAVES: usize = 5;
const _: () = assert!(
    CLOUD_TILE << (OCTAVES - 1) <= NOISE_SIZE,
    "the finest octave must fit the lattice"
);
/// Cloud-plane units per unit of the plane coordinates `d.xz / (d.y + 0.15)`.
const CLOUD_SCALE: f32 = 3.0;
/// Luminance of the ground relative to the clear zenith.
const GROUND_LUMINANCE: f32 = 0.12;

/// A rectangle in lat-long coordinates that is lit on part of a fixed period.
#[derive(Clone, Debug)]
struct AreaLight {
    u0: f32,
    u1: f32,
    v0: f32,
    v1: f32,
    radiance: Vec3,
    period_s: f32,
    phase: f32,
    duty: f32,
}

impl AreaLight {
    fn is_on(&self, time: f32) -> bool {
        (time / self.period_s + self.phase).rem_euclid(1.0) < self.duty
    }
}

/// A colour scaled to luminance 1.
fn unit_luminance(c: Vec3) -> Vec3 {
    c / luminance(c)
}

/// The squared chord `4 sin²(γ/2)` between two unit vectors `γ` radians apart.
fn chord2(gamma: f32) -> f32 {
    let s = (0.5 * gamma).sin();
    4.0 * s * s
}

fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Per-frame quantities shared by every texel.
struct FrameState {
    sun: Vec3,
    /// Squared chord lengths `|d − sun|² = 4 sin²(γ/2)` (accurate for small angles, unlike
    /// `1 − cos γ` in f32) of the sun radius; of the radius plus half a texel diagonal (texels
    /// farther away miss the disk); of the radius minus half a diagonal (texels nearer lie
    /// wholly on it; negative when a texel is larger than the disk).
    chord2_radius: f32,
    chord2_rim: f32,
    chord2_core: f32,
    wind: (f32, f32),
    lights_on: [bool; 3],
}

/// Value noise at `(x, y)`: the hashed lattice values at the four surrounding integer points,
/// blended with the quintic fade `6t⁵ − 15t⁴ + 10t³`. The lattice repeats every `period`
/// cells (a power of two at most `NOISE_SIZE`) and is read shifted by `shift` cells.
#[inline]
fn value_noise(lattice: &[f32], x: f32, y: f32, period: usize, shift: (usize, usize)) -> f32 {
    let (fx, fy) = (x.floor(), y.floor());
    let (tx, ty) = (x - fx, y - fy);
    let mask = period as i64 - 1;
    let (ix, iy) = ((fx as i64 & mask) as usize, (fy as i64 & mask) as usize);
    let (jx, jy) = ((ix + 1) & mask as usize, (iy + 1) & mask as usize);
    let at = |a: usize, b: usize| {
        lattice[((b + shift.1) % NOISE_SIZE) * NOISE_SIZE + (a + shift.0) % NOISE_SIZE]
    };
    let fade = |t: f32| t * t * t * (t * (t * 6.0 - 15.0) + 10.0);
    let (sx, sy) = (fade(tx), fade(ty));
    let top = at(ix, iy) + (at(jx, iy) - at(ix, iy)) * sx;
    let bottom = at(ix, jy) + (at(jx, jy) - at(ix, jy)) * sx;
    top + (bottom - top) * sy
}

/// Fractal noise in `[0, 1)`: `Σₒ 2⁻ᵒ noiseₒ(2ᵒ x, 2ᵒ y) / Σₒ 2⁻ᵒ` over `OCTAVES` octaves, octave
/// `o` on a lattice of period `CLOUD_TILE · 2ᵒ` (so the sum repeats every `CLOUD_TILE` units)
/// shifted by `offsets[o]`.
fn fbm(lattice: &[f32], offsets: &[(usize, usize); OCTAVES], x: f32, y: f32) -> f32 {
    let (mut sum, mut amplitude, mut frequency, mut period) = (0.0, 1.0, 1.0, CLOUD_TILE);
    for &shift in offsets {
        sum += amplitude * value_noise(lattice, x * frequency, y * frequency, period, shift);
        amplitude *= 0.5;
        frequency *= 2.0;
        period *= 2;
    }
    sum / (2.0 - 0.5f32.powi(OCTAVES as i32 - 1))
}

/// The synthetic HDR environment video.
#[derive(Clone)]
pub struct SyntheticSource {
    cfg: SyntheticConfig,
    frames: Vec<i64>,
    next: usize,
    /// `(sin φ, cos φ)` at column centres.
    columns: Vec<(f32, f32)>,
    /// `(sin θ, cos θ)` at row centres.
    rows: Vec<(f32, f32)>,
    /// Value-noise lattice, `NOISE_SIZE²` values in `[0, 1)`.
    noise: Vec<f32>,
    /// Fractal noise over one periodic cloud tile, `(CLOUD_TILE · CLOUD_SAMPLES)²` samples.
    cloud_tile: Vec<f32>,
    /// The clear-sky gradient at each row above the horizon.
    clear_rows: Vec<Vec3>,
    /// The first row whose centre is below the horizon.
    ground_start: usize,
    /// The static ground, rows `ground_start..height`.
    ground: Vec<Vec3>,
    lights: Vec<AreaLight>,
}

impl std::fmt::Debug for SyntheticSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SyntheticSource")
            .field("cfg", &self.cfg)
            .field("frames", &self.frames.len())
            .field("next", &self.next)
            .field("lights", &self.lights)
            .finish_non_exhaustive()
    }
}

impl SyntheticSource {
    /// The source of frames `0..cfg.frames`.
    ///
    /// # Errors
    /// [`Error::Config`] for a parameter out of range (see [`SyntheticConfig::validate`]).
    pub fn new(cfg: SyntheticConfig) -> Result<Self> {
        cfg.validate()?;
        let range = FrameRange::first_n(0, cfg.frames)?;
        Self::with_frames(cfg, range)
    }

    /// The source of the frames of `range` (frame `n` shows the sky at `n / frame_rate`
    /// seconds); `cfg.frames` is ignored.
    ///
    /// # Errors
    /// [`Error::Config`] for a parameter out of range.
    pub fn with_frames(cfg: SyntheticConfig, range: FrameRange) -> Result<Self> {
        SyntheticConfig {
            frames: cfg.frames.max(1),
            ..cfg.clone()
        }
        .validate()?;
        let (w, h) = (cfg.width as usize, cfg.height as usize);
        let columns = (0..w)
            .map(|i| {
                let phi = 2.0 * PI * (i as f32 + 0.5) / w as f32;
                phi.sin_cos()
            })
            .collect();
        let rows: Vec<(f32, f32)> = (0..h)
            .map(|j| {
                let theta = PI * (j as f32 + 0.5) / h as f32;
                theta.sin_cos()
            })
            .collect();
        let seed = cfg.seed;
        let noise = (0..NOISE_SIZE * NOISE_SIZE)
            .map(|k| {
                let (x, y) = ((k % NOISE_SIZE) as u32, (k / NOISE_SIZE) as u32);
                u32_to_unit_f32(pcg4d(UVec4::new(x, y, seed, 0x00C1_0D05)).x)
            })
            .collect();
        let noise: Vec<f32> = noise;
        let mut octave_offsets = [(0usize, 0usize); OCTAVES];
        for (o, off) in octave_offsets.iter_mut().enumerate() {
            let hsh = pcg4d(UVec4::new(o as u32, 0, seed, 0x000F_F5E7));
            *off = (hsh.x as usize % NOISE_SIZE, hsh.y as usize % NOISE_SIZE);
        }
        let side = CLOUD_TILE * CLOUD_SAMPLES;
        let mut cloud_tile = vec![0.0f32; side * side];
        cloud_tile
            .par_chunks_mut(side)
            .enumerate()
            .for_each(|(b, row)| {
                let y = b as f32 / CLOUD_SAMPLES as f32;
                for (a, out) in row.iter_mut().enumerate() {
                    *out = fbm(&noise, &octave_offsets, a as f32 / CLOUD_SAMPLES as f32, y);
                }
            });
        let lights = if cfg.lights {
            Self::make_lights(&cfg)
        } else {
            Vec::new()
        };
        let ground_start = rows
            .iter()
            .position(|&(_, cos_theta): &(f32, f32)| cos_theta < 0.0)
            .unwrap_or(h);
        // Zenith luminance 1 (the unit of radiance), paler and brighter towards the horizon:
        // clear(y) = horizon + (zenith − horizon)·√y.
        let zenith = unit_luminance(Vec3::new(0.30, 0.50, 1.00));
        let horizon = unit_luminance(Vec3::new(0.80, 0.88, 1.00)) * 2.2;
        let clear_rows = rows[..ground_start]
            .iter()
            .map(|&(_, cos_theta)| horizon + (zenith - horizon) * cos_theta.sqrt())
            .collect();
        let mut source = SyntheticSource {
            cfg,
            frames: range.to_vec(),
            next: 0,
            columns,
            rows,
            noise,
            cloud_tile,
            clear_rows,
            ground_start,
            ground: Vec::new(),
            lights,
        };
        source.ground = source.ground_rows();
        Ok(source)
    }

    fn make_lights(cfg: &SyntheticConfig) -> Vec<AreaLight> {
        let colours = [
            Vec3::new(1.0, 0.55, 0.25),
            Vec3::new(0.35, 0.55, 1.0),
            Vec3::new(0.9, 0.35, 0.9),
        ];
        let periods = [1.1f32, 1.7, 2.3];
        (0..3)
            .map(|k| {
                let hsh = pcg4d(UVec4::new(k as u32, 1, cfg.seed, 0x0019_4175));
                let r = |x: u32| u32_to_unit_f32(x);
                // Spread around the horizon, 4°–16° above it, about 7° × 5°.
                let u0 = (k as f32 / 3.0 + 0.2 * r(hsh.x)).rem_euclid(1.0);
                let elevation_deg = 4.0 + 7.0 * r(hsh.y);
                let v1 = 0.5 - elevation_deg / 180.0;
                AreaLight {
                    u0,
                    u1: u0 + 0.02,
                    v0: v1 - 0.03,
                    v1,
                    radiance: unit_luminance(colours[k]) * cfg.light_intensity,
                    period_s: periods[k],
                    phase: r(hsh.z),
                    duty: 0.5,
                }
            })
            .collect()
    }

    /// The configuration.
    pub fn config(&self) -> &SyntheticConfig {
        &self.cfg
    }

    /// The unit direction to the sun's centre at `time` seconds.
    pub fn sun_direction(&self, time: f64) -> Vec3 {
        let c = &self.cfg;
        let s = (c.sun_start_deg as f64 + c.sun_speed as f64 * time).to_radians() as f32;
        let a = c.sun_azimuth_deg.to_radians();
        let e = c.sun_max_elevation_deg.to_radians();
        // Rising point h on the horizon and the arc's highest point m, 90° apart.
        let h = Vec3::new(a.sin(), 0.0, -a.cos());
        let b = a + 0.5 * PI;
        let m = Vec3::new(b.sin() * e.cos(), e.sin(), -b.cos() * e.cos());
        (h * s.cos() + m * s.sin()).normalize()
    }

    /// Cloud density in `[0, 1]` in direction `d` at `time` seconds (0 below the horizon).
    pub fn cloud_density_at(&self, d: Vec3, time: f64) -> f32 {
        if d.y < 0.0 {
            return 0.0;
        }
        let wind = self.frame_state(time).wind;
        let k = CLOUD_SCALE / (d.y + 0.15);
        smoothstep(0.0, 0.1, d.y) * self.cloud_density(d.x * k + wind.0, d.z * k + wind.1)
    }

    /// The fraction `exp(-τ·density)` of the sun's radiance that passes the clouds in front of
    /// its centre at `time` seconds.
    pub fn sun_transmittance(&self, time: f64) -> f32 {
        let density = self.cloud_density_at(self.sun_direction(time), time);
        (-self.cfg.cloud_optical_depth * density).exp()
    }

    /// Which of the area lights are on at `time` seconds (empty without lights).
    pub fn lights_on(&self, time: f64) -> Vec<bool> {
        self.lights.iter().map(|l| l.is_on(time as f32)).collect()
    }

    /// The cloud tile's fractal noise at cloud-plane point `(x, y)`, bilinearly interpolated
    /// and repeating every `CLOUD_TILE` units.
    #[inline]
    fn cloud_noise(&self, x: f32, y: f32) -> f32 {
        let side = CLOUD_TILE * CLOUD_SAMPLES;
        let (sx, sy) = (x * CLOUD_SAMPLES as f32, y * CLOUD_SAMPLES as f32);
        let (fx, fy) = (sx.floor(), sy.floor());
        let (tx, ty) = (sx - fx, sy - fy);
        let mask = side as i64 - 1;
        let (ix, iy) = ((fx as i64 & mask) as usize, (fy as i64 & mask) as usize);
        let (jx, jy) = ((ix + 1) & mask as usize, (iy + 1) & mask as usize);
        let n = &self.cloud_tile;
        let top = n[iy * side + ix] + (n[iy * side + jx] - n[iy * side + ix]) * tx;
        let bottom = n[jy * side + ix] + (n[jy * side + jx] - n[jy * side + ix]) * tx;
        top + (bottom - top) * ty
    }

    /// Cloud density in `[0, 1]` at cloud-plane point `(x, y)`, before the horizon fade.
    #[inline]
    fn cloud_density(&self, x: f32, y: f32) -> f32 {
        let cover = self.cfg.cloud_cover;
        if cover <= 0.0 {
            return 0.0;
        }
        // fbm is mostly within [0.25, 0.75]: cover 0 puts the threshold at its top, 1 at its
        // bottom.
        let threshold = 0.75 - 0.5 * cover;
        smoothstep(threshold - 0.06, threshold + 0.06, self.cloud_noise(x, y))
    }

    fn frame_state(&self, time: f64) -> FrameState {
        let r = self.cfg.sun_radius_deg.to_radians();
        let (w, h) = (self.cfg.width as f32, self.cfg.height as f32);
        let half_diagonal = 0.5 * ((2.0 * PI / w).powi(2) + (PI / h).powi(2)).sqrt();
        let t = time as f32;
        let mut lights_on = [false; 3];
        for (on, l) in lights_on.iter_mut().zip(&self.lights) {
            *on = l.is_on(t);
        }
        // Wind blows towards −X, a little towards −Z. The layer repeats every CLOUD_TILE units
        // and (0.8, 0.6) · 5 · CLOUD_TILE is a whole number of tiles, so the drift is reduced
        // modulo 5 · CLOUD_TILE to keep f32 precision over long runs.
        let drift = (self.cfg.cloud_speed as f64 * time).rem_euclid(CLOUD_TILE as f64 * 5.0) as f32;
        FrameState {
            sun: self.sun_direction(time),
            chord2_radius: chord2(r),
            chord2_rim: chord2((r + half_diagonal).min(PI)),
            chord2_core: if r > half_diagonal {
                chord2(r - half_diagonal)
            } else {
                -1.0
            },
            wind: (-0.8 * drift, -0.6 * drift),
            lights_on,
        }
    }

    /// Fraction of the solid angle of texel `(i, j)` covered by the sun disk, by 16×16
    /// supersampling with each sample weighted by its `sin θ` (the solid-angle density).
    fn sun_coverage(&self, i: usize, j: usize, state: &FrameState) -> f32 {
        const N: usize = 16;
        let (w, h) = (self.cfg.width as f32, self.cfg.height as f32);
        let (mut inside, mut total) = (0.0f32, 0.0f32);
        for a in 0..N {
            let theta = PI * (j as f32 + (a as f32 + 0.5) / N as f32) / h;
            let (st, ct) = theta.sin_cos();
            for b in 0..N {
                let phi = 2.0 * PI * (i as f32 + (b as f32 + 0.5) / N as f32) / w;
                let (sp, cp) = phi.sin_cos();
                let d = Vec3::new(sp * st, ct, -cp * st);
                total += st;
                if (d - state.sun).length_squared() <= state.chord2_radius {
                    inside += st;
                }
            }
        }
        if total > 0.0 { inside / total } else { 0.0 }
    }

    /// Fills row `j` (above the horizon) of a frame: clear sky, aureole, clouds and sun.
    fn sky_row(&self, j: usize, row: &mut [Vec3], state: &FrameState) {
        let (sin_theta, cos_theta) = self.rows[j];
        let clear = self.clear_rows[j];
        let warm = unit_luminance(Vec3::new(1.0, 0.85, 0.65));
        let sun_radiance = unit_luminance(Vec3::new(1.0, 0.95, 0.85)) * self.cfg.sun_intensity;
        // Cloud-plane coordinates are d.xz · k; clouds fade out towards the horizon.
        let k = CLOUD_SCALE / (cos_theta + 0.15);
        let fade = smoothstep(0.0, 0.1, cos_theta);
        let cloud_grey = Vec3::splat(1.4 + 0.8 * cos_theta);
        for (i, out) in row.iter_mut().enumerate() {
            let (sin_phi, cos_phi) = self.columns[i];
            let d = Vec3::new(sin_phi * sin_theta, cos_theta, -cos_phi * sin_theta);
            // Aureole: a bright narrow glow (≈ 6°) and a wide one (≈ 30°) around the sun.
            let cos_gamma = d.dot(state.sun);
            let mut glow = 0.5 * ((cos_gamma - 1.0) / 0.15).exp();
            if cos_gamma > 1.0 - 0.006 * 25.0 {
                glow += 3.0 * ((cos_gamma - 1.0) / 0.006).exp();
            }
            let sky = clear + warm * glow;
            let density = if fade > 0.0 {
                fade * self.cloud_density(d.x * k + state.wind.0, d.z * k + state.wind.1)
            } else {
                0.0
            };
            let cloud = cloud_grey + warm * (0.6 * glow);
            let mut radiance = sky + (cloud - sky) * density;
            let sun_chord2 = (d - state.sun).length_squared();
            if sun_chord2 <= state.chord2_rim {
                let coverage = if sun_chord2 <= state.chord2_core {
                    1.0
                } else {
                    self.sun_coverage(i, j, state)
                };
                // A cloud in front of the sun attenuates it by exp(-τ·density).
                let transmittance = (-self.cfg.cloud_optical_depth * density).exp();
                radiance += sun_radiance * (coverage * transmittance);
            }
            *out = radiance;
        }
    }

    /// Adds the lit area lights that cross row `j`.
    fn light_row(&self, j: usize, row: &mut [Vec3], state: &FrameState) {
        let (w, h) = (self.cfg.width as usize, self.cfg.height as f32);
        let v = (j as f32 + 0.5) / h;
        for (l, _) in self
            .lights
            .iter()
            .zip(&state.lights_on)
            .filter(|(l, on)| **on && v >= l.v0 && v < l.v1)
        {
            // Columns whose centres (i + 0.5)/W lie in [u0, u1), wrapping around u = 1.
            let first = (l.u0 * w as f32 - 0.5).ceil().max(0.0) as usize;
            let last = (l.u1 * w as f32 - 0.5).ceil() as usize;
            for i in first..last {
                row[i % w] += l.radiance;
            }
        }
    }

    /// The static ground, rows `ground_start..height`.
    fn ground_rows(&self) -> Vec<Vec3> {
        let (w, h) = (self.cfg.width as usize, self.cfg.height as usize);
        let base = unit_luminance(Vec3::new(0.30, 0.22, 0.14)) * GROUND_LUMINANCE;
        let mut ground = vec![Vec3::ZERO; (h - self.ground_start) * w];
        ground.par_chunks_mut(w).enumerate().for_each(|(r, row)| {
            let (sin_theta, cos_theta) = self.rows[self.ground_start + r];
            // A texture on the ground plane, darker towards the nadir.
            let k = 4.0 / (0.15 - cos_theta);
            for (i, out) in row.iter_mut().enumerate() {
                let (sin_phi, cos_phi) = self.columns[i];
                let (x, z) = (sin_phi * sin_theta, -cos_phi * sin_theta);
                let texture = 0.75
                    + 0.5
                        * value_noise(&self.noise, x * k + 17.0, z * k + 41.0, NOISE_SIZE, (0, 0));
                *out = base * texture * (0.7 + 0.3 * (1.0 + cos_theta));
            }
        });
        ground
    }

    /// Frame `index`, showing the sky at `index / frame_rate` seconds (also its `time`).
    pub fn frame_at(&self, index: i64) -> EnvFrame {
        let time = index as f64 / self.cfg.frame_rate;
        let state = self.frame_state(time);
        let (w, h) = (self.cfg.width, self.cfg.height);
        let mut texels = vec![Vec3::ZERO; w as usize * h as usize];
        texels
            .par_chunks_mut(w as usize)
            .enumerate()
            .for_each(|(j, row)| {
                if j < self.ground_start {
                    self.sky_row(j, row, &state);
                } else {
                    let at = (j - self.ground_start) * row.len();
                    row.copy_from_slice(&self.ground[at..at + row.len()]);
                }
                if !self.lights.is_empty() {
                    self.light_row(j, row, &state);
                }
            });
        EnvFrame::new(index, time, w, h, texels)
    }
}

impl EnvSource for SyntheticSource {
    fn next_frame(&mut self) -> Result<Option<EnvFrame>> {
        let Some(&index) = self.frames.get(self.next) else {
            return Ok(None);
        };
        self.next += 1;
        Ok(Some(self.frame_at(index)))
    }

    fn frame_rate(&self) -> f64 {
        self.cfg.frame_rate
    }

    fn len_hint(&self) -> Option<usize> {
        Some(self.frames.len() - self.next)
    }

    fn describe(&self) -> String {
        format!(
            "synthetic sky (seed {}, {}x{}, {} frames at {} fps, sun {}x sky, {} lights)",
            self.cfg.seed,
            self.cfg.width,
            self.cfg.height,
            self.frames.len(),
            self.cfg.frame_rate,
            self.cfg.sun_intensity,
            self.lights.len()
        )
    }

    fn size(&self) -> Option<(u32, u32)> {
        Some((self.cfg.width, self.cfg.height))
    }
}
