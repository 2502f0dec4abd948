//! The `knowmesh` command line: each subcommand parses and checks its flags,
//! then calls the libraries (`knowmesh-agent`, `monitor`,
//! `knowmesh-experiment`, `knowmesh-bench`). See `knowmesh --help`.

// Doc comments here are `--help` texts (clap), where `<id>` is a
// placeholder, not an HTML tag; links are still checked.
#![allow(rustdoc::invalid_html_tags)]

mod cmd;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = cmd::Cli::parse();
    // Environment first (no other thread may run while it is set), then
    // logging, then the allocator, whose trimming thread is the first spawned.
    cmd::lean_zenoh_runtime(&cli.command);
    cmd::init_tracing(cli.verbose);
    cmd::lean_malloc(&cli.command);
    match cmd::run(cli) {
        Ok(code) => code,
        Err(e) => {
            // One line, naming what was wrong; no backtrace.
            let msg = format!("{e:#}").replace('\n', " ");
            eprintln!("knowmesh: error: {msg}");
            ExitCode::from(1)
        }
    }
}
