//! Hostile and misleading input: glTF buffers and images that are devices or symbolic links
//! out of the scene's folder, stale or colliding evaluation caches, meaningless flags, images
//! whose extension lies, radiance that overflows the estimators, messages that say what is
//! wrong in the user's terms, empty standard input, and a short bounded fuzzing run over the
//! committed corpus.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

mod common;

use dynibl::io::exr::{ExrWriteOptions, read_exr, write_exr};
use dynibl::io::hdr::{read_hdr, write_hdr};
use dynibl::io::read_image;
use dynibl::scene::{LoadOptions, Scene};
use dynibl::source::EnvSource;
use dynibl::source::animated::{AnimatedImage, AnimationConfig};
use dynibl::source::stream::PfmStream;
use dynibl::{EnvFrame, Error};
use exr::prelude::{
    AnyChannel, AnyChannels, Blocks, Encoding, FlatSamples, Image, Layer, LayerAttributes,
    LineOrder, SmallVec, WritableImage,
};
use glam::Vec3;

fn dynibl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dynibl"))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("the dynibl binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Runs `f` on a thread and waits at most `secs` for it, so a read that blocks (a FIFO) or
/// never ends (a device) fails the test instead of hanging it.
fn within<T: Send + 'static>(secs: u64, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    match rx.recv_timeout(Duration::from_secs(secs)) {
        Ok(value) => value,
        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
            panic!("did not finish within {secs} s")
        }
        Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => panic!("panicked"),
    }
}

// ---------------------------------------------------------------------------------------------
// glTF: buffers and images confined to the scene's folder, regular files only
// ---------------------------------------------------------------------------------------------

/// One triangle's positions: 36 bytes of f32.
fn triangle_bin() -> Vec<u8> {
    [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect()
}

/// A one-triangle glTF whose buffer is `buffer_uri` of `byte_length` bytes, with a
/// base-colour texture from `image_uri` when given.
fn triangle_gltf(buffer_uri: &str, byte_length: usize, image_uri: Option<&str>) -> String {
    let (material, textures) = match image_uri {
        Some(uri) => (
            r#", "material": 0"#.to_string(),
            format!(
                r#""materials": [{{"pbrMetallicRoughness": {{"baseColorTexture": {{"index": 0}}}}}}],
  "textures": [{{"source": 0}}],
  "images": [{{"uri": "{uri}"}}],"#
            ),
        ),
        None => (String::new(), String::new()),
    };
    format!(
        r#"{{
  "asset": {{"version": "2.0"}},
  "scenes": [{{"nodes": [0]}}],
  "nodes": [{{"mesh": 0}}],
  "meshes": [{{"primitives": [{{"attributes": {{"POSITION": 0}}{material}}}]}}],
  {textures}
  "accessors": [{{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                 "min": [0, 0, 0], "max": [1, 1, 0]}}],
  "bufferViews": [{{"buffer": 0, "byteOffset": 0, "byteLength": 36}}],
  "buffers": [{{"uri": "{buffer_uri}", "byteLength": {byte_length}}}]
}}"#
    )
}

/// A 1×1 PNG.
fn png() -> Vec<u8> {
    let img = image::RgbImage::from_raw(1, 1, vec![200, 100, 50]).unwrap();
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

fn load_scene(path: &Path) -> dynibl::Result<Scene> {
    Scene::load(path.to_str().unwrap(), &LoadOptions::default())
}

/// Loads the scene (within 20 s) expecting an [`Error::InvalidFile`] naming it whose reason
/// contains every one of `needles`.
fn assert_refused(path: &Path, needles: &[&str]) {
    let p = path.to_path_buf();
    let result = within(20, move || load_scene(&p).map(|_| ()));
    match result {
        Err(Error::InvalidFile {
            path: at, reason, ..
        }) => {
            assert_eq!(at, path, "{reason}");
            for needle in needles {
                assert!(reason.contains(needle), "`{reason}` should say `{needle}`");
            }
        }
        Err(e) => panic!("{}: expected InvalidFile, got {e}", path.display()),
        Ok(()) => panic!("{}: accepted", path.display()),
    }
}

fn symlink(target: impl AsRef<Path>, link: impl AsRef<Path>) {
    std::os::unix::fs::symlink(target, link).unwrap();
}

#[test]
fn gltf_buffers_are_read_to_their_byte_length_and_dev_zero_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    symlink("/dev/zero", dir.path().join("zero.bin"));
    let scene = dir.path().join("zero.gltf");
    std::fs::write(&scene, triangle_gltf("zero.bin", 840, None)).unwrap();
    assert_refused(
        &scene,
        &["buffer 0", "zero.bin", "outside the scene's folder"],
    );

    // A regular file is read only to byteLength: 36 bytes of triangle, then 8 MiB unused.
    let mut bytes = triangle_bin();
    bytes.resize(36 + (8 << 20), 0xAB);
    std::fs::write(dir.path().join("big.bin"), &bytes).unwrap();
    let big = dir.path().join("big.gltf");
    std::fs::write(&big, triangle_gltf("big.bin", 36, None)).unwrap();
    assert_eq!(load_scene(&big).unwrap().mesh().len(), 1);
    // Shorter than byteLength: refused, naming both lengths.
    std::fs::write(dir.path().join("short.bin"), &triangle_bin()[..20]).unwrap();
    let short = dir.path().join("short.gltf");
    std::fs::write(&short, triangle_gltf("short.bin", 36, None)).unwrap();
    assert_refused(&short, &["20 bytes", "byteLength 36"]);
}

#[test]
fn gltf_buffer_that_is_a_fifo_is_refused_without_blocking() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("pipe.bin");
    let made = Command::new("mkfifo").arg(&fifo).status();
    if !made.is_ok_and(|s| s.success()) {
        eprintln!("mkfifo is not available; skipping");
        return;
    }
    let scene = dir.path().join("pipe.gltf");
    std::fs::write(&scene, triangle_gltf("pipe.bin", 36, None)).unwrap();
    assert_refused(&scene, &["buffer 0", "not a regular file"]);
    // The scene file itself, too.
    let scene_fifo = dir.path().join("scene-pipe.gltf");
    Command::new("mkfifo").arg(&scene_fifo).status().unwrap();
    assert_refused(&scene_fifo, &["not a regular file"]);
}

#[test]
fn gltf_symlinks_out_of_the_folder_are_refused_and_inside_it_followed() {
    let root = tempfile::tempdir().unwrap();
    let scene_dir = root.path().join("scene");
    let outside = root.path().join("outside");
    std::fs::create_dir_all(&scene_dir).unwrap();
    std::fs::create_dir_all(&outside).unwrap();
    std::fs::write(outside.join("t.bin"), triangle_bin()).unwrap();
    std::fs::write(outside.join("t.png"), png()).unwrap();
    std::fs::write(scene_dir.join("t.bin"), triangle_bin()).unwrap();

    // A linked file: to /etc/passwd and to a real buffer outside.
    symlink("/etc/passwd", scene_dir.join("link.bin"));
    let passwd = scene_dir.join("passwd.gltf");
    std::fs::write(&passwd, triangle_gltf("link.bin", 36, None)).unwrap();
    assert_refused(
        &passwd,
        &[
            "buffer 0",
            "link.bin",
            "/etc/passwd",
            "outside the scene's folder",
        ],
    );
    symlink(outside.join("t.bin"), scene_dir.join("out.bin"));
    let linked_file = scene_dir.join("file.gltf");
    std::fs::write(&linked_file, triangle_gltf("out.bin", 36, None)).unwrap();
    assert_refused(&linked_file, &["outside the scene's folder"]);

    // A linked folder.
    symlink(&outside, scene_dir.join("sub"));
    let linked_dir = scene_dir.join("folder.gltf");
    std::fs::write(&linked_dir, triangle_gltf("sub/t.bin", 36, None)).unwrap();
    assert_refused(&linked_dir, &["outside the scene's folder"]);

    // An image through a linked file and through a linked folder.
    symlink(outside.join("t.png"), scene_dir.join("out.png"));
    let image = scene_dir.join("image.gltf");
    std::fs::write(&image, triangle_gltf("t.bin", 36, Some("out.png"))).unwrap();
    assert_refused(&image, &["image 0", "outside the scene's folder"]);
    let image_dir = scene_dir.join("image-dir.gltf");
    std::fs::write(&image_dir, triangle_gltf("t.bin", 36, Some("sub/t.png"))).unwrap();
    assert_refused(&image_dir, &["image 0", "outside the scene's folder"]);

    // The textual refusals stay.
    let dotdot = scene_dir.join("dotdot.gltf");
    std::fs::write(&dotdot, triangle_gltf("../outside/t.bin", 36, None)).unwrap();
    assert_refused(&dotdot, &["escapes"]);
    let file_uri = scene_dir.join("file-uri.gltf");
    std::fs::write(&file_uri, triangle_gltf("file:///etc/passwd", 36, None)).unwrap();
    assert_refused(&file_uri, &["absolute"]);
    let absolute = scene_dir.join("absolute.gltf");
    std::fs::write(&absolute, triangle_gltf("/etc/passwd", 36, None)).unwrap();
    assert_refused(&absolute, &["absolute"]);

    gltf_symlinks_inside_the_folder_are_followed();
}

/// Links that stay inside the scene's folder still work (called by the test above).
fn gltf_symlinks_inside_the_folder_are_followed() {
    let root = tempfile::tempdir().unwrap();
    let real = root.path().join("real");
    std::fs::create_dir_all(real.join("data")).unwrap();
    std::fs::write(real.join("data/t.bin"), triangle_bin()).unwrap();
    std::fs::write(real.join("data/t.png"), png()).unwrap();
    // A link to a file and a link to a folder, both inside the scene's folder.
    symlink("data/t.bin", real.join("alias.bin"));
    symlink("data", real.join("more"));
    std::fs::write(
        real.join("s.gltf"),
        triangle_gltf("alias.bin", 36, Some("more/t.png")),
    )
    .unwrap();
    assert_eq!(load_scene(&real.join("s.gltf")).unwrap().mesh().len(), 1);
    // The scene's folder itself reached through a link.
    symlink(&real, root.path().join("linked"));
    let via_link = root.path().join("linked/s.gltf");
    let scene = load_scene(&via_link).unwrap();
    assert_eq!(scene.mesh().len(), 1);
    assert_eq!(scene.textures().len(), 1);
}

// ---------------------------------------------------------------------------------------------
// Images: the label from the contents, radiance that overflows, messages in the user's terms
// ---------------------------------------------------------------------------------------------

/// A small smooth frame of radiance 0.5–2.
fn small_frame(w: u32, h: u32) -> EnvFrame {
    let texels = (0..w * h)
        .map(|k| Vec3::splat(0.5 + (k % 7) as f32 / 4.0))
        .collect();
    EnvFrame::new(0, 0.0, w, h, texels)
}

#[test]
fn info_labels_the_format_from_the_contents_not_the_extension() {
    let dir = tempfile::tempdir().unwrap();
    let exr_as_png = dir.path().join("g.png");
    write_exr(&exr_as_png, &small_frame(8, 4), &ExrWriteOptions::default()).unwrap();
    let o = dynibl(&["info", exr_as_png.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert!(text.contains("OpenEXR, zip compression"), "{text}");
    assert!(text.contains("B:float G:float R:float"), "{text}");
    assert!(!text.contains("Radiance"), "{text}");

    let hdr_as_exr = dir.path().join("h.exr");
    write_hdr(&hdr_as_exr, &small_frame(8, 4)).unwrap();
    let o = dynibl(&["info", hdr_as_exr.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("Radiance RGBE"), "{}", stdout(&o));
}

/// A frame with one texel of `value` at column 3, row 1.
fn frame_with(value: f32) -> EnvFrame {
    let mut f = small_frame(8, 4);
    f.texels_mut()[8 + 3] = Vec3::new(value, 1.0, 1.0);
    f
}

#[test]
fn radiance_that_would_overflow_is_refused_naming_file_frame_and_texel() {
    let dir = tempfile::tempdir().unwrap();
    // 3·10³⁸ is a finite f32: the filter keeps it, and the estimators' sums overflow.
    let hot = dir.path().join("hot.exr");
    write_exr(&hot, &frame_with(3e38), &ExrWriteOptions::default()).unwrap();
    match read_exr(&hot) {
        Err(Error::InvalidFile { path, reason, .. }) => {
            assert_eq!(path, hot);
            assert!(reason.contains("texel (3, 1)"), "{reason}");
            assert!(reason.contains("1e30"), "{reason}");
        }
        other => panic!("expected InvalidFile, got {:?}", other.map(|_| ())),
    }
    // Through the command line: exit 1, the file named, nothing rendered.
    let out = dir.path().join("r.%04d.exr");
    let o = dynibl(&[
        "render",
        "--env",
        hot.to_str().unwrap(),
        "--frames",
        "0-1",
        "--size",
        "8x8",
        "-o",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("hot.exr"), "{}", stderr(&o));
    assert!(!dir.path().join("r.0000.exr").exists());

    // In a sequence the frame is named.
    let seq = dir.path().join("s.%04d.exr");
    for n in 0..3 {
        let f = if n == 2 {
            frame_with(1e35)
        } else {
            small_frame(8, 4)
        };
        write_exr(
            dir.path().join(format!("s.{n:04}.exr")),
            &f,
            &Default::default(),
        )
        .unwrap();
    }
    let o = dynibl(&[
        "render",
        "--env",
        seq.to_str().unwrap(),
        "--size",
        "8x8",
        "-o",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("s.0002.exr (frame 2)"),
        "{}",
        stderr(&o)
    );

    // A Radiance file and a PFM stream, frame 1 of it.
    let hot_hdr = dir.path().join("hot.hdr");
    write_hdr(&hot_hdr, &frame_with(1e35)).unwrap();
    let e = read_hdr(&hot_hdr).unwrap_err().to_string();
    assert!(e.contains("hot.hdr") && e.contains("texel (3, 1)"), "{e}");
    let mut pfm = Vec::new();
    for value in [1.0f32, 3e38] {
        pfm.extend(b"PF\n2 1\n-1\n");
        for v in [1.0, 1.0, 1.0, value, 1.0, 1.0] {
            pfm.extend(f32::to_le_bytes(v));
        }
    }
    let mut s = PfmStream::new(std::io::Cursor::new(pfm), "<stdin>", 30.0).unwrap();
    assert!(s.next_frame().unwrap().is_some());
    let e = s.next_frame().unwrap_err().to_string();
    assert!(
        e.contains("<stdin> (frame 1)") && e.contains("texel (1, 0)"),
        "{e}"
    );

    // The largest accepted value stays finite in the render; an exposure ramp may not push
    // an image past the limit.
    let bright = dir.path().join("bright.exr");
    write_exr(&bright, &frame_with(1e30), &ExrWriteOptions::default()).unwrap();
    let o = dynibl(&[
        "render",
        "--env",
        bright.to_str().unwrap(),
        "--frames",
        "0-0",
        "--size",
        "8x8",
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rendered = read_exr(dir.path().join("r.0000.exr")).unwrap();
    assert!(rendered.texels().iter().all(|t| t.is_finite()));
    let ramp = AnimatedImage::new(
        frame_with(1e29),
        AnimationConfig {
            rotation_deg_per_s: 0.0,
            exposure_ev: (0.0, 8.0),
            frames: "0-1".parse().unwrap(),
            frame_rate: 30.0,
        },
        "bright.exr",
    );
    let Err(e) = ramp else {
        panic!("an exposure ramp past the limit is accepted")
    };
    let e = e.to_string();
    assert!(e.contains("bright.exr") && e.contains("exposure"), "{e}");
}

/// Writes one part with the given channels through the exr crate.
fn write_channels(path: &Path, size: (usize, usize), channels: Vec<AnyChannel<FlatSamples>>) {
    let layer = Layer::new(
        size,
        LayerAttributes::named("test"),
        Encoding {
            compression: exr::compression::Compression::ZIP16,
            blocks: Blocks::ScanLines,
            line_order: LineOrder::Increasing,
        },
        AnyChannels::sort(SmallVec::from_vec(channels)),
    );
    Image::from_layer(layer).write().to_file(path).unwrap();
}

/// The byte where an EXR file's offset table starts: after the 8-byte magic and version, the
/// header's attributes (name, type, size, value) and its terminating NUL.
fn offset_table_start(bytes: &[u8]) -> usize {
    let mut at = 8;
    while bytes[at] != 0 {
        let name_end = at + bytes[at..].iter().position(|&b| b == 0).unwrap();
        let type_end = name_end + 1 + bytes[name_end + 1..].iter().position(|&b| b == 0).unwrap();
        let size = u32::from_le_bytes(bytes[type_end + 1..type_end + 5].try_into().unwrap());
        at = type_end + 5 + size as usize;
    }
    at + 1
}

/// `dynibl info PATH`'s error message (the command must fail with exit 1).
fn info_error(path: &Path) -> String {
    let o = dynibl(&["info", path.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1), "{}", stdout(&o));
    stderr(&o)
}

#[test]
fn broken_images_get_messages_that_say_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.exr");
    write_exr(&good, &small_frame(64, 32), &ExrWriteOptions::default()).unwrap();
    let bytes = std::fs::read(&good).unwrap();

    // Truncated: in the header, and in the pixel data.
    for keep in [100, bytes.len() - 10] {
        let cut = dir.path().join(format!("cut{keep}.exr"));
        std::fs::write(&cut, &bytes[..keep]).unwrap();
        let e = info_error(&cut);
        assert!(e.contains(&format!("cut{keep}.exr")), "{e}");
        assert!(
            e.contains("truncated") && e.contains(&format!("{keep} bytes")),
            "{e}"
        );
        assert!(!e.contains("missing bytes"), "{e}");
    }

    // A crafted offset table pointing past 2⁶³.
    let mut crafted = bytes.clone();
    let at = offset_table_start(&crafted);
    crafted[at..at + 8].copy_from_slice(&u64::MAX.to_le_bytes());
    let crafted_path = dir.path().join("crafted.exr");
    std::fs::write(&crafted_path, &crafted).unwrap();
    let e = info_error(&crafted_path);
    assert!(e.contains("crafted.exr") && e.contains("corrupt"), "{e}");
    assert!(!e.contains("os error 22"), "{e}");

    // Devices are not images.
    for name in ["zero.exr", "zero.hdr"] {
        let link = dir.path().join(name);
        symlink("/dev/zero", &link);
        let e = info_error(&link);
        assert!(e.contains(name) && e.contains("not a regular file"), "{e}");
        assert!(!e.contains("empty file"), "{e}");
        assert!(read_image(&link).is_err());
    }

    // R without G and B: which channels there are and which are needed.
    let red = dir.path().join("red.exr");
    write_channels(
        &red,
        (4, 2),
        vec![
            AnyChannel::new("R", FlatSamples::F32(vec![1.0; 8])),
            AnyChannel::new("Z", FlatSamples::F32(vec![1.0; 8])),
        ],
    );
    let e = read_exr(&red).unwrap_err().to_string();
    assert!(e.contains("red.exr"), "{e}");
    assert!(e.contains("it has channels R, Z but no G, B"), "{e}");
    assert!(e.contains("needs R, G and B"), "{e}");

    // compare of two single images of different sizes.
    let small = dir.path().join("small.exr");
    write_exr(&small, &small_frame(32, 16), &ExrWriteOptions::default()).unwrap();
    let o = dynibl(&["compare", good.to_str().unwrap(), small.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(
        e.contains("image sizes differ: A is 64x32, B") && e.contains("is 32x16"),
        "{e}"
    );
    assert!(!e.contains("stream"), "{e}");
}

#[test]
fn garbage_on_stdin_is_shown_as_a_short_escaped_prefix() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o.%04d.exr");
    let mut garbage = b"PF\n\x1b[31mRED\x07".to_vec();
    garbage.extend(std::iter::repeat_n(b'A', 30));
    garbage.extend(b" 2\n-1\n");
    let o = common::dynibl_with_stdin(
        &[
            "stream",
            "--env",
            "-",
            "--size",
            "8x8",
            "-o",
            out.to_str().unwrap(),
        ],
        garbage,
    );
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    let line = e
        .lines()
        .find(|l| l.starts_with("error:"))
        .unwrap_or_else(|| panic!("{e}"));
    assert!(line.contains("<stdin> (frame 0): PFM width"), "{line}");
    assert!(line.contains(r"`\x1b[31mRED\x07AAAAAAA…`"), "{line}");
    assert!(!e.contains('\x1b') && !e.contains('\x07'), "{e:?}");
    assert!(!line.contains(&"A".repeat(20)), "{line}");
}

#[test]
fn empty_stdin_is_an_error_not_an_empty_video() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o.%04d.exr");
    let out = out.to_str().unwrap();
    for args in [
        vec!["stream", "--env", "-", "--size", "8x8", "-o", out],
        vec![
            "stream",
            "--env",
            "-",
            "--video-size",
            "4x2",
            "--size",
            "8x8",
            "-o",
            out,
        ],
        vec!["render", "--env", "-", "--size", "8x8", "-o", out],
    ] {
        let o = common::dynibl_with_stdin(&args, Vec::new());
        assert_eq!(o.status.code(), Some(1), "{args:?}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("<stdin>: no frames were read from stdin"),
            "{args:?}: {}",
            stderr(&o)
        );
    }
    // A stream from any other reader may still be empty.
    let s = PfmStream::new(std::io::Cursor::new(Vec::new()), "empty", 30.0).unwrap();
    assert_eq!(s.len_hint(), Some(0));
}

// ---------------------------------------------------------------------------------------------
// Fuzzing: the committed corpus and a few thousand mutants of it, for every target
// ---------------------------------------------------------------------------------------------

#[path = "../fuzz/harness.rs"]
mod harness;

thread_local! {
    /// Whether this thread is fuzzing, so that the panic hook keeps quiet about the panics
    /// that parsers catch themselves (and the harness reports).
    static FUZZING: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Installs a panic hook that is silent on fuzzing threads and the default elsewhere, so other
/// tests running at the same time keep their messages.
fn quiet_fuzzing_panics() {
    static INSTALL: std::sync::Once = std::sync::Once::new();
    INSTALL.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !FUZZING.with(std::cell::Cell::get) {
                previous(info);
            }
        }));
    });
}

/// Runs `f` with this thread marked as fuzzing (its own assertions stay loud).
fn fuzzing<T>(f: impl FnOnce() -> T) -> T {
    FUZZING.with(|flag| flag.set(true));
    let value = f();
    FUZZING.with(|flag| flag.set(false));
    value
}

#[test]
fn fuzz_corpus_and_mutants_never_panic() {
    quiet_fuzzing_panics();
    let shm = Path::new("/dev/shm");
    let parent = if shm.is_dir() {
        shm.to_path_buf()
    } else {
        std::env::temp_dir()
    };
    let scratch = harness::Scratch::new(&parent);
    for target in harness::Target::ALL {
        let corpus = harness::load_corpus(target);
        assert!(
            corpus.len() >= 3,
            "{}: the corpus is missing",
            target.name()
        );
        // The seeds are valid input (their names say otherwise for regressions and bad ones).
        for (path, bytes) in &corpus {
            let name = path.file_name().unwrap().to_string_lossy();
            let outcome = fuzzing(|| harness::run_one(target, bytes, &scratch));
            let outcome = outcome.unwrap_or_else(|m| panic!("{name} panics: {m}"));
            if !name.starts_with("regression") && target != harness::Target::FrameRange {
                // (The stream target reports the PFM and the raw reading, one of them fits.)
                let ok = outcome.split(" | ").any(|o| o == "ok");
                assert!(ok, "{name}: {outcome}");
            }
        }
        let seeds: Vec<Vec<u8>> = corpus.into_iter().map(|(_, b)| b).collect();
        let report = fuzzing(|| harness::fuzz(target, &seeds, 5000, 7, &scratch, |_| {}));
        assert_eq!(report.executions, seeds.len() as u64 + 5000);
        assert!(
            report.crashes.is_empty(),
            "{}: {} inputs panic, the first: {:?}",
            target.name(),
            report.crash_count,
            report
                .crashes
                .first()
                .map(|(input, message)| (String::from_utf8_lossy(input).into_owned(), message))
        );
    }
}

// ---------------------------------------------------------------------------------------------
// evaluate: the reference cache keyed by content, injective names, validated flags
// ---------------------------------------------------------------------------------------------

/// A quick `dynibl evaluate` of MIS alone on `sequence` into `out`.
fn quick_evaluate(sequence: &str, out: &Path) -> Output {
    dynibl(&[
        "evaluate",
        "--sequence",
        sequence,
        "--frames",
        "0-1",
        "--size",
        "8x8",
        "--spp",
        "2",
        "--reference-spp",
        "16",
        "--seeds",
        "1",
        "--methods",
        "mis",
        "--no-equal-time",
        "-o",
        out.to_str().unwrap(),
    ])
}

/// The CSV files in `out`, sorted.
fn csv_files(out: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "csv"))
        .collect();
    files.sort();
    files
}

/// A 16×8 map, uniform `value` with a bright patch.
fn env_map(value: f32) -> EnvFrame {
    let mut f = EnvFrame::constant(16, 8, Vec3::splat(value));
    f.texels_mut()[16 * 2 + 5] = Vec3::splat(50.0 * value);
    f
}

#[test]
fn evaluate_reference_is_keyed_on_the_content_of_the_hdri() {
    let dir = tempfile::tempdir().unwrap();
    let hdri = dir.path().join("env.exr");
    let sequence = format!("hdri:{}", hdri.display());
    let out = dir.path().join("eval");
    write_exr(&hdri, &env_map(1.0), &ExrWriteOptions::default()).unwrap();
    let o = quick_evaluate(&sequence, &out);
    assert!(o.status.success(), "{}", stderr(&o));
    // The same file: the reference is reused.
    let o = quick_evaluate(&sequence, &out);
    assert!(stderr(&o).contains("reference: cached"), "{}", stderr(&o));

    // Replaced by another image under the same name: a new reference, and the same table as
    // a run that never saw the old file.
    write_exr(&hdri, &env_map(4.0), &ExrWriteOptions::default()).unwrap();
    let o = quick_evaluate(&sequence, &out);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!stderr(&o).contains("reference: cached"), "{}", stderr(&o));
    let fresh = dir.path().join("fresh");
    let f = quick_evaluate(&sequence, &fresh);
    assert!(f.status.success(), "{}", stderr(&f));
    let (a, b) = (csv_files(&out), csv_files(&fresh));
    assert_eq!(a.len(), 1);
    assert_eq!(
        std::fs::read_to_string(&a[0])
            .unwrap()
            .lines()
            .nth(1)
            .map(|l| l.split(',').nth(7).map(str::to_owned)),
        std::fs::read_to_string(&b[0])
            .unwrap()
            .lines()
            .nth(1)
            .map(|l| l.split(',').nth(7).map(str::to_owned)),
        "RMSE against the cached reference differs from a fresh one"
    );
    assert_eq!(
        std::fs::read_dir(out.join("reference")).unwrap().count(),
        2,
        "one reference per content"
    );
}

#[test]
fn evaluate_names_are_injective() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("x-y")).unwrap();
    std::fs::create_dir_all(dir.path().join("x")).unwrap();
    // `x-y/z.exr` and `x/y-z.exr` sanitise alike; so do `a b.exr` and `a-b.exr`.
    let files = ["x-y/z.exr", "x/y-z.exr", "a b.exr", "a-b.exr"];
    let out = dir.path().join("eval");
    for (k, name) in files.iter().enumerate() {
        let path = dir.path().join(name);
        write_exr(&path, &env_map(1.0 + k as f32), &ExrWriteOptions::default()).unwrap();
        let o = quick_evaluate(&format!("hdri:{}", path.display()), &out);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        assert!(
            !stderr(&o).contains("reference: cached"),
            "{name}: {}",
            stderr(&o)
        );
    }
    assert_eq!(csv_files(&out).len(), files.len(), "{:?}", csv_files(&out));
    assert_eq!(
        std::fs::read_dir(out.join("reference")).unwrap().count(),
        files.len()
    );
    // Named sequences keep their plain names.
    let o = quick_evaluate("sun-slow", &out);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("sun-slow.csv").is_file());
}

#[test]
fn evaluate_refuses_meaningless_numbers_naming_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("eval");
    for (flag, value) in [
        ("--reference-spp", "0"),
        ("--seeds", "0"),
        ("--spp", "0"),
        ("--fps", "0"),
        ("--fps", "nan"),
        ("--spin", "nan"),
        ("--spin", "inf"),
        ("--seeds", "100000"),
        ("--reference-spp", "4000000000"),
    ] {
        let o = dynibl(&[
            "evaluate",
            "--frames",
            "0-1",
            "--size",
            "8x8",
            flag,
            value,
            "-o",
            out.to_str().unwrap(),
        ]);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{flag} {value}: {e}");
        assert!(
            e.to_lowercase()
                .contains(&format!("invalid {flag}: {value}")),
            "{flag} {value}: {e}"
        );
        assert!(stdout(&o).is_empty(), "{flag} {value} printed a table");
    }
}

#[test]
fn gltf_that_panicked_the_parser_is_an_error() {
    // Found by the fuzzer: `accessors` misspelt, so gltf-json's validation indexed an empty
    // array and panicked.
    let seed = harness::corpus_dir(harness::Target::Gltf).join("regression-no-accessors.gltf");
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("broken.gltf");
    std::fs::copy(seed, &scene).unwrap();
    assert_refused(&scene, &["invalid glTF", "malformed"]);
}
