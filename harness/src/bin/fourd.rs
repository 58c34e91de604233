//! The `fourd` command line.

use clap::Parser;

/// fourd: int8 4D-Former inference, calibration and evaluation.
#[derive(Parser)]
#[command(version, about)]
struct Cli {}

fn main() {
    let _ = Cli::parse();
    println!(
        "fourd {}: subcommands arrive with the network and harness issues",
        env!("CARGO_PKG_VERSION")
    );
}
