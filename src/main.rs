//! `mpflow`: run a case locally, serve the job API, or run a study.

mod plots;
mod run;
mod study;
mod vtk;

use clap::{Parser, Subcommand};
use mpflow::case;

/// Material Point Method solver for free-surface water flow with inflow and outflow boundaries.
#[derive(Parser)]
#[command(name = "mpflow", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a case to its end time and report.
    Run(run::RunArgs),
    /// Run a study: convergence (error against run time) or stability.
    #[command(subcommand)]
    Study(study::Study),
    /// Serve the gRPC job API: queue cases, run them, keep them in SQLite.
    Serve(mpflow::server::config::ServeArgs),
    /// Ask a running server's gRPC health service whether it serves (exit 0 if so).
    Health(mpflow::server::health_probe::HealthArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(args) => run::run(args),
        Command::Study(s) => study::run(s),
        Command::Serve(args) => mpflow::server::run_blocking(args),
        Command::Health(args) => mpflow::server::health_probe::run_blocking(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // One readable line with its causes, no backtrace.
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
