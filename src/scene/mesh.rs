//! The triangle soup a scene is made of: per-triangle world-space vertex positions, unit shading
//! normals, texture coordinates and a material index, plus builders for the analytic shapes of
//! the built-in scenes (UV spheres and quads). Degenerate and non-finite triangles never enter a
//! mesh, so every triangle has a well-defined geometric normal.

use glam::{Vec2, Vec3};

/// A list of triangles in world space. Triangle `i` has vertices `positions()[i]`, wound
/// counter-clockwise when seen from its front side, so its geometric normal is
/// `normalize((p1 − p0) × (p2 − p0))`.
#[derive(Clone, Debug, Default)]
pub struct TriangleMesh {
    positions: Vec<[Vec3; 3]>,
    normals: Vec<[Vec3; 3]>,
    uvs: Vec<[Vec2; 3]>,
    material_ids: Vec<u32>,
}

impl TriangleMesh {
    /// An empty mesh.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one triangle and returns `true`, or skips it and returns `false` when it has zero
    /// area or a non-finite coordinate. Missing normals (`None`) become the geometric normal;
    /// a given normal is normalised, and one that is zero or non-finite is replaced by the
    /// geometric normal too.
    pub fn push(
        &mut self,
        positions: [Vec3; 3],
        normals: Option<[Vec3; 3]>,
        uvs: [Vec2; 3],
        material: u32,
    ) -> bool {
        if !positions.iter().all(|p| p.is_finite()) {
            return false;
        }
        // The area vector (p1 − p0) × (p2 − p0); zero (or underflowing) means no surface.
        let area = (positions[1] - positions[0]).cross(positions[2] - positions[0]);
        let n_geometric = area.normalize_or_zero();
        if n_geometric == Vec3::ZERO || !n_geometric.is_finite() {
            return false;
        }
        let normals = match normals {
            Some(ns) => ns.map(|n| {
                let u = n.normalize_or_zero();
                if u == Vec3::ZERO || !u.is_finite() {
                    n_geometric
                } else {
                    u
                }
            }),
            None => [n_geometric; 3],
        };
        let uvs = uvs.map(|uv| if uv.is_finite() { uv } else { Vec2::ZERO });
        self.positions.push(positions);
        self.normals.push(normals);
        self.uvs.push(uvs);
        self.material_ids.push(material);
        true
    }

    /// The number of triangles.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Whether the mesh has no triangles.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Vertex positions in world space, three per triangle.
    pub fn positions(&self) -> &[[Vec3; 3]] {
        &self.positions
    }

    /// Unit shading normals in world space, three per triangle (on the front side of their
    /// triangle as authored; they need not agree with the geometric normal).
    pub fn normals(&self) -> &[[Vec3; 3]] {
        &self.normals
    }

    /// Texture coordinates, three per triangle; (0, 0) is the top-left corner of a texture.
    pub fn uvs(&self) -> &[[Vec2; 3]] {
        &self.uvs
    }

    /// The material index of each triangle, into [`crate::scene::Scene::materials`].
    pub fn material_ids(&self) -> &[u32] {
        &self.material_ids
    }

    /// The unit geometric normal of triangle `i`, `normalize((p1 − p0) × (p2 − p0))`.
    ///
    /// # Panics
    /// If `i >= self.len()`.
    pub fn geometric_normal(&self, i: usize) -> Vec3 {
        let [p0, p1, p2] = self.positions[i];
        (p1 - p0).cross(p2 - p0).normalize()
    }

    /// The axis-aligned bounding box `(min, max)` of all vertices, or `None` for an empty mesh.
    pub fn bounds(&self) -> Option<(Vec3, Vec3)> {
        let mut it = self.positions.iter().flatten();
        let first = *it.next()?;
        Some(it.fold((first, first), |(lo, hi), &p| (lo.min(p), hi.max(p))))
    }

    /// Adds a UV sphere of `rings` latitude bands and `segments` longitude slices with smooth
    /// normals `(p − centre) / radius`, wound outwards, with `u` along longitude and `v` from the
    /// north (+Y) pole to the south pole. It has `2 · segments · (rings − 1)` triangles; `rings`
    /// is clamped to at least 2 and `segments` to at least 3.
    pub fn add_uv_sphere(
        &mut self,
        centre: Vec3,
        radius: f32,
        rings: u32,
        segments: u32,
        material: u32,
    ) {
        let (rings, segments) = (rings.max(2), segments.max(3));
        // Unit direction of the grid vertex (i, j): θ = π i / rings from +Y, φ = 2π j / segments,
        // d = (sinθ sinφ, cosθ, sinθ cosφ). Computed in f64 so the poles and seams are exact.
        let dir = |i: u32, j: u32| {
            let theta = std::f64::consts::PI * f64::from(i) / f64::from(rings);
            let phi = std::f64::consts::TAU * f64::from(j % segments) / f64::from(segments);
            let (st, ct) = if i == 0 {
                (0.0, 1.0)
            } else if i == rings {
                (0.0, -1.0)
            } else {
                theta.sin_cos()
            };
            let (sp, cp) = phi.sin_cos();
            Vec3::new((st * sp) as f32, ct as f32, (st * cp) as f32)
        };
        let uv = |i: u32, j: u32| Vec2::new(j as f32 / segments as f32, i as f32 / rings as f32);
        let vertex = |i: u32, j: u32| {
            let d = dir(i, j);
            (centre + radius * d, d, uv(i, j))
        };
        for i in 0..rings {
            for j in 0..segments {
                // The grid cell between rings i, i+1 and slices j, j+1: seen from outside, with +Y
                // up, φ increases to the right, so (i, j) → (i+1, j) → (i+1, j+1) is counter-clockwise.
                let a = vertex(i, j);
                let b = vertex(i + 1, j);
                let c = vertex(i + 1, j + 1);
                let d = vertex(i, j + 1);
                if i != rings - 1 {
                    self.push(
                        [a.0, b.0, c.0],
                        Some([a.1, b.1, c.1]),
                        [a.2, b.2, c.2],
                        material,
                    );
                }
                if i != 0 {
                    self.push(
                        [a.0, c.0, d.0],
                        Some([a.1, c.1, d.1]),
                        [a.2, c.2, d.2],
                        material,
                    );
                }
            }
        }
    }

    /// Adds the planar quad `corners[0..4]` (counter-clockwise seen from its front) as two
    /// triangles with the flat geometric normal and uvs (0,0), (1,0), (1,1), (0,1) scaled by
    /// `uv_scale`.
    pub fn add_quad(&mut self, corners: [Vec3; 4], uv_scale: f32, material: u32) {
        let uv = [
            Vec2::new(0.0, 0.0),
            Vec2::new(1.0, 0.0),
            Vec2::new(1.0, 1.0),
            Vec2::new(0.0, 1.0),
        ]
        .map(|t| t * uv_scale);
        let [a, b, c, d] = corners;
        self.push([a, b, c], None, [uv[0], uv[1], uv[2]], material);
        self.push([a, c, d], None, [uv[0], uv[2], uv[3]], material);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sphere_is_closed_outward_and_round() {
        let mut m = TriangleMesh::new();
        let c = Vec3::new(0.5, 1.0, -2.0);
        m.add_uv_sphere(c, 2.0, 8, 12, 3);
        assert_eq!(m.len(), 2 * 12 * 7);
        // Divergence theorem: the enclosed volume Σ p0·((p1−p0)×(p2−p0))/6 is positive for
        // outward winding and close to 4/3 π r³ from below (an inscribed polytope).
        let mut volume = 0.0f64;
        for (i, t) in m.positions().iter().enumerate() {
            let [p0, p1, p2] = t.map(|p| p - c);
            volume += f64::from(p0.dot((p1 - p0).cross(p2 - p0))) / 6.0;
            assert!(
                m.geometric_normal(i).dot(m.normals()[i][0]) > 0.5,
                "triangle {i}"
            );
            for p in t {
                assert!(((*p - c).length() - 2.0).abs() < 1e-5);
            }
        }
        let sphere = 4.0 / 3.0 * std::f64::consts::PI * 8.0;
        assert!(
            volume > 0.8 * sphere && volume < sphere,
            "{volume} vs {sphere}"
        );
        assert!(m.material_ids().iter().all(|&id| id == 3));
    }

    #[test]
    fn degenerate_triangles_are_skipped() {
        let mut m = TriangleMesh::new();
        let uv = [Vec2::ZERO; 3];
        assert!(!m.push([Vec3::ZERO, Vec3::X, 2.0 * Vec3::X], None, uv, 0));
        assert!(!m.push([Vec3::ZERO, Vec3::X, Vec3::NAN], None, uv, 0));
        assert!(m.push(
            [Vec3::ZERO, Vec3::X, Vec3::Y],
            Some([Vec3::ZERO, 2.0 * Vec3::Z, Vec3::X]),
            uv,
            0
        ));
        assert_eq!(m.len(), 1);
        assert_eq!(m.normals()[0], [Vec3::Z, Vec3::Z, Vec3::X]);
        assert_eq!(m.bounds(), Some((Vec3::ZERO, Vec3::new(1.0, 1.0, 0.0))));
    }
}
