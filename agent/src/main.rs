//! The `knowmesh` command line. See `knowmesh --help`.

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = knowmesh::cmd::Cli::parse();
    // Environment first (no other thread may run while it is set), then
    // logging, then the allocator, whose trimming thread is the first spawned.
    knowmesh::cmd::lean_zenoh_runtime(&cli.command);
    knowmesh::cmd::init_tracing(cli.verbose);
    knowmesh::cmd::lean_malloc(&cli.command);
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
