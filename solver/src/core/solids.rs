//! Solid shapes inside the domain (weirs, dykes, gates, sloped beds, piers)
//! and the geometry queries the boundary conditions need of them: the
//! nearest surface point, the normal there and whether a point is inside.
//!
//! Every query goes through parry (`parry2d-f64` for polygons,
//! `parry3d-f64` for closed triangulated surfaces); nothing here walks a
//! polygon by hand except the checks that a polygon is simple (parry's
//! segment intersection test over the pairs of edges) and its orientation
//! (the sign of its area), and the clipping of a polygon by a triangle, and
//! of a tetrahedron by a polygon's prisms, for the exact open part of a cut
//! element ([`Shape::triangle_overlap`], [`Shape::tetrahedron_overlap`]).
//!
//! * A [`Polygon`] is a simple polygon in the (x, y) plane, stored
//!   counter-clockwise (the solid on the left of each edge, parry's outward
//!   segment normal on the right). In 3D it is extruded without end along z:
//!   the quasi-2D scenes, whose front and back are the domain's own walls.
//! * A [`Surface`] is a closed, consistently oriented triangle mesh with
//!   outward normals (an STL file, or a polygon extruded along an axis over a
//!   range, [`Surface::prism`]).
//!
//! The queries are made once per node when a run is set up, and during the
//! run only for points that end a step within a fraction of a cell of a solid
//! ([`crate::core::boundary::solids`]).

use parry2d_f64::math::Vector as V2;
use parry2d_f64::query::PointQueryWithLocation as _;
use parry2d_f64::shape::{Polyline, SegmentPointLocation, TriMesh as TriMesh2};
use parry2d_f64::utils::{point_in_poly2d, segments_intersection2d};
use parry3d_f64::bounding_volume::Aabb;
use parry3d_f64::math::Vector as V3;
use parry3d_f64::query::PointQueryWithLocation as _;
use parry3d_f64::shape::{TriMesh, TriMeshFlags, TrianglePointLocation};

use nalgebra::Vector3;

use crate::core::clip::ConvexPolyhedron;
use crate::core::mesh::Vector;

/// Why a shape cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShapeError {
    /// A polygon needs at least three vertices.
    #[error("{0} vertices: a polygon needs at least 3")]
    TooFewVertices(usize),
    /// A coordinate is NaN or infinite.
    #[error("vertex {0} is not finite")]
    NotFinite(usize),
    /// Two edges of a polygon cross or overlap (edge `i` runs from vertex `i` to `i + 1`).
    #[error("edges {0} and {1} intersect: the polygon is not simple")]
    SelfIntersecting(usize, usize),
    /// The polygon or surface encloses no area or volume.
    #[error("it encloses no area or volume")]
    Degenerate,
    /// A triangle surface is not closed and consistently oriented.
    #[error("the triangle surface is not closed and consistently oriented: {0}")]
    OpenSurface(String),
}

/// A simple polygon in the (x, y) plane, counter-clockwise.
#[derive(Clone)]
pub struct Polygon {
    line: Polyline,
    vertices: Vec<V2>,
    /// Per vertex: the solid is convex there (a re-entrant corner of the water).
    convex: Vec<bool>,
    /// A triangulation (parry's), each triangle counter-clockwise: the
    /// convex pieces [`Shape::tetrahedron_overlap`] clips a 3D element by.
    /// Empty if parry finds none.
    triangles: Vec<[V2; 3]>,
}

impl std::fmt::Debug for Polygon {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Polygon").field("vertices", &self.vertices).finish()
    }
}

/// Twice the signed area of a closed polygon (positive counter-clockwise).
fn twice_area(v: &[V2]) -> f64 {
    (0..v.len()).map(|i| v[i].perp_dot(v[(i + 1) % v.len()])).sum()
}

impl Polygon {
    /// A polygon from its vertices in either orientation; refused unless
    /// it is simple, finite and has three vertices or more.
    pub fn new(vertices: &[[f64; 2]]) -> Result<Self, ShapeError> {
        let n = vertices.len();
        if n < 3 {
            return Err(ShapeError::TooFewVertices(n));
        }
        if let Some(i) = vertices.iter().position(|v| !(v[0].is_finite() && v[1].is_finite())) {
            return Err(ShapeError::NotFinite(i));
        }
        let mut v: Vec<V2> = vertices.iter().map(|p| V2::new(p[0], p[1])).collect();
        let scale = v.iter().fold(0.0f64, |m, p| m.max(p.abs().max_element())).max(1e-300);
        let eps = 1e-12 * scale;
        for i in 0..n {
            if (v[(i + 1) % n] - v[i]).length() <= eps {
                return Err(ShapeError::SelfIntersecting(i, (i + 1) % n));
            }
        }
        // Every pair of edges: adjacent edges meet at their shared vertex
        // only, the others not at all.
        for i in 0..n {
            for j in i + 1..n {
                let (a, b, c, d) = (v[i], v[(i + 1) % n], v[j], v[(j + 1) % n]);
                let adjacent = j == i + 1 || (i == 0 && j == n - 1);
                if adjacent {
                    // Adjacent edges share a vertex; they overlap only if
                    // one turns straight back along the other.
                    let (u, w) = if j == i + 1 { (b - a, d - c) } else { (d - c, b - a) };
                    if u.perp_dot(w).abs() <= eps * (u.length() + w.length()) && u.dot(w) < 0.0 {
                        return Err(ShapeError::SelfIntersecting(i, j));
                    }
                    continue;
                }
                if segments_intersection2d(a, b, c, d, eps).is_some() {
                    return Err(ShapeError::SelfIntersecting(i, j));
                }
            }
        }
        let area = twice_area(&v);
        if area.abs() <= eps * scale {
            return Err(ShapeError::Degenerate);
        }
        if area < 0.0 {
            v.reverse();
        }
        let convex = (0..n)
            .map(|i| {
                let (prev, next) = (v[(i + n - 1) % n], v[(i + 1) % n]);
                (v[i] - prev).perp_dot(next - v[i]) > 0.0
            })
            .collect();
        let indices = (0..n as u32).map(|i| [i, (i + 1) % n as u32]).collect();
        let line = Polyline::new(v.clone(), Some(indices));
        let triangles = TriMesh2::from_polygon(v.clone())
            .map(|t| {
                t.indices()
                    .iter()
                    .map(|i| {
                        let [a, b, c] = i.map(|k| v[k as usize]);
                        if (b - a).perp_dot(c - a) < 0.0 {
                            [a, c, b]
                        } else {
                            [a, b, c]
                        }
                    })
                    .collect()
            })
            .unwrap_or_default();
        Ok(Polygon { line, vertices: v, convex, triangles })
    }

    /// The vertices, counter-clockwise.
    pub fn vertices(&self) -> impl Iterator<Item = [f64; 2]> + '_ {
        self.vertices.iter().map(|v| [v.x, v.y])
    }

    /// The normals into the solid of the two edges that meet at `(x, y)`,
    /// if it is a convex vertex (to round-off).
    fn vertex_faces(&self, x: f64, y: f64) -> Option<[V2; 2]> {
        let p = V2::new(x, y);
        let n = self.vertices.len();
        let k = (0..n).find(|&k| self.convex[k] && (self.vertices[k] - p).length() <= 1e-12 * (1.0 + p.length()))?;
        let inward = |s: usize| -self.line.segment(s as u32).normal().unwrap_or(V2::ZERO);
        Some([inward((k + n - 1) % n), inward(k)])
    }

    /// The normals into the solid of the outer faces of the convex
    /// vertices strictly within `h` of `(x, y)` along each axis (within a
    /// grid node's support), if there are any and they are consecutive
    /// along the polygon and turn by less than half a turn together.
    fn support_faces(&self, x: f64, y: f64, h: f64) -> Option<[V2; 2]> {
        let (p, n, lim) = (V2::new(x, y), self.vertices.len(), h * (1.0 - 1e-9));
        let near = |k: usize| self.convex[k] && (self.vertices[k] - p).abs().max_element() < lim;
        // The first vertex of the run: near, with its predecessor not.
        let first = (0..n).find(|&k| near(k) && !near((k + n - 1) % n))?;
        let count = (0..n).take_while(|&i| near((first + i) % n)).count();
        if (0..n).filter(|&k| near(k)).count() != count {
            return None;
        }
        let inward = |s: usize| -self.line.segment(s as u32).normal().unwrap_or(V2::ZERO);
        let (a, b) = (inward((first + n - 1) % n), inward((first + count - 1) % n));
        (a.perp_dot(b) > 1e-9).then_some([a, b])
    }

    /// Nearest boundary point, normal into the solid there, inside flag,
    /// distance, and whether the nearest feature is a convex vertex.
    fn project(&self, x: f64, y: f64) -> ([f64; 2], [f64; 2], bool, f64, bool) {
        let p = V2::new(x, y);
        let (proj, (seg, loc)) = self.line.project_local_point_and_get_location(p, false);
        let inside = point_in_poly2d(p, &self.vertices);
        let q = proj.point;
        let d = (p - q).length();
        let n = self.vertices.len();
        let outward = |s: u32| self.line.segment(s).normal().unwrap_or(V2::ZERO);
        let (normal, corner) = match loc {
            SegmentPointLocation::OnEdge(_) => (-outward(seg), false),
            SegmentPointLocation::OnVertex(k) => {
                let vertex = (seg as usize + k as usize) % n;
                let dir = if d > 1e-12 * (1.0 + q.length()) {
                    if inside {
                        (p - q) / d
                    } else {
                        (q - p) / d
                    }
                } else {
                    let before = (vertex + n - 1) % n;
                    -(outward(before as u32) + outward(vertex as u32)).normalize_or_zero()
                };
                (dir, self.convex[vertex])
            }
        };
        // parry may locate a point on a vertex as on the end of an edge
        // (a node on the step's edge at cell 0.02 m, not at 0.01 m): the
        // distance to the convex vertices decides.
        let corner = corner || self.vertex_faces(x, y).is_some();
        ([q.x, q.y], [normal.x, normal.y], inside, d, corner)
    }
}

/// A closed triangle surface with outward normals (3D solids).
#[derive(Clone)]
pub struct Surface {
    mesh: TriMesh,
    /// Per vertex, the triangles that meet there (for [`Surface::on_convex_edge`]).
    incident: Vec<Vec<u32>>,
    /// The polygon and range a prism was built from ([`Surface::prism`]),
    /// kept so that [`Shape::tetrahedron_overlap`] can clip by it exactly.
    extrusion: Option<Box<Extrusion>>,
}

/// A polygon extruded along `axis` over `from..to`.
#[derive(Debug, Clone)]
struct Extrusion {
    polygon: Polygon,
    /// The polygon's two coordinates, then the extrusion axis.
    axes: [usize; 3],
    from: f64,
    to: f64,
}

impl std::fmt::Debug for Surface {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Surface").field("triangles", &self.mesh.num_triangles()).finish()
    }
}

impl Surface {
    /// A surface from vertices and triangles in either orientation (made
    /// outward here); refused unless it is closed and consistently oriented.
    pub fn new(vertices: Vec<[f64; 3]>, triangles: Vec<[u32; 3]>) -> Result<Self, ShapeError> {
        if let Some(i) = vertices.iter().position(|v| v.iter().any(|c| !c.is_finite())) {
            return Err(ShapeError::NotFinite(i));
        }
        if triangles.iter().flatten().any(|&i| i as usize >= vertices.len()) {
            return Err(ShapeError::OpenSurface("a triangle names a vertex that does not exist".into()));
        }
        let v: Vec<V3> = vertices.iter().map(|p| V3::new(p[0], p[1], p[2])).collect();
        // Signed volume by the divergence theorem: negative for inward normals.
        let volume: f64 =
            triangles.iter().map(|t| v[t[0] as usize].dot(v[t[1] as usize].cross(v[t[2] as usize]))).sum();
        let scale = v.iter().fold(0.0f64, |m, p| m.max(p.abs().max_element())).max(1e-300);
        if volume.abs() <= 1e-12 * scale.powi(3) {
            return Err(ShapeError::Degenerate);
        }
        let triangles: Vec<[u32; 3]> =
            if volume < 0.0 { triangles.into_iter().map(|[a, b, c]| [a, c, b]).collect() } else { triangles };
        let mut mesh = TriMesh::new(v, triangles).map_err(|e| ShapeError::OpenSurface(format!("{e:?}")))?;
        mesh.set_flags(TriMeshFlags::MERGE_DUPLICATE_VERTICES | TriMeshFlags::HALF_EDGE_TOPOLOGY)
            .map_err(|e| ShapeError::OpenSurface(format!("{e:?}")))?;
        let topo = mesh.topology().ok_or_else(|| ShapeError::OpenSurface("no topology".into()))?;
        if let Some(i) = topo.half_edges.iter().position(|h| h.twin == u32::MAX) {
            return Err(ShapeError::OpenSurface(format!("edge {i} has only one triangle")));
        }
        mesh.set_flags(
            TriMeshFlags::MERGE_DUPLICATE_VERTICES | TriMeshFlags::HALF_EDGE_TOPOLOGY | TriMeshFlags::ORIENTED,
        )
        .map_err(|e| ShapeError::OpenSurface(format!("{e:?}")))?;
        let mut incident = vec![Vec::new(); mesh.vertices().len()];
        for (t, tri) in mesh.indices().iter().enumerate() {
            for &v in tri {
                incident[v as usize].push(t as u32);
            }
        }
        Ok(Surface { mesh, incident, extrusion: None })
    }

    /// The polygon `poly` extruded along `axis` (0, 1, 2) from `from` to
    /// `to`; its coordinates are those of the two other axes, in order
    /// (for `axis = 1`, (x, z)). The caps are triangulated by parry.
    pub fn prism(poly: &Polygon, axis: usize, from: f64, to: f64) -> Result<Self, ShapeError> {
        let (a, b) = match axis {
            0 => (1, 2),
            1 => (0, 2),
            _ => (0, 1),
        };
        let ring: Vec<[f64; 2]> = poly.vertices().collect();
        let n = ring.len() as u32;
        let point = |uv: [f64; 2], w: f64| {
            let mut p = [0.0; 3];
            (p[a], p[b], p[axis]) = (uv[0], uv[1], w);
            p
        };
        let mut vertices: Vec<[f64; 3]> = ring.iter().map(|&uv| point(uv, from)).collect();
        vertices.extend(ring.iter().map(|&uv| point(uv, to)));
        let caps = TriMesh2::from_polygon(poly.vertices.clone()).ok_or(ShapeError::Degenerate)?;
        let mut triangles = Vec::new();
        for t in caps.indices() {
            triangles.push([t[0], t[2], t[1]]);
            triangles.push([t[0] + n, t[1] + n, t[2] + n]);
        }
        for i in 0..n {
            let j = (i + 1) % n;
            triangles.push([i, j, j + n]);
            triangles.push([i, j + n, i + n]);
        }
        // The orientation is fixed by `new` from the sign of the volume.
        let mut surface = Surface::new(vertices, triangles)?;
        surface.extrusion = Some(Box::new(Extrusion { polygon: poly.clone(), axes: [a, b, axis], from, to }));
        Ok(surface)
    }

    /// The part of the tetrahedron `v` inside the surface: its volume and
    /// first moment (volume × centroid), exact up to round-off.
    ///
    /// The solid's indicator is a signed sum over its triangles of the
    /// columns above them: the points straight above (along +z) a triangle
    /// whose outward normal points down count +1, above one whose normal
    /// points up −1: below a point inside lies one more floor than roof,
    /// below one outside as many of each. A column is convex
    /// (the triangle's footprint prism, above its plane), so each piece is
    /// the tetrahedron clipped by four planes ([`ConvexPolyhedron`]), and
    /// only the triangles under the tetrahedron's top within its footprint
    /// count (found with the mesh's bounding volume tree). Vertical
    /// triangles have no column. The pieces of the triangles that do not
    /// cross the tetrahedron cancel up to round-off.
    pub fn tetrahedron_overlap(&self, v: [Vector3<f64>; 4]) -> (f64, Vector3<f64>) {
        let (lo, hi) = v.iter().fold((v[0], v[0]), |(lo, hi), x| (lo.inf(x), hi.sup(x)));
        let bottom = self.mesh.local_aabb().mins.z;
        let column = Aabb::new(V3::new(lo.x, lo.y, bottom.min(lo.z)), V3::new(hi.x, hi.y, hi.z));
        let whole = ConvexPolyhedron::tetrahedron(v).volume_and_moment();
        let (mut volume, mut moment) = (0.0, Vector3::zeros());
        let vertices = self.mesh.vertices();
        for t in self.mesh.bvh().intersect_aabb(&column) {
            let [a, b, c] = self.mesh.indices()[t as usize].map(|i| {
                let p = vertices[i as usize];
                Vector3::new(p.x, p.y, p.z)
            });
            let n = (b - a).cross(&(c - a));
            if n.z == 0.0 {
                continue;
            }
            // A floor (outward normal down) counts +1 above it, a roof −1.
            let sign = -n.z.signum();
            // Above the triangle's plane; inside its footprint, whose
            // winding in (x, y) is the sign of n.z.
            let up = n * n.z.signum();
            let mut planes = [(up, up.dot(&a)); 4];
            for (k, (p, q)) in [(a, b), (b, c), (c, a)].into_iter().enumerate() {
                let inward = Vector3::new(p.y - q.y, q.x - p.x, 0.0) * n.z.signum();
                planes[k + 1] = (inward, inward.dot(&p));
            }
            let sides = planes.map(|(m, d)| v.map(|x| m.dot(&x) - d));
            if sides.iter().any(|s| s.iter().all(|&s| s <= 0.0)) {
                continue;
            }
            let (dv, dm) = if sides.iter().all(|s| s.iter().all(|&s| s >= 0.0)) {
                whole
            } else {
                let mut piece = ConvexPolyhedron::tetrahedron(v);
                for (m, d) in planes {
                    piece.clip(m, d);
                }
                piece.volume_and_moment()
            };
            volume += sign * dv;
            moment += dm * sign;
        }
        (volume, moment)
    }

    fn project(&self, p: [f64; 3]) -> ([f64; 3], [f64; 3], bool, f64, bool) {
        let x = V3::new(p[0], p[1], p[2]);
        let (proj, (tri, loc)) = self.mesh.project_local_point_and_get_location(x, false);
        let q = proj.point;
        let d = (x - q).length();
        let face = self.mesh.triangle(tri).normal().unwrap_or(V3::ZERO);
        let on_face = matches!(loc, TrianglePointLocation::OnFace(..) | TrianglePointLocation::OnSolid);
        let normal = if on_face || d <= 1e-12 * (1.0 + q.length()) {
            -face
        } else if proj.is_inside {
            (x - q) / d
        } else {
            (q - x) / d
        };
        // parry may locate a point on an edge as on a face: the edge test
        // decides.
        let corner = d <= 1e-12 * (1.0 + q.length()) && self.convex_edge_normals(tri, q).is_some();
        ([q.x, q.y, q.z], [normal.x, normal.y, normal.z], proj.is_inside, d, corner)
    }

    /// For `q` on an edge or a vertex of triangle `tri`: the outward
    /// normals of the planes that meet there, if they are more than one
    /// and the solid is convex there (each triangle that meets at `q` lies
    /// behind the others' planes). An edge or vertex inside a flat face
    /// (the diagonal of a prism's side, a cap's triangulation) has one
    /// plane: such a node is held by the face like any other, where taking
    /// it for a corner left it free and still water ran along a pier at
    /// 0.6 m/s within 0.2 s (docs/VALIDATION.md, "Piers at rest").
    fn convex_edge_normals(&self, tri: u32, q: V3) -> Option<Vec<V3>> {
        let (vertices, indices) = (self.mesh.vertices(), self.mesh.indices());
        let scale = 1e-9 * (1.0 + q.length());
        let contains = |t: u32| {
            let [a, b, c] = indices[t as usize].map(|i| vertices[i as usize]);
            let n = (b - a).cross(c - a);
            let area2 = n.length();
            if area2 == 0.0 || (q - a).dot(n).abs() > scale * area2 {
                return false;
            }
            // Barycentric signs in the triangle's plane, with round-off.
            [(a, b), (b, c), (c, a)].iter().all(|&(u, w)| (w - u).cross(q - u).dot(n) >= -scale * area2)
        };
        let mut faces: Vec<u32> =
            indices[tri as usize].iter().flat_map(|&v| self.incident[v as usize].iter().copied()).collect();
        faces.sort_unstable();
        faces.dedup();
        faces.retain(|&t| contains(t));
        let normal = |t: u32| self.mesh.triangle(t).normal().unwrap_or(V3::ZERO);
        let mut planes: Vec<V3> = Vec::new();
        for &t in &faces {
            let n = normal(t);
            if !planes.iter().any(|m| m.dot(n) > 1.0 - 1e-9) {
                planes.push(n);
            }
        }
        let convex = faces.iter().all(|&a| {
            let (na, pa) = (normal(a), vertices[indices[a as usize][0] as usize]);
            faces.iter().all(|&b| indices[b as usize].iter().all(|&v| (vertices[v as usize] - pa).dot(na) <= scale))
        });
        (planes.len() > 1 && convex).then_some(planes)
    }

    /// The triangles within the support of a grid node at `x` (the cube of
    /// half-width `h` around it), where the surface is convex there (every
    /// triangle behind every other's plane) and a convex edge crosses the
    /// support (an edge shared by two of them with different planes that
    /// passes through the cube). `None` elsewhere: a concave surface, fewer
    /// than two triangles, or no convex edge through the cube.
    fn support_triangles(&self, x: [f64; 3], h: f64) -> Option<Vec<u32>> {
        let lim = h * (1.0 - 1e-9);
        let (lo, hi) = (V3::new(x[0] - lim, x[1] - lim, x[2] - lim), V3::new(x[0] + lim, x[1] + lim, x[2] + lim));
        let (vertices, indices) = (self.mesh.vertices(), self.mesh.indices());
        let near: Vec<u32> = self.mesh.bvh().intersect_aabb(&Aabb::new(lo, hi)).collect();
        if near.len() < 2 {
            return None;
        }
        let normal = |t: u32| self.mesh.triangle(t).normal().unwrap_or(V3::ZERO);
        let scale = 1e-9 * (1.0 + V3::new(x[0], x[1], x[2]).length());
        // Convex here: every triangle behind every other's plane.
        let convex = near.iter().all(|&a| {
            let (na, pa) = (normal(a), vertices[indices[a as usize][0] as usize]);
            near.iter().all(|&b| indices[b as usize].iter().all(|&v| (vertices[v as usize] - pa).dot(na) <= scale))
        });
        if !convex {
            return None;
        }
        // A convex edge within the support: an edge shared by two of the
        // triangles with different planes that passes through the cube.
        let through = |p: V3, q: V3| {
            let (mut t0, mut t1) = (0.0f64, 1.0f64);
            for d in 0..3 {
                let (a, b) = (p[d], q[d] - p[d]);
                if b.abs() < 1e-300 {
                    if a <= lo[d] || a >= hi[d] {
                        return false;
                    }
                    continue;
                }
                let (u, w) = ((lo[d] - a) / b, (hi[d] - a) / b);
                t0 = t0.max(u.min(w));
                t1 = t1.min(u.max(w));
            }
            t0 < t1
        };
        let crossed = near.iter().any(|&a| {
            near.iter().filter(|&&b| b > a).any(|&b| {
                let shared: Vec<u32> =
                    indices[a as usize].iter().copied().filter(|v| indices[b as usize].contains(v)).collect();
                shared.len() == 2
                    && normal(a).dot(normal(b)) < 1.0 - 1e-9
                    && through(vertices[shared[0] as usize], vertices[shared[1] as usize])
            })
        });
        crossed.then_some(near)
    }

    /// For a grid node at `x` whose support convex edges of the surface
    /// cross (a block's edges, a ball's facets, a round pier's sides), where
    /// the surface is convex there: the normals into the solid of the
    /// planes of the triangles in the support that press the node, two or
    /// more. A node outside the solid stands in front of the planes that
    /// press it: a side face whose plane it is behind (a node over the
    /// middle of a block's top, with a side edge in its support) does not.
    /// Inside, every plane in the support. `None` elsewhere.
    fn support_cone(&self, x: [f64; 3], h: f64) -> Option<Vec<[f64; 3]>> {
        let near = self.support_triangles(x, h)?;
        let (vertices, indices) = (self.mesh.vertices(), self.mesh.indices());
        let xv = V3::new(x[0], x[1], x[2]);
        let scale = 1e-9 * (1.0 + xv.length());
        let mut planes: Vec<(V3, bool)> = Vec::new();
        for &t in &near {
            let n = self.mesh.triangle(t).normal().unwrap_or(V3::ZERO);
            let facing = (xv - vertices[indices[t as usize][0] as usize]).dot(n) > scale;
            match planes.iter_mut().find(|(m, _)| m.dot(n) > 1.0 - 1e-9) {
                Some((_, f)) => *f |= facing,
                None => planes.push((n, facing)),
            }
        }
        if planes.iter().any(|&(_, f)| f) {
            planes.retain(|&(_, f)| f);
        }
        (planes.len() >= 2).then(|| planes.iter().map(|(n, _)| [-n.x, -n.y, -n.z]).collect())
    }

    /// At a convex edge or vertex (two planes or more meeting at `x`, to
    /// round-off): their normals into the solid.
    fn convex_faces(&self, x: [f64; 3]) -> Option<Vec<[f64; 3]>> {
        let x = V3::new(x[0], x[1], x[2]);
        let (proj, (tri, _)) = self.mesh.project_local_point_and_get_location(x, false);
        if (x - proj.point).length() > 1e-12 * (1.0 + x.length()) {
            return None;
        }
        let planes = self.convex_edge_normals(tri, proj.point)?;
        Some(planes.iter().map(|n| [-n.x, -n.y, -n.z]).collect())
    }
}

/// A solid's shape.
#[derive(Debug, Clone)]
pub enum Shape {
    /// A polygon in (x, y), extruded without end along z in 3D.
    Polygon(Polygon),
    /// A closed surface (3D only).
    Surface(Surface),
}

/// What [`Shape::project`] finds for a point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection<const D: usize> {
    /// The point is inside the solid.
    pub inside: bool,
    /// Nearest point of the surface.
    pub point: Vector<D>,
    /// Unit normal of the surface there, pointing into the solid.
    pub normal: Vector<D>,
    /// Signed distance to the surface: negative inside.
    pub distance: f64,
    /// The nearest feature is a corner where the solid is convex (a
    /// re-entrant corner of the water, such as the brink of an overfall),
    /// and the point is on it.
    pub corner: bool,
}

impl Shape {
    /// Nearest surface point, normal and inside test for `x`.
    pub fn project<const D: usize>(&self, x: &Vector<D>) -> Projection<D> {
        let (point, normal, inside, d, corner) = match self {
            Shape::Polygon(p) => {
                let (q, n, inside, d, corner) = p.project(x[0], x[1]);
                ([q[0], q[1], if D == 3 { x[2] } else { 0.0 }], [n[0], n[1], 0.0], inside, d, corner)
            }
            Shape::Surface(s) => s.project([x[0], x[1], if D == 3 { x[2] } else { 0.0 }]),
        };
        Projection {
            inside,
            point: Vector::<D>::from_fn(|i, _| point[i]),
            normal: Vector::<D>::from_fn(|i, _| normal[i]),
            distance: if inside { -d } else { d },
            corner: corner && d <= 1e-12 * (1.0 + x.norm()),
        }
    }

    /// At a convex corner of the solid (`x` on it, to round-off): the
    /// normals into the solid of the faces that meet there, whose
    /// intersection of half-spaces is the solid next to it. Two at a
    /// polygon's vertex (and along its edge in 3D) and at a triangle
    /// surface's convex edge; three or more at a triangle surface's vertex
    /// (a ball's facets around one of its vertices, a block's corner).
    /// `None` elsewhere.
    pub fn convex_faces<const D: usize>(&self, x: &Vector<D>) -> Option<Vec<Vector<D>>> {
        match self {
            Shape::Polygon(p) => {
                let faces = p.vertex_faces(x[0], x[1])?;
                Some(faces.iter().map(|f| Vector::<D>::from_fn(|i, _| if i < 2 { f[i] } else { 0.0 })).collect())
            }
            Shape::Surface(s) if D == 3 => {
                let faces = s.convex_faces([x[0], x[1], x[2]])?;
                Some(faces.iter().map(|f| Vector::<D>::from_fn(|i, _| f[i])).collect())
            }
            Shape::Surface(_) => None,
        }
    }

    /// [`Shape::convex_faces`] where exactly two faces meet: a polygon's
    /// vertex, a triangle surface's convex edge.
    pub fn corner_faces<const D: usize>(&self, x: &Vector<D>) -> Option<[Vector<D>; 2]> {
        self.convex_faces(x)?.try_into().ok()
    }

    /// For a grid node at `x` whose support (the cells around it, edge `h`)
    /// holds convex edges of a triangle surface between grid lines: the
    /// normals into the solid of the planes there that press the node, two
    /// or more (those it stands in front of; inside the solid, all).
    /// `None` elsewhere, for a polygon and for a polygon's prism, which take
    /// [`Shape::support_faces`]: at the caps of a block given as a prism,
    /// whose cap edges lie between grid lines, the cone let still water
    /// reach 1.36 m/s within 0.3 s where the nearest faces alone reach
    /// 0.26 m/s (both wrong; docs/VALIDATION.md, "A ball at rest").
    pub fn support_cone<const D: usize>(&self, x: &Vector<D>, h: f64) -> Option<Vec<Vector<D>>> {
        match self {
            Shape::Surface(s) if D == 3 && s.extrusion.is_none() => {
                let faces = s.support_cone([x[0], x[1], x[2]], h)?;
                Some(faces.iter().map(|f| Vector::<D>::from_fn(|i, _| f[i])).collect())
            }
            _ => None,
        }
    }

    /// For a grid node at `x` whose support (the cells around it, edge `h`)
    /// holds convex corners of the solid between grid lines: the normals
    /// into the solid of the two outer faces that meet there (the first
    /// and last faces of the run of corners), whose wedge takes the
    /// pressure the water puts on the node through both faces. For a
    /// polygon and a prism away from its caps; `None` elsewhere (a
    /// triangle surface, which takes [`Shape::support_cone`]; a run of
    /// corners that is not convex).
    pub fn support_faces<const D: usize>(&self, x: &Vector<D>, h: f64) -> Option<[Vector<D>; 2]> {
        let (poly, axes) = match self {
            Shape::Polygon(p) => (p, [0, 1, 2]),
            Shape::Surface(Surface { extrusion: Some(e), .. }) if D == 3 => {
                let w = x[e.axes[2]];
                if w - h <= e.from || w + h >= e.to {
                    return None;
                }
                (&e.polygon, e.axes)
            }
            Shape::Surface(_) => return None,
        };
        let faces = poly.support_faces(x[axes[0]], x[axes[1]], h)?;
        Some(faces.map(|f| {
            let mut v = Vector::<D>::zeros();
            (v[axes[0]], v[axes[1]]) = (f.x, f.y);
            v
        }))
    }

    /// The part of the triangle `tri` inside a polygon solid: its area and
    /// centroid, exact. `None` for a triangle surface.
    ///
    /// The polygon is clipped by the triangle's three half-planes
    /// (Sutherland–Hodgman). A concave polygon can come out as one loop
    /// with edges that run along a side of the triangle and back; they
    /// enclose nothing, so the area and the first moment of the loop are
    /// those of the intersection. Written here because parry's
    /// `polygons_intersection_points` returned the whole triangle for one
    /// crossing a concave corner (the test below).
    pub fn triangle_overlap(&self, tri: [[f64; 2]; 3]) -> Option<(f64, [f64; 2])> {
        let Shape::Polygon(p) = self else { return None };
        let mut t: Vec<V2> = tri.iter().map(|v| V2::new(v[0], v[1])).collect();
        if twice_area(&t) < 0.0 {
            t.swap(1, 2);
        }
        let mut poly = p.vertices.clone();
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            let side = |x: V2| (b - a).perp_dot(x - a);
            let input = std::mem::take(&mut poly);
            for i in 0..input.len() {
                let (u, w) = (input[i], input[(i + 1) % input.len()]);
                let (su, sw) = (side(u), side(w));
                if su >= 0.0 {
                    poly.push(u);
                }
                if (su >= 0.0) != (sw >= 0.0) {
                    poly.push(u + (w - u) * (su / (su - sw)));
                }
            }
        }
        let (mut a2, mut m) = (0.0, V2::ZERO);
        for i in 0..poly.len() {
            let (u, w) = (poly[i], poly[(i + 1) % poly.len()]);
            let c = u.perp_dot(w);
            a2 += c;
            m += (u + w) * c;
        }
        if a2 <= 0.0 {
            return Some((0.0, [0.0; 2]));
        }
        let c = m / (3.0 * a2);
        Some((0.5 * a2, [c.x, c.y]))
    }

    /// The part of the tetrahedron `tet` inside a polygon solid extruded
    /// along z, inside a prism ([`Surface::prism`], a polygon extruded
    /// along an axis over a range), or inside any other closed triangle
    /// surface (an STL file, [`Surface::tetrahedron_overlap`]): its volume
    /// and centroid, exact. `None` for a polygon parry could not
    /// triangulate.
    ///
    /// The polygon's triangles are disjoint convex prisms; the tetrahedron
    /// is clipped by the three side planes of each prism it meets, and by
    /// the two end caps of a range ([`ConvexPolyhedron`]), and the pieces
    /// are summed. A prism is clipped in its own axes (the polygon's two,
    /// then the extrusion's), where it is a polygon extruded along the
    /// third.
    pub fn tetrahedron_overlap(&self, tet: [[f64; 3]; 4]) -> Option<(f64, [f64; 3])> {
        let (p, axes, range) = match self {
            Shape::Polygon(p) => (p, [0, 1, 2], None),
            Shape::Surface(Surface { extrusion: Some(e), .. }) => (&e.polygon, e.axes, Some((e.from, e.to))),
            Shape::Surface(s) => {
                let (volume, moment) = s.tetrahedron_overlap(tet.map(|x| Vector3::new(x[0], x[1], x[2])));
                if volume <= 0.0 {
                    return Some((0.0, [0.0; 3]));
                }
                let c = moment / volume;
                return Some((volume, [c.x, c.y, c.z]));
            }
        };
        if p.triangles.is_empty() {
            return None;
        }
        let v = tet.map(|x| Vector3::new(x[axes[0]], x[axes[1]], x[axes[2]]));
        let (lo, hi) = v.iter().fold((v[0], v[0]), |(lo, hi), x| (lo.inf(x), hi.sup(x)));
        let mut caps = Vec::new();
        if let Some((from, to)) = range {
            if hi.z <= from || lo.z >= to {
                return Some((0.0, [0.0; 3]));
            }
            caps.extend([(Vector3::z(), from), (-Vector3::z(), -to)]);
        }
        let whole = ConvexPolyhedron::tetrahedron(v).volume_and_moment();
        let (mut volume, mut moment) = (0.0, Vector3::zeros());
        for t in &p.triangles {
            if t.iter().all(|c| c.x < lo.x) || t.iter().all(|c| c.x > hi.x) {
                continue;
            }
            if t.iter().all(|c| c.y < lo.y) || t.iter().all(|c| c.y > hi.y) {
                continue;
            }
            // The three side planes and the caps, each with the prism on
            // its positive side.
            let planes: Vec<(Vector3<f64>, f64)> = (0..3)
                .map(|k| {
                    let (a, b) = (t[k], t[(k + 1) % 3]);
                    let n = Vector3::new(a.y - b.y, b.x - a.x, 0.0);
                    (n, n.x * a.x + n.y * a.y)
                })
                .chain(caps.iter().copied())
                .collect();
            let sides: Vec<[f64; 4]> = planes.iter().map(|(n, c)| v.map(|x| n.dot(&x) - c)).collect();
            if sides.iter().any(|s| s.iter().all(|&s| s <= 0.0)) {
                continue;
            }
            let (dv, dm) = if sides.iter().all(|s| s.iter().all(|&s| s >= 0.0)) {
                whole
            } else {
                let mut piece = ConvexPolyhedron::tetrahedron(v);
                for &(n, c) in &planes {
                    piece.clip(n, c);
                }
                piece.volume_and_moment()
            };
            volume += dv;
            moment += dm;
        }
        if volume <= 0.0 {
            return Some((0.0, [0.0; 3]));
        }
        let c = moment / volume;
        let mut centroid = [0.0; 3];
        for (k, &axis) in axes.iter().enumerate() {
            centroid[axis] = c[k];
        }
        Some((volume, centroid))
    }

    /// Whether `x` is inside the solid.
    pub fn contains<const D: usize>(&self, x: &Vector<D>) -> bool {
        self.project(x).inside
    }

    /// Points spread over the surface at most `spacing` apart, each with the
    /// area it stands for (m² in 3D, m in 2D): for a polygon its edges,
    /// extruded over `z` in 3D.
    pub fn surface_samples<const D: usize>(&self, spacing: f64, z: (f64, f64)) -> Vec<(Vector<D>, f64)> {
        let mut out = Vec::new();
        match self {
            Shape::Polygon(p) => {
                let v: Vec<[f64; 2]> = p.vertices().collect();
                let (nz, dz) = if D == 3 {
                    let n = ((z.1 - z.0) / spacing).ceil().max(1.0) as usize;
                    (n, (z.1 - z.0) / n as f64)
                } else {
                    (1, 1.0)
                };
                for i in 0..v.len() {
                    let (a, b) = (v[i], v[(i + 1) % v.len()]);
                    let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
                    let m = (len / spacing).ceil().max(1.0) as usize;
                    for k in 0..m {
                        let t = (k as f64 + 0.5) / m as f64;
                        let xy = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
                        for l in 0..nz {
                            let zz = z.0 + (l as f64 + 0.5) * dz;
                            let x = Vector::<D>::from_fn(|d, _| [xy[0], xy[1], zz][d]);
                            out.push((x, len / m as f64 * dz));
                        }
                    }
                }
            }
            Shape::Surface(s) => {
                for t in s.mesh.triangles() {
                    let longest = (t.b - t.a).length().max((t.c - t.b).length()).max((t.a - t.c).length());
                    let m = (longest / spacing).ceil().max(1.0) as usize;
                    let area = t.area() / (m * m) as f64;
                    // The m² sub-triangles of a uniform split, by their centroids.
                    for i in 0..m {
                        for j in 0..m - i {
                            let mut centroids = vec![[i as f64 + 1.0 / 3.0, j as f64 + 1.0 / 3.0]];
                            if i + j + 1 < m {
                                centroids.push([i as f64 + 2.0 / 3.0, j as f64 + 2.0 / 3.0]);
                            }
                            for [u, w] in centroids {
                                let p = t.a + (t.b - t.a) * (u / m as f64) + (t.c - t.a) * (w / m as f64);
                                out.push((Vector::<D>::from_fn(|d, _| [p.x, p.y, p.z][d]), area));
                            }
                        }
                    }
                }
            }
        }
        out
    }

    /// Axis-aligned bounds (lower, upper corner); a polygon is unbounded in z.
    pub fn bounds(&self) -> ([f64; 3], [f64; 3]) {
        match self {
            Shape::Polygon(p) => {
                let (mut lo, mut hi) = ([f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY], [f64::NEG_INFINITY; 3]);
                hi[2] = f64::INFINITY;
                for v in p.vertices() {
                    for k in 0..2 {
                        lo[k] = lo[k].min(v[k]);
                        hi[k] = hi[k].max(v[k]);
                    }
                }
                (lo, hi)
            }
            Shape::Surface(s) => {
                let b = s.mesh.local_aabb();
                ([b.mins.x, b.mins.y, b.mins.z], [b.maxs.x, b.maxs.y, b.maxs.z])
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v2(x: f64, y: f64) -> Vector<2> {
        Vector::<2>::new(x, y)
    }

    /// The faces at a dyke's convex crest edge, and none off its convex vertices.
    #[test]
    fn convex_vertices_give_their_two_faces() {
        let dyke = Shape::Polygon(Polygon::new(&[[0.5, -0.05], [1.0, 0.2], [1.3, 0.2], [1.8, -0.05]]).unwrap());
        let [a, b] = dyke.corner_faces(&v2(1.0, 0.2)).expect("a convex vertex");
        let slope = v2(1.0, -2.0) / 5f64.sqrt();
        let crest = v2(0.0, -1.0);
        let is = |u: Vector<2>, w: Vector<2>| (u - w).norm() < 1e-12;
        assert!((is(a, slope) && is(b, crest)) || (is(a, crest) && is(b, slope)), "{a:?} {b:?}");
        assert!(dyke.corner_faces(&v2(1.1, 0.2)).is_none(), "on a face");
        assert!(dyke.corner_faces(&v2(1.0, 0.21)).is_none(), "off the vertex");
        // An L-shaped solid's inner corner is concave: no corner there.
        let l = Shape::Polygon(
            Polygon::new(&[[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [1.0, 1.0], [1.0, 2.0], [0.0, 2.0]]).unwrap(),
        );
        assert!(l.corner_faces(&v2(1.0, 1.0)).is_none());
        assert!(l.corner_faces(&v2(2.0, 1.0)).is_some());
    }

    /// A node whose cells hold a convex corner between grid lines takes
    /// the two faces that meet there; one whose cells reach a single face
    /// (or a corner exactly a cell away, on their edge) does not; nor does
    /// a plate thinner than the cells, whose faces oppose each other.
    #[test]
    fn corners_within_a_nodes_cells_give_their_two_faces() {
        let step = Shape::Polygon(Polygon::new(&[[0.4, -0.1], [0.6, -0.1], [0.6, 0.1], [0.4, 0.1]]).unwrap());
        let h = 0.04;
        let (left, top, right) = (v2(1.0, 0.0), v2(0.0, -1.0), v2(-1.0, 0.0));
        let same = |f: Option<[Vector<2>; 2]>, a: Vector<2>, b: Vector<2>| {
            f.is_some_and(|[p, q]| {
                ((p - a).norm() < 1e-12 && (q - b).norm() < 1e-12) || ((p - b).norm() < 1e-12 && (q - a).norm() < 1e-12)
            })
        };
        for x in [v2(0.4, 0.08), v2(0.4, 0.12), v2(0.37, 0.13), v2(0.43, 0.07)] {
            assert!(same(step.support_faces(&x, h), left, top), "{x:?}: {:?}", step.support_faces(&x, h));
        }
        assert!(same(step.support_faces(&v2(0.58, 0.12), h), top, right));
        for x in [v2(0.44, 0.12), v2(0.48, 0.08), v2(0.4, 0.04), v2(0.36, 0.1), v2(0.5, 0.1)] {
            assert_eq!(step.support_faces(&x, h), None, "{x:?}");
        }
        // Several corners of a fine polygon: the outer faces of the run.
        let k = 24;
        let ring: Vec<[f64; 2]> = (0..k)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / k as f64;
                [0.5 + 0.05 * a.cos(), 0.5 + 0.05 * a.sin()]
            })
            .collect();
        let round = Shape::Polygon(Polygon::new(&ring).unwrap());
        let [a, b] = round.support_faces(&v2(0.55, 0.5), 0.02).unwrap();
        // Vertices at angles −15° … 15° are within the cells: faces from
        // −22.5° to 22.5°, normals pointing inwards.
        let angle = |n: Vector<2>| (-n[1]).atan2(-n[0]).to_degrees();
        let (lo, hi) = (angle(a).min(angle(b)), angle(a).max(angle(b)));
        assert!((lo + 22.5).abs() < 1e-9 && (hi - 22.5).abs() < 1e-9, "{lo} {hi}");
        // A plate a quarter cell thick: its faces oppose, no wedge.
        let plate = Shape::Polygon(Polygon::new(&[[0.4, 0.0], [0.41, 0.0], [0.41, 0.1], [0.4, 0.1]]).unwrap());
        assert_eq!(plate.support_faces(&v2(0.4, 0.12), 0.04), None);
    }

    #[test]
    fn polygons_are_checked_and_oriented() {
        assert_eq!(Polygon::new(&[[0.0, 0.0], [1.0, 0.0]]).unwrap_err(), ShapeError::TooFewVertices(2));
        assert!(matches!(Polygon::new(&[[0.0, 0.0], [1.0, 0.0], [f64::NAN, 1.0]]), Err(ShapeError::NotFinite(2))));
        let bow = [[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]];
        assert!(matches!(Polygon::new(&bow), Err(ShapeError::SelfIntersecting(..))), "a bow tie");
        assert!(Polygon::new(&[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]).is_err(), "collinear");
        // Either orientation: the same solid.
        let cw = Shape::Polygon(Polygon::new(&[[0.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, 0.0]]).unwrap());
        let ccw = Shape::Polygon(Polygon::new(&[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]).unwrap());
        for s in [&cw, &ccw] {
            let p = s.project(&v2(0.5, 0.9));
            assert!(p.inside);
            assert!((p.distance + 0.1).abs() < 1e-12);
            assert!((p.normal - v2(0.0, -1.0)).norm() < 1e-12, "into the solid: {:?}", p.normal);
            let p = s.project(&v2(0.5, 1.2));
            assert!(!p.inside && (p.distance - 0.2).abs() < 1e-12 && (p.normal - v2(0.0, -1.0)).norm() < 1e-12);
            let c = s.project(&v2(1.0, 1.0));
            assert!(c.corner, "on a convex vertex of the solid");
        }
    }

    #[test]
    fn a_slope_has_its_own_normal() {
        // A 1:2 slope (rise 1 over run 2): the solid below the line y = x / 2.
        let s = Shape::Polygon(Polygon::new(&[[0.0, 0.0], [2.0, 0.0], [2.0, 1.0]]).unwrap());
        let p = s.project(&v2(1.0, 0.6));
        let n = v2(1.0, -2.0) / 5f64.sqrt();
        assert!(!p.inside && (p.normal - n).norm() < 1e-12, "{:?}", p.normal);
        assert!((p.distance - 0.1 * 2.0 / 5f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn prisms_and_surfaces() {
        let poly = Polygon::new(&[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]).unwrap();
        let s = Shape::Surface(Surface::prism(&poly, 1, 0.0, 2.0).unwrap());
        let x = Vector::<3>::new(0.5, 1.0, 0.9);
        let p = s.project(&x);
        assert!(p.inside && (p.distance + 0.1).abs() < 1e-12, "{p:?}");
        assert!((p.normal - Vector::<3>::new(0.0, 0.0, -1.0)).norm() < 1e-12, "{:?}", p.normal);
        assert!(!s.contains(&Vector::<3>::new(0.5, 2.5, 0.5)));
        // An open surface is refused.
        let open = Surface::new(
            vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            vec![[0, 2, 1], [0, 1, 3], [0, 3, 2]],
        );
        assert!(open.is_err(), "{open:?}");
    }

    /// Nodes on a prism's faces: a point on the diagonal that splits a
    /// side into two triangles, or on an edge of a cap's triangulation, is
    /// on a flat face (one normal, no corner); a point on a vertical edge is
    /// on a convex corner with the two sides' normals. The unit square
    /// prism up y over 0..2, in (x, z).
    #[test]
    fn only_convex_edges_of_a_surface_are_corners() {
        let poly = Polygon::new(&[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]).unwrap();
        let s = Shape::Surface(Surface::prism(&poly, 1, 0.0, 2.0).unwrap());
        // Every point of both diagonals of the side x = 0, and of the top.
        for k in 1..10 {
            let t = k as f64 / 10.0;
            for x in [[0.0, 2.0 * t, t], [0.0, 2.0 * t, 1.0 - t], [t, 2.0, t], [t, 2.0, 1.0 - t]] {
                let x = Vector::<3>::new(x[0], x[1], x[2]);
                let p = s.project(&x);
                assert!(!p.corner && p.distance.abs() < 1e-12, "{x:?}: {p:?}");
                assert!(s.corner_faces(&x).is_none(), "{x:?}");
            }
        }
        let x = Vector::<3>::new(1.0, 0.7, 1.0);
        assert!(s.project(&x).corner, "{:?}", s.project(&x));
        let [a, b] = s.corner_faces(&x).expect("a vertical edge is a corner");
        let sum = a + b;
        assert!((sum - Vector::<3>::new(-1.0, 0.0, -1.0)).norm() < 1e-9 && a.dot(&b).abs() < 1e-9, "{a:?} {b:?}");
    }

    /// The overlap tests' solids: a 1:1.25 bank and an L with a concave corner.
    fn slope_and_ell() -> (Shape, Shape) {
        let slope =
            Shape::Polygon(Polygon::new(&[[-0.1, -0.05], [0.4293, -0.05], [-0.0082, 0.3], [-0.1, 0.3]]).unwrap());
        let ell = Shape::Polygon(
            Polygon::new(&[[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [1.0, 1.0], [1.0, 2.0], [0.0, 2.0]]).unwrap(),
        );
        (slope, ell)
    }

    /// The part of a triangle inside a polygon, against the plain reference:
    /// the centroids of the n² equal sub-triangles of a lattice that fall
    /// inside (area and centroid), for triangles cut by a slope, by a
    /// concave corner, wholly inside and wholly outside, in both windings.
    #[test]
    fn a_triangle_overlap_is_the_sampled_one() {
        let (slope, ell) = slope_and_ell();
        let cases = [
            (&slope, [[0.27, 0.06], [0.28, 0.07], [0.27, 0.07]]),
            (&slope, [[0.27, 0.06], [0.28, 0.06], [0.28, 0.07]]),
            (&slope, [[0.3, 0.0], [0.31, 0.0], [0.31, 0.01]]),
            (&ell, [[0.5, 0.5], [1.5, 1.5], [0.8, 1.6]]),
            (&ell, [[0.9, 0.9], [1.2, 0.9], [1.2, 1.2]]),
            (&ell, [[0.1, 0.1], [0.3, 0.1], [0.1, 0.3]]),
            (&ell, [[1.5, 1.5], [1.9, 1.5], [1.5, 1.9]]),
        ];
        for (shape, tri) in cases {
            for tri in [tri, [tri[0], tri[2], tri[1]]] {
                let (area, centroid) = shape.triangle_overlap(tri).unwrap();
                let v: Vec<Vector<2>> = tri.iter().map(|p| v2(p[0], p[1])).collect();
                let whole = 0.5 * ((v[1] - v[0]).perp(&(v[2] - v[0]))).abs();
                let n = 400;
                let (mut k, mut sum) = (0usize, Vector::<2>::zeros());
                for i in 0..n {
                    for j in 0..n - i {
                        for (off, fits) in [(1.0 / 3.0, true), (2.0 / 3.0, i + j + 2 <= n)] {
                            let (a, b) = ((i as f64 + off) / n as f64, (j as f64 + off) / n as f64);
                            let x = v[0] * (1.0 - a - b) + v[1] * a + v[2] * b;
                            if fits && shape.contains(&x) {
                                k += 1;
                                sum += x;
                            }
                        }
                    }
                }
                let sampled = whole * k as f64 / (n * n) as f64;
                assert!((area - sampled).abs() <= 0.01 * whole, "{tri:?}: {area} against {sampled}");
                if k > 1000 {
                    let c = sum / k as f64;
                    let size = (v[1] - v[0]).norm();
                    assert!(
                        (v2(centroid[0], centroid[1]) - c).norm() <= 0.01 * size,
                        "{tri:?}: {centroid:?} against {c:?}"
                    );
                }
            }
        }
    }

    /// The part of a tetrahedron inside a polygon extruded along z, against
    /// the plain reference: the points of a fine lattice over the
    /// tetrahedron's bounds that fall in it and inside the solid (volume
    /// and centroid), for tetrahedra cut by a slope, across a concave
    /// corner, wholly inside and wholly outside.
    /// A Kuhn tetrahedron of the cube at `o` with edge `h`: the path
    /// along the axes in the order `perm`.
    fn kuhn(o: [f64; 3], h: f64, perm: [usize; 3]) -> [[f64; 3]; 4] {
        let mut v = [o; 4];
        for (k, &axis) in perm.iter().enumerate() {
            v[k + 1] = v[k];
            v[k + 1][axis] += h;
        }
        v
    }

    /// Checks the exact overlap of `tet` with `shape` against a 120³
    /// lattice over its bounding box, tested with `contains`.
    fn check_overlap_against_samples(shape: &Shape, tet: [[f64; 3]; 4]) {
        let (volume, centroid) = shape.tetrahedron_overlap(tet).unwrap();
        let v = tet.map(|p| Vector3::new(p[0], p[1], p[2]));
        let edges = nalgebra::Matrix3::from_columns(&[v[1] - v[0], v[2] - v[0], v[3] - v[0]]);
        let whole = edges.determinant().abs() / 6.0;
        let to_bary = edges.try_inverse().unwrap();
        let (lo, hi) = v.iter().fold((v[0], v[0]), |(lo, hi), x| (lo.inf(x), hi.sup(x)));
        let n = 120;
        let (mut in_tet, mut k, mut sum) = (0usize, 0usize, Vector3::zeros());
        for i in 0..n * n * n {
            let t = Vector3::new((i % n) as f64, ((i / n) % n) as f64, (i / (n * n)) as f64).add_scalar(0.5) / n as f64;
            let x = lo + (hi - lo).component_mul(&t);
            let b = to_bary * (x - v[0]);
            if b.min() < 0.0 || b.sum() > 1.0 {
                continue;
            }
            in_tet += 1;
            if shape.contains(&Vector::<3>::new(x.x, x.y, x.z)) {
                k += 1;
                sum += x;
            }
        }
        let sampled = whole * k as f64 / in_tet as f64;
        assert!((volume - sampled).abs() <= 0.01 * whole, "{tet:?}: {volume} against {sampled}");
        if k > 1000 {
            let c = sum / k as f64;
            let size = (v[1] - v[0]).norm();
            assert!((Vector3::from(centroid) - c).norm() <= 0.01 * size, "{tet:?}: {centroid:?} against {c:?}");
        }
    }

    #[test]
    fn a_tetrahedron_overlap_is_the_sampled_one() {
        let (slope, ell) = slope_and_ell();
        let cases = [
            (&slope, kuhn([0.27, 0.06, 0.0], 0.01, [0, 1, 2])),
            (&slope, kuhn([0.27, 0.06, 0.0], 0.01, [2, 1, 0])),
            (&slope, kuhn([0.30, 0.00, 0.1], 0.01, [1, 2, 0])),
            (&slope, kuhn([0.28, 0.06, 0.1], 0.01, [1, 0, 2])),
            (&slope, kuhn([0.28, 0.06, 0.1], 0.01, [2, 0, 1])),
            (&ell, [[0.5, 0.5, 0.0], [1.5, 1.5, 0.2], [0.8, 1.6, -0.3], [1.4, 0.7, 0.5]]),
            (&ell, kuhn([0.9, 0.9, 0.0], 0.3, [0, 1, 2])),
            (&ell, kuhn([0.1, 0.1, 0.0], 0.2, [1, 0, 2])),
            (&ell, kuhn([1.5, 1.5, 0.0], 0.4, [0, 2, 1])),
        ];
        for (shape, tet) in cases {
            check_overlap_against_samples(shape, tet);
        }
    }

    /// A twelve-sided pier's polygon of radius 0.05 m around `c`.
    fn twelve_sided(c: [f64; 2]) -> Vec<[f64; 2]> {
        (0..12)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / 12.0 + 0.1;
                [c[0] + 0.05 * a.cos(), c[1] + 0.05 * a.sin()]
            })
            .collect()
    }

    /// An L 0.2 m across with a concave corner at (0.1, 0.1).
    fn small_ell() -> Polygon {
        Polygon::new(&[[0.0, 0.0], [0.2, 0.0], [0.2, 0.1], [0.1, 0.1], [0.1, 0.2], [0.0, 0.2]]).unwrap()
    }

    /// The same surface as a plain triangle surface, as an STL file gives
    /// it: the prism's triangles without the polygon they came from, each
    /// vertex moved by `f`.
    fn as_stl(shape: &Shape, f: impl Fn(Vector3<f64>) -> Vector3<f64>) -> Shape {
        let Shape::Surface(s) = shape else { panic!("a surface") };
        let vertices = s.mesh.vertices().iter().map(|p| f(Vector3::new(p.x, p.y, p.z)).into()).collect();
        Shape::Surface(Surface::new(vertices, s.mesh.indices().to_vec()).unwrap())
    }

    /// A concave solid (an L extruded along y over a range, its top cutting
    /// the cells) and a twelve-sided pier, each given by its triangles
    /// alone: the overlap by the triangles' columns is the prisms' exact
    /// one to round-off, volume and centroid, for tetrahedra across faces,
    /// edges, the caps, the concave corner, wholly inside and outside.
    #[test]
    fn a_triangle_surface_overlap_is_its_prisms() {
        let ell = small_ell();
        let ring = twelve_sided([0.2, 0.153]);
        let prisms = [
            Shape::Surface(Surface::prism(&ell, 1, -0.1, 0.105).unwrap()),
            Shape::Surface(Surface::prism(&Polygon::new(&ring).unwrap(), 1, -0.1, 0.205).unwrap()),
        ];
        let tets = [
            kuhn([0.09, 0.02, 0.09], 0.02, [0, 1, 2]),
            kuhn([0.09, 0.02, 0.09], 0.02, [2, 0, 1]),
            kuhn([0.19, 0.09, 0.05], 0.02, [1, 2, 0]),
            kuhn([0.05, 0.10, 0.15], 0.02, [0, 2, 1]),
            kuhn([0.03, 0.03, 0.03], 0.02, [1, 0, 2]),
            kuhn([0.15, 0.03, 0.15], 0.02, [2, 1, 0]),
            kuhn([0.24, 0.10, 0.14], 0.02, [0, 1, 2]),
            kuhn([0.24, 0.20, 0.18], 0.02, [1, 0, 2]),
            kuhn([0.16, 0.04, 0.10], 0.02, [1, 2, 0]),
        ];
        let mut crossed = 0;
        for prism in &prisms {
            let stl = as_stl(prism, |x| x);
            for tet in tets {
                let (v0, c0) = prism.tetrahedron_overlap(tet).unwrap();
                let (v1, c1) = stl.tetrahedron_overlap(tet).unwrap();
                let whole = 0.02f64.powi(3) / 6.0;
                assert!((v1 - v0).abs() <= 1e-9 * whole, "{tet:?}: {v1} against the prism's {v0}");
                if v0 > 1e-3 * whole {
                    let d = (Vector3::from(c1) - Vector3::from(c0)).norm();
                    assert!(d <= 1e-9 * 0.02, "{tet:?}: centroid {c1:?} against {c0:?}");
                }
                crossed += usize::from(v0 > 1e-3 * whole && v0 < (1.0 - 1e-3) * whole);
            }
        }
        assert!(crossed >= 8, "the tetrahedra must cross the surfaces: {crossed}");
    }

    /// A twelve-sided pier given by its triangles alone presses a node
    /// outside it through the sides it stands in front of: wherever the
    /// prism it came from takes a wedge, the triangle surface takes two
    /// sides or more, each one the node stands in front of. Beyond an
    /// octahedron's vertex a node takes the four faces around it; halfway
    /// along an edge, outside both faces, those two.
    #[test]
    fn a_triangle_surface_takes_the_planes_it_faces() {
        let ring = twelve_sided([0.12, 0.12]);
        let prism = Shape::Surface(Surface::prism(&Polygon::new(&ring).unwrap(), 1, -0.1, 0.4).unwrap());
        let stl = as_stl(&prism, |x| x);
        let Shape::Surface(surface) = &stl else { unreachable!() };
        // The node stands in front of a triangle whose inward normal is n.
        let in_front = |x: &Vector<3>, n: &Vector<3>| {
            let (v, t) = (surface.mesh.vertices(), surface.mesh.indices());
            let (q, out) = (V3::new(x[0], x[1], x[2]), V3::new(-n[0], -n[1], -n[2]));
            (0..t.len() as u32).any(|k| {
                let normal = surface.mesh.triangle(k).normal().unwrap_or(V3::ZERO);
                normal.dot(out) > 1.0 - 1e-9 && (q - v[t[k as usize][0] as usize]).dot(out) > 0.0
            })
        };
        let (h, mut cones) = (0.02, 0);
        for i in 0..=12 {
            for k in 0..=12 {
                let x = Vector::<3>::new(i as f64 * h, 0.1, k as f64 * h);
                let p = stl.project(&x);
                if prism.support_faces(&x, h).is_none() || p.distance <= 0.0 {
                    continue;
                }
                let cone = stl.support_cone(&x, h).unwrap_or_else(|| panic!("{x:?}: no planes"));
                assert!(cone.len() >= 2, "{x:?}: {cone:?}");
                for n in &cone {
                    assert!(n[1].abs() < 1e-12, "{x:?}: a cap's plane {n:?}");
                    assert!(in_front(&x, n), "{x:?}: behind {n:?}");
                    // The way to the nearest point goes into every plane it faces.
                    assert!(p.normal.dot(n) > 0.0, "{x:?}: {n:?} against {:?}", p.normal);
                }
                cones += 1;
            }
        }
        assert!(cones >= 12, "{cones} nodes");
        let v =
            [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]];
        let t = [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]];
        let octahedron = Shape::Surface(Surface::new(v.to_vec(), t.to_vec()).unwrap());
        let r = 1.0 / 3f64.sqrt();
        // Beyond the vertex at x = 1: the four faces around it.
        let cone = octahedron.support_cone(&Vector::<3>::new(1.05, 0.0, 0.0), 0.2).unwrap();
        assert_eq!(cone.len(), 4, "{cone:?}");
        assert!(cone.iter().all(|f| (f[0] + r).abs() < 1e-12), "{cone:?}");
        // Halfway along an edge, outside both faces: those two.
        let cone = octahedron.support_cone(&Vector::<3>::new(0.55, 0.55, 0.0), 0.2).unwrap();
        assert_eq!(cone.len(), 2, "{cone:?}");
        for f in cone {
            assert!((f[0] + r).abs() < 1e-12 && (f[1] + r).abs() < 1e-12 && (f[2].abs() - r).abs() < 1e-12, "{f:?}");
        }
    }

    /// The same L turned off the axes, so that no face is vertical or along
    /// the grid, and a tetrahedron's overlap against the sampled reference.
    #[test]
    fn a_turned_triangle_surface_overlap_is_the_sampled_one() {
        let ell = small_ell();
        let turn = nalgebra::Rotation3::from_euler_angles(0.3, -0.5, 0.7);
        let stl = as_stl(&Shape::Surface(Surface::prism(&ell, 2, -0.05, 0.08).unwrap()), |x| turn * x);
        let at = |x: [f64; 3]| {
            let p = turn * Vector3::new(x[0], x[1], x[2]);
            [p.x, p.y, p.z]
        };
        let mut crossed = 0;
        for (o, perm) in [
            ([0.09, 0.09, 0.0], [0, 1, 2]),
            ([0.09, 0.09, 0.0], [2, 1, 0]),
            ([0.19, 0.05, 0.07], [1, 0, 2]),
            ([0.02, 0.19, -0.06], [0, 2, 1]),
            ([0.04, 0.04, 0.0], [1, 2, 0]),
        ] {
            let tet = kuhn(at(o), 0.03, perm);
            check_overlap_against_samples(&stl, tet);
            let (v, _) = stl.tetrahedron_overlap(tet).unwrap();
            let whole = 0.03f64.powi(3) / 6.0;
            crossed += usize::from(v > 1e-3 * whole && v < (1.0 - 1e-3) * whole);
        }
        assert!(crossed >= 3, "the tetrahedra must cross the surface: {crossed}");
    }

    /// A pier: a twelve-sided polygon in (x, z) extruded up y over a range
    /// whose top cuts the cells, as `extrude = { axis = "y", .. }` builds it.
    #[test]
    fn a_prism_overlap_is_the_sampled_one() {
        let ring = twelve_sided([0.2, 0.153]);
        let pier = Shape::Surface(Surface::prism(&Polygon::new(&ring).unwrap(), 1, -0.1, 0.205).unwrap());
        let along_x = Shape::Surface(Surface::prism(&Polygon::new(&ring).unwrap(), 0, 0.013, 0.3).unwrap());
        let cases = [
            // Across the pier's side, below the top.
            (&pier, kuhn([0.24, 0.10, 0.14], 0.02, [0, 1, 2])),
            (&pier, kuhn([0.24, 0.10, 0.18], 0.02, [2, 0, 1])),
            (&pier, kuhn([0.16, 0.04, 0.10], 0.02, [1, 2, 0])),
            // Across the top cap, inside and at the side.
            (&pier, kuhn([0.18, 0.20, 0.14], 0.02, [0, 2, 1])),
            (&pier, kuhn([0.24, 0.20, 0.18], 0.02, [1, 0, 2])),
            // Wholly above the top, wholly inside.
            (&pier, kuhn([0.18, 0.22, 0.14], 0.02, [0, 1, 2])),
            (&pier, kuhn([0.19, 0.10, 0.14], 0.01, [2, 1, 0])),
            // Extruded along x: the polygon's coordinates are (y, z).
            (&along_x, kuhn([0.00, 0.24, 0.14], 0.02, [0, 1, 2])),
            (&along_x, kuhn([0.10, 0.16, 0.18], 0.02, [1, 2, 0])),
        ];
        for (shape, tet) in cases {
            check_overlap_against_samples(shape, tet);
        }
    }
}
