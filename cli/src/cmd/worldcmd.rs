//! `knowmesh world ...`: look at the simulated truth.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::{anyhow, bail, Result};
use clap::Subcommand;

#[derive(Subcommand, Debug)]
pub enum WorldCommand {
    /// Print the true travel-time series of one robot on one edge (CSV).
    ///
    /// The robot drives the edge over and over, so the battery curve (sag,
    /// plateau, rise, swap) and the floor's events show in the series.
    ///
    /// Example:
    ///   knowmesh world sample --map map1 --robot r1 --edge p1/j_0_0 --from 0 --to 3600 --step 60
    #[command(verbatim_doc_comment)]
    Sample {
        #[arg(long, default_value = "map1")]
        map: String,
        #[arg(long, value_name = "FILE")]
        scenario: Option<PathBuf>,
        #[arg(long, default_value = "r1")]
        robot: String,
        /// The edge as <origin>/<dest>.
        #[arg(long)]
        edge: String,
        /// Start, mission seconds.
        #[arg(long, default_value_t = 0.0)]
        from: f64,
        /// End, mission seconds.
        #[arg(long, default_value_t = 3600.0)]
        to: f64,
        /// Step, seconds.
        #[arg(long, default_value_t = 60.0)]
        step: f64,
    },
}

pub fn run(cmd: WorldCommand) -> Result<ExitCode> {
    match cmd {
        WorldCommand::Sample {
            map,
            scenario,
            robot,
            edge,
            from,
            to,
            step,
        } => {
            ontology::ids::check_id(&robot).map_err(|e| anyhow!("--robot {robot:?}: {e}"))?;
            if !(from.is_finite() && to.is_finite() && from >= 0.0 && to > from) {
                bail!("--from {from} --to {to}: need 0 <= from < to");
            }
            if !(step.is_finite() && step > 0.0) || (to - from) / step > 1e6 {
                bail!("--step {step}: must be positive and give at most a million rows");
            }
            let m = Arc::new(super::load_map(&map)?);
            let (o, d) = edge
                .split_once('/')
                .ok_or_else(|| anyhow!("--edge {edge:?}: expected <origin>/<dest>"))?;
            let e = m.edge_idx(o, d).ok_or_else(|| {
                anyhow!("--edge {edge:?}: no edge {o} -> {d} in map {}", m.name())
            })?;
            let world = super::agent::load_world(m, scenario.as_ref())?;
            print!("{}", world.sample_csv(&robot, e, from, to, step)?);
        }
    }
    Ok(ExitCode::SUCCESS)
}
