use dynibl::frame::Frame;
use dynibl::output::video::*;
use dynibl::source::EnvSource;
use dynibl::source::synthetic::{SyntheticConfig, SyntheticSource};
use dynibl::source::video::{VideoSource, VideoSourceOptions};
use std::time::Instant;

#[test]
fn timing() {
    let dir = tempfile::tempdir().unwrap();
    for (w, h) in [(256u32, 256u32), (1024, 512)] {
        let n = 30;
        let src = SyntheticSource::new(SyntheticConfig { width: w, height: h, frames: n, ..Default::default() }).unwrap();
        let frames: Vec<Frame> = src.into_frames().map(|f| { let f = f.unwrap(); Frame { index: f.index, time: f.time, width: w, height: h, pixels: f.texels().iter().map(|c| *c * 0.05).collect() } }).collect();
        for (codec, ext, preset) in [(VideoCodec::H264Sdr, "mp4", "medium"), (VideoCodec::H264Sdr, "mp4", "veryfast"), (VideoCodec::Hevc10Hdr10, "mp4", "medium"), (VideoCodec::Hevc10Hdr10, "mkv", "veryfast"), (VideoCodec::Ffv1, "mkv", "-")] {
            let path = dir.path().join(format!("t{w}.{preset}.{ext}"));
            let opts = VideoSinkOptions { codec, preset: preset.into(), ..Default::default() };
            let t0 = Instant::now();
            let mut s = open_sink(&path, w, h, &opts).unwrap();
            for f in &frames { s.write(f).unwrap(); }
            s.finish().unwrap();
            let enc = t0.elapsed().as_secs_f64() * 1000.0 / n as f64;
            let t1 = Instant::now();
            let mut src = VideoSource::open(&path, VideoSourceOptions::default()).unwrap();
            let mut k = 0; while let Some(_) = src.next_frame().unwrap() { k += 1; }
            assert_eq!(k, n);
            let dec = t1.elapsed().as_secs_f64() * 1000.0 / n as f64;
            eprintln!("TIMING {w}x{h} {codec:?} {preset}: encode {enc:.1} ms/frame, decode {dec:.1} ms/frame, {} KiB, CLL {:?}", std::fs::metadata(&path).unwrap().len() / 1024, s.content_light_level());
        }
    }
}
