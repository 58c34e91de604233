//! Every `fourd` subcommand and every one of their options has help text:
//! walks the clap command tree of [`Cli`] (what `fourd --help` and `fourd
//! SUBCOMMAND --help` print) and fails naming each one without.

use clap::CommandFactory;
use fourd_harness::cmd::Cli;

/// Some help text that is not blank.
fn has_text(help: Option<&clap::builder::StyledStr>) -> bool {
    help.is_some_and(|h| !h.to_string().trim().is_empty())
}

/// `path: what` for every subcommand (recursively) or argument of `cmd`
/// without help text.
fn missing_help(cmd: &clap::Command, path: &str, out: &mut Vec<String>) {
    // clap's own --help / --version (and the help subcommand) carry theirs.
    let own = |id: &str| id == "help" || id == "version";
    let args = cmd.get_arguments().filter(|a| !own(a.get_id().as_str()));
    for arg in args {
        if !has_text(arg.get_help().or(arg.get_long_help())) {
            out.push(format!(
                "{path}: argument {} has no help text",
                arg.get_id()
            ));
        }
    }
    for sub in cmd.get_subcommands().filter(|s| !own(s.get_name())) {
        let name = format!("{path} {}", sub.get_name());
        if !has_text(sub.get_about().or(sub.get_long_about())) {
            out.push(format!("{name}: subcommand has no help text"));
        }
        missing_help(sub, &name, out);
    }
}

#[test]
fn every_subcommand_and_option_has_help_text() {
    let cmd = Cli::command();
    cmd.clone().debug_assert();
    let mut missing = Vec::new();
    missing_help(&cmd, "fourd", &mut missing);
    assert!(missing.is_empty(), "{}", missing.join("\n"));
    // The walk saw the whole tree: all ten subcommands, with options.
    let subs: Vec<&str> = cmd.get_subcommands().map(|s| s.get_name()).collect();
    for want in [
        "init-model",
        "config",
        "calibrate",
        "metrics",
        "eval",
        "demo",
        "golden",
        "firmware-expect",
        "sim",
        "trace",
    ] {
        assert!(subs.contains(&want), "no subcommand {want} in {subs:?}");
    }
    let calibrate = cmd
        .find_subcommand("calibrate")
        .expect("calibrate subcommand");
    assert!(calibrate.get_arguments().count() >= 12);
}

#[test]
fn the_walk_catches_an_option_without_help() {
    #[derive(clap::Parser)]
    struct Bad {
        #[arg(long)]
        quiet: bool,
    }
    let mut missing = Vec::new();
    missing_help(&Bad::command(), "bad", &mut missing);
    assert_eq!(missing, ["bad: argument quiet has no help text"]);
}
