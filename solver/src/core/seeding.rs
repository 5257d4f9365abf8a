//! Where material points start: the pattern inside an element, the points of
//! a cell or of a box, and the stress they start with. Water bodies at
//! t = 0 and inflow batches are both seeded here.
//!
//! Each point of an element carries the same volume, `V_e / PPE`; only the
//! positions differ between patterns. Positions are given in barycentric
//! coordinates and are either a symmetric Gauss rule or the centroids of an
//! equal-volume subdivision, so every pattern is exact for the element volume.
//!
//! | shape | PPE | placement |
//! |---|---|---|
//! | triangle | 1 | centroid |
//! | triangle | 3 | Gauss (2/3, 1/6, 1/6) orbit |
//! | triangle | 4 | centroids of the 4 midpoint sub-triangles |
//! | triangle | 6 | Gauss degree-4 rule (two 3-point orbits) |
//! | triangle | 8 | the 4 sub-triangles each halved along a median (no symmetric 8-point rule exists) |
//! | triangle | 9 | centroids of a 3 × 3 subdivision |
//! | triangle | 12 | Gauss degree-6 rule |
//! | triangle | 16 | centroids of a 4 × 4 subdivision |
//! | tetrahedron | 1 | centroid |
//! | tetrahedron | 4 | Gauss (0.585, 0.138, 0.138, 0.138) orbit |
//! | tetrahedron | 8 | centroids of the 8 midpoint sub-tetrahedra |
//! | tetrahedron | 10 | 4 near the vertices (5/8, 1/8, 1/8, 1/8) and 6 near the edge midpoints (0.35, 0.35, 0.15, 0.15) |
//! | tetrahedron | 20 | two 4-point orbits (0.7, 0.1³), (0.1, 0.3³) and a 12-point orbit (0.4, 0.4, 0.15, 0.05) |

use serde::{Deserialize, Serialize};

use crate::core::mesh::{simplices_per_cell, CellKind, GridMesh, Vector, MAX_NODES};
use crate::core::water::Water;

/// Initial stress of created water.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InitialStress {
    /// p = ρ0 |g| (surface − y) below the stated surface.
    Hydrostatic,
    /// p = 0: the water is released and must find its equilibrium.
    Zero,
}

impl InitialStress {
    /// Density of water created at height `y` under a free surface at `surface`.
    #[inline]
    pub fn density(self, water: &Water, g: f64, surface: f64, y: f64) -> f64 {
        let p = match self {
            InitialStress::Hydrostatic => (water.rho0 * g * (surface - y)).max(0.0),
            InitialStress::Zero => 0.0,
        };
        water.density_for(p)
    }
}

/// The domain cells that the box `[lo, hi]` overlaps by more than a
/// sliver, each with the overlapped part: `(cell, lower, upper corner)`.
pub fn covered_cells<'a, const D: usize>(
    mesh: &'a GridMesh<D>,
    lo: &'a Vector<D>,
    hi: &'a Vector<D>,
) -> impl Iterator<Item = (usize, Vector<D>, Vector<D>)> + 'a {
    (0..mesh.cell_count()).filter(|&c| mesh.kind(c) == CellKind::Domain).filter_map(move |c| {
        let cmin = mesh.cell_min(c);
        let cmax = cmin.add_scalar(mesh.h);
        let sub_lo = cmin.sup(lo);
        let sub_hi = cmax.inf(hi);
        if (0..D).any(|d| sub_hi[d] - sub_lo[d] <= 1e-12 * mesh.h) {
            None
        } else {
            Some((c, sub_lo, sub_hi))
        }
    })
}

/// Seeds the domain cells that the box `[lo, hi]` overlaps, each over the
/// overlapped part only ([`seed_cell`]); returns the number of points.
/// Calls `f(position, volume)` per point.
pub fn seed_box<const D: usize>(
    mesh: &GridMesh<D>,
    lo: &Vector<D>,
    hi: &Vector<D>,
    ppe: usize,
    mut f: impl FnMut(Vector<D>, f64),
) -> usize {
    let mut n = 0;
    for (_, sub_lo, sub_hi) in covered_cells(mesh, lo, hi) {
        seed_cell(mesh, &sub_lo, &sub_hi, ppe, |x, vol| {
            n += 1;
            f(x, vol)
        });
    }
    n
}

/// Seeds one cell's points over the part `[lo, hi]` of it (lo and hi inside
/// one cell): the element pattern in each of the cell's simplices, mapped
/// affinely from the cell onto the part. Calls `f(position, volume)` per point.
pub fn seed_cell<const D: usize>(
    mesh: &GridMesh<D>,
    lo: &Vector<D>,
    hi: &Vector<D>,
    ppe: usize,
    mut f: impl FnMut(Vector<D>, f64),
) {
    let pattern = pattern(D, ppe);
    let ns = simplices_per_cell(D);
    let size = hi - lo;
    let vol = size.iter().product::<f64>() / (ns * ppe) as f64;
    if vol <= 0.0 {
        return;
    }
    for s in 0..ns {
        let verts: [Vector<D>; MAX_NODES] = mesh.local_vertices(s);
        for b in &pattern {
            let mut xi = Vector::<D>::zeros();
            for k in 0..=D {
                xi += verts[k] * b[k];
            }
            let x = lo + xi.component_mul(&size);
            f(x, vol);
        }
    }
}

/// PPE values the seeding supports in `d` dimensions.
pub fn supported_counts(d: usize) -> Vec<usize> {
    match d {
        2 => vec![1, 3, 4, 6, 8, 9, 12, 16],
        3 => vec![1, 4, 8, 10, 20],
        _ => vec![],
    }
}

/// Barycentric positions (D+1 components each) of `ppe` points in a `d`-simplex.
///
/// Panics on an unsupported count; scenes are validated against
/// [`supported_counts`] first.
pub fn pattern(d: usize, ppe: usize) -> Vec<Vec<f64>> {
    let out = match (d, ppe) {
        (2, 1) => vec![vec![1.0 / 3.0; 3]],
        (2, 3) => s21(1.0 / 6.0),
        (2, 4) => subdivide_triangle(2),
        (2, 6) => [s21(0.445948490915965), s21(0.091576213509771)].concat(),
        (2, 8) => triangle_eight(),
        (2, 9) => subdivide_triangle(3),
        (2, 12) => {
            [s21(0.063089014491502), s21(0.249286745170910), s111(0.053145049844817, 0.310352451033784)].concat()
        }
        (2, 16) => subdivide_triangle(4),
        (3, 1) => vec![vec![0.25; 4]],
        (3, 4) => s31(0.1381966011250105),
        (3, 8) => tet_eight(),
        (3, 10) => [s31(0.125), s22(0.35)].concat(),
        (3, 20) => [s31(0.1), s31(0.3), s211(0.4, 0.15)].concat(),
        _ => panic!("unsupported points per element {ppe} in {d}D"),
    };
    debug_assert_eq!(out.len(), ppe);
    out
}

/// The three points (1−2a, a, a) and permutations.
fn s21(a: f64) -> Vec<Vec<f64>> {
    let b = 1.0 - 2.0 * a;
    vec![vec![b, a, a], vec![a, b, a], vec![a, a, b]]
}

/// The six points (a, b, 1−a−b) and permutations.
fn s111(a: f64, b: f64) -> Vec<Vec<f64>> {
    let c = 1.0 - a - b;
    vec![vec![a, b, c], vec![a, c, b], vec![b, a, c], vec![b, c, a], vec![c, a, b], vec![c, b, a]]
}

/// The four points (1−3a, a, a, a) and permutations.
fn s31(a: f64) -> Vec<Vec<f64>> {
    let b = 1.0 - 3.0 * a;
    (0..4).map(|i| (0..4).map(|j| if i == j { b } else { a }).collect()).collect()
}

/// The six points (a, a, ½−a, ½−a) and permutations.
fn s22(a: f64) -> Vec<Vec<f64>> {
    let b = 0.5 - a;
    let mut out = Vec::new();
    for i in 0..4 {
        for j in i + 1..4 {
            out.push((0..4).map(|k| if k == i || k == j { a } else { b }).collect());
        }
    }
    out
}

/// The twelve points (a, a, b, 1−2a−b) and permutations.
fn s211(a: f64, b: f64) -> Vec<Vec<f64>> {
    let c = 1.0 - 2.0 * a - b;
    let mut out = Vec::new();
    for i in 0..4 {
        for j in 0..4 {
            if i == j {
                continue;
            }
            // positions i and j hold b and c; the other two hold a
            out.push(
                (0..4)
                    .map(|k| {
                        if k == i {
                            b
                        } else if k == j {
                            c
                        } else {
                            a
                        }
                    })
                    .collect(),
            );
        }
    }
    out
}

/// Centroids of the n² congruent sub-triangles of an edgewise subdivision.
fn subdivide_triangle(n: usize) -> Vec<Vec<f64>> {
    let nf = n as f64;
    let mut out = Vec::new();
    for i in 0..n {
        for j in 0..n - i {
            let (a, b) = ((i as f64 + 1.0 / 3.0) / nf, (j as f64 + 1.0 / 3.0) / nf);
            out.push(vec![a, b, 1.0 - a - b]);
            if i + j + 1 < n {
                let (a, b) = ((i as f64 + 2.0 / 3.0) / nf, (j as f64 + 2.0 / 3.0) / nf);
                out.push(vec![a, b, 1.0 - a - b]);
            }
        }
    }
    out
}

fn centroid(pts: &[Vec<f64>]) -> Vec<f64> {
    let n = pts.len() as f64;
    (0..pts[0].len()).map(|k| pts.iter().map(|p| p[k]).sum::<f64>() / n).collect()
}

fn mid(a: &[f64], b: &[f64]) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| 0.5 * (x + y)).collect()
}

/// Eight equal-area pieces: midpoint subdivision, each piece halved along a median.
fn triangle_eight() -> Vec<Vec<f64>> {
    let v: Vec<Vec<f64>> = (0..3).map(|i| (0..3).map(|k| if k == i { 1.0 } else { 0.0 }).collect()).collect();
    let m01 = mid(&v[0], &v[1]);
    let m12 = mid(&v[1], &v[2]);
    let m02 = mid(&v[0], &v[2]);
    let subs = [
        [v[0].clone(), m01.clone(), m02.clone()],
        [v[1].clone(), m12.clone(), m01.clone()],
        [v[2].clone(), m02.clone(), m12.clone()],
        [m01.clone(), m12.clone(), m02.clone()],
    ];
    let mut out = Vec::new();
    for [a, b, c] in subs {
        let m = mid(&b, &c);
        out.push(centroid(&[a.clone(), b.clone(), m.clone()]));
        out.push(centroid(&[a, m, c]));
    }
    out
}

/// Centroids of the 8 equal-volume tetrahedra of the midpoint subdivision.
fn tet_eight() -> Vec<Vec<f64>> {
    let v: Vec<Vec<f64>> = (0..4).map(|i| (0..4).map(|k| if k == i { 1.0 } else { 0.0 }).collect()).collect();
    let m = |i: usize, j: usize| mid(&v[i], &v[j]);
    let mut out = Vec::new();
    for i in 0..4 {
        let others: Vec<usize> = (0..4).filter(|&j| j != i).collect();
        out.push(centroid(&[v[i].clone(), m(i, others[0]), m(i, others[1]), m(i, others[2])]));
    }
    // Inner octahedron split along the diagonal m01–m23; its equator is the cycle
    // m02 → m03 → m13 → m12.
    let equator = [m(0, 2), m(0, 3), m(1, 3), m(1, 2)];
    for k in 0..4 {
        out.push(centroid(&[m(0, 1), m(2, 3), equator[k].clone(), equator[(k + 1) % 4].clone()]));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeded_cell_volume_is_exact() {
        let mut m = GridMesh::<2>::new(1.0, [0, 0], [3, 3]);
        m.set_kind(4, CellKind::Domain);
        let lo = m.cell_min(4);
        let hi = lo + Vector::<2>::new(1.0, 0.4);
        let mut vol = 0.0;
        let mut n = 0;
        seed_cell(&m, &lo, &hi, 6, |x, v| {
            assert!(x[1] > lo[1] && x[1] < hi[1]);
            vol += v;
            n += 1;
        });
        assert_eq!(n, 12);
        assert!((vol - 0.4).abs() < 1e-12);
        // A box over the whole grid seeds the one domain cell only.
        let count = seed_box(&m, &Vector::<2>::new(-1.0, -1.0), &Vector::<2>::new(4.0, 4.0), 6, |_, _| {});
        assert_eq!(count, 12);
    }

    #[test]
    fn patterns_are_inside_and_distinct() {
        for d in [2, 3] {
            for ppe in supported_counts(d) {
                let p = pattern(d, ppe);
                assert_eq!(p.len(), ppe, "{d}D {ppe}");
                for b in &p {
                    assert_eq!(b.len(), d + 1);
                    assert!((b.iter().sum::<f64>() - 1.0).abs() < 1e-12, "{d}D {ppe}: {b:?}");
                    assert!(b.iter().all(|&x| x > 0.0), "{d}D {ppe}: {b:?} on the boundary");
                }
                for i in 0..p.len() {
                    for j in i + 1..p.len() {
                        let dist: f64 = p[i].iter().zip(&p[j]).map(|(a, b)| (a - b).abs()).sum();
                        assert!(dist > 1e-6, "{d}D {ppe}: duplicate point");
                    }
                }
                // Symmetric or subdivision patterns have their centroid at the element's.
                let c = centroid(&p);
                for x in c {
                    assert!((x - 1.0 / (d + 1) as f64).abs() < 0.03, "{d}D {ppe}: off-centre {x}");
                }
            }
        }
    }
}
