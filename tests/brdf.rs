//! Tests of the BRDFs in `dynibl::brdf`: chi-square goodness of fit of every sampler against its
//! own density (Šidák-corrected), agreement of sampled values with `pdf`/`eval`, reciprocity,
//! normalisation, white-furnace and energy-conservation checks (quadrature against Monte Carlo),
//! and the glTF material's special cases (specular factor 0 is Lambert, metal is GGX, metallic
//! mixes linearly).
//!
//! Integrals over the hemisphere are computed by adaptive Gauss-Legendre quadrature over
//! `(φ, θ)` rectangles with the area element `sin θ dθ dφ`; cell edges always fall on bin edges
//! and on the horizon, where densities may be discontinuous.

use dynibl::brdf::ggx::MIN_ALPHA;
use dynibl::brdf::lambert::{
    invert_concentric_disk, invert_cosine_hemisphere, sample_concentric_disk,
    sample_cosine_hemisphere,
};
use dynibl::brdf::{
    Brdf, BrdfSample, Ggx, GgxDistribution, Lambert, Material, ShadingBasis, SmithForm,
};
use dynibl::sampling::rng::SampleRng;
use glam::{Vec2, Vec3};

mod common;

use common::chi_square;
use statrs::distribution::{ChiSquared, ContinuousCDF};
use std::f64::consts::{FRAC_PI_2, PI};

// ---------------------------------------------------------------------------------------------
// Helpers: directions, random numbers, quadrature.

/// The local direction at polar angle `theta` and azimuth `phi` (radians).
fn dir(theta: f64, phi: f64) -> Vec3 {
    let (st, ct) = theta.sin_cos();
    let (sp, cp) = phi.sin_cos();
    Vec3::new((st * cp) as f32, (st * sp) as f32, ct as f32)
}

/// The local direction at polar angle `theta_deg` degrees, at an azimuth off every bin edge.
fn wo_deg(theta_deg: f64) -> Vec3 {
    dir(theta_deg.to_radians(), 0.3)
}

/// A uniformly distributed direction of the upper hemisphere from two uniforms.
fn uniform_hemisphere(u: Vec2) -> Vec3 {
    let z = 1.0 - u.x; // in (0, 1]
    let r = (1.0 - z * z).max(0.0).sqrt();
    let (s, c) = (2.0 * std::f32::consts::PI * u.y).sin_cos();
    Vec3::new(r * c, r * s, z)
}

/// A uniformly distributed direction of the whole sphere.
fn uniform_sphere(u: Vec2) -> Vec3 {
    let z = 1.0 - 2.0 * u.x;
    let r = (1.0 - z * z).max(0.0).sqrt();
    let (s, c) = (2.0 * std::f32::consts::PI * u.y).sin_cos();
    Vec3::new(r * c, r * s, z)
}

/// Relative difference, safe at zero.
fn rel(a: f32, b: f32) -> f32 {
    (a - b).abs() / a.abs().max(b.abs()).max(1e-30)
}

fn rel3(a: Vec3, b: Vec3) -> f32 {
    rel(a.x, b.x).max(rel(a.y, b.y)).max(rel(a.z, b.z))
}

const GL_X: [f64; 4] = [
    -0.861_136_311_594_052_6,
    -0.339_981_043_584_856_3,
    0.339_981_043_584_856_3,
    0.861_136_311_594_052_6,
];
const GL_W: [f64; 4] = [
    0.347_854_845_137_453_8,
    0.652_145_154_862_546_1,
    0.652_145_154_862_546_1,
    0.347_854_845_137_453_8,
];

/// A rectangle `[phi0, phi1] × [th0, th1]` of the sphere in (azimuth, polar angle).
#[derive(Clone, Copy)]
struct Rect {
    phi0: f64,
    phi1: f64,
    th0: f64,
    th1: f64,
}

impl Rect {
    fn quarters(self) -> [Rect; 4] {
        let pm = 0.5 * (self.phi0 + self.phi1);
        let tm = 0.5 * (self.th0 + self.th1);
        [
            Rect {
                phi0: self.phi0,
                phi1: pm,
                th0: self.th0,
                th1: tm,
            },
            Rect {
                phi0: pm,
                phi1: self.phi1,
                th0: self.th0,
                th1: tm,
            },
            Rect {
                phi0: self.phi0,
                phi1: pm,
                th0: tm,
                th1: self.th1,
            },
            Rect {
                phi0: pm,
                phi1: self.phi1,
                th0: tm,
                th1: self.th1,
            },
        ]
    }
}

/// 4×4-point Gauss-Legendre estimate of `∫∫ f(ω) sin θ dθ dφ` over `r`.
fn gauss_rect(f: &dyn Fn(Vec3) -> f64, r: Rect) -> f64 {
    let (pc, ph) = (0.5 * (r.phi0 + r.phi1), 0.5 * (r.phi1 - r.phi0));
    let (tc, th) = (0.5 * (r.th0 + r.th1), 0.5 * (r.th1 - r.th0));
    let mut sum = 0.0;
    for (xt, wt) in GL_X.iter().zip(GL_W) {
        let theta = tc + th * xt;
        let sin_theta = theta.sin();
        for (xp, wp) in GL_X.iter().zip(GL_W) {
            let phi = pc + ph * xp;
            sum += wt * wp * sin_theta * f(dir(theta, phi));
        }
    }
    sum * ph * th
}

/// Adaptive refinement: split into quarters until they agree with the parent to `tol`
/// (absolute) or to a relative 1e-5 (above the f32 rounding noise of the integrand, which
/// does not shrink with the cell).
fn adaptive(f: &dyn Fn(Vec3) -> f64, r: Rect, whole: f64, tol: f64, depth: u32) -> f64 {
    let quarters = r.quarters();
    let parts = quarters.map(|q| gauss_rect(f, q));
    let sum: f64 = parts.iter().sum();
    let diff = (sum - whole).abs();
    if depth == 0 || diff <= tol || diff <= 1e-5 * sum.abs() {
        return sum;
    }
    quarters
        .iter()
        .zip(parts)
        .map(|(&q, p)| adaptive(f, q, p, 0.25 * tol, depth - 1))
        .sum()
}

/// `∫∫_r f(ω) dω` to an absolute tolerance of about `tol`: an initial grid of cells at most
/// 0.04 rad on a side (fine enough to see the narrowest lobe's tails), each refined adaptively.
fn integrate(f: &dyn Fn(Vec3) -> f64, r: Rect, tol: f64) -> f64 {
    let n_phi = ((r.phi1 - r.phi0) / 0.04).ceil().max(1.0) as usize;
    let n_th = ((r.th1 - r.th0) / 0.04).ceil().max(1.0) as usize;
    let cell_tol = tol / (n_phi * n_th) as f64;
    let mut total = 0.0;
    for i in 0..n_phi {
        for j in 0..n_th {
            let cell = Rect {
                phi0: r.phi0 + (r.phi1 - r.phi0) * i as f64 / n_phi as f64,
                phi1: r.phi0 + (r.phi1 - r.phi0) * (i + 1) as f64 / n_phi as f64,
                th0: r.th0 + (r.th1 - r.th0) * j as f64 / n_th as f64,
                th1: r.th0 + (r.th1 - r.th0) * (j + 1) as f64 / n_th as f64,
            };
            total += adaptive(f, cell, gauss_rect(f, cell), cell_tol, 10);
        }
    }
    total
}

const HEMISPHERE: Rect = Rect {
    phi0: 0.0,
    phi1: 2.0 * PI,
    th0: 0.0,
    th1: FRAC_PI_2,
};

/// `∫ pdf(wo, ω) dω` over the upper hemisphere.
fn pdf_integral(brdf: &dyn Brdf, wo: Vec3) -> f64 {
    integrate(&|wi| brdf.pdf(wo, wi) as f64, HEMISPHERE, 1e-6)
}

/// Directional albedo `∫ f(wo, ω) cos θ dω` per channel by quadrature.
fn albedo_quadrature(brdf: &dyn Brdf, wo: Vec3) -> [f64; 3] {
    [0, 1, 2].map(|c| integrate(&|wi| (brdf.eval(wo, wi)[c] * wi.z) as f64, HEMISPHERE, 1e-6))
}

/// Directional albedo by BRDF sampling: mean and standard error of `f cos θ / pdf` per channel
/// (0 for a failed sample).
fn albedo_mc(brdf: &dyn Brdf, wo: Vec3, n: u32, seed: u32) -> ([f64; 3], [f64; 3]) {
    let mut sum = [0.0f64; 3];
    let mut sum2 = [0.0f64; 3];
    for i in 0..n {
        let mut rng = SampleRng::new(seed, 0, i, 0);
        let u = rng.next_vec2();
        let u_lobe = rng.next_f32();
        if let Some(s) = brdf.sample(wo, u, u_lobe) {
            let w = s.f * s.wi.z / s.pdf;
            for c in 0..3 {
                sum[c] += w[c] as f64;
                sum2[c] += (w[c] as f64).powi(2);
            }
        }
    }
    let n = n as f64;
    let mean = sum.map(|s| s / n);
    let se = [0, 1, 2].map(|c| ((sum2[c] / n - mean[c] * mean[c]).max(0.0) / n).sqrt());
    (mean, se)
}

// ---------------------------------------------------------------------------------------------
// Chi-square goodness of fit.

const N_PHI: usize = 16;
const N_COS: usize = 8;

/// The bin of a direction of the upper hemisphere in (φ, cos θ).
fn bin_of(w: Vec3) -> usize {
    let mut phi = (w.y as f64).atan2(w.x as f64);
    if phi < 0.0 {
        phi += 2.0 * PI;
    }
    let i = ((phi / (2.0 * PI) * N_PHI as f64) as usize).min(N_PHI - 1);
    let j = ((w.z as f64 * N_COS as f64) as usize).min(N_COS - 1);
    j * N_PHI + i
}

/// The solid angle rectangle of bin `(i, j)`: `φ ∈ [2πi/16, 2π(i+1)/16]`,
/// `cos θ ∈ [j/8, (j+1)/8]`.
fn bin_rect(i: usize, j: usize) -> Rect {
    Rect {
        phi0: 2.0 * PI * i as f64 / N_PHI as f64,
        phi1: 2.0 * PI * (i + 1) as f64 / N_PHI as f64,
        th0: ((j + 1) as f64 / N_COS as f64).acos(),
        th1: (j as f64 / N_COS as f64).acos(),
    }
}

struct Case {
    name: String,
    brdf: Box<dyn Brdf>,
    wo: Vec3,
}

fn chi_square_cases() -> Vec<Case> {
    let mut cases = Vec::new();
    let mut add = |name: String, brdf: Box<dyn Brdf>, wo: Vec3| cases.push(Case { name, brdf, wo });
    for theta in [0.0, 50.0, 85.0] {
        add(
            format!("lambert wo={theta}°"),
            Box::new(Lambert::new(Vec3::new(0.8, 0.5, 0.2))),
            wo_deg(theta),
        );
    }
    for roughness in [0.1, 0.3, 0.6, 1.0] {
        for theta in [0.0, 45.0, 70.0, 85.0] {
            add(
                format!("ggx r={roughness} wo={theta}°"),
                Box::new(Ggx::new(roughness, Vec3::new(0.9, 0.6, 0.3))),
                wo_deg(theta),
            );
        }
    }
    let plastic = Material::dielectric(Vec3::new(0.8, 0.3, 0.1), 0.3);
    let glossy = Material::dielectric(Vec3::new(0.2, 0.6, 0.9), 0.1);
    let half_metal = Material {
        metallic: 0.5,
        roughness: 0.6,
        specular_factor: 0.7,
        specular_color: Vec3::new(1.0, 0.8, 0.5),
        base_color: Vec3::new(0.9, 0.7, 0.4),
    };
    let gold = Material::metal(Vec3::new(1.0, 0.78, 0.34), 0.3);
    for (label, m) in [
        ("plastic r=0.3", plastic),
        ("glossy r=0.1", glossy),
        ("half-metal r=0.6", half_metal),
        ("gold r=0.3", gold),
    ] {
        for theta in [30.0, 80.0] {
            add(
                format!("material {label} wo={theta}°"),
                Box::new(m),
                wo_deg(theta),
            );
        }
    }
    cases
}

/// The outcome of one goodness-of-fit test.
struct Fit {
    /// `∫ pdf` over the hemisphere by quadrature.
    total: f64,
    dof: usize,
    stat: f64,
    p_value: f64,
}

/// Draws `n` samples from `brdf` given `wo` and bins them over the hemisphere in (φ, cos θ),
/// plus one cell for failed samples; the expected counts come from quadrature of `pdf` over
/// each bin, the failure cell gets the missing mass `1 − ∫ pdf`.
fn goodness_of_fit(brdf: &dyn Brdf, wo: Vec3, n: u32, seed: u32) -> Fit {
    let mut observed = vec![0.0f64; N_PHI * N_COS + 1];
    for i in 0..n {
        let mut rng = SampleRng::new(seed, 0, i, 0);
        let u = rng.next_vec2();
        let u_lobe = rng.next_f32();
        match brdf.sample(wo, u, u_lobe) {
            Some(s) => {
                assert!(
                    s.wi.z > 0.0 && (s.wi.length() - 1.0).abs() < 1e-4,
                    "bad wi {}",
                    s.wi
                );
                observed[bin_of(s.wi)] += 1.0;
            }
            None => observed[N_PHI * N_COS] += 1.0,
        }
    }
    let mut expected = vec![0.0f64; N_PHI * N_COS + 1];
    let f = |wi: Vec3| brdf.pdf(wo, wi) as f64;
    let mut total = 0.0;
    for j in 0..N_COS {
        for i in 0..N_PHI {
            let p = integrate(&f, bin_rect(i, j), 1e-7);
            total += p;
            expected[j * N_PHI + i] = p * n as f64;
        }
    }
    expected[N_PHI * N_COS] = (1.0 - total).max(0.0) * n as f64;
    let (stat, dof) = chi_square(&observed, &expected);
    let p_value = if dof == 0 {
        1.0
    } else {
        ChiSquared::new(dof as f64).unwrap().sf(stat)
    };
    Fit {
        total,
        dof,
        stat,
        p_value,
    }
}

/// For every sampler, [`goodness_of_fit`] with 10⁵ samples, Šidák-corrected over all cases at
/// α = 0.01; also `∫ pdf ≤ 1`.
#[test]
fn sampling_matches_pdf_chi_square() {
    let cases = chi_square_cases();
    let alpha_each = 1.0 - (1.0 - 0.01f64).powf(1.0 / cases.len() as f64);
    let fits: Vec<Fit> = std::thread::scope(|scope| {
        let handles: Vec<_> = cases
            .iter()
            .enumerate()
            .map(|(k, c)| {
                scope
                    .spawn(move || goodness_of_fit(c.brdf.as_ref(), c.wo, 100_000, 1000 + k as u32))
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (c, f) in cases.iter().zip(&fits) {
        println!(
            "{:32} ∫pdf = {:.6}  chi2 = {:9.2}  dof = {:3}  p = {:.4}",
            c.name, f.total, f.stat, f.dof, f.p_value
        );
    }
    for (c, f) in cases.iter().zip(&fits) {
        let name = &c.name;
        assert!(f.total <= 1.0 + 1e-4, "{name}: ∫ pdf = {} > 1", f.total);
        assert!(
            f.dof >= 3,
            "{name}: only {} degrees of freedom: no power",
            f.dof
        );
        assert!(
            f.p_value >= alpha_each,
            "{name}: chi2 = {} with {} dof, p = {} < {alpha_each} (Šidák)",
            f.stat,
            f.dof,
            f.p_value
        );
    }
}

/// Samples from one BRDF, density reported from another.
struct Mismatched<A, B>(A, B);

impl<A: Brdf, B: Brdf> Brdf for Mismatched<A, B> {
    fn eval(&self, wo: Vec3, wi: Vec3) -> Vec3 {
        self.1.eval(wo, wi)
    }
    fn pdf(&self, wo: Vec3, wi: Vec3) -> f32 {
        self.1.pdf(wo, wi)
    }
    fn sample(&self, wo: Vec3, u: Vec2, u_lobe: f32) -> Option<BrdfSample> {
        self.0.sample(wo, u, u_lobe)
    }
}

/// The goodness-of-fit test has power: a 10 % error in roughness, or a Lambertian sampler
/// checked against a slightly different mixture, is rejected far beyond the Šidák level.
#[test]
fn chi_square_rejects_a_wrong_pdf() {
    let wrong_roughness = Mismatched(Ggx::new(0.3, Vec3::ONE), Ggx::new(0.33, Vec3::ONE));
    let fit = goodness_of_fit(&wrong_roughness, wo_deg(45.0), 100_000, 7);
    assert!(
        fit.p_value < 1e-6,
        "roughness 0.3 vs 0.33 not rejected: p = {}",
        fit.p_value
    );
    let wrong_mixture = Mismatched(
        Lambert::new(Vec3::ONE),
        Material::dielectric(Vec3::ONE, 0.5),
    );
    let fit = goodness_of_fit(&wrong_mixture, wo_deg(30.0), 100_000, 8);
    assert!(
        fit.p_value < 1e-6,
        "cosine vs mixture not rejected: p = {}",
        fit.p_value
    );
}

// ---------------------------------------------------------------------------------------------
// Point-wise properties.

/// Every kind of BRDF under test, with a label.
fn all_brdfs() -> Vec<(String, Box<dyn Brdf>)> {
    let mut v: Vec<(String, Box<dyn Brdf>)> = vec![(
        "lambert".into(),
        Box::new(Lambert::new(Vec3::new(0.7, 0.4, 0.1))),
    )];
    for r in [0.0, 0.1, 0.3, 0.6, 1.0] {
        v.push((
            format!("ggx r={r}"),
            Box::new(Ggx::new(r, Vec3::new(0.9, 0.5, 0.04))),
        ));
        v.push((
            format!("ggx-hc r={r}"),
            Box::new(Ggx::new(r, Vec3::ONE).with_smith(SmithForm::HeightCorrelated)),
        ));
        v.push((
            format!("dielectric r={r}"),
            Box::new(Material::dielectric(Vec3::new(0.8, 0.2, 0.5), r)),
        ));
        v.push((
            format!("mixed r={r}"),
            Box::new(Material {
                base_color: Vec3::new(0.3, 0.9, 0.6),
                metallic: 0.4,
                roughness: r,
                specular_factor: 0.5,
                specular_color: Vec3::new(2.0, 1.0, 0.5),
            }),
        ));
    }
    v
}

#[test]
fn sample_reports_its_own_pdf_and_value() {
    for (k, (name, brdf)) in all_brdfs().iter().enumerate() {
        let mut some = 0;
        for i in 0..4000 {
            let mut rng = SampleRng::new(77, k as u32, i, 0);
            let wo = uniform_hemisphere(rng.next_vec2());
            let u = rng.next_vec2();
            let u_lobe = rng.next_f32();
            if let Some(s) = brdf.sample(wo, u, u_lobe) {
                some += 1;
                assert!(s.wi.z > 0.0 && (s.wi.length() - 1.0).abs() < 1e-4, "{name}");
                assert!(s.pdf > 0.0 && s.pdf.is_finite(), "{name}: pdf {}", s.pdf);
                assert!(
                    rel(s.pdf, brdf.pdf(wo, s.wi)) <= 1e-6,
                    "{name}: {} vs {}",
                    s.pdf,
                    brdf.pdf(wo, s.wi)
                );
                assert!(
                    rel3(s.f, brdf.eval(wo, s.wi)) <= 1e-6,
                    "{name}: {} vs {}",
                    s.f,
                    brdf.eval(wo, s.wi)
                );
            }
        }
        assert!(some > 2000, "{name}: only {some} of 4000 samples succeeded");
    }
}

#[test]
fn reciprocal_non_negative_and_zero_below_horizon() {
    for (k, (name, brdf)) in all_brdfs().iter().enumerate() {
        for i in 0..4000 {
            let mut rng = SampleRng::new(5, k as u32, i, 0);
            let a = uniform_sphere(rng.next_vec2());
            let b = uniform_sphere(rng.next_vec2());
            let (fab, fba) = (brdf.eval(a, b), brdf.eval(b, a));
            let pdf = brdf.pdf(a, b);
            assert!(
                fab.is_finite() && fab.min_element() >= 0.0,
                "{name}: f = {fab}"
            );
            assert!(pdf.is_finite() && pdf >= 0.0, "{name}: pdf = {pdf}");
            if a.z <= 0.0 || b.z <= 0.0 {
                assert_eq!(fab, Vec3::ZERO, "{name}: below horizon");
                assert_eq!(pdf, 0.0, "{name}: below horizon");
            } else {
                assert!(
                    rel3(fab, fba) <= 1e-6,
                    "{name}: f(a,b) = {fab}, f(b,a) = {fba}"
                );
                assert!(pdf > 0.0, "{name}: zero pdf above the horizon");
            }
            if a.z <= 0.0 {
                assert!(
                    brdf.sample(a, rng.next_vec2(), 0.5).is_none(),
                    "{name}: sampled from below"
                );
            }
        }
    }
}

#[test]
fn shading_frame_is_orthonormal_and_round_trips() {
    let mut normals = vec![
        Vec3::Z,
        -Vec3::Z,
        Vec3::X,
        Vec3::Y,
        -Vec3::Y,
        Vec3::new(1e-4, 0.0, -1.0).normalize(),
        Vec3::new(0.0, 1e-6, 1.0).normalize(),
    ];
    for i in 0..2000 {
        normals.push(uniform_sphere(SampleRng::new(9, 0, i, 0).next_vec2()));
    }
    for n in normals {
        let f = ShadingBasis::new(n);
        let (t, b) = (f.tangent, f.bitangent);
        for (x, y) in [
            (t.dot(t), 1.0),
            (b.dot(b), 1.0),
            (t.dot(b), 0.0),
            (t.dot(n), 0.0),
            (b.dot(n), 0.0),
        ] {
            assert!((x - y).abs() < 1e-5, "n = {n}: {x} vs {y}");
        }
        assert!(
            (t.cross(b) - n).length() < 1e-5,
            "n = {n}: not right-handed"
        );
        assert!((f.to_local(n) - Vec3::Z).length() < 1e-5);
        let v = Vec3::new(0.3, -0.5, 0.8);
        assert!((f.to_world(f.to_local(v)) - v).length() < 1e-5);
        assert!((f.to_local(f.to_world(v)) - v).length() < 1e-5);
    }
}

#[test]
fn disk_and_cosine_warps_invert() {
    for i in 0..10_000 {
        let u = SampleRng::new(3, 0, i, 0).next_vec2();
        let p = sample_concentric_disk(u);
        assert!(p.length() <= 1.0 + 1e-6);
        assert!(
            (invert_concentric_disk(p) - u).abs().max_element() < 1e-4,
            "u = {u}"
        );
        let w = sample_cosine_hemisphere(u);
        assert!((w.length() - 1.0).abs() < 1e-5 && w.z >= 0.0);
        assert!(
            (invert_cosine_hemisphere(w) - u).abs().max_element() < 1e-4,
            "u = {u}"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Integrals.

#[test]
fn pdf_integrates_to_at_most_one() {
    let lambert = Lambert::new(Vec3::splat(0.5));
    for theta in [0.0, 60.0, 89.0] {
        let total = pdf_integral(&lambert, wo_deg(theta));
        assert!((total - 1.0).abs() < 1e-5, "lambert: {total}");
    }
    // At normal incidence wi = 2(h·z)h − z is above the horizon iff θh < 45°, and the visible
    // normals are distributed as D(h) cos θh, whose mass inside tan θh < 1 is 1 / (1 + α²).
    for r in [0.0, 0.1, 0.3, 0.6, 1.0] {
        let ggx = Ggx::new(r, Vec3::ONE);
        let alpha = ggx.distribution.alpha() as f64;
        let total = pdf_integral(&ggx, Vec3::Z);
        let exact = 1.0 / (1.0 + alpha * alpha);
        assert!(
            (total - exact).abs() < 1e-5,
            "ggx r={r}: {total} vs {exact}"
        );
    }
    // Away from normal incidence some visible normals still reflect below the horizon.
    for r in [0.3, 0.6, 1.0] {
        let ggx = Ggx::new(r, Vec3::ONE);
        for theta in [45.0, 70.0, 85.0] {
            let total = pdf_integral(&ggx, wo_deg(theta));
            assert!(
                total <= 1.0 + 1e-4 && total > 0.5,
                "ggx r={r} wo={theta}°: {total}"
            );
        }
    }
    let m = Material {
        metallic: 0.3,
        ..Material::dielectric(Vec3::splat(0.5), 0.5)
    };
    for theta in [0.0, 80.0] {
        let total = pdf_integral(&m, wo_deg(theta));
        assert!(total <= 1.0 + 1e-4 && total > 0.9, "material: {total}");
    }
}

#[test]
fn ggx_distribution_is_normalised_and_smith_consistent() {
    for alpha in [MIN_ALPHA, 0.01, 0.09, 0.36, 1.0] {
        let dist = GgxDistribution::from_alpha(alpha, SmithForm::Separable);
        // ∫ D(h) cos θh dωh = 1: projected microfacet area equals the macro surface.
        let proj = integrate(&|h| (dist.d(h) * h.z) as f64, HEMISPHERE, 1e-6);
        assert!((proj - 1.0).abs() < 1e-4, "α = {alpha}: ∫ D cos = {proj}");
        for theta in [0.0, 40.0, 80.0, 89.0] {
            let wo = wo_deg(theta);
            // ∫ D_wo(h) dωh = 1: the visible normals form a density.
            let vis = integrate(&|h| dist.visible_normal_pdf(wo, h) as f64, HEMISPHERE, 1e-6);
            assert!(
                (vis - 1.0).abs() < 2e-4,
                "α = {alpha}, wo = {theta}°: ∫ D_wo = {vis}"
            );
            // G1 = 1 / (1 + Λ), and the height-correlated G2 = 1 / (1 + Λo + Λi).
            let wi = wo_deg(theta * 0.5 + 10.0);
            assert!(rel(dist.g1(wo), 1.0 / (1.0 + dist.lambda(wo))) < 1e-5);
            let hc = GgxDistribution::from_alpha(alpha, SmithForm::HeightCorrelated);
            assert!(rel(hc.g2(wo, wi), 1.0 / (1.0 + hc.lambda(wo) + hc.lambda(wi))) < 1e-5);
            assert!(rel(dist.g2(wo, wi), dist.g1(wo) * dist.g1(wi)) < 1e-6);
            assert!(hc.g2(wo, wi) >= dist.g2(wo, wi) * (1.0 - 1e-6));
        }
    }
    // α is clamped to MIN_ALPHA (roughness 0 stays finite).
    assert_eq!(
        GgxDistribution::from_roughness(0.0, SmithForm::Separable).alpha(),
        MIN_ALPHA
    );
    assert_eq!(
        GgxDistribution::from_roughness(0.5, SmithForm::Separable).alpha(),
        0.25
    );
}

#[test]
fn lambert_white_furnace() {
    let a = Vec3::new(0.2, 0.5, 0.9);
    let lambert = Lambert::new(a);
    for theta in [0.0, 45.0, 85.0] {
        let wo = wo_deg(theta);
        let q = albedo_quadrature(&lambert, wo);
        let (mc, se) = albedo_mc(&lambert, wo, 20_000, 11);
        // Uniform hemisphere sampling (pdf 1/2π) has non-zero variance: a 4σ test.
        let n = 50_000;
        let (mut sum, mut sum2) = ([0.0f64; 3], [0.0f64; 3]);
        for i in 0..n {
            let wi = uniform_hemisphere(SampleRng::new(12, 0, i, 0).next_vec2());
            let w = lambert.eval(wo, wi) * wi.z * (2.0 * std::f32::consts::PI);
            for c in 0..3 {
                sum[c] += w[c] as f64;
                sum2[c] += (w[c] as f64).powi(2);
            }
        }
        for c in 0..3 {
            assert!(
                (q[c] - a[c] as f64).abs() < 1e-5,
                "quadrature {} vs {}",
                q[c],
                a[c]
            );
            // With cosine sampling every weight is exactly the albedo.
            assert!(
                (mc[c] - a[c] as f64).abs() < 1e-5 && se[c] < 1e-6,
                "cosine MC {} ± {}",
                mc[c],
                se[c]
            );
            let mean = sum[c] / n as f64;
            let sigma = ((sum2[c] / n as f64 - mean * mean) / n as f64).sqrt();
            assert!(
                sigma > 0.0 && (mean - a[c] as f64).abs() < 4.0 * sigma,
                "uniform MC {mean} ± {sigma} vs {}",
                a[c]
            );
        }
    }
}

/// GGX with F0 = 1: the directional albedo by quadrature and by VNDF sampling agree, never
/// exceed 1, are ≥ 0.99 for α = 0.01, and fall monotonically with roughness at normal
/// incidence (single-scattering loss). Prints the table.
#[test]
fn ggx_energy_conservation_table() {
    let roughnesses = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0];
    let angles = [0.0, 45.0, 70.0, 85.0];
    println!("GGX F0 = 1 directional albedo (quadrature; MC ± σ where checked)");
    for smith in [SmithForm::Separable, SmithForm::HeightCorrelated] {
        let mut normal_incidence = Vec::new();
        for (ri, &r) in roughnesses.iter().enumerate() {
            let ggx = Ggx::new(r, Vec3::ONE).with_smith(smith);
            let mut row = format!("{smith:?} r={r:.1} α={:.2}:", r * r);
            for (ai, &theta) in angles.iter().enumerate() {
                let wo = wo_deg(theta);
                let q = integrate(&|wi| (ggx.eval(wo, wi).x * wi.z) as f64, HEMISPHERE, 1e-6);
                row += &format!("  {theta}°: {q:.4}");
                assert!(q <= 1.0 + 1e-4, "{row}: albedo above 1");
                if [0.1, 0.3, 0.6, 1.0].contains(&r) {
                    let (mc, se) = albedo_mc(&ggx, wo, 40_000, 100 + (ri * 10 + ai) as u32);
                    row += &format!(" (MC {:.4}±{:.4})", mc[0], se[0]);
                    assert!(
                        (mc[0] - q).abs() <= 4.0 * se[0] + 1e-4,
                        "{row}: MC {} ± {} vs quadrature {q}",
                        mc[0],
                        se[0]
                    );
                }
                if theta == 0.0 {
                    normal_incidence.push(q);
                }
            }
            println!("{row}");
        }
        assert!(
            normal_incidence[0] >= 0.99,
            "{smith:?}: albedo at α = 0.01 is {}",
            normal_incidence[0]
        );
        for w in normal_incidence.windows(2) {
            assert!(
                w[1] <= w[0] + 1e-5,
                "{smith:?}: albedo rises with roughness: {normal_incidence:?}"
            );
        }
        // At normal incidence with α = 1, D = 1/π, the visible normals are cosine-distributed,
        // wi stays above the horizon for θh < 45° and G₂ = G₁(wi) = 2 cos θi / (1 + cos θi):
        // the albedo is ∫₀^{π/4} 2 tan θ cos 2θ dθ = 1 − ln 2 for both Smith forms.
        let exact = 1.0 - std::f64::consts::LN_2;
        let measured = normal_incidence[roughnesses.len() - 1];
        assert!(
            (measured - exact).abs() < 1e-4,
            "{smith:?}: α = 1 albedo {measured} vs 1 − ln 2"
        );
    }
}

/// The glTF material's albedo by quadrature and by its lobe-mixture sampling agree; metals and
/// dielectrics at normal incidence reflect at most all the light. Prints the table.
#[test]
fn material_albedo_quadrature_matches_sampling() {
    let materials = [
        Material::dielectric(Vec3::ONE, 0.3),
        Material::dielectric(Vec3::new(0.8, 0.3, 0.1), 0.1),
        Material {
            metallic: 0.5,
            ..Material::dielectric(Vec3::new(0.9, 0.7, 0.4), 0.6)
        },
        Material::metal(Vec3::new(1.0, 0.78, 0.34), 0.5),
    ];
    for (k, m) in materials.iter().enumerate() {
        for theta in [0.0, 60.0, 85.0] {
            let wo = wo_deg(theta);
            let q = albedo_quadrature(m, wo);
            let (mc, se) = albedo_mc(m, wo, 40_000, 500 + k as u32 * 10 + theta as u32);
            println!("{m:?} wo={theta}°: quadrature {q:.4?}, MC {mc:.4?} ± {se:.4?}");
            for c in 0..3 {
                // Metals (GGX alone) never gain energy; the glTF dielectric mix does at oblique
                // incidence (see `Material`), but not at normal incidence.
                if m.metallic == 1.0 || theta == 0.0 {
                    assert!(q[c] <= 1.0 + 1e-4, "{m:?} wo={theta}°: albedo {}", q[c]);
                }
                assert!(
                    (mc[c] - q[c]).abs() <= 4.0 * se[c] + 1e-4,
                    "{m:?} wo={theta}° channel {c}: MC {} ± {} vs {}",
                    mc[c],
                    se[c],
                    q[c]
                );
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The glTF material's special cases.

#[test]
fn specular_factor_zero_dielectric_is_exactly_lambert() {
    let albedo = Vec3::new(0.6, 0.3, 0.9);
    let lambert = Lambert::new(albedo);
    for roughness in [0.0, 0.2, 0.7, 1.0] {
        let m = Material {
            base_color: albedo,
            metallic: 0.0,
            roughness,
            specular_factor: 0.0,
            specular_color: Vec3::new(3.0, 0.5, 1.0),
        };
        for mat in [m, Material::lambert(albedo)] {
            for i in 0..5000 {
                let mut rng = SampleRng::new(21, 0, i, 0);
                let wo = uniform_sphere(rng.next_vec2());
                let wi = uniform_sphere(rng.next_vec2());
                assert_eq!(mat.eval(wo, wi), lambert.eval(wo, wi));
                assert_eq!(mat.pdf(wo, wi), lambert.pdf(wo, wi));
                let (u, u_lobe) = (rng.next_vec2(), rng.next_f32());
                assert_eq!(mat.sample(wo, u, u_lobe), lambert.sample(wo, u, u_lobe));
            }
        }
    }
}

#[test]
fn metal_is_ggx_and_metallic_mixes_linearly() {
    let color = Vec3::new(0.95, 0.64, 0.54);
    for roughness in [0.1, 0.4, 1.0] {
        let metal = Material::metal(color, roughness);
        let ggx = Ggx::new(roughness, color);
        let dielectric = Material::dielectric(color, roughness);
        let half = Material {
            metallic: 0.5,
            ..dielectric
        };
        for i in 0..5000 {
            let mut rng = SampleRng::new(31, 0, i, 0);
            let wo = uniform_hemisphere(rng.next_vec2());
            let wi = uniform_hemisphere(rng.next_vec2());
            assert!(rel3(metal.eval(wo, wi), ggx.eval(wo, wi)) <= 1e-6);
            assert!(rel(metal.pdf(wo, wi), ggx.pdf(wo, wi)) <= 1e-6);
            let mix = 0.5 * dielectric.eval(wo, wi) + 0.5 * metal.eval(wo, wi);
            assert!(
                rel3(half.eval(wo, wi), mix) <= 1e-5,
                "{} vs {mix}",
                half.eval(wo, wi)
            );
        }
    }
    // At normal incidence the dielectric's specular reflectance is 0.04 · color · factor.
    let m = Material {
        specular_factor: 0.5,
        specular_color: Vec3::new(1.0, 0.5, 2.0),
        ..Material::dielectric(Vec3::ZERO, 0.05)
    };
    let q = albedo_quadrature(&m, Vec3::Z);
    for (c, expected) in [0.02, 0.01, 0.04].into_iter().enumerate() {
        assert!(
            (q[c] - expected).abs() < 0.002,
            "channel {c}: {} vs {expected}",
            q[c]
        );
    }
}
