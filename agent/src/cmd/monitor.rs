//! `knowmesh monitor`: watch a fleet through zenoh.

use std::process::ExitCode;

use anyhow::Result;
use clap::Args;

/// Watch a fleet (placeholder).
#[derive(Args, Debug)]
pub struct MonitorArgs {}

pub fn run(_args: MonitorArgs) -> Result<ExitCode> {
    anyhow::bail!("not implemented yet")
}
