//! `knowmesh certs`: everything a secure fleet needs, in one directory.
//!
//! A fleet CA, one TLS certificate per agent (common name = agent id, signed
//! by the CA), one Ed25519 signing key per agent, the fleet's public keys,
//! and one zenoh config per agent with mutual TLS and access control: only
//! the fleet's certificates may put, query or declare anything on `edge/**`
//! and `agent/**`; everything else is denied.
//!
//! Not for: certificate rotation or revocation (regenerate the fleet), nor
//! key distribution (copy each robot its own files).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;
use clap::Args;
use protocol::keys::DEFAULT_NAMESPACE;
use protocol::signing::{ed25519, FleetKeys, SigningKey};
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, KeyPair,
    KeyUsagePurpose,
};
use thiserror::Error;

/// Generate a secure fleet: CA, per-agent certificates, signing keys and zenoh configs.
///
/// Writes into --fleet DIR:
///   ca.pem, ca.key            the fleet CA (keep ca.key off the robots)
///   <id>.pem, <id>.key        agent <id>'s TLS certificate (CN = <id>) and key
///   <id>.signing              agent <id>'s Ed25519 key for signed observations
///   fleet-keys                every agent's public signing key
///   <id>.json5                agent <id>'s zenoh config: TLS with mutual
///                             authentication, access control by certificate
///
/// Then start each agent with its files, e.g.:
///   knowmesh agent --id r1 --config DIR/r1.json5 --signing-key DIR/r1.signing \
///       --fleet-keys DIR/fleet-keys -l tls/0.0.0.0:7447 -e tls/<seed host>:7447
#[derive(Args, Debug, Clone)]
#[command(verbatim_doc_comment)]
pub struct CertsArgs {
    /// Directory to write the fleet's files into (created; must not exist unless --force).
    #[arg(long, value_name = "DIR")]
    pub fleet: PathBuf,
    /// Agent ids, comma-separated (letters, digits, '_' and '-').
    #[arg(long, value_name = "ID,ID,...", value_delimiter = ',', required = true)]
    pub agents: Vec<String>,
    /// Operator ids, comma-separated: people who close and open edges
    /// (`knowmesh close --as <id> --signing-key DIR/<id>.signing -c DIR/<id>.json5`).
    /// Each gets a certificate, a signing key and a config as an agent does;
    /// only an operator's key signs an operator's closure.
    #[arg(long, value_name = "ID,ID,...", value_delimiter = ',')]
    pub operators: Vec<String>,
    /// Fleet namespace the configs set and the access rules cover.
    #[arg(long, value_name = "NS", default_value = DEFAULT_NAMESPACE)]
    pub namespace: String,
    /// Overwrite the files of an existing fleet directory.
    #[arg(long)]
    pub force: bool,
}

/// A fleet that cannot be generated.
#[derive(Debug, Error)]
pub enum CertsError {
    #[error("--agents: no agent ids given")]
    NoAgents,
    #[error("--agents: agent id {id:?}: {reason}")]
    BadId { id: String, reason: String },
    #[error("--agents: agent id {0:?} is listed twice")]
    Duplicate(String),
    #[error("--namespace {ns:?}: {reason}")]
    BadNamespace { ns: String, reason: String },
    #[error("{0}: already exists and is not empty (pass --force to overwrite its files)")]
    Exists(String),
    #[error("{path}: {reason}")]
    Io { path: String, reason: String },
    #[error("generating {what}: {reason}")]
    Generate { what: String, reason: String },
    #[error("the operating system gave no random bytes for a signing key")]
    NoRandom,
}

/// What [`generate`] wrote.
#[derive(Debug, Clone)]
pub struct FleetFiles {
    pub dir: PathBuf,
    pub ca_cert: PathBuf,
    pub fleet_keys: PathBuf,
    pub agents: Vec<AgentFiles>,
    /// The operators' files (the same four as an agent's).
    pub operators: Vec<AgentFiles>,
}

/// One agent's files.
#[derive(Debug, Clone)]
pub struct AgentFiles {
    pub id: String,
    pub cert: PathBuf,
    pub key: PathBuf,
    pub signing_key: PathBuf,
    pub config: PathBuf,
}

/// Every zenoh message kind, all of which fleet members need on the fleet's keys.
const MESSAGES: &[&str] = &[
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
];

fn gen_err(what: &str) -> impl Fn(rcgen::Error) -> CertsError + '_ {
    move |e| CertsError::Generate {
        what: what.to_string(),
        reason: e.to_string(),
    }
}

fn check_agents(agents: &[String]) -> Result<(), CertsError> {
    if agents.is_empty() {
        return Err(CertsError::NoAgents);
    }
    let mut seen = std::collections::BTreeSet::new();
    for id in agents {
        ontology::ids::check_id(id).map_err(|e| CertsError::BadId {
            id: id.clone(),
            reason: e.to_string(),
        })?;
        if !seen.insert(id.as_str()) {
            return Err(CertsError::Duplicate(id.clone()));
        }
    }
    Ok(())
}

fn check_namespace(ns: &str) -> Result<(), CertsError> {
    let bad = |reason: &str| CertsError::BadNamespace {
        ns: ns.to_string(),
        reason: reason.to_string(),
    };
    if ns.is_empty() || ns.starts_with('/') || ns.ends_with('/') || ns.contains("//") {
        return Err(bad(
            "expected chunks separated by '/', e.g. knowmesh/site-a",
        ));
    }
    if ns.contains(['*', '$', '?', '#', '"', '\\']) || ns.chars().any(char::is_whitespace) {
        return Err(bad(
            "wildcards, '$', '?', '#', quotes and spaces are not allowed",
        ));
    }
    Ok(())
}

/// Writes a file; private keys get mode 0600.
fn write(path: &Path, text: &str, private: bool) -> Result<(), CertsError> {
    use std::os::unix::fs::OpenOptionsExt;
    let io = |e: std::io::Error| CertsError::Io {
        path: path.display().to_string(),
        reason: e.to_string(),
    };
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(if private { 0o600 } else { 0o644 })
        .open(path)
        .map_err(io)?;
    f.write_all(text.as_bytes()).map_err(io)
}

/// Generates the fleet's files in `dir` (see [`CertsArgs`]).
pub fn generate(
    dir: &Path,
    agents: &[String],
    operators: &[String],
    namespace: &str,
    force: bool,
) -> Result<FleetFiles, CertsError> {
    check_agents(agents)?;
    let members: Vec<String> = agents.iter().chain(operators).cloned().collect();
    check_agents(&members)?;
    check_namespace(namespace)?;
    let shown = dir.display().to_string();
    let io = |e: std::io::Error| CertsError::Io {
        path: shown.clone(),
        reason: e.to_string(),
    };
    if dir.exists() {
        let non_empty = std::fs::read_dir(dir).map_err(io)?.next().is_some();
        if non_empty && !force {
            return Err(CertsError::Exists(shown));
        }
    }
    std::fs::create_dir_all(dir).map_err(io)?;
    // Configs name files by absolute path: zenoh resolves them against the
    // working directory, not the config's.
    let dir = dir.canonicalize().map_err(io)?;

    let ca_key = KeyPair::generate().map_err(gen_err("the CA key"))?;
    let mut ca_params = CertificateParams::new(Vec::<String>::new()).map_err(gen_err("the CA"))?;
    ca_params.distinguished_name.push(
        DnType::CommonName,
        format!("knowmesh fleet CA ({namespace})"),
    );
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca_params.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    let ca = ca_params.self_signed(&ca_key).map_err(gen_err("the CA"))?;
    let ca_cert = dir.join("ca.pem");
    write(&ca_cert, &ca.pem(), false)?;
    write(&dir.join("ca.key"), &ca_key.serialize_pem(), true)?;

    let mut fleet_keys = FleetKeys::new();
    let mut out = Vec::new();
    for id in &members {
        let key = KeyPair::generate().map_err(gen_err(id))?;
        // Loopback names for tests and single-host fleets, the id as a host
        // name where it is one (DNS names have no '_').
        let mut sans = vec!["localhost".to_string(), "127.0.0.1".to_string()];
        if !id.contains('_') {
            sans.push(id.clone());
        }
        let mut params = CertificateParams::new(sans).map_err(gen_err(id))?;
        params
            .distinguished_name
            .push(DnType::CommonName, id.as_str());
        params.key_usages = vec![
            KeyUsagePurpose::DigitalSignature,
            KeyUsagePurpose::KeyEncipherment,
        ];
        // Every peer both accepts and opens links.
        params.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        let cert = params.signed_by(&key, &ca, &ca_key).map_err(gen_err(id))?;
        let files = AgentFiles {
            id: id.clone(),
            cert: dir.join(format!("{id}.pem")),
            key: dir.join(format!("{id}.key")),
            signing_key: dir.join(format!("{id}.signing")),
            config: dir.join(format!("{id}.json5")),
        };
        write(&files.cert, &cert.pem(), false)?;
        write(&files.key, &key.serialize_pem(), true)?;
        let signing =
            SigningKey::from_seed(id, ed25519::random_seed().ok_or(CertsError::NoRandom)?);
        if operators.contains(id) {
            fleet_keys.insert_operator(id, signing.public_key());
        } else {
            fleet_keys.insert(id, signing.public_key());
        }
        write(&files.signing_key, &signing.to_text(), true)?;
        out.push(files);
    }
    for files in &out {
        write(
            &files.config,
            &secure_config(namespace, &members, &ca_cert, &files.cert, &files.key),
            false,
        )?;
    }
    let fleet_keys_path = dir.join("fleet-keys");
    write(&fleet_keys_path, &fleet_keys.to_text(), false)?;
    let operators_files = out.split_off(agents.len());
    Ok(FleetFiles {
        dir,
        ca_cert,
        fleet_keys: fleet_keys_path,
        agents: out,
        operators: operators_files,
    })
}

fn json(s: &str) -> String {
    serde_json::Value::String(s.to_string()).to_string()
}

/// One agent's zenoh config: peer, TLS only, mutual authentication against
/// the fleet CA, and access control: everything denied except the fleet's
/// keys, for the fleet's certificates (by common name), in both directions.
pub fn secure_config(
    namespace: &str,
    agents: &[String],
    ca: &Path,
    cert: &Path,
    key: &Path,
) -> String {
    let list = |items: &[String]| items.iter().map(|s| json(s)).collect::<Vec<_>>().join(", ");
    let messages: Vec<String> = MESSAGES.iter().map(|m| m.to_string()).collect();
    // Access control sees keys on the wire, namespace included. Who may
    // close an edge as an operator is the signature's to say (only an
    // operator's key signs an operator's closure): the access control
    // admits the fleet's certificates, robots and operators, and no one else.
    let key_exprs = vec![
        format!("{namespace}/edge/**"),
        format!("{namespace}/agent/**"),
        format!("{namespace}/closure/**"),
    ];
    let (ca, cert, key) = (
        json(&ca.display().to_string()),
        json(&cert.display().to_string()),
        json(&key.display().to_string()),
    );
    format!(
        r#"// knowmesh secure peer config, written by `knowmesh certs`.
// Start with: knowmesh agent --config <this file> --signing-key ... --fleet-keys ...
//             -l tls/<address>:<port> -e tls/<seed address>:<port>
{{
  mode: "peer",
  namespace: {ns},
  // TLS only: a plain tcp listener would take anyone's connection.
  listen: {{ endpoints: ["tls/0.0.0.0:7447"] }},
  scouting: {{
    multicast: {{ enabled: false }},
    gossip: {{ enabled: true }},
  }},
  // No HLC in agents: observations carry UNIX time in their payload.
  timestamping: {{ enabled: {{ router: true, peer: false, client: false }} }},
  transport: {{
    link: {{
      tls: {{
        root_ca_certificate: {ca},
        listen_certificate: {cert},
        listen_private_key: {key},
        connect_certificate: {cert},
        connect_private_key: {key},
        // Both ends must show a certificate of the fleet CA.
        enable_mtls: true,
        // Robots are reached by addresses no certificate can know in
        // advance; the CA and the common names below authenticate them.
        verify_name_on_connect: false,
      }},
    }},
  }},
  access_control: {{
    enabled: true,
    default_permission: "deny",
    rules: [
      {{
        id: "fleet-keys",
        messages: [{messages}],
        flows: ["egress", "ingress"],
        permission: "allow",
        key_exprs: [{keys}],
      }},
    ],
    subjects: [
      {{ id: "fleet", cert_common_names: [{cns}] }},
    ],
    policies: [
      {{ rules: ["fleet-keys"], subjects: ["fleet"] }},
    ],
  }},
}}
"#,
        ns = json(namespace),
        messages = list(&messages),
        keys = list(&key_exprs),
        cns = list(agents),
    )
}

pub fn run(args: CertsArgs) -> Result<ExitCode> {
    let files = generate(
        &args.fleet,
        &args.agents,
        &args.operators,
        &args.namespace,
        args.force,
    )?;
    let d = files.dir.display();
    println!(
        "fleet CA:      {} (keep {d}/ca.key off the robots)",
        files.ca_cert.display()
    );
    println!("fleet keys:    {}", files.fleet_keys.display());
    for a in &files.agents {
        println!(
            "agent {:<8} {} {} {} {}",
            a.id,
            a.cert.display(),
            a.key.display(),
            a.signing_key.display(),
            a.config.display()
        );
    }
    for o in &files.operators {
        println!(
            "operator {:<5} {} {} {} {}",
            o.id,
            o.cert.display(),
            o.key.display(),
            o.signing_key.display(),
            o.config.display()
        );
    }
    if let (Some(first), Some(op)) = (files.agents.first(), files.operators.first()) {
        println!();
        println!("Close an edge for the fleet, as operator {}, with:", op.id);
        println!(
            "  knowmesh close <origin>/<dest> --for 30m --why \"...\" --as {id} --signing-key {d}/{id}.signing --config {d}/{id}.json5 -e tls/<seed host>:7447",
            id = op.id
        );
        let _ = first;
    }
    if let Some(first) = files.agents.first() {
        println!();
        println!("Start agent {} (the seed) with:", first.id);
        println!(
            "  knowmesh agent --id {id} --config {d}/{id}.json5 --signing-key {d}/{id}.signing --fleet-keys {d}/fleet-keys -l tls/0.0.0.0:7447",
            id = first.id
        );
        println!("and every other agent <id> with:");
        println!(
            "  knowmesh agent --id <id> --config {d}/<id>.json5 --signing-key {d}/<id>.signing --fleet-keys {d}/fleet-keys -l tls/0.0.0.0:7447 -e tls/<seed host>:7447"
        );
        println!("and watch the fleet, verifying every signature, with:");
        println!(
            "  knowmesh monitor --config {d}/{id}.json5 --fleet-keys {d}/fleet-keys -e tls/<seed host>:7447",
            id = first.id
        );
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Standard base64 (PEM bodies), enough for the tests.
    fn unbase64(s: &str) -> Vec<u8> {
        let val = |c: u8| -> u32 {
            match c {
                b'A'..=b'Z' => (c - b'A') as u32,
                b'a'..=b'z' => (c - b'a' + 26) as u32,
                b'0'..=b'9' => (c - b'0' + 52) as u32,
                b'+' => 62,
                b'/' => 63,
                _ => panic!("not base64: {c}"),
            }
        };
        let clean: Vec<u8> = s
            .bytes()
            .filter(|c| !c.is_ascii_whitespace() && *c != b'=')
            .collect();
        let mut out = Vec::new();
        for chunk in clean.chunks(4) {
            let mut n = 0u32;
            for (i, c) in chunk.iter().enumerate() {
                n |= val(*c) << (18 - 6 * i);
            }
            let bytes = [(n >> 16) as u8, (n >> 8) as u8, n as u8];
            out.extend_from_slice(&bytes[..chunk.len() - 1]);
        }
        out
    }

    fn der_of(pem: &str) -> Vec<u8> {
        let body: String = pem.lines().filter(|l| !l.starts_with("-----")).collect();
        unbase64(&body)
    }

    /// The common names (OID 2.5.4.3) in a DER certificate, subject last.
    fn common_names(der: &[u8]) -> Vec<String> {
        let oid = [0x06, 0x03, 0x55, 0x04, 0x03];
        let mut out = Vec::new();
        for i in 0..der.len().saturating_sub(oid.len() + 2) {
            if der[i..i + oid.len()] == oid {
                let len = der[i + oid.len() + 1] as usize;
                let start = i + oid.len() + 2;
                out.push(String::from_utf8_lossy(&der[start..start + len]).into_owned());
            }
        }
        out
    }

    fn ids(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn generates_a_fleet_with_one_certificate_per_agent() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("fleet");
        let files = generate(
            &dir,
            &ids(&["r1", "r2", "robot_3"]),
            &ids(&["ops"]),
            "knowmesh/test",
            false,
        )
        .unwrap();
        assert_eq!(files.agents.len(), 3);
        let ca = std::fs::read_to_string(dir.join("ca.pem")).unwrap();
        assert!(ca.starts_with("-----BEGIN CERTIFICATE-----"));
        assert!(std::fs::read_to_string(dir.join("ca.key"))
            .unwrap()
            .contains("PRIVATE KEY"));
        let fleet = FleetKeys::load(&files.fleet_keys).unwrap();
        assert_eq!(
            fleet.robots().collect::<Vec<_>>(),
            vec!["r1", "r2", "robot_3"]
        );
        assert!(fleet.is_operator("ops") && !fleet.is_operator("r1"));
        assert_eq!(files.operators.len(), 1);
        let config = std::fs::read_to_string(&files.agents[0].config).unwrap();
        assert!(
            config.contains("\"knowmesh/test/closure/**\"") && config.contains("\"ops\""),
            "closures are fleet keys, operators fleet members: {config}"
        );
        for a in &files.agents {
            let pem = std::fs::read_to_string(&a.cert).unwrap();
            let cns = common_names(&der_of(&pem));
            // Issuer (the CA) first, then the subject: the agent id.
            assert_eq!(
                cns.last().map(String::as_str),
                Some(a.id.as_str()),
                "{cns:?}"
            );
            assert!(cns[0].starts_with("knowmesh fleet CA"), "{cns:?}");
            assert!(std::fs::read_to_string(&a.key)
                .unwrap()
                .contains("PRIVATE KEY"));
            use std::os::unix::fs::PermissionsExt;
            assert_eq!(
                std::fs::metadata(&a.key).unwrap().permissions().mode() & 0o077,
                0,
                "private keys are private"
            );
            // The signing key belongs to this agent and is the fleet's.
            let s =
                protocol::signing::Signing::load(&a.signing_key, &files.fleet_keys, &a.id).unwrap();
            assert_eq!(s.key.robot(), a.id);
            // zenoh accepts the config, with TLS, mTLS and access control on.
            let c = zenoh::Config::from_file(&a.config).unwrap();
            assert_eq!(
                c.get_json("transport/link/tls/enable_mtls").unwrap(),
                "true"
            );
            assert!(c
                .get_json("transport/link/tls/root_ca_certificate")
                .unwrap()
                .contains("ca.pem"));
            assert_eq!(c.get_json("access_control/enabled").unwrap(), "true");
            assert_eq!(
                c.get_json("access_control/default_permission").unwrap(),
                "\"deny\""
            );
            let subjects = c.get_json("access_control/subjects").unwrap();
            assert!(
                subjects.contains("\"r1\"") && subjects.contains("\"robot_3\""),
                "{subjects}"
            );
            assert!(c
                .get_json("access_control/rules")
                .unwrap()
                .contains("knowmesh/test/edge/**"));
            assert!(c.get_json("namespace").unwrap().contains("knowmesh/test"));
            assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
            // And knowmesh's own loader too.
            mesh::ZenohArgs {
                config: Some(a.config.clone()),
                ..Default::default()
            }
            .to_config()
            .unwrap();
        }
        // Two fleets never share keys.
        let other = generate(
            &tmp.path().join("other"),
            &ids(&["r1"]),
            &[],
            "knowmesh/test",
            false,
        )
        .unwrap();
        assert_ne!(std::fs::read_to_string(&other.ca_cert).unwrap(), ca);
        assert_ne!(
            FleetKeys::load(&other.fleet_keys).unwrap(),
            FleetKeys::parse(&std::fs::read_to_string(&files.fleet_keys).unwrap(), "x").unwrap()
        );
    }

    #[test]
    fn refuses_bad_ids_and_existing_fleets() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("fleet");
        let e = generate(&dir, &ids(&["r1", "bad id"]), &[], DEFAULT_NAMESPACE, false).unwrap_err();
        assert!(e.to_string().contains("\"bad id\""), "{e}");
        let e = generate(&dir, &ids(&["r1", "r1"]), &[], DEFAULT_NAMESPACE, false).unwrap_err();
        assert!(e.to_string().contains("twice"), "{e}");
        let e = generate(&dir, &[], &[], DEFAULT_NAMESPACE, false).unwrap_err();
        assert!(matches!(e, CertsError::NoAgents), "{e}");
        let e = generate(&dir, &ids(&["r1"]), &[], "a/**", false).unwrap_err();
        assert!(e.to_string().contains("--namespace"), "{e}");
        generate(&dir, &ids(&["r1"]), &[], DEFAULT_NAMESPACE, false).unwrap();
        let e = generate(&dir, &ids(&["r1"]), &[], DEFAULT_NAMESPACE, false).unwrap_err();
        assert!(e.to_string().contains("--force"), "{e}");
        generate(&dir, &ids(&["r1", "r2"]), &[], DEFAULT_NAMESPACE, true).unwrap();
        assert!(dir.join("r2.json5").is_file());
    }
}
