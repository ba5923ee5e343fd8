//! glTF 2.0 import (`.gltf` with external or `data:` buffers, and binary `.glb`): the triangle
//! meshes of the default scene in world space, its first perspective camera, and the
//! metallic-roughness materials with `KHR_materials_specular` and base-colour textures.
//!
//! The `gltf` crate parses and validates the JSON; everything that touches bytes is done here,
//! with every length checked before use, so malformed input is an [`Error::InvalidFile`] naming
//! the scene file and the buffer, image, accessor or node at fault, never a panic: the GLB
//! container, buffer and image URIs (relative to the scene's folder only: absolute URIs and
//! paths escaping the folder are refused, textually with `..` and, once every symbolic link is
//! resolved, through linked files or folders; only regular files are read, a buffer's file no
//! further than its byteLength), buffer views, accessors (strided, sparse) and indices.

use std::borrow::Cow;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use base64::Engine;
use glam::{Mat3, Mat4, Vec2, Vec3};
use gltf::accessor::{DataType, Dimensions};
use gltf::json::validation::Checked;
use gltf::mesh::Mode;

use super::camera::Camera;
use super::material::{SceneMaterial, Texture, TextureId};
use super::mesh::TriangleMesh;
use crate::error::{Error, Result};

/// The largest element count accepted for an accessor with no buffer view (all zeros), whose
/// size no file length bounds.
const MAX_UNBACKED_ELEMENTS: usize = 1 << 24;

/// What a glTF file contributes to a [`crate::scene::Scene`].
pub(crate) struct ImportedGltf {
    pub mesh: TriangleMesh,
    pub materials: Vec<SceneMaterial>,
    pub textures: Vec<Texture>,
    /// The first perspective camera of the scene (at a provisional size) and its aspect ratio,
    /// if the file gives one.
    pub camera: Option<(Camera, Option<f32>)>,
}

/// Imports the glTF or GLB file at `path` (told apart by the GLB magic, not the extension).
///
/// # Errors
/// [`Error::Io`] when the file cannot be read, [`Error::InvalidFile`] for anything malformed
/// and [`Error::NotSupported`] for a GLB container version other than 2.
pub(crate) fn import(path: &Path) -> Result<ImportedGltf> {
    let invalid = |reason: String| Error::invalid(path, reason);
    // A device such as /dev/zero would be read until memory runs out, a FIFO would block.
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if !meta.is_file() {
        return Err(invalid(
            "not a regular file (a folder, device, FIFO or socket); give a .gltf or .glb file"
                .into(),
        ));
    }
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    if bytes.is_empty() {
        return Err(invalid("the file is empty, not glTF".into()));
    }
    let (json, bin) = if bytes.starts_with(b"glTF") {
        split_glb(path, &bytes)?
    } else {
        (&bytes[..], None)
    };
    // The gltf crate's validation indexes arrays by unchecked indices in places (a primitive
    // whose accessors array is missing panics in gltf-json 1.4.1, found by fuzzing), so the
    // parse and the import run under `catch_unwind`, like the EXR decoder: a panic on
    // malformed data becomes an error naming the file. (The default panic hook still prints
    // the panic message to stderr before it is caught.)
    let parsed = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let gltf = gltf::Gltf::from_slice(json).map_err(|e| invalid(describe_gltf_error(&e)))?;
        let importer = Importer {
            path,
            folder: folder_of(path),
            doc: &gltf.document,
        };
        importer.run(bin)
    }));
    parsed.unwrap_or_else(|payload| {
        let message = payload
            .downcast_ref::<&str>()
            .map(|s| (*s).to_owned())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown panic".to_owned());
        Err(invalid(format!(
            "invalid glTF: the glTF parser failed on malformed data ({message}); check the file \
             with the Khronos glTF validator"
        )))
    })
}

/// The folder URIs resolve against: the scene file's parent, or `.` for a bare file name.
fn folder_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

fn describe_gltf_error(e: &gltf::Error) -> String {
    match e {
        gltf::Error::Deserialize(e) => {
            format!(
                "not a glTF file (neither glTF JSON nor a GLB container starting with `glTF`): {e}"
            )
        }
        gltf::Error::Validation(errors) => {
            let shown: Vec<String> = errors
                .iter()
                .take(4)
                .map(|(p, e)| format!("{p}: {e}"))
                .collect();
            let more = errors.len().saturating_sub(shown.len());
            let more = if more > 0 {
                format!(" (and {more} more)")
            } else {
                String::new()
            };
            format!("invalid glTF: {}{more}", shown.join("; "))
        }
        other => format!("invalid glTF: {other}"),
    }
}

/// Splits a GLB container into its JSON chunk and optional BIN chunk (glTF 2.0 spec, §4.4):
/// a 12-byte header (magic, version, total length), then chunks of (length, type, data).
fn split_glb<'b>(path: &Path, bytes: &'b [u8]) -> Result<(&'b [u8], Option<&'b [u8]>)> {
    let invalid = |reason: String| Error::invalid(path, reason);
    let u32_at = |at: usize| -> Option<u32> {
        bytes
            .get(at..at + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    };
    let (Some(version), Some(length)) = (u32_at(4), u32_at(8)) else {
        return Err(invalid(format!(
            "truncated GLB: {} bytes, shorter than the 12-byte header",
            bytes.len()
        )));
    };
    if version != 2 {
        return Err(Error::NotSupported {
            path: path.into(),
            frame: None,
            reason: format!("GLB container version {version}"),
        });
    }
    let length = length as usize;
    if length > bytes.len() {
        return Err(invalid(format!(
            "truncated GLB: the header declares {length} bytes but the file has {}",
            bytes.len()
        )));
    }
    let mut at = 12;
    let mut json = None;
    let mut bin = None;
    while at < length {
        let (Some(chunk_length), Some(chunk_type)) = (u32_at(at), u32_at(at + 4)) else {
            return Err(invalid(format!(
                "truncated GLB: chunk header at byte {at} is cut off"
            )));
        };
        let start = at + 8;
        let end = start
            .checked_add(chunk_length as usize)
            .filter(|&e| e <= length);
        let Some(end) = end else {
            return Err(invalid(format!(
                "truncated GLB: the chunk at byte {at} declares {chunk_length} bytes but only {} remain",
                length.saturating_sub(start)
            )));
        };
        let data = &bytes[start..end];
        match &chunk_type.to_le_bytes() {
            b"JSON" if json.is_none() && at == 12 => json = Some(data),
            b"BIN\0" if bin.is_none() && json.is_some() => bin = Some(data),
            b"JSON" | b"BIN\0" => {
                return Err(invalid(format!(
                    "GLB chunk at byte {at} is out of order or repeated"
                )));
            }
            _ => {} // Unknown chunk types are to be ignored.
        }
        // Chunks start on 4-byte boundaries.
        at = end.div_ceil(4) * 4;
    }
    let json = json.ok_or_else(|| invalid("GLB has no JSON chunk".into()))?;
    Ok((json, bin))
}

/// Decodes `%XX` escapes (RFC 3986); any other `%` is malformed.
fn percent_decode(s: &str) -> std::result::Result<Vec<u8>, String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = b
                .get(i + 1..i + 3)
                .filter(|h| h.iter().all(u8::is_ascii_hexdigit));
            let byte = hex
                .and_then(|h| std::str::from_utf8(h).ok())
                .and_then(|h| u8::from_str_radix(h, 16).ok());
            let Some(byte) = byte else {
                return Err(format!("malformed percent-escape at character {i}"));
            };
            out.push(byte);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    Ok(out)
}

/// Decodes the part of a `data:` URI after `data:`: `[<media type>][;base64],<payload>`.
fn decode_data_uri(rest: &str) -> std::result::Result<Vec<u8>, String> {
    let (header, payload) = rest
        .split_once(',')
        .ok_or("no `,` separating the header from the data")?;
    if header.to_ascii_lowercase().ends_with(";base64") {
        let payload: String = payload
            .chars()
            .filter(|c| !c.is_ascii_whitespace())
            .collect();
        base64::engine::general_purpose::STANDARD
            .decode(payload)
            .map_err(|e| format!("bad base64: {e}"))
    } else {
        percent_decode(payload)
    }
}

/// Resolves a relative URI reference against `folder`, refusing absolute URIs and paths and
/// any path that climbs out of `folder` with `..`.
fn resolve_relative_uri(folder: &Path, uri: &str) -> std::result::Result<PathBuf, String> {
    if uri.is_empty() {
        return Err("the URI is empty".into());
    }
    // A scheme (`http:`, `file:`, `C:`) is a `:` before the first `/`.
    let first_segment = uri.split('/').next().unwrap_or_default();
    if first_segment.contains(':') {
        return Err(
            "absolute URIs are not allowed; URIs must be relative to the scene's folder".into(),
        );
    }
    let decoded = String::from_utf8(percent_decode(uri)?)
        .map_err(|_| "not UTF-8 once percent-decoded".to_string())?;
    if decoded.starts_with('/') {
        return Err(
            "absolute paths are not allowed; URIs must be relative to the scene's folder".into(),
        );
    }
    if decoded.contains('\\') || decoded.contains('\0') {
        return Err("contains a backslash or NUL (glTF URIs separate folders with `/`)".into());
    }
    let mut parts: Vec<&str> = Vec::new();
    for segment in decoded.split('/') {
        match segment {
            "" | "." => {}
            ".." => {
                if parts.pop().is_none() {
                    return Err("the path escapes the scene's folder".into());
                }
            }
            s => parts.push(s),
        }
    }
    if parts.is_empty() {
        return Err("names the scene's folder, not a file".into());
    }
    Ok(parts.iter().fold(folder.to_path_buf(), |p, s| p.join(s)))
}

/// Reads the file `file` (a path [`resolve_relative_uri`] made under `folder`) after checking
/// where it really is: with every symbolic link resolved, it must still lie inside `folder`
/// (itself resolved), so a link to `/etc/passwd` or a linked folder pointing elsewhere is
/// refused, and it must be a regular file (not a device such as `/dev/zero`, a FIFO or a
/// folder). With `limit` (a buffer's byteLength) the file must hold at least that many bytes
/// and only those are read; without it, the whole file is.
fn read_confined(
    folder: &Path,
    file: &Path,
    limit: Option<usize>,
) -> std::result::Result<Vec<u8>, String> {
    let root = folder.canonicalize().map_err(|e| {
        format!(
            "cannot resolve the scene's folder {}: {e}",
            folder.display()
        )
    })?;
    let real = file
        .canonicalize()
        .map_err(|e| format!("cannot read {}: {e}", file.display()))?;
    if !real.starts_with(&root) {
        return Err(format!(
            "{} resolves (through a symbolic link) to {}, outside the scene's folder {}; \
             copy the file into the scene's folder",
            file.display(),
            real.display(),
            root.display()
        ));
    }
    let not_regular = || {
        format!(
            "{} is not a regular file (a device, FIFO, socket or folder); glTF buffers and \
             images must be files",
            file.display()
        )
    };
    // Checked before opening (opening a FIFO would block) and again on the open handle.
    let meta =
        std::fs::metadata(&real).map_err(|e| format!("cannot read {}: {e}", file.display()))?;
    if !meta.is_file() {
        return Err(not_regular());
    }
    let handle =
        std::fs::File::open(&real).map_err(|e| format!("cannot read {}: {e}", file.display()))?;
    let meta = handle
        .metadata()
        .map_err(|e| format!("cannot read {}: {e}", file.display()))?;
    if !meta.is_file() {
        return Err(not_regular());
    }
    let len = meta.len();
    let want = match limit {
        Some(n) if (n as u64) > len => {
            return Err(format!(
                "{} holds {len} bytes, fewer than its declared byteLength {n}",
                file.display()
            ));
        }
        Some(n) => n as u64,
        None => len,
    };
    let mut bytes = Vec::with_capacity(want as usize);
    std::io::Read::read_to_end(&mut std::io::Read::take(handle, want), &mut bytes)
        .map_err(|e| format!("cannot read {}: {e}", file.display()))?;
    if (bytes.len() as u64) < want {
        return Err(format!(
            "{} ended after {} of its {want} bytes while being read",
            file.display(),
            bytes.len()
        ));
    }
    Ok(bytes)
}

/// The components of one accessor element, widened to f64 (exact for every glTF component
/// type), with normalised integers mapped to [0, 1] or [−1, 1].
fn decode_components(bytes: &[u8], data_type: DataType, n: usize, normalized: bool) -> [f64; 4] {
    let mut out = [0.0; 4];
    for (k, slot) in out.iter_mut().enumerate().take(n) {
        *slot = match data_type {
            DataType::I8 => {
                let x = f64::from(bytes[k] as i8);
                if normalized { (x / 127.0).max(-1.0) } else { x }
            }
            DataType::U8 => {
                let x = f64::from(bytes[k]);
                if normalized { x / 255.0 } else { x }
            }
            DataType::I16 => {
                let x = f64::from(i16::from_le_bytes([bytes[2 * k], bytes[2 * k + 1]]));
                if normalized {
                    (x / 32767.0).max(-1.0)
                } else {
                    x
                }
            }
            DataType::U16 => {
                let x = f64::from(u16::from_le_bytes([bytes[2 * k], bytes[2 * k + 1]]));
                if normalized { x / 65535.0 } else { x }
            }
            DataType::U32 => f64::from(u32::from_le_bytes([
                bytes[4 * k],
                bytes[4 * k + 1],
                bytes[4 * k + 2],
                bytes[4 * k + 3],
            ])),
            DataType::F32 => f64::from(f32::from_le_bytes([
                bytes[4 * k],
                bytes[4 * k + 1],
                bytes[4 * k + 2],
                bytes[4 * k + 3],
            ])),
        };
    }
    out
}

fn component_count(d: Dimensions) -> Option<usize> {
    match d {
        Dimensions::Scalar => Some(1),
        Dimensions::Vec2 => Some(2),
        Dimensions::Vec3 => Some(3),
        Dimensions::Vec4 => Some(4),
        Dimensions::Mat2 | Dimensions::Mat3 | Dimensions::Mat4 => None,
    }
}

/// Per-import state: the file, its folder and the parsed document.
struct Importer<'a> {
    path: &'a Path,
    folder: PathBuf,
    doc: &'a gltf::Document,
}

/// The world transform of a node and the node itself, in traversal order.
struct Placed<'a> {
    node: gltf::Node<'a>,
    world: Mat4,
}

impl<'a> Importer<'a> {
    fn invalid(&self, reason: impl Into<String>) -> Error {
        Error::invalid(self.path, reason)
    }

    fn run(&self, bin: Option<&[u8]>) -> Result<ImportedGltf> {
        let buffers = self.load_buffers(bin)?;
        let placed = self.placed_nodes()?;

        let mut materials: Vec<SceneMaterial> = Vec::with_capacity(self.doc.materials().len() + 1);
        let mut textures = Vec::new();
        let mut image_textures: HashMap<usize, TextureId> = HashMap::new();
        for material in self.doc.materials() {
            materials.push(self.material(
                &material,
                &buffers,
                &mut textures,
                &mut image_textures,
            )?);
        }
        // Primitives with no material use the glTF default material, appended when first needed.
        let mut default_material: Option<u32> = None;

        let mut mesh = TriangleMesh::new();
        let mut skipped = 0usize;
        let mut camera = None;
        for Placed { node, world } in &placed {
            if camera.is_none()
                && let Some(c) = node.camera()
            {
                camera = self.camera(c.index(), *world)?;
            }
            let Some(gltf_mesh) = node.mesh() else {
                continue;
            };
            let linear = Mat3::from_mat4(*world);
            let det = linear.determinant();
            if det == 0.0 || !det.is_finite() || !world.is_finite() {
                tracing::debug!(
                    "{}: node {} has a singular transform; its mesh is skipped",
                    self.path.display(),
                    node.index()
                );
                continue;
            }
            // Normals transform by the inverse transpose; a mirroring transform (det < 0)
            // reverses the winding, so the vertex order is swapped to keep fronts counter-clockwise.
            let normal_matrix = linear.inverse().transpose();
            let mirrored = det < 0.0;
            for primitive in gltf_mesh.primitives() {
                let material_id = match primitive.material().index() {
                    Some(i) => i as u32,
                    None => *default_material.get_or_insert_with(|| {
                        materials.push(SceneMaterial::default());
                        (materials.len() - 1) as u32
                    }),
                };
                let uv_set = primitive
                    .material()
                    .pbr_metallic_roughness()
                    .base_color_texture()
                    .map_or(0, |t| t.tex_coord());
                let triangles = self.primitive_triangles(&primitive, uv_set, &buffers)?;
                let Some(tri) = triangles else { continue };
                for [a, b, c] in tri.indices {
                    let (a, b, c) = if mirrored { (a, c, b) } else { (a, b, c) };
                    let p = [a, b, c].map(|i| world.transform_point3(tri.positions[i]));
                    let n = tri
                        .normals
                        .as_ref()
                        .map(|ns| [a, b, c].map(|i| normal_matrix * ns[i]));
                    let uv = [a, b, c].map(|i| tri.uvs.as_ref().map_or(Vec2::ZERO, |uvs| uvs[i]));
                    if !mesh.push(p, n, uv, material_id) {
                        skipped += 1;
                    }
                }
            }
        }
        if skipped > 0 {
            tracing::warn!(
                "{}: skipped {skipped} degenerate or non-finite triangles",
                self.path.display()
            );
        }
        if mesh.is_empty() {
            return Err(self.invalid("the scene contains no triangles"));
        }
        Ok(ImportedGltf {
            mesh,
            materials,
            textures,
            camera,
        })
    }

    /// Reads a URI: a `data:` URI in place, anything else as a file relative to the folder
    /// (see [`read_confined`]): its first `limit` bytes when a limit is given (a buffer's
    /// byteLength), else all of it.
    fn read_uri(&self, uri: &str, what: &str, limit: Option<usize>) -> Result<Vec<u8>> {
        if uri
            .get(..5)
            .is_some_and(|scheme| scheme.eq_ignore_ascii_case("data:"))
        {
            return decode_data_uri(&uri[5..])
                .map_err(|r| self.invalid(format!("{what}: malformed data URI: {r}")));
        }
        let file = resolve_relative_uri(&self.folder, uri)
            .map_err(|r| self.invalid(format!("{what} (URI `{uri}`): {r}")))?;
        read_confined(&self.folder, &file, limit)
            .map_err(|r| self.invalid(format!("{what} (URI `{uri}`): {r}")))
    }

    fn load_buffers<'b>(&self, bin: Option<&'b [u8]>) -> Result<Vec<Cow<'b, [u8]>>> {
        let mut buffers = Vec::new();
        for buffer in self.doc.buffers() {
            let what = format!("buffer {}", buffer.index());
            let data: Cow<[u8]> = match buffer.source() {
                gltf::buffer::Source::Bin => match bin {
                    Some(b) => Cow::Borrowed(b),
                    None => {
                        return Err(self.invalid(format!(
                            "{what} has no URI, but the file has no GLB binary chunk"
                        )));
                    }
                },
                gltf::buffer::Source::Uri(uri) => {
                    Cow::Owned(self.read_uri(uri, &what, Some(buffer.length()))?)
                }
            };
            if data.len() < buffer.length() {
                return Err(self.invalid(format!(
                    "{what} holds {} bytes, fewer than its declared byteLength {}",
                    data.len(),
                    buffer.length()
                )));
            }
            buffers.push(data);
        }
        Ok(buffers)
    }

    /// The bytes of a buffer view, checked against its buffer's declared byteLength.
    fn view_bytes<'b>(
        &self,
        view: &gltf::buffer::View,
        buffers: &'b [Cow<'b, [u8]>],
    ) -> Result<&'b [u8]> {
        let buffer = view.buffer();
        let end = view
            .offset()
            .checked_add(view.length())
            .filter(|&e| e <= buffer.length());
        match (end, buffers.get(buffer.index())) {
            (Some(end), Some(data)) => Ok(&data[view.offset()..end]),
            _ => Err(self.invalid(format!(
                "buffer view {} (bytes {}..+{}) lies outside buffer {} of {} bytes",
                view.index(),
                view.offset(),
                view.length(),
                buffer.index(),
                buffer.length()
            ))),
        }
    }

    /// `count` elements of `elem` bytes, `stride` apart from `offset`, within `data`.
    fn strided<'b>(
        &self,
        data: &'b [u8],
        offset: usize,
        stride: usize,
        count: usize,
        elem: usize,
        what: &dyn Fn() -> String,
    ) -> Result<Vec<&'b [u8]>> {
        if count == 0 {
            return Ok(Vec::new());
        }
        let end = stride
            .checked_mul(count - 1)
            .and_then(|x| x.checked_add(offset))
            .and_then(|x| x.checked_add(elem))
            .filter(|&e| e <= data.len());
        if end.is_none() {
            return Err(self.invalid(format!(
                "{} is out of bounds: {count} elements of {elem} bytes, stride {stride}, from byte {offset} of a {}-byte buffer view",
                what(),
                data.len()
            )));
        }
        Ok((0..count)
            .map(|k| &data[offset + k * stride..offset + k * stride + elem])
            .collect())
    }

    /// The raw bytes of each element of `accessor`, with sparse substitutions applied.
    fn accessor_elements<'b>(
        &self,
        accessor: &gltf::Accessor,
        buffers: &'b [Cow<'b, [u8]>],
    ) -> Result<Vec<&'b [u8]>> {
        static ZEROS: [u8; 16] = [0; 16];
        let what = || format!("accessor {}", accessor.index());
        let n = component_count(accessor.dimensions()).ok_or_else(|| {
            self.invalid(format!(
                "{}: matrix accessors are not supported here",
                what()
            ))
        })?;
        let elem = n * accessor.data_type().size();
        let count = accessor.count();
        let mut elements = match accessor.view() {
            Some(view) => {
                let stride = view.stride().unwrap_or(elem);
                if stride < elem {
                    return Err(self.invalid(format!(
                        "{}: buffer view {} has byteStride {stride}, less than the element size {elem}",
                        what(),
                        view.index()
                    )));
                }
                let data = self.view_bytes(&view, buffers)?;
                self.strided(data, accessor.offset(), stride, count, elem, &what)?
            }
            None => {
                if count > MAX_UNBACKED_ELEMENTS {
                    return Err(
                        self.invalid(format!("{}: {count} elements with no buffer view", what()))
                    );
                }
                vec![&ZEROS[..elem]; count]
            }
        };
        if let Some(sparse) = accessor.sparse() {
            let k = sparse.count();
            let indices = sparse.indices();
            let index_size = indices.index_type().size();
            let index_data = self.view_bytes(&indices.view(), buffers)?;
            let sparse_what = || format!("{} (sparse indices)", what());
            let index_bytes = self.strided(
                index_data,
                indices.offset(),
                index_size,
                k,
                index_size,
                &sparse_what,
            )?;
            let values = sparse.values();
            let value_data = self.view_bytes(&values.view(), buffers)?;
            let values_what = || format!("{} (sparse values)", what());
            let value_bytes =
                self.strided(value_data, values.offset(), elem, k, elem, &values_what)?;
            for (ib, vb) in index_bytes.into_iter().zip(value_bytes) {
                let index = match index_size {
                    1 => usize::from(ib[0]),
                    2 => usize::from(u16::from_le_bytes([ib[0], ib[1]])),
                    _ => u32::from_le_bytes([ib[0], ib[1], ib[2], ib[3]]) as usize,
                };
                let slot = elements.get_mut(index).ok_or_else(|| {
                    self.invalid(format!("{}: sparse index {index} ≥ count {count}", what()))
                })?;
                *slot = vb;
            }
        }
        Ok(elements)
    }

    /// An accessor's elements as f64 vectors, after checking its type against `allowed`.
    fn read_accessor(
        &self,
        accessor: &gltf::Accessor,
        semantic: &str,
        allowed: &[(Dimensions, DataType, bool)],
        buffers: &[Cow<[u8]>],
    ) -> Result<Vec<[f64; 4]>> {
        let (dims, data_type, normalized) = (
            accessor.dimensions(),
            accessor.data_type(),
            accessor.normalized(),
        );
        if !allowed.iter().any(|&(d, t, norm)| {
            d == dims && t == data_type && (norm == normalized || t == DataType::F32)
        }) {
            return Err(self.invalid(format!(
                "accessor {} ({semantic}) has type {dims:?} of {data_type:?}{}, which is not allowed there",
                accessor.index(),
                if normalized { " (normalized)" } else { "" }
            )));
        }
        let n = component_count(dims).unwrap_or(1);
        let elements = self.accessor_elements(accessor, buffers)?;
        Ok(elements
            .iter()
            .map(|b| decode_components(b, data_type, n, normalized))
            .collect())
    }

    /// A primitive's vertices and triangle index triples in its own space, or `None` for
    /// non-triangle modes.
    fn primitive_triangles(
        &self,
        primitive: &gltf::Primitive,
        uv_set: u32,
        buffers: &[Cow<[u8]>],
    ) -> Result<Option<PrimitiveTriangles>> {
        let mode = primitive.mode();
        if !matches!(
            mode,
            Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
        ) {
            tracing::debug!("{}: skipping a {mode:?} primitive", self.path.display());
            return Ok(None);
        }
        let Some(pos_acc) = primitive.get(&gltf::Semantic::Positions) else {
            return Err(self.invalid("a mesh primitive has no POSITION attribute"));
        };
        let to_vec3 = |v: &[f64; 4]| Vec3::new(v[0] as f32, v[1] as f32, v[2] as f32);
        let vec3_f32 = [(Dimensions::Vec3, DataType::F32, false)];
        let positions: Vec<Vec3> = self
            .read_accessor(&pos_acc, "POSITION", &vec3_f32, buffers)?
            .iter()
            .map(to_vec3)
            .collect();
        let n_vertices = positions.len();
        let check_count = |acc: &gltf::Accessor, semantic: &str, len: usize| {
            if len == n_vertices {
                Ok(())
            } else {
                Err(self.invalid(format!(
                    "accessor {} ({semantic}) has {len} elements but POSITION has {n_vertices}",
                    acc.index()
                )))
            }
        };
        let normals = match primitive.get(&gltf::Semantic::Normals) {
            Some(acc) => {
                let ns: Vec<Vec3> = self
                    .read_accessor(&acc, "NORMAL", &vec3_f32, buffers)?
                    .iter()
                    .map(to_vec3)
                    .collect();
                check_count(&acc, "NORMAL", ns.len())?;
                Some(ns)
            }
            None => None,
        };
        let uvs = match primitive.get(&gltf::Semantic::TexCoords(uv_set)) {
            Some(acc) => {
                let allowed = [
                    (Dimensions::Vec2, DataType::F32, false),
                    (Dimensions::Vec2, DataType::U8, true),
                    (Dimensions::Vec2, DataType::U16, true),
                ];
                let semantic = format!("TEXCOORD_{uv_set}");
                let uvs: Vec<Vec2> = self
                    .read_accessor(&acc, &semantic, &allowed, buffers)?
                    .iter()
                    .map(|v| Vec2::new(v[0] as f32, v[1] as f32))
                    .collect();
                check_count(&acc, &semantic, uvs.len())?;
                Some(uvs)
            }
            None => None,
        };
        let vertex_order: Vec<usize> = match primitive.indices() {
            Some(acc) => {
                let allowed = [
                    (Dimensions::Scalar, DataType::U8, false),
                    (Dimensions::Scalar, DataType::U16, false),
                    (Dimensions::Scalar, DataType::U32, false),
                ];
                let raw = self.read_accessor(&acc, "indices", &allowed, buffers)?;
                let mut out = Vec::with_capacity(raw.len());
                for v in raw {
                    let i = v[0] as usize;
                    if i >= n_vertices {
                        return Err(self.invalid(format!(
                            "accessor {} (indices): index {i} is out of range for {n_vertices} vertices",
                            acc.index()
                        )));
                    }
                    out.push(i);
                }
                out
            }
            None => (0..n_vertices).collect(),
        };
        // Triangle k of each topology (glTF 2.0 §3.7.2.1): lists take vertices 3k..3k+2,
        // strips (k, k+1+k%2, k+2−k%2), fans (k+1, k+2, 0).
        let v = &vertex_order;
        let indices: Vec<[usize; 3]> = match mode {
            Mode::Triangles => v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            Mode::TriangleStrip => (0..v.len().saturating_sub(2))
                .map(|k| [v[k], v[k + 1 + k % 2], v[k + 2 - k % 2]])
                .collect(),
            _ => (0..v.len().saturating_sub(2))
                .map(|k| [v[k + 1], v[k + 2], v[0]])
                .collect(),
        };
        Ok(Some(PrimitiveTriangles {
            positions,
            normals,
            uvs,
            indices,
        }))
    }

    /// The nodes of the default scene (or the first scene, or else every root node) with their
    /// world transforms, depth first in file order.
    fn placed_nodes(&self) -> Result<Vec<Placed<'a>>> {
        let roots: Vec<gltf::Node<'a>> = match self
            .doc
            .default_scene()
            .or_else(|| self.doc.scenes().next())
        {
            Some(scene) => scene.nodes().collect(),
            None => {
                let mut is_child = vec![false; self.doc.nodes().len()];
                for node in self.doc.nodes() {
                    for child in node.children() {
                        is_child[child.index()] = true;
                    }
                }
                self.doc.nodes().filter(|n| !is_child[n.index()]).collect()
            }
        };
        let mut visited = vec![false; self.doc.nodes().len()];
        let mut placed = Vec::new();
        // An explicit stack (children pushed in reverse) keeps file order without recursion.
        let mut stack: Vec<(gltf::Node<'a>, Mat4)> = roots
            .into_iter()
            .rev()
            .map(|n| (n, Mat4::IDENTITY))
            .collect();
        while let Some((node, parent)) = stack.pop() {
            if std::mem::replace(&mut visited[node.index()], true) {
                return Err(self.invalid(format!(
                    "node {} is reached twice (a cycle, or a node with two parents)",
                    node.index()
                )));
            }
            let world = parent * Mat4::from_cols_array_2d(&node.transform().matrix());
            let children: Vec<gltf::Node<'a>> = node.children().collect();
            stack.extend(children.into_iter().rev().map(|c| (c, world)));
            placed.push(Placed { node, world });
        }
        Ok(placed)
    }

    /// Camera `index` placed at `world`, if it is perspective (orthographic ones are skipped).
    fn camera(&self, index: usize, world: Mat4) -> Result<Option<(Camera, Option<f32>)>> {
        let json = &self.doc.as_json().cameras[index];
        if !matches!(
            json.type_,
            Checked::Valid(gltf::json::camera::Type::Perspective)
        ) {
            tracing::warn!(
                "{}: camera {index} is not perspective; it is ignored",
                self.path.display()
            );
            return Ok(None);
        }
        let Some(p) = json.perspective.as_ref() else {
            return Err(self.invalid(format!(
                "camera {index} is perspective but has no `perspective` object"
            )));
        };
        let aspect = match p.aspect_ratio {
            Some(a) if !(a.is_finite() && a > 0.0) => {
                return Err(
                    self.invalid(format!("camera {index}: aspectRatio {a} is not positive"))
                );
            }
            a => a,
        };
        let (w, h) = provisional_size(aspect.unwrap_or(1.0));
        let camera = Camera::from_world_from_camera(world, p.yfov, w, h)
            .map_err(|e| self.invalid(format!("camera {index}: {e}")))?;
        Ok(Some((camera, aspect)))
    }

    fn material(
        &self,
        material: &gltf::Material,
        buffers: &[Cow<[u8]>],
        textures: &mut Vec<Texture>,
        image_textures: &mut HashMap<usize, TextureId>,
    ) -> Result<SceneMaterial> {
        let pbr = material.pbr_metallic_roughness();
        let [r, g, b, _alpha] = pbr.base_color_factor();
        let base_color_texture = match pbr.base_color_texture() {
            Some(info) => {
                let image = info.texture().source().index();
                match image_textures.get(&image) {
                    Some(&id) => Some(id),
                    None => {
                        let id = TextureId(textures.len() as u32);
                        textures.push(self.decode_image(image, buffers)?);
                        image_textures.insert(image, id);
                        Some(id)
                    }
                }
            }
            None => None,
        };
        let (specular_factor, specular_color) = match material.specular() {
            Some(s) => (s.specular_factor(), Vec3::from(s.specular_color_factor())),
            None => (1.0, Vec3::ONE),
        };
        Ok(SceneMaterial {
            base_color: Vec3::new(r, g, b),
            base_color_texture,
            metallic: pbr.metallic_factor(),
            roughness: pbr.roughness_factor(),
            specular_factor,
            specular_color,
        })
    }

    /// Decodes image `index` (PNG or JPEG from a buffer view, a `data:` URI or a file) into a
    /// linear texture, treating its RGB as sRGB-encoded.
    fn decode_image(&self, index: usize, buffers: &[Cow<[u8]>]) -> Result<Texture> {
        let json = &self.doc.as_json().images[index];
        let what = format!("image {index}");
        let bytes: Cow<[u8]> = match (&json.buffer_view, &json.uri) {
            (Some(view), _) => {
                let view = self.doc.views().nth(view.value()).ok_or_else(|| {
                    self.invalid(format!("{what}: no buffer view {}", view.value()))
                })?;
                Cow::Borrowed(self.view_bytes(&view, buffers)?)
            }
            (None, Some(uri)) => Cow::Owned(self.read_uri(uri, &what, None)?),
            (None, None) => {
                return Err(self.invalid(format!("{what} has neither a uri nor a bufferView")));
            }
        };
        let decoded = image::load_from_memory(&bytes)
            .map_err(|e| self.invalid(format!("{what}: cannot decode: {e}")))?;
        let rgb = decoded.to_rgb32f();
        Texture::from_srgb(rgb.width(), rgb.height(), rgb.as_raw())
            .ok_or_else(|| self.invalid(format!("{what} has no pixels")))
    }
}

/// Vertices of one primitive (in its node's space) and its triangles as vertex index triples.
struct PrimitiveTriangles {
    positions: Vec<Vec3>,
    normals: Option<Vec<Vec3>>,
    uvs: Option<Vec<Vec2>>,
    indices: Vec<[usize; 3]>,
}

/// A 256-pixel-wide image size for `aspect` (width / height), at least one pixel high.
fn provisional_size(aspect: f32) -> (u32, u32) {
    (256, ((256.0 / aspect).round() as u32).max(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uris_stay_in_the_folder() {
        let f = Path::new("/scenes/a");
        assert_eq!(
            resolve_relative_uri(f, "x.bin").unwrap(),
            Path::new("/scenes/a/x.bin")
        );
        assert_eq!(
            resolve_relative_uri(f, "t/../x%20y.bin").unwrap(),
            Path::new("/scenes/a/x y.bin")
        );
        assert_eq!(
            resolve_relative_uri(f, "./t//u.png").unwrap(),
            Path::new("/scenes/a/t/u.png")
        );
        for bad in [
            "../x.bin",
            "t/../../x.bin",
            "%2E%2E/x.bin",
            "/etc/passwd",
            "%2Fetc%2Fpasswd",
            "file:///x",
            "C:/x",
            "x%zz",
            "",
            "t/..",
        ] {
            assert!(resolve_relative_uri(f, bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn data_uris_decode() {
        assert_eq!(
            decode_data_uri("application/octet-stream;base64,AAEC").unwrap(),
            vec![0, 1, 2]
        );
        assert_eq!(decode_data_uri(",a%20b").unwrap(), b"a b".to_vec());
        assert!(decode_data_uri("application/octet-stream;base64").is_err());
        assert!(decode_data_uri(";base64,!!!").is_err());
    }
}
