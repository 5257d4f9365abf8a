//! `mpflow run`: one case, locally, with a progress bar, snapshots and a JSON report.

use std::io::IsTerminal;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use mpflow_solver::{Checkpointing, Observer, Progress, Report, SectionSample, Snapshot};

use crate::vtk::VtkSeries;

/// Arguments of `mpflow run`.
#[derive(Args, Debug)]
pub struct RunArgs {
    /// Scene file (TOML) or preset name.
    pub case: String,
    /// Override a scene value by its dotted path, e.g. `--set mesh.cell=0.01`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Write the JSON run report here.
    #[arg(long, value_name = "FILE")]
    pub report: Option<PathBuf>,
    /// Write snapshots (VTU + PVD) at the scene's snapshot times and PNG plots
    /// (free surface, section profiles) into this folder.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// Print nothing but errors.
    #[arg(long)]
    pub quiet: bool,
    /// Save the run's state to this file every `--checkpoint-interval`
    /// seconds and when Ctrl-C stops it (written to a temporary file, then
    /// renamed: the file always holds a whole checkpoint).
    #[arg(long, value_name = "FILE")]
    pub checkpoint: Option<PathBuf>,
    /// Wall seconds between two checkpoints (0: after every step).
    #[arg(long, value_name = "SECONDS", default_value_t = 60.0, requires = "checkpoint")]
    pub checkpoint_interval: f64,
    /// Continue the run saved in this checkpoint (of the same case and
    /// overrides) instead of starting at t = 0.
    #[arg(long, value_name = "FILE")]
    pub resume: Option<PathBuf>,
}

/// Writes `bytes` to `path` through a temporary file beside it and a rename,
/// so that a crash mid-write leaves the previous checkpoint whole.
fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)
}

/// Raises `cancel` on Ctrl-C (SIGINT), from a thread of its own.
fn cancel_on_ctrl_c(cancel: Arc<AtomicBool>) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread().enable_io().build().context("watching for Ctrl-C")?;
    std::thread::spawn(move || {
        if rt.block_on(tokio::signal::ctrl_c()).is_ok() {
            cancel.store(true, Ordering::SeqCst);
        }
    });
    Ok(())
}

/// Shows progress and writes snapshots as the run goes.
struct CliObserver {
    bar: Option<ProgressBar>,
    quiet: bool,
    last_log: Instant,
    vtk: Option<VtkSeries>,
    error: Option<std::io::Error>,
}

impl Observer for CliObserver {
    fn progress(&mut self, p: &Progress) {
        if let Some(bar) = &self.bar {
            bar.set_position((p.time / p.end_time * 1000.0) as u64);
            bar.set_message(format!(
                "t = {:.4}/{:.3} s  step {}  {:.0} steps/s  {} points",
                p.time, p.end_time, p.step, p.steps_per_second, p.particles
            ));
        } else if !self.quiet && self.last_log.elapsed() >= Duration::from_secs(2) {
            self.last_log = Instant::now();
            eprintln!(
                "t = {:.4}/{:.3} s  step {}  dt {:.3e}  {:.0} steps/s  {} points  eta {:.0} s",
                p.time, p.end_time, p.step, p.dt, p.steps_per_second, p.particles, p.eta_seconds
            );
        }
    }
    fn section(&mut self, s: &SectionSample) {
        if !self.quiet && self.bar.is_none() {
            eprintln!("section {} at t = {:.3} s: depth {:.5} m, {} points", s.name, s.t, s.depth, s.points.len());
        }
    }
    fn wants_snapshots(&self) -> bool {
        self.vtk.is_some()
    }
    fn snapshot(&mut self, s: &Snapshot) {
        if let Some(v) = &mut self.vtk {
            if let Err(e) = v.write(s) {
                self.error.get_or_insert(e);
            }
        }
    }
}

/// Runs the command.
pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let scene = crate::case::load(&args.case, &args.set)?;
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(n) = args.threads {
        anyhow::ensure!(n >= 1, "--threads must be at least 1");
        builder = builder.num_threads(n);
    }
    let pool = builder.build().context("starting the worker threads")?;
    let bar = (!args.quiet && std::io::stderr().is_terminal()).then(|| {
        let bar = ProgressBar::new(1000);
        bar.set_style(
            ProgressStyle::with_template("{bar:30} {percent:>3}% {msg} (eta {eta})")
                .expect("valid template")
                .progress_chars("█▉▊▋▌▍▎▏ "),
        );
        bar
    });
    let mut observer = CliObserver {
        bar,
        quiet: args.quiet,
        last_log: Instant::now(),
        vtk: args.out.as_deref().map(VtkSeries::new).transpose().context("creating the output folder")?,
        error: None,
    };
    let resume = match &args.resume {
        Some(p) => Some(std::fs::read(p).with_context(|| format!("reading the checkpoint {}", p.display()))?),
        None => None,
    };
    let cancel = Arc::new(AtomicBool::new(false));
    let mut save_error = None;
    let mut saved = 0usize;
    let mut sink = |bytes: Vec<u8>| {
        if let Some(path) = &args.checkpoint {
            match write_atomically(path, &bytes) {
                Ok(()) => saved += 1,
                Err(e) => {
                    save_error.get_or_insert(e);
                }
            }
        }
    };
    let checkpointing = match &args.checkpoint {
        Some(_) => {
            anyhow::ensure!(
                args.checkpoint_interval.is_finite() && args.checkpoint_interval >= 0.0,
                "--checkpoint-interval must be a number of seconds, 0 or more"
            );
            cancel_on_ctrl_c(cancel.clone())?;
            Some(Checkpointing { every: Duration::from_secs_f64(args.checkpoint_interval), sink: &mut sink })
        }
        None => None,
    };
    let result = pool.install(|| {
        mpflow_solver::run_with_checkpoints(&scene, &mut observer, &cancel, resume.as_deref(), checkpointing)
    });
    if let Some(e) = save_error {
        let path = args.checkpoint.as_deref().unwrap_or(Path::new("")).display();
        return Err(e).with_context(|| format!("writing the checkpoint {path}"));
    }
    if let Some(bar) = &observer.bar {
        bar.finish_and_clear();
    }
    // A run that failed still writes what it measured, then reports the error.
    let (report, failure) = match result {
        Ok(report) => (report, None),
        Err(mpflow_solver::RunError { error, report: Some(report) }) => (*report, Some(error)),
        Err(e) => return Err(e.into()),
    };
    if let Some(e) = observer.error.take() {
        return Err(e).context("writing snapshots");
    }
    if let Some(v) = &observer.vtk {
        v.finish().context("writing the snapshot series")?;
    }
    if let Some(dir) = &args.out {
        crate::plots::write_all(&report, dir)?;
    }
    if let Some(path) = &args.report {
        let json = serde_json::to_string_pretty(&report)?;
        std::fs::write(path, json).with_context(|| format!("writing {}", path.display()))?;
    }
    if !args.quiet {
        print_summary(&report);
        if let Some(r) = &report.resumed_from {
            println!("  resumed from the checkpoint at step {}, t = {:.4} s", r.step, r.time);
        }
    }
    match failure {
        None => Ok(()),
        Some(e) => {
            let mut what = match &args.report {
                Some(p) => format!("the run stopped; what it measured is in {}", p.display()),
                None => "the run stopped".to_string(),
            };
            if let (Some(p), true) = (&args.checkpoint, saved > 0) {
                what += &format!("; continue it with --resume {}", p.display());
            }
            Err(anyhow::Error::new(e).context(what))
        }
    }
}

fn print_summary(r: &Report) {
    println!(
        "{}: {}D, cell {} m, {} elements, PPE {}, {} steps, mean dt {:.3e} s, t = {:.4} s",
        r.case, r.dimension, r.mesh.cell, r.mesh.elements, r.ppe, r.steps, r.dt, r.end_time
    );
    println!(
        "  wall {:.2} s on {} threads, {:.2} M particle-steps/s; points {} → {} (max {})",
        r.wall_seconds,
        r.threads,
        r.particle_steps_per_second / 1e6,
        r.particles.initial,
        r.particles.r#final,
        r.particles.max
    );
    println!(
        "  mass in {:.6e} out {:.6e} balance error {:.2e}; max speed {:.3} m/s (Mach {:.3}), density {:.2}–{:.2}",
        r.mass.inflow,
        r.mass.outflow,
        r.mass.balance_error,
        r.stability.max_speed,
        r.stability.max_mach,
        r.stability.min_density,
        r.stability.max_density
    );
    for m in &r.metrics {
        match (m.reference, m.relative_error) {
            (Some(rf), Some(e)) => {
                println!("  {} = {:.6} (reference {:.6}, error {:.2} %)", m.name, m.value, rf, e * 100.0)
            }
            _ => println!("  {} = {:.6}", m.name, m.value),
        }
    }
}
