//! Loopback ports for fleets, tests and benchmarks on one host.
//!
//! A port handed out is reserved for the rest of the process's life by an
//! advisory lock (`flock`) on a file named after it in
//! `$TMPDIR/knowmesh-ports/`: no other knowmesh process of the host (a
//! launch, a test binary, a benchmark) is handed the same one while this
//! process runs, and neither is this process twice. The lock goes with the
//! process, however it ends. What it cannot stop is a program of another
//! kind listening on the port between the check here and the listen of
//! whoever was handed it; below the ephemeral range, only a server bound
//! on purpose could.

use std::fs::File;
use std::path::PathBuf;
use std::sync::Mutex;

/// The lock files of the ports this process was handed (held open: closing
/// one would release its lock).
static RESERVED: Mutex<Vec<(u16, Option<File>)>> = Mutex::new(Vec::new());

/// Where the lock files are; `None` when the directory cannot be made (then
/// ports are only kept apart within this process).
fn lock_dir() -> Option<PathBuf> {
    let dir = std::env::temp_dir().join("knowmesh-ports");
    if !dir.is_dir() {
        std::fs::create_dir_all(&dir).ok()?;
        // Every user's processes share it (sticky, like /tmp).
        use std::os::unix::fs::PermissionsExt;
        let _ = std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o1777));
    }
    Some(dir)
}

/// Reserves `port` for this process: `Some(lock)` when no other holder
/// has it, `Some(None)` when there is no lock directory, `None` when the
/// port is someone's.
fn reserve(dir: Option<&PathBuf>, port: u16) -> Option<Option<File>> {
    let Some(dir) = dir else {
        return Some(None);
    };
    let path = dir.join(port.to_string());
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .or_else(|_| File::open(&path))
        .ok()?;
    use std::os::fd::AsRawFd;
    // SAFETY: flock on a descriptor we hold open; no memory is involved.
    let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    (rc == 0).then_some(Some(file))
}

/// `n` free loopback TCP ports, below the kernel's ephemeral range (so that
/// an outgoing connection of another process cannot take one between this
/// check and the agent's listen), starting at a place that depends on the
/// process and the time, each reserved for this process (see the module):
/// never handed out twice on one host while its holder runs.
pub fn listen_ports(n: usize) -> std::io::Result<Vec<u16>> {
    let low = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<u16>().ok())
        .unwrap_or(32768);
    let (lo, hi) = (10_000u16, low.max(10_000 + 2048));
    let span = (hi - lo) as u32;
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    let mut port = lo as u32 + (std::process::id().wrapping_mul(7919) + nanos % 997) % span;
    let dir = lock_dir();
    let mut reserved = RESERVED.lock().unwrap_or_else(|p| p.into_inner());
    let mut out = Vec::with_capacity(n);
    for _ in 0..span {
        if out.len() == n {
            break;
        }
        let p = port as u16;
        port = lo as u32 + (port - lo as u32 + 1) % span;
        if reserved.iter().any(|(q, _)| *q == p) {
            continue;
        }
        let Some(lock) = reserve(dir.as_ref(), p) else {
            continue;
        };
        if std::net::TcpListener::bind(("127.0.0.1", p)).is_ok() {
            reserved.push((p, lock));
            out.push(p);
        }
    }
    if out.len() < n {
        return Err(std::io::Error::new(
            std::io::ErrorKind::AddrNotAvailable,
            format!(
                "only {} free loopback ports between {lo} and {hi}, {n} wanted",
                out.len()
            ),
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    #[test]
    fn ports_are_distinct_free_and_below_the_ephemeral_range() {
        let ports = super::listen_ports(8).unwrap();
        let mut sorted = ports.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), 8);
        for p in ports {
            assert!(p >= 10_000);
            std::net::TcpListener::bind(("127.0.0.1", p)).unwrap();
        }
    }

    #[test]
    fn a_port_handed_out_is_never_handed_out_again_nor_locked_by_another_holder() {
        let first = super::listen_ports(16).unwrap();
        let second = super::listen_ports(16).unwrap();
        assert!(
            first.iter().all(|p| !second.contains(p)),
            "handed out twice: {first:?} then {second:?}"
        );
        // Another holder (another open file, as another process has) cannot
        // lock a port this process holds; a port nobody holds it can.
        let dir = super::lock_dir().expect("a lock directory");
        for p in first.iter().chain(&second) {
            assert!(
                super::reserve(Some(&dir), *p).is_none(),
                "port {p} is locked by its holder"
            );
        }
        // 65535 is above the range ports are handed out from: nobody holds it.
        let free = super::reserve(Some(&dir), u16::MAX);
        assert!(
            matches!(free, Some(Some(_))),
            "an unheld port can be locked (the positive control): {free:?}"
        );
    }
}
