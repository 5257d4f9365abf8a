//! `mpflow study stability`: stiff and extreme variants of the shipped cases,
//! each with a bounded budget, reporting whether it stayed stable and why not.

use std::path::PathBuf;

use serde::Serialize;

/// Arguments of `mpflow study stability`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Output folder for the Markdown table and CSV.
    #[arg(long, default_value = "study-stability")]
    pub out: PathBuf,
    /// Write the rows as JSON here.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Worker threads per run.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Cap every run at this many steps (a smoke check; 0 = each variant's own budget).
    #[arg(long, default_value_t = 0)]
    pub max_steps: u64,
    /// Run only variants whose name contains this text.
    #[arg(long)]
    pub only: Option<String>,
}

/// One variant: a shipped case, overrides and a budget.
pub struct Variant {
    /// Label.
    pub name: &'static str,
    /// Preset.
    pub case: &'static str,
    /// Overrides (the budget included).
    pub set: Vec<String>,
}

/// The matrix (issue 5): stiffness, time step, fast inflow, viscosity,
/// resolution and geometry extremes.
pub fn variants() -> Vec<Variant> {
    let v = |name, case, set: &[&str]| Variant { name, case, set: set.iter().map(|s| s.to_string()).collect() };
    // Budgets reach the flow each variant tests: the dam break hits the far
    // wall at ≈ 0.3 s and its splash comes back; the columns settle; the
    // channels flow through many times; the jump forms its roller.
    let dam = ["mesh.cell=0.005", "time.end=1.0"];
    let col = ["water.0.stress=zero", "mesh.cell=0.01", "time.end=0.5"];
    let chan = ["mesh.cell=0.01", "time.end=0.3", "sections=[]", "metrics=[]"];
    let join = |a: &[&str], b: &[&str]| -> Vec<String> { a.iter().chain(b).map(|s| s.to_string()).collect() };
    vec![
        Variant { name: "K paper (2e7 Pa)", case: "dam-break", set: join(&dam, &[]) },
        Variant {
            name: "K real water (2.2e9 Pa)",
            case: "dam-break",
            set: join(&dam, &["material.bulk_modulus=2.2e9", "time.max_steps=4000"]),
        },
        Variant {
            name: "K 10x real (2.2e10 Pa)",
            case: "dam-break",
            set: join(&dam, &["material.bulk_modulus=2.2e10", "time.max_steps=4000"]),
        },
        v(
            "K paper / 10 (2e6 Pa), free overfall",
            "free-overfall",
            &["mesh.cell=0.03", "time.end=4.0", "material.bulk_modulus=2e6"],
        ),
        Variant { name: "Courant 0.5", case: "dam-break", set: join(&dam, &["time.courant=0.5"]) },
        Variant { name: "Courant 0.98", case: "dam-break", set: join(&dam, &["time.courant=0.98"]) },
        Variant { name: "Courant 1.2", case: "dam-break", set: join(&dam, &["time.courant=1.2"]) },
        Variant { name: "Courant 2.0", case: "dam-break", set: join(&dam, &["time.courant=2.0"]) },
        Variant { name: "Courant 2.0 column", case: "hydrostatic-column", set: join(&col, &["time.courant=2.0"]) },
        Variant { name: "inflow 5 m/s", case: "uniform-channel", set: join(&chan, &["inflow.0.velocity=5.0"]) },
        Variant {
            name: "inflow 10 m/s",
            case: "uniform-channel",
            set: join(&chan, &["inflow.0.velocity=10.0", "time.end=0.2"]),
        },
        Variant { name: "viscosity 0", case: "hydrostatic-column", set: join(&col, &["material.viscosity=0"]) },
        Variant { name: "viscosity 1e-3", case: "hydrostatic-column", set: join(&col, &["material.viscosity=1e-3"]) },
        Variant { name: "viscosity 1", case: "hydrostatic-column", set: join(&col, &["material.viscosity=1"]) },
        v(
            "viscosity 100 (cell 0.0025)",
            "hydrostatic-column",
            &["water.0.stress=zero", "mesh.cell=0.0025", "time.end=0.02", "material.viscosity=100"],
        ),
        Variant { name: "PPE 1", case: "dam-break", set: join(&dam, &["particles.per_element=1"]) },
        v(
            "flow one element deep",
            "uniform-channel",
            &[
                "mesh.cell=0.01",
                "time.end=0.3",
                "sections=[]",
                "metrics=[]",
                "inflow.0.max=[0.0, 0.01]",
                "outflow.0.level=0.01",
            ],
        ),
        v("cell 0.0025", "uniform-channel", &["mesh.cell=0.0025", "time.end=0.1", "sections=[]", "metrics=[]"]),
        v(
            "tall dam break (10 m)",
            "dam-break",
            &[
                "mesh.cell=0.1",
                "mesh.boxes=[{min = [0.0, 0.0], max = [25.0, 12.0]}]",
                "water.0.max=[5.0, 10.0]",
                // The front reaches the far wall at ≈ 1.2 s and runs up it.
                "time.end=3.0",
                "output.series=[]",
            ],
        ),
        // The same with c ≥ 10 × the ≈ 20 m/s of the front: K = ρ (447 m/s)².
        v(
            "tall dam break (10 m), K 2e8 Pa",
            "dam-break",
            &[
                "mesh.cell=0.1",
                "mesh.boxes=[{min = [0.0, 0.0], max = [25.0, 12.0]}]",
                "water.0.max=[5.0, 10.0]",
                "time.end=3.0",
                "output.series=[]",
                "material.bulk_modulus=2e8",
            ],
        ),
        Variant { name: "gravity off", case: "dam-break", set: join(&dam, &["gravity=[0.0, 0.0]"]) },
        v(
            "hydraulic jump F1 = 4",
            "hydraulic-jump",
            &[
                "time.end=3.0",
                "inflow.0.velocity=2.5056",
                "water.0.velocity=[2.5056, 0.0]",
                "water.1.max=[4.0, 0.20715]",
                "water.1.velocity=[0.48382, 0.0]",
                "outflow.0.level=0.20715",
                "metrics=[]",
            ],
        ),
    ]
}

/// Relative energy growth of a closed scene above which a run that the
/// monitor let through counts as unstable.
pub const ENERGY_GROWTH: f64 = 0.05;

/// Result of one variant.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Variant label.
    pub name: String,
    /// Preset.
    pub case: String,
    /// Overrides.
    pub overrides: Vec<String>,
    /// True when the run reached its budget without the monitor stopping it
    /// and, in a closed scene, without its energy growing by more than
    /// [`ENERGY_GROWTH`].
    pub stable: bool,
    /// The solver's error when not.
    pub reason: Option<String>,
    /// Mean time step (s).
    pub dt: f64,
    /// Which bound set Δt.
    pub dt_limit: String,
    /// Steps taken.
    pub steps: u64,
    /// Simulated time reached (s).
    pub time: f64,
    /// Largest speed (m/s).
    pub max_speed: f64,
    /// Wave speed c (m/s).
    pub wave_speed: f64,
    /// c / max speed; below 10 the weak compressibility shows (flagged).
    pub c_over_vmax: f64,
    /// Flag: c < 10 × max speed.
    pub compressibility_flag: bool,
    /// Density range (kg/m³).
    pub min_density: f64,
    /// Density range (kg/m³).
    pub max_density: f64,
    /// Relative mass-balance error.
    pub mass_balance_error: f64,
    /// Relative energy drift (closed scenes only).
    pub energy_drift: Option<f64>,
    /// Wall time (s).
    pub wall_seconds: f64,
}

/// Runs one variant with an optional step cap.
pub fn run_variant(v: &Variant, max_steps: u64, threads: Option<usize>) -> anyhow::Result<Row> {
    let mut set = v.set.clone();
    if max_steps > 0 {
        set.push(format!("time.max_steps={max_steps}"));
    }
    let scene = crate::case::load(v.case, &set)?;
    let c = scene.wave_speed();
    let t0 = std::time::Instant::now();
    let res = super::run_scene(&scene, threads)?;
    let wall = t0.elapsed().as_secs_f64();
    Ok(match res {
        Ok(r) => {
            let ratio = c / r.stability.max_speed.max(1e-12);
            // A closed scene cannot gain energy: growth past the few per cent
            // of the pressure waves is an instability the monitor's bounds
            // did not catch.
            let grew = r.stability.energy_drift.filter(|&e| e > ENERGY_GROWTH);
            Row {
                name: v.name.into(),
                case: v.case.into(),
                overrides: v.set.clone(),
                stable: grew.is_none(),
                reason: grew.map(|e| format!("energy grew by {:.0} % in a closed scene", e * 100.0)),
                dt: r.dt,
                dt_limit: r.dt_limit.clone(),
                steps: r.steps,
                time: r.end_time,
                max_speed: r.stability.max_speed,
                wave_speed: c,
                c_over_vmax: ratio,
                compressibility_flag: ratio < 10.0,
                min_density: r.stability.min_density,
                max_density: r.stability.max_density,
                mass_balance_error: r.mass.balance_error,
                energy_drift: r.stability.energy_drift,
                wall_seconds: wall,
            }
        }
        Err(e) => {
            let (steps, time) = match &e {
                mpflow_solver::SolverError::Unstable { step, time, .. } => (*step, *time),
                _ => (0, 0.0),
            };
            let plan = mpflow_solver::plan(&scene).ok();
            Row {
                name: v.name.into(),
                case: v.case.into(),
                overrides: v.set.clone(),
                stable: false,
                reason: Some(e.to_string()),
                dt: plan.as_ref().map_or(0.0, |p| p.dt),
                dt_limit: plan.map_or(String::new(), |p| p.dt_limit),
                steps,
                time,
                max_speed: f64::NAN,
                wave_speed: c,
                c_over_vmax: f64::NAN,
                compressibility_flag: false,
                min_density: f64::NAN,
                max_density: f64::NAN,
                mass_balance_error: f64::NAN,
                energy_drift: None,
                wall_seconds: wall,
            }
        }
    })
}

/// Runs the study.
pub fn run(args: Args) -> anyhow::Result<()> {
    let list: Vec<Variant> =
        variants().into_iter().filter(|v| args.only.as_ref().is_none_or(|o| v.name.contains(o.as_str()))).collect();
    let mut rows = Vec::new();
    for (k, v) in list.iter().enumerate() {
        let row = run_variant(v, args.max_steps, args.threads)?;
        eprintln!(
            "[{}/{}] {}: {} ({} steps, Δt {:.2e} s {}, {:.1} s wall)",
            k + 1,
            list.len(),
            row.name,
            if row.stable {
                "stable".to_string()
            } else {
                format!("UNSTABLE: {}", row.reason.clone().unwrap_or_default())
            },
            row.steps,
            row.dt,
            row.dt_limit,
            row.wall_seconds
        );
        rows.push(row);
    }
    let md = markdown(&rows);
    std::fs::create_dir_all(&args.out)?;
    super::write(&args.out.join("stability.md"), &md)?;
    if let Some(p) = &args.report {
        super::write(p, &serde_json::to_string_pretty(&rows)?)?;
    }
    println!("{md}");
    Ok(())
}

fn markdown(rows: &[Row]) -> String {
    let mut s = String::from(
        "| variant | stable | Δt (s) | limit | steps | t (s) | max speed (m/s) | c/vmax | ρ min–max (kg/m³) | mass error | energy drift | reason |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        s += &format!(
            "| {} | {} | {:.2e} | {} | {} | {:.4} | {:.3} | {:.1}{} | {:.2}–{:.2} | {:.1e} | {} | {} |\n",
            r.name,
            if r.stable { "yes" } else { "**no**" },
            r.dt,
            r.dt_limit,
            r.steps,
            r.time,
            r.max_speed,
            r.c_over_vmax.min(1e9),
            if r.compressibility_flag { " ⚠ (c < 10 v)" } else { "" },
            r.min_density,
            r.max_density,
            r.mass_balance_error,
            r.energy_drift.map_or("–".into(), |e| format!("{:+.2} %", e * 100.0)),
            r.reason.clone().unwrap_or_default()
        );
    }
    s
}
