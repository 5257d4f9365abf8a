//! [`Scene::validate`]: every field against its allowed range, the error
//! naming the field and the range, so that nothing later has to guess.

use super::{Face, FrictionSpec, OutflowPressure, Scene, SolidSpec, MAX_CELLS, MAX_POINTS};
use crate::core::solids::Polygon;
use crate::error::SceneError;

impl Scene {
    /// Checks every field; the error names the field and the allowed range.
    pub fn validate(&self) -> Result<(), SceneError> {
        let d = self.dimension;
        if d != 2 && d != 3 {
            return Err(invalid("dimension", d, "2 or 3"));
        }
        let vec_ok = |len: usize| len == d || (d == 3 && len == 2);
        let dims_msg = if d == 3 { "3 (or 2, extruded)" } else { "2" };
        if !vec_ok(self.gravity.len()) {
            return Err(invalid("gravity", format!("{} components", self.gravity.len()), dims_msg));
        }
        for (i, g) in self.gravity.iter().enumerate() {
            finite(&format!("gravity[{i}]"), *g, f64::MIN, f64::MAX, "a finite number (m/s²), |g| ≤ 1000")?;
            if g.abs() > 1000.0 {
                return Err(invalid(&format!("gravity[{i}]"), g, "|g| ≤ 1000 m/s²"));
            }
        }
        let cell = self.mesh.cell;
        positive("mesh.cell", cell, 1e-5, 100.0, "1e-5 ≤ cell ≤ 100 (m)")?;
        if let Some(t) = self.mesh.thickness {
            positive("mesh.thickness", t, cell * 0.999, 1e4, "at least one cell (m)")?;
        }
        if self.mesh.boxes.is_empty() {
            return Err(invalid("mesh.boxes", "[]", "at least one box"));
        }
        let mut bbox_min = [f64::INFINITY; 3];
        let mut bbox_max = [f64::NEG_INFINITY; 3];
        for (i, b) in self.mesh.boxes.iter().enumerate() {
            check_box(&format!("mesh.boxes[{i}]"), &b.min, &b.max, d, cell)?;
            for k in 0..b.min.len() {
                bbox_min[k] = bbox_min[k].min(b.min[k]);
                bbox_max[k] = bbox_max[k].max(b.max[k]);
            }
        }
        let dims2 = self.mesh.boxes[0].min.len();
        if self.mesh.boxes.iter().any(|b| b.min.len() != dims2) {
            return Err(invalid("mesh.boxes", "mixed dimensions", "all boxes with the same number of components"));
        }
        let mut cells: f64 = 1.0;
        for k in 0..dims2 {
            cells *= ((bbox_max[k] - bbox_min[k]) / cell).ceil() + 2.0;
        }
        if d == 3 && dims2 == 2 {
            cells *= (self.thickness() / cell).ceil() + 2.0;
        }
        if cells > MAX_CELLS as f64 {
            return Err(invalid(
                "mesh.cell",
                cell,
                &format!("a cell giving at most {MAX_CELLS} grid cells (this gives {cells:.3e})"),
            ));
        }
        let m = &self.material;
        positive("material.density", m.density, 1e-3, 1e5, "0.001 to 100000 (kg/m³)")?;
        positive("material.bulk_modulus", m.bulk_modulus, 1.0, 1e12, "1 to 1e12 (Pa)")?;
        finite("material.viscosity", m.viscosity, 0.0, 1e6, "0 to 1e6 (Pa·s)")?;
        finite("material.cavitation_pressure", m.cavitation_pressure, -1e9, 0.0, "−1e9 to 0 (Pa)")?;
        if m.cavitation_pressure <= -m.bulk_modulus {
            return Err(invalid("material.cavitation_pressure", m.cavitation_pressure, "above −bulk_modulus"));
        }
        finite("material.free_surface_fill", m.free_surface_fill, 0.0, 1.0, "0 to 1")?;
        finite(
            "material.detached_fill",
            m.detached_fill,
            0.0,
            m.free_surface_fill,
            "0 to material.free_surface_fill (a detached node is at the free surface)",
        )?;
        if let Some(a) = self.particles.shifting {
            finite("particles.shifting", a, 0.0, 1.0, "0 to 1 (0 is off)")?;
        }
        let ppe = self.particles.per_element;
        let supported = crate::core::seeding::supported_counts(d);
        if !supported.contains(&ppe) {
            return Err(invalid("particles.per_element", ppe, &format!("one of {supported:?} in {d}D")));
        }
        let mut domain_cells = 0.0;
        for b in &self.mesh.boxes {
            let mut n = 1.0;
            for k in 0..b.min.len() {
                n *= ((b.max[k] - b.min[k]) / cell).round().max(1.0);
            }
            if d == 3 && b.min.len() == 2 {
                n *= (self.thickness() / cell).round().max(1.0);
            }
            domain_cells += n;
        }
        let points = domain_cells * if d == 3 { 6.0 } else { 2.0 } * ppe as f64;
        if points > MAX_POINTS as f64 {
            return Err(invalid(
                "mesh.cell",
                cell,
                &format!(
                    "a cell and PPE giving at most {MAX_POINTS} points in a filled domain (this gives {points:.3e})"
                ),
            ));
        }
        finite("integration.fill_threshold", self.integration.fill_threshold, 0.0, 1.0, "0 to 1")?;
        finite("integration.smoothing_weight", self.integration.smoothing_weight, 0.0, 1.0, "0 to 1")?;
        let fs = self.integration.force_smoothing;
        if !(fs.is_finite() && (0.0..1.0).contains(&fs)) {
            return Err(invalid("integration.force_smoothing", fs, "0 ≤ weight < 1 (0: off)"));
        }
        let t = &self.time;
        positive("time.end", t.end, 0.0, 1e6, "0 < end ≤ 1e6 (s)")?;
        if let Some(st) = &t.steady {
            // A window longer than the run only means the run cannot get steady.
            positive("time.steady.window", st.window, 0.0, 1e6, "0 < window ≤ 1e6 (s)")?;
            positive("time.steady.tolerance", st.tolerance, 0.0, 1.0, "0 < tolerance ≤ 1")?;
            finite("time.steady.after", st.after, 0.0, 1e6, "0 ≤ after ≤ 1e6 (s)")?;
        }
        positive("time.courant", t.courant, 0.0, 10.0, "0 < courant ≤ 10 (values above ~1 are unstable)")?;
        if let Some(dt) = t.max_dt {
            positive("time.max_dt", dt, 0.0, 1e3, "0 < max_dt (s)")?;
        }
        let s = &self.stability;
        positive("stability.max_mach", s.max_mach, 0.0, 100.0, "0 < max_mach ≤ 100")?;
        if s.density_band.len() != 2 || !(s.density_band[0] < 1.0 && s.density_band[1] > 1.0) {
            return Err(invalid("stability.density_band", format!("{:?}", s.density_band), "[low < 1, high > 1]"));
        }
        for (i, w) in self.water.iter().enumerate() {
            let f = format!("water[{i}]");
            check_box(&f, &w.min, &w.max, d, 0.0)?;
            if w.min.len() != dims2 {
                return Err(invalid(&format!("{f}.min"), w.min.len(), "as many components as mesh.boxes"));
            }
            if let Some(sfc) = w.surface {
                finite(&format!("{f}.surface"), sfc, -1e6, 1e6, "a finite level (m)")?;
            }
            if let Some(v) = &w.velocity {
                if !vec_ok(v.len()) {
                    return Err(invalid(&format!("{f}.velocity"), v.len(), dims_msg));
                }
                for (k, c) in v.iter().enumerate() {
                    finite(&format!("{f}.velocity[{k}]"), *c, -1e4, 1e4, "−1e4 to 1e4 (m/s)")?;
                }
            }
        }
        for (i, inf) in self.inflow.iter().enumerate() {
            let f = format!("inflow[{i}]");
            check_face(&f, inf.face, &inf.min, &inf.max, d, dims2)?;
            finite(&format!("{f}.velocity"), inf.velocity, 0.0, 1e3, "0 to 1000 (m/s), into the domain")?;
            let mut last = f64::NEG_INFINITY;
            for (k, row) in inf.hydrograph.iter().enumerate() {
                if row.len() != 2 {
                    return Err(invalid(&format!("{f}.hydrograph[{k}]"), row.len(), "[t, velocity] pairs"));
                }
                finite(&format!("{f}.hydrograph[{k}][0]"), row[0], 0.0, 1e6, "times ≥ 0, increasing (s)")?;
                if row[0] <= last {
                    return Err(invalid(&format!("{f}.hydrograph[{k}][0]"), row[0], "times strictly increasing"));
                }
                last = row[0];
                finite(&format!("{f}.hydrograph[{k}][1]"), row[1], 0.0, 1e3, "0 to 1000 (m/s)")?;
            }
            if let Some(q) = inf.discharge {
                positive(
                    &format!("{f}.discharge"),
                    q,
                    0.0,
                    1e4,
                    "0 < discharge ≤ 1e4 (m²/s in a scene written in 2D, m³/s in one written in 3D)",
                )?;
                if inf.velocity != 0.0 || !inf.hydrograph.is_empty() {
                    return Err(invalid(&format!("{f}.discharge"), q, "a discharge or a velocity, not both"));
                }
                if inf.face.axis() == 1 {
                    return Err(invalid(
                        &format!("{f}.face"),
                        crate::wire::name(&inf.face),
                        "a side face (the depth is along y) for a discharge",
                    ));
                }
            }
            if let Some(h) = inf.min_depth {
                if inf.discharge.is_none() {
                    return Err(invalid(&format!("{f}.min_depth"), h, "only with a discharge"));
                }
                let height = inf.max[1] - inf.min[1];
                positive(
                    &format!("{f}.min_depth"),
                    h,
                    0.0,
                    height,
                    &format!("0 < min_depth ≤ the opening's height ({height} m)"),
                )?;
            }
        }
        // A point's removal flag holds the outflow id in a byte (two values reserved).
        if self.outflow.len() > 250 {
            return Err(invalid("outflow", self.outflow.len(), "at most 250 outflow openings"));
        }
        for (i, out) in self.outflow.iter().enumerate() {
            let f = format!("outflow[{i}]");
            check_face(&f, out.face, &out.min, &out.max, d, dims2)?;
            match out.pressure {
                OutflowPressure::Zero => {}
                _ => {
                    let level = out.level.ok_or_else(|| {
                        invalid(&format!("{f}.level"), "missing", "a water level (m) for hydrostatic outflow")
                    })?;
                    finite(&format!("{f}.level"), level, -1e6, 1e6, "a finite level (m)")?;
                }
            }
            positive(&format!("{f}.follow_time"), out.follow_time, 0.0, 1e3, "0 < follow_time (s)")?;
            positive(&format!("{f}.absorb_time"), out.absorb_time, 0.0, 1e4, "0 < absorb_time (s)")?;
            if let Some(v) = out.mean_velocity {
                finite(&format!("{f}.mean_velocity"), v, -100.0, 100.0, "-100 to 100 (m/s)")?;
            }
        }
        finite("boundary.solid_reach", self.boundary.solid_reach, 0.0, 3.0, "0 to 3 (cells)")?;
        if let Some(fr) = &self.boundary.friction {
            check_friction("boundary.friction", fr)?;
        }
        for (i, solid) in self.solids.iter().enumerate() {
            check_solid(&format!("solids[{i}]"), solid, d, (&bbox_min, &bbox_max), self.base_dir.is_some())?;
        }
        for (i, sec) in self.sections.iter().enumerate() {
            let f = format!("sections[{i}]");
            if sec.name.is_empty() {
                return Err(invalid(&format!("{f}.name"), "\"\"", "a non-empty label"));
            }
            finite(&format!("{f}.x"), sec.x, bbox_min[0], bbox_max[0], "inside the domain's x range")?;
            if let Some(b) = sec.bed {
                finite(&format!("{f}.bed"), b, -1e6, 1e6, "a finite level (m)")?;
            }
            if let Some(w) = sec.half_width {
                positive(&format!("{f}.half_width"), w, 0.0, cell * 10.0, "0 < half_width ≤ 10 cells (m)")?;
            }
            if sec.bins == 0 || sec.bins > 10_000 {
                return Err(invalid(&format!("{f}.bins"), sec.bins, "1 to 10000"));
            }
            for (k, t) in sec.times.iter().enumerate() {
                finite(&format!("{f}.times[{k}]"), *t, 0.0, 1e6, "0 ≤ t (s); times after time.end are not reached")?;
            }
        }
        for (k, t) in self.output.snapshot_times.iter().enumerate() {
            finite(
                &format!("output.snapshot_times[{k}]"),
                *t,
                0.0,
                1e6,
                "0 ≤ t (s); times after time.end are not reached",
            )?;
        }
        finite("output.series_interval", self.output.series_interval, 0.0, 1e6, "≥ 0 (s)")?;
        if let Some(yc) = self.output.critical_depth {
            positive("output.critical_depth", yc, 0.0, 1e6, "> 0 (m)")?;
        }
        for (k, m) in self.metrics.iter().enumerate() {
            let kind = m.name;
            if kind.needs_section() {
                let name = m
                    .section
                    .as_deref()
                    .ok_or_else(|| invalid(&format!("metrics[{k}].section"), "missing", "the name of a section"))?;
                if !self.sections.iter().any(|s| s.name == name) {
                    return Err(invalid(
                        &format!("metrics[{k}].section"),
                        name,
                        "the name of a section in [[sections]]",
                    ));
                }
            }
            if let Some(r) = m.reference {
                finite(&format!("metrics[{k}].reference"), r, f64::MIN, f64::MAX, "a finite number")?;
            }
            if let Some(dir) = &m.direction {
                if !vec_ok(dir.len()) || dir.iter().any(|c| !c.is_finite()) || dir.iter().all(|&c| c == 0.0) {
                    return Err(invalid(
                        &format!("metrics[{k}].direction"),
                        format!("{dir:?}"),
                        "a finite non-zero vector",
                    ));
                }
            }
            if let Some(l) = m.level {
                finite(&format!("metrics[{k}].level"), l, -1e6, 1e6, "a finite level (m)")?;
            }
            if kind == super::MetricKind::HeadOverCrest && m.level.is_none() {
                return Err(invalid(&format!("metrics[{k}].level"), "missing", "the crest level (m)"));
            }
            if let Some(w) = m.window {
                // A window longer than the run (time.end shortened from the command
                // line) averages over the whole run.
                finite(&format!("metrics[{k}].window"), w, 0.0, 1e6, "0 ≤ window ≤ 1e6 (s)")?;
            }
            if kind == crate::spec::MetricKind::JumpToe && m.level.is_none() {
                let inflow = self.inflow.first().filter(|i| i.face.axis() == 0);
                let outflow = self.outflow.iter().find(|o| o.pressure != OutflowPressure::Zero && o.level.is_some());
                if inflow.is_none() || outflow.is_none() {
                    return Err(invalid(
                        &format!("metrics[{k}].level"),
                        "missing",
                        "a depth (m): the default needs a side inflow and a hydrostatic outflow with a level",
                    ));
                }
            }
        }
        Ok(())
    }
}

fn invalid(field: &str, value: impl std::fmt::Display, allowed: &str) -> SceneError {
    SceneError::Invalid { field: field.to_string(), value: value.to_string(), allowed: allowed.to_string() }
}

fn finite(field: &str, v: f64, lo: f64, hi: f64, allowed: &str) -> Result<(), SceneError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(invalid(field, v, allowed))
    }
}

/// `v` within `[lo, hi]` and above zero (the bounds as the message states them).
fn positive(field: &str, v: f64, lo: f64, hi: f64, allowed: &str) -> Result<(), SceneError> {
    if v.is_finite() && v >= lo && v <= hi && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(field, v, allowed))
    }
}

fn check_box(field: &str, min: &[f64], max: &[f64], d: usize, cell: f64) -> Result<(), SceneError> {
    let ok_len = |n: usize| n == d || (d == 3 && n == 2);
    if !ok_len(min.len()) {
        return Err(invalid(&format!("{field}.min"), format!("{} components", min.len()), "as many as the dimension"));
    }
    if max.len() != min.len() {
        return Err(invalid(&format!("{field}.max"), format!("{} components", max.len()), "as many as min"));
    }
    for k in 0..min.len() {
        finite(&format!("{field}.min[{k}]"), min[k], -1e6, 1e6, "a finite coordinate, |x| ≤ 1e6 (m)")?;
        finite(&format!("{field}.max[{k}]"), max[k], -1e6, 1e6, "a finite coordinate, |x| ≤ 1e6 (m)")?;
        if max[k] - min[k] < cell.max(1e-12) {
            return Err(invalid(
                &format!("{field}.max[{k}]"),
                max[k],
                &format!("greater than min[{k}] = {} by at least {} (m)", min[k], cell.max(1e-12)),
            ));
        }
    }
    Ok(())
}

fn check_friction(field: &str, fr: &FrictionSpec) -> Result<(), SceneError> {
    match (fr.manning, fr.roughness) {
        (Some(n), None) => positive(&format!("{field}.manning"), n, 0.0, 1.0, "0 < manning ≤ 1 (s/m^(1/3))"),
        (None, Some(k)) => positive(&format!("{field}.roughness"), k, 0.0, 10.0, "0 < roughness ≤ 10 (m)"),
        (Some(_), Some(_)) => Err(invalid(field, "manning and roughness", "one of manning or roughness")),
        (None, None) => Err(invalid(field, "{}", "one of manning or roughness")),
    }
}

/// A solid: one shape (a simple polygon, or an STL file in 3D), an
/// extrusion only in 3D, and some part inside the domain's bounds.
fn check_solid(
    field: &str,
    s: &SolidSpec,
    d: usize,
    (lo, hi): (&[f64; 3], &[f64; 3]),
    has_folder: bool,
) -> Result<(), SceneError> {
    if let Some(fr) = &s.friction {
        check_friction(&format!("{field}.friction"), fr)?;
    }
    match (&s.stl, s.polygon.is_empty()) {
        (Some(path), true) => {
            if d != 3 {
                return Err(invalid(&format!("{field}.stl"), path, "an STL surface in a 3D scene only"));
            }
            if path.trim().is_empty() {
                return Err(invalid(&format!("{field}.stl"), "\"\"", "the path of an STL file"));
            }
            if !has_folder {
                return Err(invalid(
                    &format!("{field}.stl"),
                    path,
                    "an STL file next to a scene file (a scene given as text has no folder to read it from)",
                ));
            }
            if s.extrude.is_some() {
                return Err(invalid(
                    &format!("{field}.extrude"),
                    "set",
                    "an extrusion of a polygon, not of an STL surface",
                ));
            }
            return Ok(());
        }
        (Some(_), false) => return Err(invalid(field, "polygon and stl", "one of polygon or stl")),
        (None, true) => return Err(invalid(&format!("{field}.polygon"), "[]", "at least 3 vertices [[x, y], ...]")),
        (None, false) => {}
    }
    let f = format!("{field}.polygon");
    let mut vertices = Vec::with_capacity(s.polygon.len());
    for (k, v) in s.polygon.iter().enumerate() {
        if v.len() != 2 {
            return Err(invalid(&format!("{f}[{k}]"), format!("{} components", v.len()), "[x, y] pairs"));
        }
        for (c, &x) in v.iter().enumerate() {
            finite(&format!("{f}[{k}][{c}]"), x, -1e6, 1e6, "a finite coordinate, |x| ≤ 1e6 (m)")?;
        }
        vertices.push([v[0], v[1]]);
    }
    let poly = Polygon::new(&vertices)
        .map_err(|e| invalid(&f, format!("{:?}", s.polygon), &format!("a simple polygon ({e})")))?;
    // The polygon's plane: (x, y), or the two axes other than the extrusion's.
    let axes = match &s.extrude {
        None => [0, 1],
        Some(e) => {
            if d != 3 {
                return Err(invalid(&format!("{field}.extrude"), "set", "an extrusion in a 3D scene only"));
            }
            finite(&format!("{field}.extrude.from"), e.from, -1e6, 1e6, "a finite coordinate (m)")?;
            finite(&format!("{field}.extrude.to"), e.to, -1e6, 1e6, "a finite coordinate (m)")?;
            if e.to <= e.from {
                return Err(invalid(&format!("{field}.extrude.to"), e.to, &format!("greater than from = {}", e.from)));
            }
            let a = e.axis.index();
            if a < 2 && (e.from >= hi[a] || e.to <= lo[a]) {
                return Err(invalid(&format!("{field}.extrude.from"), e.from, "a range that overlaps the domain"));
            }
            match a {
                0 => [1, 2],
                1 => [0, 2],
                _ => [0, 1],
            }
        }
    };
    let (mut plo, mut phi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for v in poly.vertices() {
        for k in 0..2 {
            plo[k] = plo[k].min(v[k]);
            phi[k] = phi[k].max(v[k]);
        }
    }
    // Only the axes the boxes state are known here (z of an extruded 2D scene is not).
    for k in 0..2 {
        let a = axes[k];
        if lo[a].is_finite() && (plo[k] >= hi[a] || phi[k] <= lo[a]) {
            return Err(invalid(&f, format!("{:?}", s.polygon), "a polygon that overlaps the domain's bounds"));
        }
    }
    Ok(())
}

fn check_face(field: &str, face: Face, min: &[f64], max: &[f64], d: usize, dims2: usize) -> Result<(), SceneError> {
    if face.axis() >= dims2.min(d) {
        return Err(invalid(&format!("{field}.face"), crate::wire::name(&face), "left, right, bottom or top in 2D"));
    }
    if min.len() != dims2 || max.len() != dims2 {
        return Err(invalid(&format!("{field}.min"), min.len(), "as many components as mesh.boxes"));
    }
    for k in 0..dims2 {
        finite(&format!("{field}.min[{k}]"), min[k], -1e6, 1e6, "a finite coordinate (m)")?;
        finite(&format!("{field}.max[{k}]"), max[k], -1e6, 1e6, "a finite coordinate (m)")?;
        if k == face.axis() {
            if (max[k] - min[k]).abs() > 1e-9 {
                return Err(invalid(
                    &format!("{field}.max[{k}]"),
                    max[k],
                    &format!("equal to min[{k}]: the opening lies on the face"),
                ));
            }
        } else if max[k] <= min[k] {
            return Err(invalid(&format!("{field}.max[{k}]"), max[k], &format!("greater than min[{k}] = {}", min[k])));
        }
    }
    Ok(())
}
