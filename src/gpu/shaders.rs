//! The WGSL programs, embedded at compile time from the top-level `shaders/` folder.
//!
//! WGSL has no `#include`, so a [`Program`] is a list of files concatenated in order: shared
//! libraries (`rng.wgsl`, …) first, the file with the entry points last. Every file in
//! `shaders/` belongs to at least one program, and every program is parsed and validated by naga
//! in the test suite (`tests/shaders.rs`), so a broken shader fails without an adapter.

/// One WGSL file: its name in `shaders/` and its text.
pub type ShaderFile = (&'static str, &'static str);

macro_rules! shader_file {
    ($name:literal) => {
        (
            $name,
            include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/shaders/", $name)),
        )
    };
}

/// The counter-based random numbers (`src/sampling/rng.rs` ported bit for bit).
pub const RNG: ShaderFile = shader_file!("rng.wgsl");

/// Owen-scrambled Sobol' nets (`src/sampling/sobol.rs` ported bit for bit; needs [`RNG`]).
pub const SOBOL: ShaderFile = shader_file!("sobol.wgsl");

/// A WGSL module made of several files.
#[derive(Clone, Copy, Debug)]
pub struct Program {
    /// A name for labels and messages.
    pub name: &'static str,
    /// The files, in the order they are concatenated.
    pub files: &'static [ShaderFile],
}

impl Program {
    /// The module's source: the files joined, each preceded by a comment naming it.
    pub fn source(&self) -> String {
        let mut s = String::new();
        for (name, text) in self.files {
            s.push_str("// ---- ");
            s.push_str(name);
            s.push_str(" ----\n");
            s.push_str(text);
            s.push('\n');
        }
        s
    }
}

/// The random-number known-answer kernel (tests compare it with the CPU).
pub const RNG_TEST: Program = Program {
    name: "rng_test",
    files: &[RNG, shader_file!("rng_test.wgsl")],
};

/// The 8-wide BVH's closest-hit and any-hit queries (group 0).
pub const BVH: ShaderFile = shader_file!("bvh.wgsl");
/// The shading frame and ordered vector helpers.
pub const BASIS: ShaderFile = shader_file!("basis.wgsl");
/// The shading point struct.
pub const POINTS: ShaderFile = shader_file!("points.wgsl");

/// Primary hits: camera rays to shading points.
pub const PRIMARY: Program = Program {
    name: "primary",
    files: &[BVH, BASIS, POINTS, shader_file!("primary.wgsl")],
};

/// sin and cos to about an ulp (the built-ins may be off by 2^-11).
pub const MATH: ShaderFile = shader_file!("math.wgsl");
/// Environment importance sampling.
pub const ENV: ShaderFile = shader_file!("env.wgsl");
/// The glTF metallic-roughness BRDF.
pub const BRDF: ShaderFile = shader_file!("brdf.wgsl");

/// The per-frame estimators `env`, `brdf` and `mis` (`main`), and the per-sample probe of the
/// parity tests (`probe`).
pub const MIS: Program = Program {
    name: "mis",
    files: &[
        RNG,
        SOBOL,
        BVH,
        BASIS,
        POINTS,
        MATH,
        ENV,
        BRDF,
        shader_file!("mis.wgsl"),
    ],
};

/// The particle filter (`pf`), one thread per shading point.
pub const PF: Program = Program {
    name: "pf",
    files: &[
        RNG,
        BVH,
        BASIS,
        POINTS,
        MATH,
        ENV,
        BRDF,
        shader_file!("pf.wgsl"),
    ],
};

/// Every program the backend builds.
pub const PROGRAMS: &[Program] = &[RNG_TEST, PRIMARY, MIS, PF];
