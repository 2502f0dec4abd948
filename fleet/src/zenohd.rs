//! zenoh's router, `zenohd`: found, and checked to speak knowmesh's zenoh.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// The zenoh version knowmesh is built with: the `zenoh` crate of the
/// workspace's Cargo.lock (a unit test keeps them equal; `.ci/run` reads
/// the lock file itself). A router must be of the same minor version.
pub const ZENOH_VERSION: &str = "1.10.2";

/// The environment variable that names the router binary, before `PATH`.
pub const ZENOHD_ENV: &str = "KNOWMESH_ZENOHD";

/// `1.10` of [`ZENOH_VERSION`]: the routers knowmesh can talk to.
pub fn zenoh_minor() -> &'static str {
    ZENOH_VERSION
        .rsplit_once('.')
        .map_or(ZENOH_VERSION, |(minor, _)| minor)
}

/// How to get the router, for error messages.
pub fn install_hint() -> String {
    format!(
        "install it with `cargo install --locked zenohd --version {ZENOH_VERSION}` \
         (then it is in ~/.cargo/bin), or set {ZENOHD_ENV} to its path"
    )
}

/// Why no usable router was found; each message says what to do.
#[derive(Debug, thiserror::Error)]
pub enum ZenohdError {
    #[error("{ZENOHD_ENV}={}: no such file; {}", .path.display(), install_hint())]
    NoSuchFile { path: PathBuf },
    #[error(
        "zenoh's router, zenohd {ZENOH_VERSION}, is neither in ${ZENOHD_ENV} nor on PATH; {}",
        install_hint()
    )]
    NotFound,
    #[error("{}: cannot run it: {source}", .path.display())]
    CannotRun {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "{} says {version:?}: knowmesh speaks zenoh {ZENOH_VERSION}, so its router must be zenohd {}.x; {}",
        .path.display(), zenoh_minor(), install_hint()
    )]
    WrongVersion { path: PathBuf, version: String },
}

/// A `zenohd` binary of knowmesh's zenoh minor version.
#[derive(Debug, Clone)]
pub struct Zenohd {
    path: PathBuf,
    version: String,
}

impl Zenohd {
    /// `$KNOWMESH_ZENOHD`, else the first `zenohd` on `PATH`, checked with
    /// `zenohd --version`.
    pub fn find() -> Result<Zenohd, ZenohdError> {
        let path = locate(std::env::var_os(ZENOHD_ENV), std::env::var_os("PATH"))?;
        Zenohd::at(path)
    }

    /// The router at `path`, checked with `zenohd --version`.
    pub fn at(path: PathBuf) -> Result<Zenohd, ZenohdError> {
        let out = Command::new(&path)
            .arg("--version")
            .stdin(Stdio::null())
            .stderr(Stdio::null())
            .output()
            .map_err(|source| ZenohdError::CannotRun {
                path: path.clone(),
                source,
            })?;
        // "zenohd v1.10.2 built with rustc ..." (cargo install builds it
        // outside a git checkout).
        let version = String::from_utf8_lossy(&out.stdout).trim().to_string();
        if !speaks_our_zenoh(&version) {
            return Err(ZenohdError::WrongVersion { path, version });
        }
        Ok(Zenohd { path, version })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What `zenohd --version` said.
    pub fn version(&self) -> &str {
        &self.version
    }
}

/// The router's path from `$KNOWMESH_ZENOHD` (which must name a file) or
/// else the directories of `PATH`.
fn locate(env: Option<OsString>, path: Option<OsString>) -> Result<PathBuf, ZenohdError> {
    if let Some(p) = env {
        let p = PathBuf::from(p);
        return if p.is_file() {
            Ok(p)
        } else {
            Err(ZenohdError::NoSuchFile { path: p })
        };
    }
    path.and_then(|dirs| {
        std::env::split_paths(&dirs)
            .map(|d| d.join("zenohd"))
            .find(|p| p.is_file())
    })
    .ok_or(ZenohdError::NotFound)
}

/// Whether `zenohd --version`'s line is of [`zenoh_minor`].
fn speaks_our_zenoh(version: &str) -> bool {
    version.contains(&format!("v{}.", zenoh_minor()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_version_is_the_lock_files_zenoh() {
        let lock =
            std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../Cargo.lock"))
                .unwrap();
        let at = lock
            .find("\nname = \"zenoh\"\n")
            .expect("zenoh in Cargo.lock");
        let version = lock[at..]
            .lines()
            .find_map(|l| l.strip_prefix("version = \""))
            .and_then(|v| v.strip_suffix('"'))
            .unwrap();
        assert_eq!(version, ZENOH_VERSION);
        assert!(version.starts_with(&format!("{}.", zenoh_minor())));
    }

    #[test]
    fn versions_of_another_minor_are_refused() {
        assert!(speaks_our_zenoh(&format!(
            "zenohd v{ZENOH_VERSION} built with rustc 1.95.0"
        )));
        assert!(!speaks_our_zenoh("zenohd v0.11.0"));
        assert!(!speaks_our_zenoh(""));
    }

    #[test]
    fn the_environment_comes_before_path_and_errors_name_both() {
        let dir =
            std::env::temp_dir().join(format!("knowmesh-fleet-zenohd-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bin = dir.join("zenohd");
        std::fs::write(&bin, "").unwrap();
        let path = Some(OsString::from(&dir));
        assert_eq!(locate(None, path.clone()).unwrap(), bin);
        let missing = dir.join("nothing-here");
        let e = locate(Some(missing.clone().into()), path).unwrap_err();
        assert!(
            matches!(&e, ZenohdError::NoSuchFile { path } if *path == missing),
            "{e}"
        );
        let e = locate(None, Some(OsString::from("/nonexistent-knowmesh"))).unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("$KNOWMESH_ZENOHD")
                && text.contains("PATH")
                && text.contains("cargo install --locked zenohd --version"),
            "{text}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
