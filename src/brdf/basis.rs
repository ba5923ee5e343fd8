//! The shading basis: an orthonormal basis around a surface normal, so that every BRDF can
//! be written with the normal along +Z (`cos θ = w.z`).

use glam::Vec3;

/// An orthonormal basis `(tangent, bitangent, normal)` built from a unit normal, right-handed
/// (`tangent × bitangent = normal`). Local coordinates have the normal along +Z.
///
/// The basis is the branchless construction of Duff et al., continuous everywhere except where
/// `n.z` changes sign, with no singularity at `n = ±Z`:
///
/// ```text
/// s = sign(n.z),  a = −1 / (s + n.z),  b = n.x n.y a
/// t = (1 + s n.x² a,  s b,  −s n.x)
/// b = (b,  s + n.y² a,  −n.y)
/// ```
///
/// ## References
/// T. Duff, J. Burgess, P. Christensen, C. Hery, A. Kensler, M. Liani, R. Villemin,
/// "Building an Orthonormal Basis, Revisited", JCGT 6(1), 2017.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShadingBasis {
    /// The first tangent, local +X.
    pub tangent: Vec3,
    /// The second tangent, local +Y.
    pub bitangent: Vec3,
    /// The unit normal, local +Z.
    pub normal: Vec3,
}

impl ShadingBasis {
    /// The basis around the unit normal `n` (the caller normalises it; the basis is orthonormal
    /// only to the extent that `n` is of unit length).
    #[inline]
    pub fn new(n: Vec3) -> Self {
        let s = 1.0f32.copysign(n.z);
        let a = -1.0 / (s + n.z);
        let b = n.x * n.y * a;
        let tangent = Vec3::new(1.0 + s * n.x * n.x * a, s * b, -s * n.x);
        let bitangent = Vec3::new(b, s + n.y * n.y * a, -n.y);
        ShadingBasis {
            tangent,
            bitangent,
            normal: n,
        }
    }

    /// World-space vector `v` in local coordinates: `(v·t, v·b, v·n)`.
    #[inline]
    pub fn to_local(&self, v: Vec3) -> Vec3 {
        Vec3::new(
            v.dot(self.tangent),
            v.dot(self.bitangent),
            v.dot(self.normal),
        )
    }

    /// Local vector `v` in world coordinates: `v.x t + v.y b + v.z n`.
    #[inline]
    pub fn to_world(&self, v: Vec3) -> Vec3 {
        self.tangent * v.x + self.bitangent * v.y + self.normal * v.z
    }
}
