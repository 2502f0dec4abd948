//! What /proc says about a fleet's processes: CPU time, sampled before and
//! after production ([`CpuSample`], [`CpuUse`]), and memory, read once when
//! production ends ([`Memory`]).

use crate::stats;

/// CPU seconds of each member and each router, and the host's jiffies, at
/// one moment.
pub struct CpuSample {
    members: Vec<f64>,
    routers: Vec<f64>,
    host: Option<(u64, u64)>,
}

impl CpuSample {
    /// Reads `/proc/<pid>/stat` of every member and router (0 for one that
    /// is gone) and `/proc/stat`.
    pub fn take(members: &[u32], routers: &[u32]) -> CpuSample {
        let cpu = |pids: &[u32]| -> Vec<f64> {
            pids.iter()
                .map(|&p| stats::cpu_seconds(p).unwrap_or(0.0))
                .collect()
        };
        CpuSample {
            members: cpu(members),
            routers: cpu(routers),
            host: host_jiffies(),
        }
    }
}

/// CPU used between two samples `wall` seconds apart.
pub struct CpuUse {
    /// Each member's, % of one core.
    pub members: Vec<f64>,
    /// Each router's, % of one core.
    pub routers: Vec<f64>,
    /// All routers' CPU seconds together.
    pub router_seconds: f64,
    /// Busy share of every CPU of the host (every process, the bench's and
    /// anyone else's), %; NaN when /proc/stat could not be read.
    pub host_busy_pct: f64,
}

impl CpuUse {
    pub fn between(before: &CpuSample, after: &CpuSample, wall: f64) -> CpuUse {
        let pct = |a: &[f64], b: &[f64]| -> Vec<f64> {
            a.iter()
                .zip(b)
                .map(|(a, b)| (b - a) / wall * 100.0)
                .collect()
        };
        let host_busy_pct = match (before.host, after.host) {
            (Some((b0, t0)), Some((b1, t1))) if t1 > t0 => {
                (b1 - b0) as f64 / (t1 - t0) as f64 * 100.0
            }
            _ => f64::NAN,
        };
        CpuUse {
            members: pct(&before.members, &after.members),
            routers: pct(&before.routers, &after.routers),
            router_seconds: before
                .routers
                .iter()
                .zip(&after.routers)
                .map(|(a, b)| b - a)
                .sum(),
            host_busy_pct,
        }
    }
}

/// Memory of each member, MB (threads: a count), and of all routers
/// together. RSS = anonymous (a process's own heap and stacks) + file
/// (pages of the binary and libraries, shared by every member) + shmem;
/// PSS divides each shared page among the processes mapping it.
pub struct Memory {
    pub rss: Vec<f64>,
    pub anon: Vec<f64>,
    pub file: Vec<f64>,
    pub pss: Vec<f64>,
    pub threads: Vec<f64>,
    pub router_rss: f64,
    pub router_anon: f64,
    pub router_file: f64,
}

impl Memory {
    /// Reads `/proc/<pid>/status` and `smaps_rollup` of every member and
    /// router (0 for one that is gone).
    pub fn read(members: &[u32], routers: &[u32]) -> Memory {
        let mb = |p: u32, field: &str| stats::status_kb(p, field).unwrap_or(0) as f64 / 1024.0;
        let each = |field: &str| -> Vec<f64> { members.iter().map(|&p| mb(p, field)).collect() };
        let routers_sum = |field: &str| routers.iter().map(|&p| mb(p, field)).sum::<f64>();
        Memory {
            rss: each("VmRSS"),
            anon: each("RssAnon"),
            file: each("RssFile"),
            pss: members
                .iter()
                .map(|&p| stats::smaps_kb(p, "Pss").unwrap_or(0) as f64 / 1024.0)
                .collect(),
            threads: members
                .iter()
                .map(|&p| stats::threads(p).unwrap_or(0) as f64)
                .collect(),
            router_rss: routers_sum("VmRSS"),
            router_anon: routers_sum("RssAnon"),
            router_file: routers_sum("RssFile"),
        }
    }
}

/// Busy and total jiffies of all CPUs (`/proc/stat`'s first line).
pub fn host_jiffies() -> Option<(u64, u64)> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    parse_host_jiffies(&stat)
}

/// [`host_jiffies`] of a `/proc/stat` text.
fn parse_host_jiffies(stat: &str) -> Option<(u64, u64)> {
    let line = stat.lines().next()?;
    let v: Vec<u64> = line
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    // user nice system idle iowait irq softirq steal ...
    let total: u64 = v.iter().take(8).sum();
    let idle = v.get(3)? + v.get(4).copied().unwrap_or(0);
    Some((total - idle, total))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn host_jiffies_are_read() {
        let (busy, total) = host_jiffies().unwrap();
        assert!(total > 0 && busy <= total);
        // user nice system idle iowait irq softirq steal guest guest_nice
        let stat = "cpu  100 5 50 800 20 3 2 0 0 0\ncpu0 1 2 3 4\n";
        assert_eq!(parse_host_jiffies(stat), Some((160, 980)));
    }

    #[test]
    fn cpu_use_is_a_share_of_the_wall_time() {
        let before = CpuSample {
            members: vec![1.0, 2.0],
            routers: vec![0.5],
            host: Some((100, 1000)),
        };
        let after = CpuSample {
            members: vec![1.5, 2.1],
            routers: vec![1.5],
            host: Some((600, 2000)),
        };
        let u = CpuUse::between(&before, &after, 10.0);
        let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(a, b)| (a - b).abs() < 1e-9);
        assert!(close(&u.members, &[5.0, 1.0]), "{:?}", u.members);
        assert!(close(&u.routers, &[10.0]), "{:?}", u.routers);
        assert!((u.router_seconds - 1.0).abs() < 1e-9);
        assert!((u.host_busy_pct - 50.0).abs() < 1e-9);
    }
}
