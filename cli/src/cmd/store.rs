//! `knowmesh store`: an agent's data dir, looked at and migrated offline.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use ontology::TimeBase;
use store::{Migration, Retention, Store};

/// An agent's durable store (its --data-dir), with the agent stopped.
#[derive(Subcommand, Debug)]
pub enum StoreCommand {
    /// What a data dir holds: its time base, observations, robots and seqs.
    ///
    /// Example:
    ///   knowmesh store info --data-dir knowmesh-data/r1
    #[command(verbatim_doc_comment)]
    Info(InfoArgs),
    /// Give a data dir written by an older knowmesh (no time base recorded,
    /// times counted from that process's own --epoch) a time base.
    ///
    /// Either shift its times by that process's epoch (from its logs or its
    /// service's start; add --speedup if it was not 1), or drop its
    /// observations and keep only the robot's sequence numbers (peers still
    /// hold what they learned, and seqs are never reused). One transaction:
    /// a failed migration changes nothing.
    ///
    /// Examples:
    ///   knowmesh store migrate --data-dir knowmesh-data/r1 --epoch 1797000000000000000
    ///   knowmesh store migrate --data-dir knowmesh-data/r1 --drop-observations
    #[command(verbatim_doc_comment)]
    Migrate(MigrateArgs),
}

#[derive(Args, Debug)]
pub struct InfoArgs {
    /// The agent's data directory.
    #[arg(long, value_name = "DIR")]
    pub data_dir: PathBuf,
}

#[derive(Args, Debug)]
pub struct MigrateArgs {
    /// The agent's data directory.
    #[arg(long, value_name = "DIR")]
    pub data_dir: PathBuf,
    /// The --epoch (UNIX ns) of the process that wrote it: its times are shifted by it.
    #[arg(
        long,
        required_unless_present = "drop_observations",
        conflicts_with = "drop_observations"
    )]
    pub epoch: Option<u64>,
    /// Its --speedup, when not 1 (the store then keeps that simulated clock).
    #[arg(long, default_value_t = 1.0, requires = "epoch")]
    pub speedup: f64,
    /// Drop every observation, keep the seqs; the store counts UNIX time.
    #[arg(long)]
    pub drop_observations: bool,
}

pub fn run(cmd: StoreCommand) -> Result<ExitCode> {
    match cmd {
        StoreCommand::Info(a) => info(a),
        StoreCommand::Migrate(a) => migrate(a),
    }
}

fn existing(dir: &std::path::Path) -> Result<()> {
    if !dir.join("store.redb").is_file() {
        bail!(
            "--data-dir {}: no store.redb there (an agent's data dir holds one)",
            dir.display()
        );
    }
    Ok(())
}

fn info(a: InfoArgs) -> Result<ExitCode> {
    existing(&a.data_dir)?;
    let store = Store::open(&a.data_dir, Retention::unbounded())
        .with_context(|| format!("--data-dir {}", a.data_dir.display()))?;
    let base = match store.time_base() {
        Some(b) => b.to_string(),
        None if store.is_empty() => "none yet (the first agent records its own)".into(),
        None => "not recorded (an older knowmesh): see `knowmesh store migrate --help`".into(),
    };
    let times = store.iter().map(|o| o.finished_at);
    let (first, last) = times.fold((u64::MAX, 0), |(lo, hi), t| (lo.min(t), hi.max(t)));
    let robots: Vec<serde_json::Value> = store
        .robots()
        .into_iter()
        .map(|r| {
            let n = store
                .query(&store::Query {
                    robot: Some(r.clone()),
                    ..Default::default()
                })
                .len();
            serde_json::json!({ "robot": r, "observations": n })
        })
        .collect();
    let line = serde_json::json!({
        "path": store.path().map(|p| p.display().to_string()),
        "time_base": base,
        "observations": store.len(),
        "finished_at_first": (first != u64::MAX).then_some(first),
        "finished_at_last": (last > 0).then_some(last),
        "robots": robots,
        "skipped_on_open": store.skipped_on_open(),
    });
    println!("{}", serde_json::to_string_pretty(&line)?);
    Ok(ExitCode::SUCCESS)
}

fn migrate(a: MigrateArgs) -> Result<ExitCode> {
    existing(&a.data_dir)?;
    let how = match a.epoch {
        Some(epoch) => {
            if !(a.speedup.is_finite() && a.speedup > 0.0) {
                bail!(
                    "--speedup {}: a positive number of seconds per wall second",
                    a.speedup
                );
            }
            knowmesh_agent::clock::FleetClock::checked(
                epoch,
                a.speedup,
                knowmesh_agent::clock::unix_now_ns(),
            )?;
            // Its times counted from 0 at the epoch; ours count from the
            // epoch itself (at speedup 1, UNIX time).
            Migration::Shift {
                by_ns: epoch,
                to: TimeBase::of_clock(epoch, a.speedup),
            }
        }
        None => Migration::DropObservations { to: TimeBase::Unix },
    };
    let kept = Store::migrate(&a.data_dir, how)
        .with_context(|| format!("--data-dir {}", a.data_dir.display()))?;
    let to = match how {
        Migration::Shift { to, .. } | Migration::DropObservations { to } => to,
    };
    println!(
        "{}: {kept} observations kept, times now count in {to}",
        a.data_dir.display()
    );
    Ok(ExitCode::SUCCESS)
}
