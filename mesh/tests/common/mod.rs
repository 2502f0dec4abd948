//! What the mesh's integration tests share: a free loopback port, and a
//! zenoh config on it in a namespace of their own.

use mesh::ZenohArgs;

/// A loopback port below the ephemeral range (as `knowmesh launch` picks them).
pub fn free_port() -> u16 {
    mesh::ports::listen_ports(1).expect("a free loopback port")[0]
}

/// Loopback only, no scouting, in `knowmesh/<test>-<pid>`.
pub fn config(test: &str, listen: Option<u16>, connect: Option<u16>) -> zenoh::Config {
    ZenohArgs {
        no_multicast_scouting: true,
        listen: listen
            .map(|p| vec![format!("tcp/127.0.0.1:{p}")])
            .unwrap_or_default(),
        connect: connect
            .map(|p| vec![format!("tcp/127.0.0.1:{p}")])
            .unwrap_or_default(),
        namespace: Some(format!("knowmesh/{test}-{}", std::process::id())),
        ..Default::default()
    }
    .to_config()
    .unwrap()
}
