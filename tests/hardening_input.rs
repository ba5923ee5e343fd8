//! Hostile and misleading input: glTF buffers and images that are devices or symbolic links
//! out of the scene's folder, stale or colliding evaluation caches, meaningless flags, images
//! whose extension lies, radiance that overflows the estimators, messages that say what is
//! wrong in the user's terms, empty standard input, and a short bounded fuzzing run over the
//! committed corpus.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use dynibl::Error;
use dynibl::scene::{LoadOptions, Scene};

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
    rx.recv_timeout(Duration::from_secs(secs))
        .unwrap_or_else(|_| panic!("did not finish within {secs} s"))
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
fn gltf_symlinks_out_of_the_folder_are_refused() {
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
}

#[test]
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
