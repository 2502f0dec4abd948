//! `knowmesh experiment`: reproduce the paper's Experiments I and II.

use std::process::ExitCode;

use anyhow::Result;
use clap::Args;

/// Reproduce the paper's experiments (placeholder).
#[derive(Args, Debug)]
pub struct ExperimentArgs {}

pub fn run(_args: ExperimentArgs) -> Result<ExitCode> {
    anyhow::bail!("not implemented yet")
}
