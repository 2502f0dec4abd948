//! Loopback ports for fleets, tests and benchmarks on one host.

/// `n` free loopback TCP ports, below the kernel's ephemeral range (so that
/// an outgoing connection of another process cannot take one between this
/// check and the agent's listen), starting at a place that depends on the
/// process and the time, so that concurrent launches rarely collide.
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
    let mut out = Vec::with_capacity(n);
    for _ in 0..span {
        if out.len() == n {
            break;
        }
        let p = port as u16;
        if std::net::TcpListener::bind(("127.0.0.1", p)).is_ok() {
            out.push(p);
        }
        port = lo as u32 + (port - lo as u32 + 1) % span;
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
}
