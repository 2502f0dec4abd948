//! The `knowmesh` command line. See `knowmesh --help`.

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = knowmesh::cmd::Cli::parse();
    knowmesh::cmd::lean_malloc(&cli.command);
    knowmesh::cmd::lean_zenoh_runtime(&cli.command);
    knowmesh::cmd::init_tracing(cli.verbose);
    match knowmesh::cmd::run(cli) {
        Ok(code) => code,
        Err(e) => {
            // One line, naming what was wrong; no backtrace.
            let msg = format!("{e:#}").replace('\n', " ");
            eprintln!("knowmesh: error: {msg}");
            ExitCode::from(1)
        }
    }
}
