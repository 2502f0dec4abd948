//! Percentiles, the machine description, and what /proc says about a child.

use crate::Setup;

/// Percentiles of a sample, in the sample's unit.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Summary {
    pub n: usize,
    pub p50: f64,
    pub p99: f64,
    pub min: f64,
    pub max: f64,
}

/// Nearest-rank percentile of a sorted slice (`q` in 0..=1); 0 when empty.
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = (q.clamp(0.0, 1.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// Sorts (NaN-free input assumed; NaNs go last) and summarises.
pub fn summarize(values: &mut [f64]) -> Summary {
    values.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Greater));
    Summary {
        n: values.len(),
        p50: percentile(values, 0.5),
        p99: percentile(values, 0.99),
        min: values.first().copied().unwrap_or(0.0),
        max: values.last().copied().unwrap_or(0.0),
    }
}

/// `a / b`, or NaN when `b` is not positive.
pub fn ratio(a: f64, b: f64) -> f64 {
    if b > 0.0 {
        a / b
    } else {
        f64::NAN
    }
}

/// A duration in µs for a table (ms above 10 ms).
pub fn fmt_us(us: f64) -> String {
    if us >= 10_000.0 {
        format!("{:.1} ms", us / 1000.0)
    } else {
        format!("{us:.0} µs")
    }
}

/// Prints one JSON line with the figure's name, when --json.
pub fn json_line(setup: &Setup, bench: &str, v: &serde_json::Value) {
    if setup.json {
        let mut v = v.clone();
        if let Some(o) = v.as_object_mut() {
            o.insert("bench".into(), bench.into());
        }
        println!("{v}");
    }
}

/// `nproc`, CPU model, memory, kernel, date, build: one line.
pub fn machine_line() -> String {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = cpuinfo
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split_once(':'))
        .map(|(_, m)| m.trim().to_string())
        .unwrap_or_else(|| "unknown CPU".into());
    let nproc = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(0);
    let mem_kb = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|m| {
            m.lines()
                .find(|l| l.starts_with("MemTotal"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        })
        .unwrap_or(0);
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .unwrap_or_default()
        .trim()
        .to_string();
    let build = if cfg!(debug_assertions) {
        "debug build"
    } else {
        "release build"
    };
    let date = knowmesh_agent::clock::unix_now_ns() / 1_000_000_000;
    format!(
        "machine: {nproc} CPUs ({model}), {:.1} GiB, Linux {kernel}, {build}, unix time {date}",
        mem_kb as f64 / 1024.0 / 1024.0
    )
}

/// Clock ticks per second of /proc's CPU times.
fn ticks_per_s() -> f64 {
    // SAFETY: sysconf has no preconditions.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if t > 0 {
        t as f64
    } else {
        100.0
    }
}

/// CPU seconds (user + system) a process has used, from `/proc/<pid>/stat`.
pub fn cpu_seconds(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    parse_cpu_ticks(&stat).map(|t| t as f64 / ticks_per_s())
}

/// utime + stime (fields 14 and 15) of a `/proc/<pid>/stat` line; the command
/// name (field 2) may hold spaces and parentheses, so fields count from the last ')'.
pub fn parse_cpu_ticks(stat: &str) -> Option<u64> {
    let rest = &stat[stat.rfind(')')? + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // rest starts at field 3 (state): utime is field 14, i.e. index 11.
    let utime: u64 = fields.get(11)?.parse().ok()?;
    let stime: u64 = fields.get(12)?.parse().ok()?;
    Some(utime + stime)
}

/// A `Vm*:` figure of `/proc/<pid>/status`, in kB.
pub fn status_kb(pid: u32, field: &str) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    parse_status_kb(&status, field)
}

/// A `kB` field of `/proc/<pid>/smaps_rollup` (e.g. `Pss`), the sums over
/// every mapping of the process.
pub fn smaps_kb(pid: u32, field: &str) -> Option<u64> {
    let rollup = std::fs::read_to_string(format!("/proc/{pid}/smaps_rollup")).ok()?;
    parse_status_kb(&rollup, field)
}

pub fn parse_status_kb(status: &str, field: &str) -> Option<u64> {
    status
        .lines()
        .find(|l| l.strip_prefix(field).is_some_and(|r| r.starts_with(':')))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

/// Threads of a process, from `/proc/<pid>/status`.
pub fn threads(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find(|l| l.starts_with("Threads:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn percentiles_by_nearest_rank() {
        let mut v: Vec<f64> = (1..=100).rev().map(f64::from).collect();
        let s = summarize(&mut v);
        assert_eq!(
            (s.n, s.p50, s.p99, s.min, s.max),
            (100, 50.0, 99.0, 1.0, 100.0)
        );
        assert_eq!(percentile(&[], 0.5), 0.0);
        assert_eq!(percentile(&[7.0], 0.99), 7.0);
        assert!(ratio(1.0, 0.0).is_nan());
    }

    #[test]
    fn reads_proc_fields() {
        let stat = "1234 (a (weird) name) S 1 2 3 4 5 6 7 8 9 10 250 50 0 0 20 0 1 0";
        assert_eq!(parse_cpu_ticks(stat), Some(300));
        assert_eq!(parse_cpu_ticks("garbage"), None);
        let status = "Name:\tx\nVmRSS:\t  20480 kB\nVmHWM:\t 30000 kB\n";
        assert_eq!(parse_status_kb(status, "VmRSS"), Some(20480));
        assert_eq!(parse_status_kb(status, "VmHWM"), Some(30000));
        assert_eq!(parse_status_kb(status, "VmSwap"), None);
        // Our own process has CPU time and memory.
        let me = std::process::id();
        assert!(cpu_seconds(me).is_some());
        assert!(status_kb(me, "VmRSS").unwrap() > 0);
        let anon = status_kb(me, "RssAnon").unwrap();
        let file = status_kb(me, "RssFile").unwrap();
        assert!(anon > 0 && file > 0);
        let pss = smaps_kb(me, "Pss").unwrap();
        assert!(
            pss > 0 && pss <= status_kb(me, "VmRSS").unwrap() + 4,
            "Pss {pss} kB"
        );
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        #[test]
        fn percentiles_are_ordered_members(mut v in proptest::collection::vec(0.0f64..1e6, 1..200)) {
            let s = summarize(&mut v);
            prop_assert!(s.min <= s.p50 && s.p50 <= s.p99 && s.p99 <= s.max);
            prop_assert!(v.contains(&s.p50) && v.contains(&s.p99));
        }

        #[test]
        fn proc_parsing_never_panics(s in ".{0,120}") {
            let _ = parse_cpu_ticks(&s);
            let _ = parse_status_kb(&s, "VmRSS");
        }
    }
}
