use dynibl::source::video::colour;
use std::time::Instant;
#[test]
fn micro() {
    let n = 1024 * 512 * 3;
    let xs: Vec<f32> = (0..n).map(|i| (i % 1000) as f32 / 1000.0).collect();
    let t = Instant::now();
    let s: f32 = xs.iter().map(|&x| colour::pq_eotf(x)).sum();
    eprintln!("MICRO pq_eotf {:.1} ms ({s})", t.elapsed().as_secs_f64() * 1e3);
    let t = Instant::now();
    let s: f32 = xs.iter().map(|&x| colour::pq_inverse_eotf(x * 1000.0)).sum();
    eprintln!("MICRO pq_inverse {:.1} ms ({s})", t.elapsed().as_secs_f64() * 1e3);
    let t = Instant::now();
    let s: f32 = xs.iter().map(|&x| dynibl::output::tonemap::srgb_encode(x)).sum();
    eprintln!("MICRO srgb {:.1} ms ({s})", t.elapsed().as_secs_f64() * 1e3);
}
