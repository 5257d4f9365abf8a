//! Exact volume and centroid of a tetrahedron cut by planes: the part of a
//! 3D element inside a solid made of convex prisms (a polygon extruded along
//! z, split into triangles), for the open share of a cut element.
//!
//! A convex polyhedron is kept as its faces, each a convex loop of vertices
//! in any winding. Clipping it by a plane clips every face by the plane
//! (Sutherland–Hodgman) and closes the cut with a cap: the vertices on the
//! plane, put in order around their centroid. Volumes come from a fan of
//! tetrahedra on a point inside, so the windings never matter.

use nalgebra::Vector3;

type V3 = Vector3<f64>;

/// A convex polyhedron as its faces.
#[derive(Debug, Clone)]
pub struct ConvexPolyhedron {
    faces: Vec<Vec<V3>>,
    /// Distances below this count as on a plane (a round-off of the
    /// polyhedron's size).
    tol: f64,
}

impl ConvexPolyhedron {
    /// The tetrahedron with vertices `v`.
    pub fn tetrahedron(v: [V3; 4]) -> Self {
        let size = (1..4).map(|i| (v[i] - v[0]).norm()).fold(0.0, f64::max);
        let faces = [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]].iter().map(|f| f.map(|i| v[i]).to_vec()).collect();
        ConvexPolyhedron { faces, tol: 1e-12 * size }
    }

    /// Keeps the part where `n · x >= c` (`n` need not be a unit vector).
    /// A plane that cuts nothing off leaves the faces as they are, so a
    /// face lying in the plane is not doubled by a cap.
    pub fn clip(&mut self, n: V3, c: f64) {
        let tol = self.tol * n.norm();
        let side = |x: &V3| {
            let s = n.dot(x) - c;
            if s.abs() <= tol {
                0.0
            } else {
                s
            }
        };
        let sides = self.faces.iter().flatten().map(side);
        let (kept, dropped) = sides.fold((false, false), |(k, d), s| (k || s > 0.0, d || s < 0.0));
        if !dropped {
            return;
        }
        if !kept {
            self.faces.clear();
            return;
        }
        let mut cap = Vec::new();
        for face in &mut self.faces {
            let input = std::mem::take(face);
            for i in 0..input.len() {
                let (u, w) = (input[i], input[(i + 1) % input.len()]);
                let (su, sw) = (side(&u), side(&w));
                if su >= 0.0 {
                    face.push(u);
                    if su == 0.0 {
                        cap.push(u);
                    }
                }
                if (su > 0.0 && sw < 0.0) || (su < 0.0 && sw > 0.0) {
                    let x = u + (w - u) * (su / (su - sw));
                    face.push(x);
                    cap.push(x);
                }
            }
        }
        self.faces.retain(|f| f.len() >= 3);
        if cap.len() >= 3 {
            let centre = cap.iter().sum::<V3>() / cap.len() as f64;
            // Two directions in the plane, to order the cap by angle.
            let a = if n.x.abs() < 0.9 * n.norm() { V3::x() } else { V3::y() };
            let u = n.cross(&a).normalize();
            let w = n.normalize().cross(&u);
            let angle = |x: &V3| (x - centre).dot(&w).atan2((x - centre).dot(&u));
            cap.sort_by(|p, q| angle(p).total_cmp(&angle(q)));
            self.faces.push(cap);
        }
    }

    /// The polyhedron's volume and first moment (volume × centroid).
    pub fn volume_and_moment(&self) -> (f64, V3) {
        let count: usize = self.faces.iter().map(Vec::len).sum();
        if count == 0 {
            return (0.0, V3::zeros());
        }
        let r = self.faces.iter().flatten().sum::<V3>() / count as f64;
        let (mut volume, mut moment) = (0.0, V3::zeros());
        for f in &self.faces {
            for i in 1..f.len() - 1 {
                let v = (f[0] - r).dot(&(f[i] - r).cross(&(f[i + 1] - r))).abs() / 6.0;
                volume += v;
                moment += (r + f[0] + f[i] + f[i + 1]) * (v / 4.0);
            }
        }
        (volume, moment)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit cube's corner tetrahedron cut by x + y + z >= 1/2 at
    /// several planes, against the closed forms: the corner below the plane
    /// is a tetrahedron of volume a³/6 with its centroid at a/4 on each axis.
    #[test]
    fn a_corner_cut_off_is_the_closed_form() {
        let tet = [V3::zeros(), V3::x(), V3::y(), V3::z()];
        let (whole, whole_m) = ConvexPolyhedron::tetrahedron(tet).volume_and_moment();
        assert!((whole - 1.0 / 6.0).abs() < 1e-15);
        assert!((whole_m / whole - V3::repeat(0.25)).norm() < 1e-15);
        for a in [0.1, 0.5, 0.9] {
            // Keep the part beyond the plane x + y + z = a.
            let mut p = ConvexPolyhedron::tetrahedron(tet);
            p.clip(V3::repeat(1.0), a);
            let (v, m) = p.volume_and_moment();
            let (corner, corner_m) = (a * a * a / 6.0, V3::repeat(a / 4.0) * (a * a * a / 6.0));
            assert!((v - (whole - corner)).abs() < 1e-14, "{a}: {v}");
            assert!((m - (whole_m - corner_m)).norm() < 1e-14, "{a}: {m:?}");
            // And the corner itself, from the other side.
            let mut q = ConvexPolyhedron::tetrahedron(tet);
            q.clip(V3::repeat(-1.0), -a);
            let (v, m) = q.volume_and_moment();
            assert!((v - corner).abs() < 1e-14 && (m - corner_m).norm() < 1e-14, "{a}: {v}, {m:?}");
        }
        // A plane through a face keeps all or nothing.
        let mut p = ConvexPolyhedron::tetrahedron(tet);
        p.clip(V3::z(), 0.0);
        assert!((p.volume_and_moment().0 - whole).abs() < 1e-15);
        p.clip(-V3::z(), 0.0);
        assert!(p.volume_and_moment().0.abs() < 1e-15);
    }
}
