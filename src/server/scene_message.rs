//! The structured `Scene` message → the solver's TOML scene.
//!
//! The message mirrors the TOML layout, so the conversion only copies the
//! fields that are set into a TOML table; the solver's own parser and
//! validation then apply the defaults and check every value. There is one
//! source of truth for what a valid scene is, and it is the solver.

use toml::{Table, Value};

use super::proto as pb;

fn floats(v: &[f64]) -> Value {
    Value::Array(v.iter().map(|x| Value::Float(*x)).collect())
}

fn put_opt(t: &mut Table, key: &str, v: Option<f64>) {
    if let Some(v) = v {
        t.insert(key.into(), Value::Float(v));
    }
}

fn put_str(t: &mut Table, key: &str, v: &str) {
    if !v.is_empty() {
        t.insert(key.into(), Value::String(v.into()));
    }
}

fn put_floats(t: &mut Table, key: &str, v: &[f64]) {
    if !v.is_empty() {
        t.insert(key.into(), floats(v));
    }
}

fn min_max(min: &[f64], max: &[f64]) -> Table {
    let mut t = Table::new();
    t.insert("min".into(), floats(min));
    t.insert("max".into(), floats(max));
    t
}

fn friction(f: &pb::FrictionSpec) -> Table {
    let mut t = Table::new();
    put_opt(&mut t, "manning", f.manning);
    put_opt(&mut t, "roughness", f.roughness);
    t
}

fn tables(items: Vec<Table>) -> Value {
    Value::Array(items.into_iter().map(Value::Table).collect())
}

/// The scene message as a TOML document the solver parses.
pub fn to_toml(s: &pb::Scene) -> String {
    let mut root = Table::new();
    put_str(&mut root, "name", &s.name);
    if s.dimension != 0 {
        root.insert("dimension".into(), Value::Integer(s.dimension as i64));
    }
    put_floats(&mut root, "gravity", &s.gravity);
    if let Some(m) = &s.mesh {
        let mut t = Table::new();
        t.insert("cell".into(), Value::Float(m.cell));
        t.insert("boxes".into(), tables(m.boxes.iter().map(|b| min_max(&b.min, &b.max)).collect()));
        put_opt(&mut t, "thickness", m.thickness);
        root.insert("mesh".into(), Value::Table(t));
    }
    if let Some(m) = &s.material {
        let mut t = Table::new();
        put_opt(&mut t, "density", m.density);
        put_opt(&mut t, "viscosity", m.viscosity);
        put_opt(&mut t, "bulk_modulus", m.bulk_modulus);
        put_opt(&mut t, "cavitation_pressure", m.cavitation_pressure);
        put_opt(&mut t, "free_surface_fill", m.free_surface_fill);
        root.insert("material".into(), Value::Table(t));
    }
    if s.particles_per_element != 0 || s.particle_shifting.is_some() {
        let mut t = Table::new();
        if s.particles_per_element != 0 {
            t.insert("per_element".into(), Value::Integer(s.particles_per_element as i64));
        }
        put_opt(&mut t, "shifting", s.particle_shifting);
        root.insert("particles".into(), Value::Table(t));
    }
    if let Some(tm) = &s.time {
        let mut t = Table::new();
        t.insert("end".into(), Value::Float(tm.end));
        put_opt(&mut t, "courant", tm.courant);
        put_opt(&mut t, "max_dt", tm.max_dt);
        if let Some(n) = tm.max_steps {
            t.insert("max_steps".into(), Value::Integer(n.min(i64::MAX as u64) as i64));
        }
        root.insert("time".into(), Value::Table(t));
    }
    if !s.walls.is_empty() || s.friction.is_some() || !s.solid_method.is_empty() || s.solid_reach.is_some() {
        let mut t = Table::new();
        put_str(&mut t, "walls", &s.walls);
        if let Some(f) = &s.friction {
            t.insert("friction".into(), Value::Table(friction(f)));
        }
        put_str(&mut t, "solid_method", &s.solid_method);
        put_opt(&mut t, "solid_reach", s.solid_reach);
        root.insert("boundary".into(), Value::Table(t));
    }
    if !s.solids.is_empty() {
        let solids = s.solids.iter().map(|x| {
            let mut t = Table::new();
            if !x.polygon.is_empty() {
                t.insert("polygon".into(), Value::Array(x.polygon.iter().map(|v| floats(&v.xy)).collect()));
            }
            if let Some(e) = &x.extrude {
                let mut et = Table::new();
                et.insert("axis".into(), Value::String(e.axis.clone()));
                et.insert("from".into(), Value::Float(e.from));
                et.insert("to".into(), Value::Float(e.to));
                t.insert("extrude".into(), Value::Table(et));
            }
            put_str(&mut t, "stl", &x.stl);
            put_str(&mut t, "wall", &x.wall);
            if let Some(f) = &x.friction {
                t.insert("friction".into(), Value::Table(friction(f)));
            }
            t
        });
        root.insert("solids".into(), tables(solids.collect()));
    }
    let water = s.water.iter().map(|w| {
        let mut t = min_max(&w.min, &w.max);
        put_str(&mut t, "stress", &w.stress);
        put_opt(&mut t, "surface", w.surface);
        put_floats(&mut t, "velocity", &w.velocity);
        t
    });
    root.insert("water".into(), tables(water.collect()));
    let inflow = s.inflow.iter().map(|o| {
        let mut t = min_max(&o.min, &o.max);
        t.insert("face".into(), Value::String(o.face.clone()));
        t.insert("velocity".into(), Value::Float(o.velocity));
        if !o.hydrograph.is_empty() {
            let rows = o.hydrograph.iter().map(|h| floats(&[h.t, h.velocity])).collect();
            t.insert("hydrograph".into(), Value::Array(rows));
        }
        put_str(&mut t, "stress", &o.stress);
        put_opt(&mut t, "discharge", o.discharge);
        put_opt(&mut t, "min_depth", o.min_depth);
        t
    });
    root.insert("inflow".into(), tables(inflow.collect()));
    let outflow = s.outflow.iter().map(|o| {
        let mut t = min_max(&o.min, &o.max);
        t.insert("face".into(), Value::String(o.face.clone()));
        put_str(&mut t, "pressure", &o.pressure);
        put_opt(&mut t, "level", o.level);
        put_opt(&mut t, "follow_time", o.follow_time);
        put_opt(&mut t, "absorb_time", o.absorb_time);
        put_opt(&mut t, "mean_velocity", o.mean_velocity);
        t
    });
    root.insert("outflow".into(), tables(outflow.collect()));
    let sections = s.sections.iter().map(|x| {
        let mut t = Table::new();
        t.insert("name".into(), Value::String(x.name.clone()));
        t.insert("x".into(), Value::Float(x.x));
        put_opt(&mut t, "bed", x.bed);
        put_opt(&mut t, "half_width", x.half_width);
        t.insert("times".into(), floats(&x.times));
        if x.bins != 0 {
            t.insert("bins".into(), Value::Integer(x.bins as i64));
        }
        t
    });
    root.insert("sections".into(), tables(sections.collect()));
    if let Some(o) = &s.output {
        let mut t = Table::new();
        if !o.series.is_empty() {
            t.insert("series".into(), Value::Array(o.series.iter().map(|n| Value::String(n.clone())).collect()));
        }
        put_opt(&mut t, "series_interval", o.series_interval);
        put_opt(&mut t, "critical_depth", o.critical_depth);
        root.insert("output".into(), Value::Table(t));
    }
    let metrics = s.metrics.iter().map(|m| {
        let mut t = Table::new();
        t.insert("name".into(), Value::String(m.name.clone()));
        put_opt(&mut t, "reference", m.reference);
        put_opt(&mut t, "from", m.from);
        put_opt(&mut t, "to", m.to);
        put_str(&mut t, "section", &m.section);
        put_opt(&mut t, "window", m.window);
        put_floats(&mut t, "direction", &m.direction);
        put_opt(&mut t, "level", m.level);
        t
    });
    root.insert("metrics".into(), tables(metrics.collect()));
    toml::to_string(&root).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_minimal_message_becomes_a_valid_scene() {
        let msg = pb::Scene {
            name: "column".into(),
            mesh: Some(pb::MeshSpec {
                cell: 0.02,
                boxes: vec![pb::BoxSpec { min: vec![0.0, 0.0], max: vec![0.2, 0.2] }],
                thickness: None,
            }),
            time: Some(pb::TimeSpec { end: 0.01, ..Default::default() }),
            water: vec![pb::WaterSpec { min: vec![0.0, 0.0], max: vec![0.2, 0.1], ..Default::default() }],
            ..Default::default()
        };
        let scene = mpflow_solver::Scene::from_toml_str(&to_toml(&msg)).unwrap();
        assert_eq!(scene.name, "column");
        assert_eq!(scene.water.len(), 1);
        assert_eq!(scene.dimension, 2);
    }

    #[test]
    fn solids_friction_and_discharge_reach_the_scene() {
        let msg = pb::Scene {
            mesh: Some(pb::MeshSpec {
                cell: 0.02,
                boxes: vec![pb::BoxSpec { min: vec![0.0, 0.0], max: vec![1.0, 0.4] }],
                thickness: None,
            }),
            time: Some(pb::TimeSpec { end: 0.01, ..Default::default() }),
            solids: vec![pb::SolidSpec {
                polygon: [[0.4, -0.1], [0.6, -0.1], [0.6, 0.1], [0.4, 0.1]]
                    .iter()
                    .map(|v| pb::Vertex { xy: v.to_vec() })
                    .collect(),
                wall: "no_slip".into(),
                friction: Some(pb::FrictionSpec { manning: Some(0.02), roughness: None }),
                ..Default::default()
            }],
            friction: Some(pb::FrictionSpec { manning: Some(0.012), roughness: None }),
            inflow: vec![pb::InflowSpec {
                face: "left".into(),
                min: vec![0.0, 0.0],
                max: vec![0.0, 0.3],
                discharge: Some(0.05),
                ..Default::default()
            }],
            ..Default::default()
        };
        let scene = mpflow_solver::Scene::from_toml_str(&to_toml(&msg)).unwrap();
        assert_eq!(scene.solids.len(), 1);
        assert_eq!(scene.solids[0].polygon[2], vec![0.6, 0.1]);
        assert_eq!(scene.solids[0].friction.as_ref().unwrap().manning, Some(0.02));
        assert_eq!(scene.boundary.friction.as_ref().unwrap().manning, Some(0.012));
        assert_eq!(scene.inflow[0].discharge, Some(0.05));
        // Unset, point shifting takes the default of a scene with solids.
        assert_eq!(scene.shifting(), mpflow_solver::spec::DEFAULT_SHIFTING);
        let msg = pb::Scene { particle_shifting: Some(0.0), ..msg };
        let scene = mpflow_solver::Scene::from_toml_str(&to_toml(&msg)).unwrap();
        assert_eq!((scene.particles.shifting, scene.particles.per_element), (Some(0.0), 4));
        assert_eq!(scene.shifting(), 0.0);
    }
}
