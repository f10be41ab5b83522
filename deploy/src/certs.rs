//! `fuzzylight certs`: a CA and one certificate per node for zenoh over TLS with mutual
//! authentication, and the router's access-control policy (deploy/TLS.md).
//!
//! The directory gets `ca.pem` (give to every node), `ca.key` (keep it off the nodes),
//! `<cn>.pem` and `<cn>.key` per node (CN `world`, `sensor-<i>`, `controller-<i>`,
//! `channel-<c>`), and with `--scope` the generated `access_control.json5`. An existing
//! `ca.pem`/`ca.key` pair is reused, so nodes can be added later under the same CA.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use fuzzylight_proto::topics::{Role, Topics};
use fuzzylight_runtime::tls::{CA_CERT_FILE, CA_KEY_FILE, CertAuthority, acl_policy, common_name};

/// `fuzzylight certs`.
#[derive(Debug, Args)]
pub struct CertsArgs {
    /// Directory to write into (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of intersections: a `sensor-<i>` and a `controller-<i>` certificate for each i
    /// in 0..N (as `fuzzylight keygen --intersections N`), at most 65536.
    #[arg(long, default_value_t = 0,
          value_parser = clap::value_parser!(u32).range(0..=i64::from(crate::keys::MAX_PROVISIONED)))]
    pub intersections: u32,
    /// Number of channel simulators: a `channel-<c>` certificate for each c in 0..N (test
    /// topologies), at most 65536.
    #[arg(long, default_value_t = 0,
          value_parser = clap::value_parser!(u32).range(0..=i64::from(crate::keys::MAX_PROVISIONED)))]
    pub channels: u32,
    /// More certificates by CN.
    #[arg(long = "node")]
    pub nodes: Vec<String>,
    /// DNS names and IP addresses the router (the world) is reached by, put in every
    /// certificate's subject alternative names; connecting nodes check them.
    #[arg(long = "host", default_values_t = ["localhost".to_owned(), "127.0.0.1".to_owned()])]
    pub hosts: Vec<String>,
    /// Also write the router's access-control policy for this scope to
    /// `<out>/access_control.json5` (the same policy `[zenoh.access_control]` with `scope`
    /// generates).
    #[arg(long)]
    pub scope: Option<String>,
    /// Skip the `world` certificate.
    #[arg(long)]
    pub no_world: bool,
}

/// The CNs `args` asks for, in a stable order.
pub fn node_names(args: &CertsArgs) -> Vec<String> {
    let mut names = Vec::new();
    if !args.no_world {
        names.push(common_name(Role::World, 0));
    }
    for i in 0..args.intersections {
        names.push(common_name(Role::Sensor, i));
        names.push(common_name(Role::Controller, i));
    }
    names.extend((0..args.channels).map(|c| common_name(Role::Channel, c)));
    names.extend(args.nodes.iter().cloned());
    names
}

fn load_or_create(dir: &Path) -> Result<(CertAuthority, bool)> {
    let (cert, key) = (dir.join(CA_CERT_FILE), dir.join(CA_KEY_FILE));
    match (cert.exists(), key.exists()) {
        (true, true) => Ok((CertAuthority::load(dir)?, false)),
        (false, false) => {
            let ca = CertAuthority::new("fuzzylight CA")?;
            ca.write(dir)?;
            Ok((ca, true))
        }
        _ => anyhow::bail!(
            "{} has only one of {CA_CERT_FILE} and {CA_KEY_FILE}: remove it or restore the other",
            dir.display()
        ),
    }
}

/// Runs `fuzzylight certs`; returns the files written.
pub fn run(args: &CertsArgs) -> Result<Vec<PathBuf>> {
    let names = node_names(args);
    let acl = args
        .scope
        .as_deref()
        .map(|scope| -> Result<_> {
            let topics = Topics::new(scope).context("--scope")?;
            let intersections: Vec<u32> = (0..args.intersections).collect();
            let channels: Vec<u32> = (0..args.channels).collect();
            Ok(acl_policy(&topics, &intersections, &channels))
        })
        .transpose()?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let (ca, created) = load_or_create(&args.out)?;
    let mut written = Vec::new();
    if created {
        written.push(args.out.join(CA_CERT_FILE));
        written.push(args.out.join(CA_KEY_FILE));
    }
    for name in &names {
        ca.write_node(&args.out, name, &args.hosts)?;
        written.push(args.out.join(format!("{name}.pem")));
        written.push(args.out.join(format!("{name}.key")));
    }
    if let Some(acl) = acl {
        let path = args.out.join("access_control.json5");
        let text = serde_json::to_string_pretty(&acl)? + "\n";
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
        written.push(path);
    }
    Ok(written)
}
