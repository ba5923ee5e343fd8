//! The GPU backend against the CPU reference, on whatever adapter wgpu finds (lavapipe in CI).
//!
//! Without an adapter each test prints one skip line and passes, except under `CI=true`, where
//! a missing adapter fails the suite: CI installs lavapipe (`scripts/install-deps`), so no adapter
//! there means a broken install, not a machine without a GPU.

use dynibl::gpu::GpuContext;
use dynibl::gpu::kernels::rng_answers;
use dynibl::gpu::layout::RngQuery;
use dynibl::sampling::rng::SampleStream;
use std::sync::OnceLock;

/// One context for the whole test binary (tests run on threads; the device is shared).
fn context() -> Option<&'static GpuContext> {
    static CONTEXT: OnceLock<Option<GpuContext>> = OnceLock::new();
    let ctx = CONTEXT.get_or_init(|| match GpuContext::new() {
        Ok(ctx) => {
            eprintln!("GPU tests on {}", ctx.description());
            Some(ctx)
        }
        Err(e) => {
            if std::env::var("CI").is_ok_and(|v| v == "true") {
                panic!(
                    "CI=true but {e}: install Mesa's lavapipe (scripts/install-deps installs \
                     mesa-vulkan-drivers and libvulkan1)"
                );
            }
            None
        }
    });
    if ctx.is_none() {
        eprintln!("skipped: no GPU adapter (install mesa-vulkan-drivers for lavapipe)");
    }
    ctx.as_ref()
}

#[test]
fn rng_matches_the_cpu_bit_for_bit() {
    let Some(ctx) = context() else { return };
    // Keys around the edges of u32 and a spread of ordinary ones; dimensions across several
    // blocks of four.
    let specials = [
        0u32,
        1,
        2,
        7,
        0x7fff_ffff,
        0x8000_0000,
        u32::MAX - 1,
        u32::MAX,
    ];
    let mut queries = Vec::new();
    for (n, &a) in specials.iter().enumerate() {
        for &b in &specials[..4] {
            let key = [a, b, specials[(n + 3) % 8], specials[(n + 5) % 8]];
            for dimension in [0, 1, 2, 3, 4, 5, 7, 8, 13, 1000, u32::MAX] {
                queries.push(RngQuery {
                    key,
                    dimension,
                    ..Default::default()
                });
            }
        }
    }
    let mut x = 12345u32;
    for _ in 0..20_000 {
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            x
        };
        let key = [next() % 97, next() % 600, next(), next() % 64];
        let dimension = next() % 40;
        queries.push(RngQuery {
            key,
            dimension,
            ..Default::default()
        });
    }
    let answers = rng_answers(ctx, &queries).unwrap();
    assert_eq!(answers.len(), queries.len());
    for (q, a) in queries.iter().zip(&answers) {
        let [seed, frame, point, sample] = q.key;
        let mut s = SampleStream::new(seed, frame, point, sample).at_dimension(q.dimension);
        let bits = s.next_u32();
        let mut t = SampleStream::new(seed, frame, point, sample).at_dimension(q.dimension);
        let unit = t.next_f32();
        assert_eq!(a.bits, bits, "{q:?}");
        assert_eq!(a.unit.to_bits(), unit.to_bits(), "{q:?}");
    }
}

#[test]
fn rng_known_answers() {
    // Values of pcg4d as published (computed independently, by a separate implementation of the
    // paper's hash), so that a change on either side is caught even if both change together.
    /// `(seed, frame, point, sample, dimension)` and the 32 bits drawn there.
    type Known = ((u32, u32, u32, u32, u32), u32);
    const KNOWN: [Known; 4] = [
        ((0, 0, 0, 0, 0), 629_284_576),
        ((1, 2, 3, 4, 0), 398_085_205),
        ((1, 2, 3, 4, 5), 3_178_286_888),
        ((7, 0, 100, 3, 11), 1_999_608_231),
    ];
    let queries: Vec<RngQuery> = KNOWN
        .iter()
        .map(|&((s, f, p, k, d), _)| RngQuery {
            key: [s, f, p, k],
            dimension: d,
            ..Default::default()
        })
        .collect();
    for (&((s, f, p, k, d), bits), _) in KNOWN.iter().zip(&queries) {
        let cpu = SampleStream::new(s, f, p, k).at_dimension(d).next_u32();
        assert_eq!(cpu, bits, "CPU generator changed at {:?}", (s, f, p, k, d));
    }
    let Some(ctx) = context() else { return };
    let answers = rng_answers(ctx, &queries).unwrap();
    for (&(key, bits), a) in KNOWN.iter().zip(&answers) {
        assert_eq!(a.bits, bits, "GPU at {key:?}");
    }
}
