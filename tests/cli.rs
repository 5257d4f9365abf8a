//! End-to-end checks of `mpflow run`: the real binary on shipped cases.

use std::process::Command;

fn mpflow() -> Command {
    Command::new(env!("CARGO_BIN_EXE_mpflow"))
}

fn case(name: &str) -> String {
    format!("{}/cases/{name}.toml", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn run_writes_a_report_with_the_documented_keys() {
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("r.json");
    let out = dir.path().join("vtk");
    let status = mpflow()
        .args(["run", &case("dam-break"), "--quiet", "--threads", "1"])
        .args(["--set", "time.end=0.02", "--set", "mesh.cell=0.005", "--set", "output.snapshot_times=[0.0, 0.02]"])
        .arg("--report")
        .arg(&report)
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    for key in [
        "case",
        "dimension",
        "mesh",
        "ppe",
        "steps",
        "dt",
        "end_time",
        "wall_seconds",
        "threads",
        "particle_steps_per_second",
        "particles",
        "mass",
        "stability",
        "features",
        "metrics",
        "series",
    ] {
        assert!(r.get(key).is_some(), "report lacks `{key}`");
    }
    for (obj, keys) in [
        ("mesh", &["cell", "elements", "nodes"][..]),
        ("particles", &["initial", "final", "max"][..]),
        ("mass", &["initial", "final", "inflow", "outflow", "balance_error"][..]),
        ("stability", &["max_speed", "min_density", "max_density"][..]),
    ] {
        for k in keys {
            assert!(r[obj].get(*k).is_some(), "report.{obj} lacks `{k}`");
        }
    }
    assert_eq!(r["case"], "dam-break");
    assert_eq!(r["threads"], 1);
    assert!((r["end_time"].as_f64().unwrap() - 0.02).abs() < 1e-9);
    assert!(r["features"].as_array().unwrap().iter().any(|f| f == "mixed_integration"));
    assert!(!r["features"].as_array().unwrap().iter().any(|f| f == "inflow"), "no inflow in a dam break");
    assert!(r["series"]["front_x"].as_array().unwrap().len() > 3);
    assert!(out.join("particles_0001.vtu").exists());
    assert!(std::fs::read_to_string(out.join("particles.pvd")).unwrap().contains("particles_0001.vtu"));
}

#[test]
fn bad_overrides_are_named_errors() {
    for (set, expect) in [
        ("material.viscosty=1", "viscosty"),
        ("mesh.cell=0", "mesh.cell"),
        ("particles.per_element=5", "particles.per_element"),
        ("time.courant=abc", "courant"),
        ("dimension=7", "dimension"),
    ] {
        let out = mpflow().args(["run", &case("hydrostatic-column"), "--quiet", "--set", set]).output().unwrap();
        assert!(!out.status.success(), "{set} was accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(expect), "{set}: {err}");
        assert!(!err.contains("panicked"), "{set}: {err}");
    }
}

#[test]
fn presets_run_by_name() {
    let out = mpflow()
        .args(["run", "hydrostatic-column", "--quiet", "--set", "time.end=0.002", "--set", "mesh.cell=0.01"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn a_failed_run_writes_its_report_and_exits_non_zero() {
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("r.json");
    let out = mpflow()
        .args(["run", &case("dam-break"), "--quiet", "--threads", "1"])
        .args(["--set", "time.courant=2.0", "--set", "time.end=0.05", "--set", "output.series_interval=0"])
        .arg("--report")
        .arg(&report)
        .output()
        .unwrap();
    assert!(!out.status.success(), "an unstable run must not exit 0");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("unstable at step") && stderr.contains(&*report.to_string_lossy()), "{stderr}");
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let failure = &r["failure"];
    assert_eq!(failure["kind"], "unstable", "{failure}");
    let step = failure["step"].as_u64().unwrap();
    assert_eq!(r["steps"].as_u64(), Some(step));
    // Every step up to the failure is in the series (sampled every step).
    let front = r["series"]["front_x"].as_array().unwrap();
    assert_eq!(front.len() as u64, step, "one sample per step before the failing one");
}

/// An ASCII STL of the box `[lo, hi]`, outward normals (12 triangles).
fn stl_box(lo: [f64; 3], hi: [f64; 3], drop_last: bool) -> String {
    let c = |i: usize| {
        [
            if i & 1 == 0 { lo[0] } else { hi[0] },
            if i & 2 == 0 { lo[1] } else { hi[1] },
            if i & 4 == 0 { lo[2] } else { hi[2] },
        ]
    };
    // Faces as corner ids, counter-clockwise seen from outside.
    let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
    let mut s = String::from("solid pier\n");
    let mut tris: Vec<[usize; 3]> = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
    if drop_last {
        tris.pop();
    }
    for t in tris {
        s.push_str("facet normal 0 0 0\nouter loop\n");
        for &i in &t {
            let p = c(i);
            s.push_str(&format!("vertex {} {} {}\n", p[0], p[1], p[2]));
        }
        s.push_str("endloop\nendfacet\n");
    }
    s + "endsolid pier\n"
}

/// A 3D scene with a pier read from an STL file next to it (and one
/// extruded from a polygon) runs; an open or unreadable surface is refused
/// naming the field.
#[test]
fn stl_solids_are_read_next_to_the_scene() {
    let dir = tempfile::tempdir().unwrap();
    let scene = r#"
        name = "pier"
        dimension = 3
        [mesh]
        cell = 0.05
        boxes = [{ min = [0.0, 0.0, 0.0], max = [1.0, 0.4, 0.5] }]
        [time]
        end = 0.01
        [[water]]
        min = [0.0, 0.0, 0.0]
        max = [1.0, 0.2, 0.5]
        [[solids]]
        stl = "pier.stl"
        [[solids]]
        polygon = [[0.7, 0.2], [0.8, 0.2], [0.8, 0.3], [0.7, 0.3]]
        extrude = { axis = "y", from = -0.1, to = 0.5 }
    "#;
    std::fs::write(dir.path().join("pier.toml"), scene).unwrap();
    std::fs::write(dir.path().join("pier.stl"), stl_box([0.4, -0.1, 0.2], [0.55, 0.5, 0.32], false)).unwrap();
    let path = dir.path().join("pier.toml");
    let out = mpflow().arg("run").arg(&path).args(["--quiet", "--threads", "1"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    std::fs::write(dir.path().join("pier.stl"), stl_box([0.4, -0.1, 0.2], [0.55, 0.5, 0.32], true)).unwrap();
    let out = mpflow().arg("run").arg(&path).args(["--quiet"]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("solids[0].stl") && err.contains("closed"), "{err}");
    std::fs::write(dir.path().join("pier.stl"), "not an stl").unwrap();
    let out = mpflow().arg("run").arg(&path).args(["--quiet"]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("solids[0].stl") && !err.contains("panicked"), "{err}");
    std::fs::remove_file(dir.path().join("pier.stl")).unwrap();
    let out = mpflow().arg("run").arg(&path).args(["--quiet"]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("solids[0].stl") && err.contains("readable"), "{err}");
}

/// The report without what depends on the wall clock or on the resume.
fn comparable(mut r: serde_json::Value) -> serde_json::Value {
    let o = r.as_object_mut().unwrap();
    for k in ["wall_seconds", "particle_steps_per_second", "resumed_from", "failure"] {
        o.remove(k);
    }
    r
}

/// `--checkpoint` saves the run as it goes and when Ctrl-C stops it;
/// `--resume` continues it, and the report is the one an uninterrupted run
/// writes (same thread count: bit for bit, JSON writes every float exactly).
#[test]
fn a_run_stopped_by_ctrl_c_resumes_from_its_checkpoint_to_the_same_report() {
    let dir = tempfile::tempdir().unwrap();
    let (full, resumed, ck) =
        (dir.path().join("full.json"), dir.path().join("resumed.json"), dir.path().join("run.ck"));
    let args = ["run", &case("free-overfall"), "--quiet", "--threads", "1"];
    let set = ["--set", "mesh.cell=0.03", "--set", "time.end=0.6"];
    let status = mpflow().args(args).args(set).arg("--report").arg(&full).status().unwrap();
    assert!(status.success());

    let child = mpflow()
        .args(args)
        .args(set)
        .arg("--checkpoint")
        .arg(&ck)
        .args(["--checkpoint-interval", "0"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    while !ck.exists() {
        assert!(t0.elapsed().as_secs() < 60, "no checkpoint written");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    std::thread::sleep(std::time::Duration::from_millis(200));
    let kill = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(kill.success());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the run was stopped by Ctrl-C: {err}");
    assert!(err.contains("cancelled") && err.contains("--resume"), "{err}");
    assert!(!dir.path().join("run.ck.tmp").exists(), "the temporary file was renamed");

    let status = mpflow().args(args).args(set).arg("--resume").arg(&ck).arg("--report").arg(&resumed).status().unwrap();
    assert!(status.success());
    let read = |p: &std::path::Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
    };
    let (a, b) = (read(&full), read(&resumed));
    let from = &b["resumed_from"];
    assert!(from["step"].as_u64().unwrap() > 0, "resumed from a later step: {from}");
    assert!(from["step"].as_u64().unwrap() < a["steps"].as_u64().unwrap(), "stopped before the end: {from}");
    assert_eq!(comparable(a), comparable(b));

    // Another scene is refused with the reason.
    let out = mpflow()
        .args(args)
        .args(["--set", "mesh.cell=0.03", "--set", "time.end=0.5"])
        .arg("--resume")
        .arg(&ck)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("another scene"));
}
