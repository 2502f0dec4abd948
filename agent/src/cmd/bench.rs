//! `knowmesh bench` and its hidden child mode `knowmesh bench-peer`
//! (the benchmarks themselves live in [`crate::bench`]).

use std::process::ExitCode;

use anyhow::Result;

pub use crate::bench::{BenchArgs, BenchPeerArgs};

pub fn run(args: BenchArgs) -> Result<ExitCode> {
    crate::bench::run(args)
}

pub fn run_peer(args: BenchPeerArgs) -> Result<ExitCode> {
    crate::bench::peer::run(args)
}
