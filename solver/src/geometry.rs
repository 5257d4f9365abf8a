//! From the scene's boxes to a mesh: the grid, the domain cells and the
//! inflow and outflow layers attached outside the domain.
//!
//! The grid is anchored at the coordinate origin: grid lines sit at `k · cell`.
//! Box bounds are snapped to the nearest grid line (a bound that moves is
//! listed in [`Geometry::snapped`], so the report can say so). Openings may
//! end anywhere: a layer cell only partly covered by the opening is seeded
//! over the covered part only, so the inflow discharge is exact.

use crate::error::SceneError;
use crate::mesh::{CellKind, GridMesh, Vector};
use crate::scene::{Face, Scene};

/// A layer cell and the part of it the opening covers.
#[derive(Debug, Clone)]
pub struct LayerCell<const D: usize> {
    /// Cell index.
    pub cell: usize,
    /// Lower corner of the covered part.
    pub lo: Vector<D>,
    /// Upper corner of the covered part.
    pub hi: Vector<D>,
}

/// One opening's layer of cells outside the domain.
#[derive(Debug, Clone)]
pub struct Layer<const D: usize> {
    /// Face the layer is attached to.
    pub face: Face,
    /// Cells of the layer, each with its covered part.
    pub cells: Vec<LayerCell<D>>,
    /// Domain cells on the other side of the layer's face, one per layer cell.
    pub inner: Vec<usize>,
    /// Opening box in run coordinates.
    pub lo: Vector<D>,
    /// Opening box in run coordinates.
    pub hi: Vector<D>,
}

/// The mesh with its domain and layers marked.
#[derive(Debug, Clone)]
pub struct Geometry<const D: usize> {
    /// The grid with cell kinds set.
    pub mesh: GridMesh<D>,
    /// Layers of the scene's inflows, in order.
    pub inflows: Vec<Layer<D>>,
    /// Layers of the scene's outflows, in order.
    pub outflows: Vec<Layer<D>>,
    /// Box bounds that were moved to the grid: (field, given, used).
    pub snapped: Vec<(String, f64, f64)>,
    /// Extent of the run in z for a 2D scene run in 3D (else the scene's own z).
    pub thickness: f64,
}

/// Converts a scene vector to run dimension, padding a missing z with `z`.
pub fn to_vector<const D: usize>(v: &[f64], z: f64) -> Vector<D> {
    Vector::<D>::from_fn(|d, _| if d < v.len() { v[d] } else { z })
}

/// A scene box in run coordinates (a 2D box in 3D spans `0..thickness` in z).
pub fn to_box<const D: usize>(min: &[f64], max: &[f64], thickness: f64) -> (Vector<D>, Vector<D>) {
    (to_vector::<D>(min, 0.0), to_vector::<D>(max, thickness))
}

impl<const D: usize> Geometry<D> {
    /// Builds the grid and marks the domain and the layers.
    pub fn build(scene: &Scene) -> Result<Self, SceneError> {
        let h = scene.mesh.cell;
        let thickness = scene.thickness();
        let mut snapped = Vec::new();
        let snap = |x: f64| (x / h).round() as i64;
        let mut boxes: Vec<([i64; D], [i64; D])> = Vec::new();
        for (i, b) in scene.mesh.boxes.iter().enumerate() {
            let (lo, hi) = to_box::<D>(&b.min, &b.max, thickness);
            let mut il = [0; D];
            let mut ih = [0; D];
            for d in 0..D {
                il[d] = snap(lo[d]);
                ih[d] = snap(hi[d]);
                for (name, given, idx) in [("min", lo[d], il[d]), ("max", hi[d], ih[d])] {
                    let used = idx as f64 * h;
                    if (used - given).abs() > 1e-9 * h.max(given.abs()) && d < b.min.len() {
                        snapped.push((format!("mesh.boxes[{i}].{name}[{d}]"), given, used));
                    }
                }
                if ih[d] <= il[d] {
                    return Err(SceneError::Invalid {
                        field: format!("mesh.boxes[{i}].max[{d}]"),
                        value: hi[d].to_string(),
                        allowed: format!("at least one cell ({h} m) above min[{d}] after snapping to the grid"),
                    });
                }
            }
            boxes.push((il, ih));
        }
        let mut gmin = [i64::MAX; D];
        let mut gmax = [i64::MIN; D];
        for (il, ih) in &boxes {
            for d in 0..D {
                gmin[d] = gmin[d].min(il[d] - 1);
                gmax[d] = gmax[d].max(ih[d] + 1);
            }
        }
        let mut cells = [0usize; D];
        for d in 0..D {
            cells[d] = (gmax[d] - gmin[d]) as usize;
        }
        let mut mesh = GridMesh::<D>::new(h, gmin, cells);
        for (il, ih) in &boxes {
            for_each_cell(il, ih, |ijk| {
                let rel = rel(ijk, &gmin);
                if let Some(c) = mesh.cell_index(rel) {
                    mesh.set_kind(c, CellKind::Domain);
                }
            });
        }
        let mut inflows = Vec::new();
        for (i, spec) in scene.inflow.iter().enumerate() {
            let (lo, hi) = to_box::<D>(&spec.min, &spec.max, thickness);
            let layer = mark_layer(&mut mesh, &format!("inflow[{i}]"), spec.face, lo, hi, CellKind::Inflow(i as u16))?;
            inflows.push(layer);
        }
        let mut outflows = Vec::new();
        for (i, spec) in scene.outflow.iter().enumerate() {
            let (lo, hi) = to_box::<D>(&spec.min, &spec.max, thickness);
            let layer =
                mark_layer(&mut mesh, &format!("outflow[{i}]"), spec.face, lo, hi, CellKind::Outflow(i as u16))?;
            outflows.push(layer);
        }
        fill_outflow_corners(&mut mesh);
        Ok(Geometry { mesh, inflows, outflows, snapped, thickness })
    }
}

fn rel<const D: usize>(ijk: [i64; D], gmin: &[i64; D]) -> [i64; D] {
    let mut r = [0; D];
    for d in 0..D {
        r[d] = ijk[d] - gmin[d];
    }
    r
}

/// Calls `f` for every integer cell coordinate in `[lo, hi)`.
pub fn for_each_cell<const D: usize>(lo: &[i64; D], hi: &[i64; D], mut f: impl FnMut([i64; D])) {
    if (0..D).any(|d| hi[d] <= lo[d]) {
        return;
    }
    let mut cur = *lo;
    loop {
        f(cur);
        let mut d = 0;
        loop {
            cur[d] += 1;
            if cur[d] < hi[d] {
                break;
            }
            cur[d] = lo[d];
            d += 1;
            if d == D {
                return;
            }
        }
    }
}

fn mark_layer<const D: usize>(
    mesh: &mut GridMesh<D>,
    field: &str,
    face: Face,
    lo: Vector<D>,
    hi: Vector<D>,
    kind: CellKind,
) -> Result<Layer<D>, SceneError> {
    let h = mesh.h;
    let a = face.axis();
    let gmin = mesh.origin_index;
    let i_face = (lo[a] / h).round() as i64;
    let mut clo = [0i64; D];
    let mut chi = [0i64; D];
    for d in 0..D {
        if d == a {
            let outside = if face.sign() > 0.0 { i_face } else { i_face - 1 };
            clo[d] = outside;
            chi[d] = outside + 1;
        } else {
            clo[d] = (lo[d] / h + 1e-9).floor() as i64;
            chi[d] = (hi[d] / h - 1e-9).ceil() as i64;
        }
    }
    let mut layer = Layer { face, cells: Vec::new(), inner: Vec::new(), lo, hi };
    let mut clash = None;
    for_each_cell(&clo, &chi, |ijk| {
        let r = rel(ijk, &gmin);
        let mut inner = r;
        inner[a] -= face.sign() as i64;
        let (Some(c), Some(ci)) = (mesh.cell_index(r), mesh.cell_index(inner)) else { return };
        if mesh.kind(ci) != CellKind::Domain {
            return;
        }
        match mesh.kind(c) {
            CellKind::Absent => {}
            CellKind::Domain => return,
            _ => {
                clash = Some(c);
                return;
            }
        }
        mesh.set_kind(c, kind);
        let cmin = mesh.cell_min(c);
        let mut sub_lo = cmin;
        let mut sub_hi = cmin.add_scalar(h);
        for d in 0..D {
            if d != a {
                sub_lo[d] = sub_lo[d].max(lo[d]);
                sub_hi[d] = sub_hi[d].min(hi[d]);
            }
        }
        layer.cells.push(LayerCell { cell: c, lo: sub_lo, hi: sub_hi });
        layer.inner.push(ci);
    });
    if clash.is_some() {
        return Err(SceneError::Invalid {
            field: format!("{field}.min"),
            value: format!("{:?}", lo.as_slice()),
            allowed: "an opening that does not overlap another inflow or outflow".into(),
        });
    }
    if layer.cells.is_empty() {
        return Err(SceneError::Invalid {
            field: format!("{field}.min"),
            value: format!("{:?}", lo.as_slice()),
            allowed: format!(
                "an opening on a {:?} boundary face of the domain (the face coordinate snaps to {} m)",
                face,
                i_face as f64 * h
            )
            .to_lowercase(),
        });
    }
    Ok(layer)
}

/// Absent cells where two outflow faces meet (the corner cell sharing a face
/// with at least two outflow cells) join the outflow, so a point crossing that
/// corner diagonally is removed rather than lost. Where an outflow face meets a
/// wall nothing is added: the wall's corner node keeps its fixity.
fn fill_outflow_corners<const D: usize>(mesh: &mut GridMesh<D>) {
    let mut add = Vec::new();
    for c in 0..mesh.cell_count() {
        if mesh.kind(c) != CellKind::Absent {
            continue;
        }
        let ijk = mesh.cell_coords(c);
        let mut outflow = None;
        let mut count = 0;
        for d in 0..D {
            for step in [-1i64, 1] {
                let mut n = ijk;
                n[d] += step;
                if let CellKind::Outflow(i) = mesh.kind_at(n) {
                    outflow = Some(i);
                    count += 1;
                }
            }
        }
        if let (Some(i), true) = (outflow, count >= 2) {
            add.push((c, i));
        }
    }
    for (c, i) in add {
        mesh.set_kind(c, CellKind::Outflow(i));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn overfall(cell: f64) -> Scene {
        Scene::from_toml_str(&format!(
            r#"
            [mesh]
            cell = {cell}
            boxes = [{{ min = [0.0, 0.0], max = [0.6, 0.21] }}, {{ min = [0.6, -0.07], max = [0.75, 0.21] }}]
            [time]
            end = 1.0
            [[inflow]]
            face = "left"
            min = [0.0, 0.0]
            max = [0.0, 0.15]
            velocity = 1.213
            [[outflow]]
            face = "right"
            min = [0.75, -0.07]
            max = [0.75, 0.21]
            [[outflow]]
            face = "bottom"
            min = [0.6, -0.07]
            max = [0.75, -0.07]
            "#
        ))
        .unwrap()
    }

    #[test]
    fn overfall_layers_and_snapping() {
        let g = Geometry::<2>::build(&overfall(0.01)).unwrap();
        assert!(g.snapped.is_empty(), "{:?}", g.snapped);
        assert_eq!(g.inflows[0].cells.len(), 15);
        assert_eq!(g.outflows[0].cells.len(), 28);
        assert_eq!(g.outflows[1].cells.len(), 15);
        let domain = (0..g.mesh.cell_count()).filter(|&c| g.mesh.kind(c) == CellKind::Domain).count();
        assert_eq!(domain, 60 * 21 + 15 * 28);
        // The block's lower right corner joins the outflow; the foot of the drop
        // face (outflow meets wall) does not.
        let corner = g.mesh.cell_of(&Vector::<2>::new(0.755, -0.075)).unwrap();
        assert!(matches!(g.mesh.kind(corner), CellKind::Outflow(_)));
        let foot = g.mesh.cell_of(&Vector::<2>::new(0.595, -0.075)).unwrap();
        assert_eq!(g.mesh.kind(foot), CellKind::Absent);
        // Cell 0.02 does not fit 0.75 and −0.07: those bounds snap and are listed.
        let g = Geometry::<2>::build(&overfall(0.02)).unwrap();
        assert!(g.snapped.iter().any(|(f, _, _)| f == "mesh.boxes[1].max[0]"));
        // The inflow opening ends mid-cell: the top layer cell is covered to 0.15 only.
        let top = g.inflows[0].cells.iter().map(|c| c.hi[1]).fold(0.0, f64::max);
        assert!((top - 0.15).abs() < 1e-12);
        assert_eq!(g.inflows[0].cells.len(), 8);
    }

    #[test]
    fn overfall_extrudes_in_3d() {
        let g = Geometry::<3>::build(&overfall(0.01)).unwrap();
        assert_eq!(g.mesh.cells[2], 3);
        assert_eq!(g.inflows[0].cells.len(), 15);
    }

    #[test]
    fn opening_off_the_boundary_is_refused() {
        let mut s = overfall(0.01);
        s.inflow[0].min[0] = 0.3;
        s.inflow[0].max[0] = 0.3;
        let e = Geometry::<2>::build(&s).unwrap_err();
        assert_eq!(e.field(), Some("inflow[0].min"));
    }
}
