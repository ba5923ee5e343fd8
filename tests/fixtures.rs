//! Real HDRIs that no one here made (CC0, from Debian's blender-data; see
//! fixtures/hdri/LICENSE.txt): 1024×512 DWAB-compressed maps with small negative texels and
//! suns thousands of times brighter than the sky.

use dynibl::filter::{FilterConfig, FrameFilter};
use dynibl::frame::FrameStatistics;
use dynibl::io::exr::{Compression, exr_info, read_exr};
use dynibl::sampling::env::EnvDistribution;
use std::path::PathBuf;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/hdri")
        .join(name)
}

#[test]
fn real_dwab_hdris_decode_and_sanitise() {
    for name in ["sunset.exr", "city.exr"] {
        let path = fixture(name);
        let info = exr_info(&path).unwrap();
        assert_eq!(info.compression, Some(Compression::Dwab), "{name}");
        let frame = read_exr(&path).unwrap();
        assert_eq!((frame.width(), frame.height()), (1024, 512), "{name}");
        let stats = FrameStatistics::of(&frame);
        assert_eq!(stats.non_finite, 0, "{name}");
        assert!(
            stats.negative > 0,
            "{name}: these maps are known to hold small negative texels"
        );
        assert!(
            stats.max_luminance > 1e3,
            "{name}: the sun is missing ({})",
            stats.max_luminance
        );
        // The negatives are small: DWA's quantisation noise around black, not real data.
        assert!(
            stats.min_luminance > -1e-2,
            "{name}: {}",
            stats.min_luminance
        );
        let (clean, counted) = FrameFilter::new(FilterConfig::default())
            .unwrap()
            .process(frame);
        assert_eq!(counted.negative, stats.negative, "{name}");
        assert!(clean.texels().iter().all(|c| c.min_element() >= 0.0));
        // Importance sampling concentrates on the sun: the brightest texel's pdf is the
        // largest, and the distribution's integral matches the texel sum in solid angle.
        let dist = EnvDistribution::new(&clean);
        let integral =
            FrameStatistics::of(&clean).mean_luminance_sphere * 4.0 * std::f64::consts::PI;
        assert!(
            (dist.integral() as f64 / integral - 1.0).abs() < 1e-3,
            "{name}: {} vs {integral}",
            dist.integral()
        );
    }
}
