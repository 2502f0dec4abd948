//! The stdout report: the paper's table, then the honest figures.

use std::fmt::Write as _;

use super::aggregate::ratio;
use super::{ArmSummary, Summary};

impl Summary {
    /// The stdout report: the paper's table, then the honest figures.
    pub fn render(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "knowmesh experiment: {} map(s), {} robots, {} plans each, seeds {:?}, transport {}, {:.1} s\n",
            self.maps.len(),
            self.robots.len(),
            self.plans_per_robot,
            self.seeds,
            self.transport,
            self.wall_time_s
        );
        if self.odd_passes {
            let seen = if self.holds_seen {
                "robots see their holds (they stand still) and report the held time"
            } else {
                "robots do not see their holds and report their travel time alone (passes.holds_seen = false)"
            };
            let _ = writeln!(
                s,
                "The odd-pass world: holds (a person, an e-stop, a pallet, an operator's pause) on a small share of passes, a slow and a fast robot; {seen}.\n"
            );
        }
        if let Some(q) = self.plan_quantile {
            let _ = writeln!(
                s,
                "Estimator arms plan on each edge's p{:.0} travel time (for deadlines), not its mean.\n",
                q * 100.0
            );
        }
        self.render_paper_table(&mut s);
        self.render_arms(&mut s);
        self.render_intervals(&mut s);
        self.render_flips(&mut s);
        self.render_sharing(&mut s);
        self.render_room(&mut s);
        self.render_late_joiner(&mut s);
        if let Some(odd) = &self.odd_pass_world {
            let _ = writeln!(s, "\n{}\n", "=".repeat(78));
            s.push_str(&odd.render());
        }
        s
    }

    fn render_flips(&self, s: &mut String) {
        if !self.odd_passes || self.arms.iter().all(|a| a.figures.flip_plans == 0) {
            return;
        }
        let _ = writeln!(
            s,
            "\nOdd passes (held for half their time or more) and the routes they flipped: plans whose route one odd pass changed that the next pass of its edge contradicted (%):"
        );
        let _ = writeln!(
            s,
            "{:<8} {:<9} {:>3} {:>3} | {:>11} {:>9} {:>13}",
            "map", "estimator", "reg", "shr", "odd pass %", "plans", "flips %"
        );
        for a in self.arms.iter().filter(|a| a.figures.flip_plans > 0) {
            let f = &a.figures;
            let odd = ratio(f.odd_passes as f64, f.traversals);
            let _ = writeln!(
                s,
                "{} | {:>11} {:>9} {:>13}",
                arm_columns(a),
                pct(odd),
                f.flip_plans,
                pm(f.single_pass_flips, a.single_pass_flips_sd, 100.0),
            );
        }
    }

    fn render_paper_table(&self, s: &mut String) {
        let _ = writeln!(
            s,
            "The paper's table: average total path cost (s) of a robot's plans, mean over seeds;"
        );
        let _ = writeln!(
            s,
            "'estimated' is what the paper compares, 'actual' is what the robot then drove."
        );
        let _ = writeln!(
            s,
            "{:<8} {:<6} {:<9} {:>3} | {:>9} {:>9} {:>7} | {:>9} {:>9} {:>7}",
            "map",
            "robot",
            "estimator",
            "reg",
            "est off",
            "est on",
            "red %",
            "act off",
            "act on",
            "red %"
        );
        for r in &self.paper_table {
            let _ = writeln!(
                s,
                "{:<8} {:<6} {:<9} {:>3} | {:>9.2} {:>9.2} {:>7.1} | {:>9.2} {:>9.2} {:>7.1}",
                r.map,
                r.robot,
                r.estimator,
                reg(r.regression),
                r.estimated_off,
                r.estimated_on,
                100.0 * r.estimated_reduction,
                r.actual_off,
                r.actual_on,
                100.0 * r.actual_reduction
            );
        }
    }

    fn render_arms(&self, s: &mut String) {
        let _ = writeln!(
            s,
            "\nHonest figures per arm (mean ± sd across seeds; regret, ETA error, MAPE in %):"
        );
        let _ = writeln!(
            s,
            "{:<8} {:<9} {:>3} {:>3} | {:>13} {:>13} {:>11} {:>11} {:>11} {:>8} {:>11} {:>9} {:>9}",
            "map",
            "estimator",
            "reg",
            "shr",
            "est cost",
            "actual cost",
            "regret",
            "regret away",
            "ETA err",
            "RMSE s",
            "MAPE",
            "MAPE away",
            "MAPE stale"
        );
        for a in &self.arms {
            let f = &a.figures;
            let _ = writeln!(
                s,
                "{} | {:>13} {:>13} {:>11} {:>11} {:>11} {:>8} {:>11} {:>9} {:>9}",
                arm_columns(a),
                pm(f.mean_estimated_cost, a.mean_estimated_cost_sd, 1.0),
                pm(f.mean_actual_cost, a.mean_actual_cost_sd, 1.0),
                pm(f.mean_regret, a.mean_regret_sd, 100.0),
                pm(f.mean_regret_away, a.mean_regret_away_sd, 100.0),
                pm(f.eta_error, a.eta_error_sd, 100.0),
                num(f.rmse_s),
                pm(f.mape, a.mape_sd, 100.0),
                pct(f.mape_away),
                pct(f.mape_stale),
            );
        }
        self.render_nav2_legend(s);
    }

    /// Which Nav2 set-up plans as each arm that has one does.
    fn render_nav2_legend(&self, s: &mut String) {
        let mut seen = Vec::new();
        for a in self.arms.iter().filter(|a| a.nav2_equivalent.is_some()) {
            let arm = format!("{} {}", a.estimator, if a.sharing { "on" } else { "off" });
            if !seen.contains(&arm) {
                let _ = writeln!(
                    s,
                    "  {arm:<12} = in Nav2: {}",
                    a.nav2_equivalent.unwrap_or("")
                );
                seen.push(arm);
            }
        }
    }

    fn render_intervals(&self, s: &mut String) {
        if self.arms.iter().all(|a| a.figures.interval_plans == 0) {
            return;
        }
        let _ = writeln!(
            s,
            "\nETA intervals (p10-p90: share of actual arrivals inside, target 80 %; mean width) and deadlines (on time: arrived within {:.2}x the oracle's cost):",
            self.deadline_factor
        );
        let _ = writeln!(
            s,
            "{:<8} {:<9} {:>3} {:>3} | {:>12} {:>9} {:>9} {:>12} {:>10}",
            "map",
            "estimator",
            "reg",
            "shr",
            "coverage %",
            "width s",
            "width %",
            "edge cov %",
            "on time %"
        );
        for a in &self.arms {
            let f = &a.figures;
            let _ = writeln!(
                s,
                "{} | {:>12} {:>9} {:>9} {:>12} {:>10}",
                arm_columns(a),
                pm(f.interval_coverage, a.interval_coverage_sd, 100.0),
                num(f.interval_width_s),
                pct(f.interval_width_rel),
                pct(f.edge_interval_coverage),
                pct(f.on_time),
            );
        }
        self.render_strengths(s);
    }

    /// What `spatial` learned of its neighbours, per arm that learned any.
    fn render_strengths(&self, s: &mut String) {
        let learned: Vec<&ArmSummary> = self
            .arms
            .iter()
            .filter(|a| !a.neighbour_strengths.is_empty())
            .collect();
        if !learned.is_empty() {
            let _ = writeln!(
                s,
                "\nNeighbours learned by `spatial` (per class: pairs believed to share a floor, of the candidates; the class's share, where a pair starts whose segments were never compared, 0 = off):"
            );
            for a in learned {
                let parts: Vec<String> = a
                    .neighbour_strengths
                    .iter()
                    .map(|c| {
                        format!(
                            "{} {:.0}/{} ({:.2})",
                            c.class, c.shared, c.candidates, c.rho
                        )
                    })
                    .collect();
                let lifetime = a
                    .event_lifetime_s
                    .map_or("not learned".to_string(), |l| format!("{:.0} s", l));
                let _ = writeln!(
                    s,
                    "{:<8} {:<9} {:>3} | {} | slow spells last {lifetime}",
                    a.map,
                    a.estimator,
                    if a.sharing { "on" } else { "off" },
                    parts.join(", ")
                );
            }
        }
    }

    fn render_sharing(&self, s: &mut String) {
        let _ = writeln!(
            s,
            "\nWhat sharing changes (actual-cost reduction: pooled, and per seed mean ± sd; in %):"
        );
        let _ = writeln!(
            s,
            "{:<8} {:<9} {:>3} | {:>7} {:>13} {:>7} {:>7} | {:>15} {:>15} {:>15} {:>15}",
            "map",
            "estimator",
            "reg",
            "act red",
            "per seed",
            "away",
            "est red",
            "regret off/on",
            "ETA off/on",
            "MAPE off/on",
            "stale off/on"
        );
        for e in &self.sharing_effect {
            let pair = |a: Option<f64>, b: Option<f64>| format!("{}/{}", pct(a), pct(b));
            let _ = writeln!(
                s,
                "{:<8} {:<9} {:>3} | {:>7} {:>13} {:>7} {:>7} | {:>15} {:>15} {:>15} {:>15}",
                e.map,
                e.estimator,
                reg(e.regression),
                pct(e.actual_cost_reduction),
                pm(
                    e.actual_cost_reduction_seed_mean,
                    e.actual_cost_reduction_seed_sd,
                    100.0
                ),
                pct(e.actual_cost_reduction_away),
                pct(e.estimated_cost_reduction),
                pair(e.mean_regret_off, e.mean_regret_on),
                pair(e.eta_error_off, e.eta_error_on),
                pair(e.mape_off, e.mape_on),
                pair(e.mape_stale_off, e.mape_stale_on),
            );
        }
    }

    fn render_room(&self, s: &mut String) {
        if !self.room.is_empty() {
            let _ = writeln!(
                s,
                "\nRoom (static above the oracle; no information can save more):"
            );
            for r in &self.room {
                let _ = writeln!(
                    s,
                    "{:<8} static {:.2} s, oracle {:.2} s: room {:.1} % (mean per-plan regret {:.1} %)",
                    r.map,
                    r.static_mean_actual_cost,
                    r.mean_oracle_cost,
                    100.0 * r.room,
                    100.0 * r.static_mean_regret
                );
            }
        }
    }

    fn render_late_joiner(&self, s: &mut String) {
        if let Some(l) = &self.late_joiner {
            let _ = writeln!(
                s,
                "\nLate joiner {} (joins half-way, empty store), its first {} plans:",
                l.robot, l.plans
            );
            let _ = writeln!(
                s,
                "{:<8} {:<9} {:>3} {:>3} | {:>9} {:>11} {:>11} {:>7}",
                "map", "estimator", "reg", "shr", "joined s", "regret %", "ETA err %", "MAPE %"
            );
            for a in &l.arms {
                let _ = writeln!(
                    s,
                    "{:<8} {:<9} {:>3} {:>3} | {:>9.0} {:>11} {:>11} {:>7}",
                    a.map,
                    a.estimator,
                    reg(a.regression),
                    if a.sharing { "on" } else { "off" },
                    a.joined_at_s,
                    pm(a.figures.mean_regret, a.mean_regret_sd, 100.0),
                    pm(a.figures.eta_error, a.eta_error_sd, 100.0),
                    pct(a.figures.mape),
                );
            }
        }
    }
}

/// An arm's first four columns: map, estimator, regression, sharing.
fn arm_columns(a: &ArmSummary) -> String {
    format!(
        "{:<8} {:<9} {:>3} {:>3}",
        a.map,
        a.estimator,
        reg(a.regression),
        if a.sharing { "on" } else { "off" }
    )
}

fn reg(r: Option<usize>) -> String {
    r.map_or("-".to_string(), |r| r.to_string())
}

fn pct(x: Option<f64>) -> String {
    x.map_or("n/a".to_string(), |x| format!("{:.1}", 100.0 * x))
}

fn num(x: Option<f64>) -> String {
    x.map_or("n/a".to_string(), |x| format!("{x:.2}"))
}

/// `mean±sd`, scaled (100 for percent).
fn pm(x: Option<f64>, sd: Option<f64>, scale: f64) -> String {
    match (x, sd) {
        (Some(x), Some(sd)) => format!("{:.2}±{:.2}", x * scale, sd * scale),
        (Some(x), None) => format!("{:.2}", x * scale),
        _ => "n/a".into(),
    }
}
