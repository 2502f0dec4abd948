//! `knowmesh bench` and its hidden child mode `knowmesh bench-peer`
//! (the benchmarks themselves live in [`knowmesh_bench`]).

use std::process::ExitCode;

use anyhow::Result;

pub use knowmesh_bench::{BenchArgs, BenchPeerArgs};

pub fn run(args: BenchArgs) -> Result<ExitCode> {
    knowmesh_bench::run(args)
}

pub fn run_peer(args: BenchPeerArgs) -> Result<ExitCode> {
    knowmesh_bench::peer::run(args)
}
