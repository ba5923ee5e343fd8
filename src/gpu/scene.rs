//! The scene on the GPU: the CPU's own BVH flattened into 8-wide nodes with float boxes, the
//! triangles in its leaf order, the per-triangle attributes of hit records, the materials and
//! their textures; and the primary-hit kernel that turns camera rays into shading points once
//! per run.

use super::GpuContext;
use super::kernels::{
    Kernel, PassTimer, ReadBack, output, staging, storage, submit_and_read_all, uniform,
};
use super::layout::{
    BvhChild, BvhNode, CameraRay, CountParams, EMPTY_CHILD, GpuMaterial, GpuPoint, LeafTriangle,
    POINT_BACKGROUND, POINT_SURFACE, TriangleAttributes,
};
use super::shaders::PRIMARY;
use crate::error::Result;
use crate::estimator::{ShadingPoint, ShadingPoints};
use crate::scene::{Bvh, Scene, pixel_offsets};
use glam::Vec3;

/// Moves each coordinate of a decoded box two ulps outwards, so that the float box contains
/// everything the quantised one does whatever the decoding's rounding.
fn widen(lo: Vec3, hi: Vec3) -> ([f32; 3], [f32; 3]) {
    let down = |x: f32| x.next_down().next_down();
    let up = |x: f32| x.next_up().next_up();
    (lo.to_array().map(down), hi.to_array().map(up))
}

/// The CPU's CWBVH as 8-wide nodes with float boxes, and its leaf triangles in leaf order. An
/// empty mesh gives one node of empty slots and no triangles.
pub fn flatten_bvh(bvh: &Bvh) -> (Vec<BvhNode>, Vec<LeafTriangle>) {
    let empty = BvhChild {
        index: EMPTY_CHILD,
        ..Default::default()
    };
    let Some(cw) = bvh.cwbvh() else {
        return (
            vec![BvhNode {
                children: [empty; 8],
            }],
            Vec::new(),
        );
    };
    let nodes = cw
        .nodes
        .iter()
        .map(|node| {
            let mut children = [empty; 8];
            for (k, c) in children.iter_mut().enumerate() {
                if node.is_child_empty(k) {
                    continue;
                }
                let aabb = node.child_aabb(k);
                let (lo, hi) = widen(aabb.min.into(), aabb.max.into());
                let (index, count) = if node.is_leaf(k) {
                    node.child_primitives(k)
                } else {
                    (node.child_node_index(k), 0)
                };
                *c = BvhChild {
                    lo,
                    count,
                    hi,
                    index,
                };
            }
            BvhNode { children }
        })
        .collect();
    let positions = bvh.mesh().positions();
    let triangles = cw
        .primitive_indices
        .iter()
        .map(|&i| {
            let [v0, v1, v2] = positions[i as usize].map(|v| v.to_array());
            LeafTriangle {
                v0,
                mesh_index: i,
                v1,
                v2,
                ..Default::default()
            }
        })
        .collect();
    (nodes, triangles)
}

/// The scene's buffers on the device.
#[derive(Debug)]
pub struct GpuScene {
    /// The flattened BVH (group 0, binding 0).
    pub nodes: wgpu::Buffer,
    /// The leaf triangles (group 0, binding 1).
    pub triangles: wgpu::Buffer,
    attributes: wgpu::Buffer,
    materials: wgpu::Buffer,
    texels: wgpu::Buffer,
}

impl GpuScene {
    /// Uploads `scene`.
    pub fn new(ctx: &GpuContext, scene: &Scene) -> Self {
        let (nodes, triangles) = flatten_bvh(scene.bvh());
        let mesh = scene.mesh();
        let a = |v: Vec3| v.to_array();
        let attributes: Vec<TriangleAttributes> = (0..mesh.len())
            .map(|i| {
                let [p0, p1, p2] = mesh.positions()[i];
                let [n0, n1, n2] = mesh.normals()[i];
                let [uv0, uv1, uv2] = mesh.uvs()[i];
                TriangleAttributes {
                    p0: a(p0),
                    material: mesh.material_ids()[i],
                    p1: a(p1),
                    p2: a(p2),
                    geometric_normal: a(mesh.geometric_normal(i)),
                    n0: a(n0),
                    n1: a(n1),
                    n2: a(n2),
                    uv0: uv0.to_array(),
                    uv1: uv1.to_array(),
                    uv2: uv2.to_array(),
                    ..Default::default()
                }
            })
            .collect();
        let mut texels: Vec<[f32; 4]> = Vec::new();
        let mut offsets = Vec::new();
        for t in scene.textures() {
            offsets.push(texels.len() as u32);
            texels.extend(t.texels().iter().map(|c| c.extend(0.0).to_array()));
        }
        let materials: Vec<GpuMaterial> = scene
            .materials()
            .iter()
            .map(|m| {
                let texture = m
                    .base_color_texture
                    .and_then(|id| scene.textures().get(id.0 as usize).map(|t| (id.0, t)));
                let (texture_offset, texture_width, texture_height) = match texture {
                    Some((id, t)) => (offsets[id as usize], t.width(), t.height()),
                    None => (0, 0, 0),
                };
                GpuMaterial {
                    base_color: a(m.base_color),
                    metallic: m.metallic,
                    specular_color: a(m.specular_color),
                    roughness: m.roughness,
                    specular_factor: m.specular_factor,
                    texture_offset,
                    texture_width,
                    texture_height,
                }
            })
            .collect();
        GpuScene {
            nodes: storage(ctx, "bvh nodes", &nodes),
            triangles: storage(ctx, "bvh triangles", &triangles),
            attributes: storage(ctx, "triangle attributes", &attributes),
            materials: storage(ctx, "materials", &materials),
            texels: storage(ctx, "texels", &texels),
        }
    }
}

/// A run of consecutive shading points in its own storage buffer: the unit of the kernels'
/// dispatches, so that no buffer exceeds the adapter's limits ([`GpuContext::points_per_tile`]).
#[derive(Debug)]
pub struct PointTile {
    /// The index of the tile's first point among all the image's points.
    pub start: u32,
    /// Points in the tile.
    pub count: u32,
    /// The tile's points (storage, read by the estimator kernels).
    pub buffer: wgpu::Buffer,
}

/// The shading points of an image on the device, `per_pixel` consecutive ones per pixel, in
/// tiles of consecutive points, with the host's copy.
#[derive(Debug)]
pub struct GpuPoints {
    /// The points in order, tile by tile (one tile unless the image exceeds the limits).
    pub tiles: Vec<PointTile>,
    /// The same points on the host.
    pub points: Vec<GpuPoint>,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Points per pixel.
    pub per_pixel: u32,
}

/// The bytes each point takes in the largest of the per-point buffers (points, results, camera
/// rays), which sets the points per tile.
pub(crate) const POINT_BYTES: u64 = size_of::<GpuPoint>() as u64;

impl GpuPoints {
    /// Traces the primary rays of `scene`'s camera on the GPU, `per_pixel` (at least 1) fixed
    /// rays per pixel at the CPU's sub-pixel positions: the GPU twin of
    /// [`ShadingPoints::build`]. One dispatch per tile of points.
    ///
    /// # Errors
    /// [`crate::Error::Gpu`] when the kernel cannot be built or run.
    pub fn trace(
        ctx: &GpuContext,
        gpu_scene: &GpuScene,
        scene: &Scene,
        per_pixel: u32,
    ) -> Result<Self> {
        let camera = scene.camera();
        let (width, height) = (camera.width(), camera.height());
        let per_pixel = per_pixel.max(1);
        let offsets = pixel_offsets(per_pixel);
        let rays: Vec<CameraRay> = (0..width * height)
            .flat_map(|p| {
                let (x, y) = (p % width, p / width);
                offsets.iter().map(move |&sub| {
                    let (origin, dir) = camera.ray(x, y, sub);
                    CameraRay {
                        origin: origin.to_array(),
                        dir: dir.to_array(),
                        ..Default::default()
                    }
                })
            })
            .collect();
        let kernel = Kernel::new(ctx, &PRIMARY, "main")?;
        let g0 = kernel.bind(ctx, 0, &[&gpu_scene.nodes, &gpu_scene.triangles]);
        let mut encoder = ctx
            .device()
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("primary"),
            });
        let mut tiles = Vec::new();
        let mut stagings = Vec::new();
        let ranges = ctx.tiles(rays.len(), POINT_BYTES);
        let mut timer = PassTimer::default();
        timer.start(ctx, ranges.len() as u32);
        for (k, (start, count)) in ranges.into_iter().enumerate() {
            let tile_rays = &rays[start as usize..(start + count) as usize];
            let params = uniform(
                ctx,
                "primary params",
                &CountParams {
                    count,
                    ..Default::default()
                },
            );
            let rays = storage(ctx, "camera rays", tile_rays);
            let buffer = output::<GpuPoint>(ctx, "shading points", count as usize);
            let g1 = kernel.bind(
                ctx,
                1,
                &[
                    &params,
                    &gpu_scene.attributes,
                    &gpu_scene.materials,
                    &gpu_scene.texels,
                    &rays,
                    &buffer,
                ],
            );
            kernel.dispatch_timed(&mut encoder, &[&g0, &g1], count, timer.pass(k as u32));
            stagings.push(staging(
                ctx,
                "shading points read-back",
                POINT_BYTES * u64::from(count),
            ));
            tiles.push(PointTile {
                start,
                count,
                buffer,
            });
        }
        timer.resolve(&mut encoder);
        let reads: Vec<ReadBack<'_>> = tiles
            .iter()
            .zip(&stagings)
            .map(|(t, s)| ReadBack {
                src: &t.buffer,
                staging: s,
                count: t.count as usize,
            })
            .collect();
        let mut points = Vec::with_capacity(rays.len());
        submit_and_read_all(ctx, encoder, &reads, None, &mut points)?;
        let (ns, clock) = timer.finish(ctx);
        tracing::info!(
            "primary hits: {} points in {} tile(s), {:.3} ms ({})",
            points.len(),
            tiles.len(),
            ns as f64 * 1e-6,
            clock.describe()
        );
        Ok(GpuPoints {
            tiles,
            points,
            width,
            height,
            per_pixel,
        })
    }

    /// Uploads points built on the CPU (so that estimator kernels can be compared with the CPU
    /// estimators on identical points).
    pub fn from_cpu(ctx: &GpuContext, points: &ShadingPoints) -> Self {
        Self::from_points(
            ctx,
            points.points(),
            (points.width(), points.height()),
            points.per_pixel(),
        )
    }

    /// Uploads any points, `per_pixel` per pixel of a `width × height` image.
    ///
    /// # Panics
    /// If `points.len() != width · height · per_pixel`.
    pub fn from_points(
        ctx: &GpuContext,
        points: &[ShadingPoint],
        (width, height): (u32, u32),
        per_pixel: u32,
    ) -> Self {
        assert_eq!(
            points.len(),
            (width * height * per_pixel) as usize,
            "points for a {width}×{height} image, {per_pixel} per pixel"
        );
        let host: Vec<GpuPoint> = points.iter().map(gpu_point).collect();
        let tiles = ctx
            .tiles(host.len(), POINT_BYTES)
            .into_iter()
            .map(|(start, count)| PointTile {
                start,
                count,
                buffer: storage(
                    ctx,
                    "shading points",
                    &host[start as usize..(start + count) as usize],
                ),
            })
            .collect();
        GpuPoints {
            tiles,
            points: host,
            width,
            height,
            per_pixel,
        }
    }
}

/// A CPU shading point in the GPU's layout (the material id is not known to the CPU point and
/// is left 0).
pub fn gpu_point(p: &ShadingPoint) -> GpuPoint {
    match p {
        ShadingPoint::Background(dir) => GpuPoint {
            origin: dir.to_array(),
            kind: POINT_BACKGROUND,
            ..Default::default()
        },
        ShadingPoint::Surface(s) => GpuPoint {
            origin: s.origin.to_array(),
            kind: POINT_SURFACE,
            geometric_normal: s.geometric_normal.to_array(),
            material: 0,
            tangent: s.basis.tangent.to_array(),
            bitangent: s.basis.bitangent.to_array(),
            normal: s.basis.normal.to_array(),
            wo: s.wo.to_array(),
            base_color: s.material.base_color.to_array(),
            metallic: s.material.metallic,
            specular_color: s.material.specular_color.to_array(),
            roughness: s.material.roughness,
            specular_factor: s.material.specular_factor,
            ..Default::default()
        },
    }
}
