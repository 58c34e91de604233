//! The `fourd` command line: parses [`Cli`] and runs the subcommand.

use std::process::ExitCode;

use clap::Parser;
use fourd_harness::cmd::{self, Cli, Command};

fn run(cli: Cli) -> Result<String, String> {
    match cli.command {
        Command::InitModel(args) => cmd::init_model::run(&args),
        Command::Config(args) => cmd::config::run(&args),
        Command::Calibrate(args) => cmd::calibrate::run(&args),
        Command::Metrics(args) => cmd::metrics::run(&args),
        Command::Eval(args) => cmd::eval::run(&args),
        Command::Demo(args) => cmd::demo::run(&args),
        Command::Golden(args) => cmd::golden::run(&args),
        Command::FirmwareExpect(args) => cmd::firmware_expect::run(&args),
        Command::Sim(args) => cmd::sim::run(&args),
        Command::Trace(args) => cmd::trace::run(&args),
        Command::Bench(args) => cmd::bench::run(&args),
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(msg) => {
            println!("{msg}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("fourd: {e}");
            ExitCode::FAILURE
        }
    }
}
