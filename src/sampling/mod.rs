//! Importance sampling over the sphere of directions.
//!
//! * [`latlong`]: the fixed mapping between directions, lat-long coordinates and texels.
//! * [`rng`]: counter-based random numbers keyed by (seed, frame, pixel, particle, dimension).
//! * [`distribution`]: piecewise-constant 1-D and 2-D distributions in pbrt's triad form
//!   (sample, pdf, invert) with binary-search sampling.
//! * [`alias`]: O(1) alias-table samplers over the same piecewise-constant functions.
//! * [`sobol`]: Owen-scrambled Sobol' nets, the stratified light samples of a pixel.
//! * [`env`](mod@env): the luminance-weighted environment distribution with its pdf in solid angle,
//!   and the MIS-compensated variant.
//! * [`cosine`]: the environment's luminance times a bound on the cosine at each cell of
//!   shading normals (`--env-cosine`).
//!
//! This module does no I/O.

pub mod alias;
pub mod cosine;
pub mod distribution;
pub mod env;
pub mod latlong;
pub mod rng;
pub mod sobol;
