//! The `pickcell` binary: parse the command line, set up tracing, hand over to the library.

use clap::{Parser, Subcommand};

/// pickcell: vision-guided litter picking with a UR arm, a RealSense D415 and a gripper.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Detect and localize objects in frames, print them (table or JSON), draw an overlay.
    Locate(pickcell::cli::locate::LocateArgs),
    /// Talk to a UR controller (or `pickcell-ursim`): status, power, moves, stop, gripper.
    Robot(pickcell::cli::robot::RobotArgs),
    /// Check a config file: every problem is reported with its file and key.
    CheckConfig {
        /// The config file.
        file: std::path::PathBuf,
    },
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Locate(args) => pickcell::cli::locate::run(&args),
        Command::Robot(args) => pickcell::cli::robot::run_blocking(args),
        Command::CheckConfig { file } => pickcell::config::Config::load(&file)
            .map(|_| println!("{}: ok", file.display()))
            .map_err(Into::into),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
