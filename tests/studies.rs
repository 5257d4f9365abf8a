//! `mpflow study` end to end, with short budgets.

use std::process::Command;

fn mpflow() -> Command {
    Command::new(env!("CARGO_BIN_EXE_mpflow"))
}

/// Runs `mpflow study ARGS --out DIR --report DIR/REPORT` and returns the report's rows.
fn run_study(args: &[&str], dir: &std::path::Path, report: &str) -> Vec<serde_json::Value> {
    let report = dir.join(report);
    let out = mpflow().arg("study").args(args).arg("--out").arg(dir).arg("--report").arg(&report).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap()
}

#[test]
fn stability_study_short_budgets() {
    let dir = tempfile::tempdir().unwrap();
    let rows = run_study(&["stability", "--max-steps", "400"], dir.path(), "stability.json");
    assert!(rows.len() >= 20);
    for r in &rows {
        let name = r["name"].as_str().unwrap();
        let courant: f64 = r["overrides"]
            .as_array()
            .unwrap()
            .iter()
            .find_map(|o| o.as_str()?.strip_prefix("time.courant=")?.parse().ok())
            .unwrap_or(0.98);
        if courant <= 0.98 {
            assert!(r["stable"].as_bool().unwrap(), "{name} went unstable: {}", r["reason"]);
            assert!(r["mass_balance_error"].as_f64().unwrap() < 1e-9, "{name}: mass");
        }
        if courant >= 2.0 {
            assert!(!r["stable"].as_bool().unwrap(), "{name} should be unstable");
            assert!(r["reason"].as_str().unwrap().contains("unstable at step"), "{name}: {}", r["reason"]);
        }
        if name.starts_with("viscosity 100") {
            assert_eq!(r["dt_limit"], "viscous", "the viscous bound sets Δt for 100 Pa·s");
        }
        if name.starts_with("K paper / 10") {
            // c = 44.7 m/s against a brink jet near 4.5 m/s: flagged below 10.
            let ratio = r["c_over_vmax"].as_f64().unwrap();
            assert_eq!(r["compressibility_flag"].as_bool().unwrap(), ratio < 10.0);
        }
    }
    assert!(dir.path().join("stability.md").exists());
}

#[test]
fn convergence_study_writes_table_csv_and_plot() {
    let dir = tempfile::tempdir().unwrap();
    let args = ["convergence", "hydrostatic-column", "--cells", "0.02,0.01", "--ppe", "3,4"];
    let rows = run_study(&[&args[..], &["--set", "time.end=0.01", "--threads", "1"]].concat(), dir.path(), "rows.json");
    assert_eq!(rows.len(), 4);
    for r in &rows {
        assert!(r["wall_seconds"].as_f64().unwrap() > 0.0);
        assert_eq!(r["metrics"][0][0], "bottom_pressure");
    }
    for f in ["convergence.csv", "convergence.md", "convergence.png"] {
        assert!(dir.path().join(f).exists(), "{f} missing");
    }
    let csv = std::fs::read_to_string(dir.path().join("convergence.csv")).unwrap();
    assert!(csv.starts_with("cell,ppe,dimension,particles,steps,dt,wall_seconds,particle_steps_per_second"));
}
