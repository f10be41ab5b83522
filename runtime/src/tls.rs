//! zenoh over TLS with mutual authentication, the router's access control, and the
//! certificates both rest on.
//!
//! - [`TlsConfig`] (`[zenoh.tls]` in a node's TOML): the CA that signs every node, this node's
//!   certificate and key; it maps to zenoh's `transport/link/tls/*` settings. With `mtls` on
//!   (the default) a router accepts only peers whose certificate that CA signed, and each link
//!   carries the peer certificate's common name (CN), which the access control matches.
//! - [`AccessControl`] (`[zenoh.access_control]`, on the router): either a zenoh
//!   `access_control` json5 file used as is, or a policy generated from the scope and the
//!   intersections ([`acl_policy`]): default deny; every certified node may receive and
//!   subscribe within the scope; only `sensor-<i>` may publish intersection i's measurements,
//!   only `controller-<i>` its commands, `channel-<c>` the relayed streams, `world` the
//!   status, detections and ticks; each may declare only its own liveliness token.
//! - [`CertAuthority`]: a CA and the per-node certificates (rcgen), for `fuzzylight certs` and
//!   for tests that need no external tool. Node certificates have CN [`common_name`]
//!   (`world`, `sensor-3`, `controller-3`, `channel-0`) and are valid for both TLS client and
//!   server use, so one certificate serves a node's listen and connect endpoints.

use std::net::IpAddr;
use std::path::{Path, PathBuf};

use fuzzylight_proto::IntersectionId;
use fuzzylight_proto::topics::{Role, Stream, TopicError, Topics};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

/// Why TLS settings, an access-control policy or a certificate could not be made.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    /// A certificate or key file is missing or unreadable.
    #[error("zenoh.tls.{field}: cannot read {path}: {source}")]
    Read {
        /// The config field naming the file.
        field: &'static str,
        /// The file.
        path: PathBuf,
        /// The IO error.
        source: std::io::Error,
    },
    /// A file was read but holds no PEM block of the expected kind.
    #[error("zenoh.tls.{field}: {path} holds no PEM {expected}")]
    NotPem {
        /// The config field naming the file.
        field: &'static str,
        /// The file.
        path: PathBuf,
        /// What was looked for (`CERTIFICATE`, `PRIVATE KEY`).
        expected: &'static str,
    },
    /// The private key is readable by others than its owner (as a pre-shared key must not be).
    #[error(
        "zenoh.tls.key: {path} has mode {mode:03o}; a private key must be readable by its owner \
         only (chmod 600 {path})"
    )]
    KeyPermissions {
        /// The file.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// The private key belongs to another user.
    #[error("zenoh.tls.key: {path} is {reason}; a node's private key must be its own")]
    KeyOwner {
        /// The file.
        path: PathBuf,
        /// Whose it is.
        reason: String,
    },
    /// mTLS is on but this node has no certificate or no key.
    #[error("zenoh.tls: mtls is on but {0} is not set (a node needs its own cert and key)")]
    MissingIdentity(&'static str),
    /// `tls` is set but no endpoint uses it: the node would talk in the clear.
    #[error("zenoh.tls is set but no listen/connect endpoint is quic/... (or tls/...): {0:?}")]
    NoTlsEndpoint(Vec<String>),
    /// The access-control file is missing or unreadable.
    #[error("zenoh.access_control.file: cannot read {path}: {source}")]
    AclFile {
        /// The file.
        path: PathBuf,
        /// The IO error.
        source: std::io::Error,
    },
    /// The access-control section is neither a file nor a generated policy.
    #[error("zenoh.access_control: {0}")]
    AclSpec(String),
    /// The scope is not a valid key chunk.
    #[error("zenoh.access_control.scope: {0}")]
    Scope(#[from] TopicError),
    /// rcgen refused a certificate.
    #[error("certificate for {name}: {source}")]
    Cert {
        /// The common name (or `CA`).
        name: String,
        /// rcgen's error.
        source: rcgen::Error,
    },
    /// Writing a generated file failed.
    #[error("writing {path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The IO error.
        source: std::io::Error,
    },
}

fn yes() -> bool {
    true
}

/// TLS on a node's zenoh links (`[zenoh.tls]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsConfig {
    /// The CA certificate (PEM) that signed every node: peers are verified against it.
    pub ca: PathBuf,
    /// This node's certificate (PEM), signed by `ca`; its CN names the node to the router's
    /// access control.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cert: Option<PathBuf>,
    /// This node's private key (PEM, PKCS#8).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub key: Option<PathBuf>,
    /// Mutual authentication: a listener demands a certificate signed by `ca` from every
    /// peer, and this node presents its own when it connects.
    #[serde(default = "yes")]
    pub mtls: bool,
    /// Check that the certificate of the router connected to names the endpoint's host (a SAN
    /// of `fuzzylight certs --host`).
    #[serde(default = "yes")]
    pub verify_name: bool,
}

fn check_pem(field: &'static str, path: &Path, expected: &'static str) -> Result<String, TlsError> {
    let text = crate::files::read_text(path, crate::files::MAX_PEM_BYTES).map_err(|source| {
        TlsError::Read {
            field,
            path: path.to_owned(),
            source,
        }
    })?;
    // `-----BEGIN CERTIFICATE-----`, `-----BEGIN PRIVATE KEY-----`, `... EC PRIVATE KEY ...`.
    let found = text
        .lines()
        .any(|l| l.starts_with("-----BEGIN ") && l.contains(expected));
    if !found {
        return Err(TlsError::NotPem {
            field,
            path: path.to_owned(),
            expected,
        });
    }
    Ok(text)
}

fn path_json(path: &Path) -> String {
    serde_json::to_string(&path.to_string_lossy()).unwrap_or_else(|_| "\"\"".into())
}

impl TlsConfig {
    /// A node's TLS settings from a directory written by [`CertAuthority::write_node`]:
    /// `<dir>/ca.pem`, `<dir>/<name>.pem`, `<dir>/<name>.key`, mTLS on.
    pub fn from_dir(dir: &Path, name: &str) -> Self {
        Self {
            ca: dir.join(CA_CERT_FILE),
            cert: Some(dir.join(format!("{name}.pem"))),
            key: Some(dir.join(format!("{name}.key"))),
            mtls: true,
            verify_name: true,
        }
    }

    /// The zenoh settings (`path`, json5 value) this describes, after checking that every
    /// file named is readable PEM of the right kind.
    pub fn zenoh_settings(&self) -> Result<Vec<(String, String)>, TlsError> {
        let base = "transport/link/tls";
        check_pem("ca", &self.ca, "CERTIFICATE")?;
        let mut out = vec![
            (format!("{base}/root_ca_certificate"), path_json(&self.ca)),
            (format!("{base}/enable_mtls"), self.mtls.to_string()),
            (
                format!("{base}/verify_name_on_connect"),
                self.verify_name.to_string(),
            ),
        ];
        match (&self.cert, &self.key) {
            (Some(cert), Some(key)) => {
                check_pem("cert", cert, "CERTIFICATE")?;
                check_pem("key", key, "PRIVATE KEY")?;
                check_private(key)?;
                for side in ["listen", "connect"] {
                    out.push((format!("{base}/{side}_certificate"), path_json(cert)));
                    out.push((format!("{base}/{side}_private_key"), path_json(key)));
                }
            }
            (None, _) if self.mtls => return Err(TlsError::MissingIdentity("cert")),
            (_, None) if self.mtls => return Err(TlsError::MissingIdentity("key")),
            (Some(_), None) => return Err(TlsError::MissingIdentity("key")),
            (None, Some(_)) => return Err(TlsError::MissingIdentity("cert")),
            (None, None) => {}
        }
        Ok(out)
    }
}

/// Refuses a private key file that its group or others may read, or that another user owns,
/// as [`crate::keys::load_key`] refuses such a pre-shared key (checked on the opened file:
/// [`crate::files::read_private`]).
fn check_private(path: &Path) -> Result<(), TlsError> {
    use crate::files::PrivateFileError;
    match crate::files::read_private(path, crate::files::MAX_PEM_BYTES) {
        Ok(_) => Ok(()),
        Err(PrivateFileError::Read(source)) => Err(TlsError::Read {
            field: "key",
            path: path.to_owned(),
            source,
        }),
        Err(PrivateFileError::Mode(mode)) => Err(TlsError::KeyPermissions {
            path: path.to_owned(),
            mode,
        }),
        Err(e @ PrivateFileError::Owner { .. }) => Err(TlsError::KeyOwner {
            path: path.to_owned(),
            reason: e.to_string(),
        }),
    }
}

/// The router's access control (`[zenoh.access_control]`): `file`, or `scope` and
/// `intersections` (and `channels`) for a generated policy ([`acl_policy`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AccessControl {
    /// A json5 file holding zenoh's whole `access_control` object, used as is.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub file: Option<PathBuf>,
    /// The deployment scope the generated policy covers.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scope: Option<String>,
    /// The intersections that have a sensor and a controller.
    pub intersections: Vec<u32>,
    /// The channel simulators (ids) relaying `y-raw`/`features-raw` to `y`/`features`. Empty:
    /// sensors publish `y`/`features` directly (no channel in the topology).
    pub channels: Vec<u32>,
}

impl AccessControl {
    /// zenoh's `access_control` object as json5 text.
    pub fn to_json5(&self) -> Result<String, TlsError> {
        match (&self.file, &self.scope) {
            (Some(path), None) => {
                if !self.intersections.is_empty() || !self.channels.is_empty() {
                    return Err(TlsError::AclSpec(
                        "file excludes intersections and channels (they are for a generated \
                         policy)"
                            .into(),
                    ));
                }
                crate::files::read_text(path, crate::files::MAX_CONFIG_BYTES).map_err(|source| {
                    TlsError::AclFile {
                        path: path.clone(),
                        source,
                    }
                })
            }
            (None, Some(scope)) => {
                let topics = Topics::new(scope)?;
                if self.intersections.is_empty() {
                    return Err(TlsError::AclSpec(
                        "a generated policy needs the intersections".into(),
                    ));
                }
                Ok(acl_policy(&topics, &self.intersections, &self.channels).to_string())
            }
            (Some(_), Some(_)) => Err(TlsError::AclSpec(
                "set either file or scope, not both".into(),
            )),
            (None, None) => Err(TlsError::AclSpec(
                "set file, or scope and intersections".into(),
            )),
        }
    }
}

/// The certificate CN of a node: `world` for the world (the router of a one-box deployment),
/// `<role>-<id>` otherwise (`sensor-3`, `controller-3`, `channel-0`).
pub fn common_name(role: Role, id: u32) -> String {
    match role {
        Role::World => "world".into(),
        _ => format!("{}-{id}", role.chunk()),
    }
}

/// Every message kind zenoh's access control knows.
const ALL_MESSAGES: [&str; 9] = [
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

fn rule(id: &str, flow: &str, messages: &[&str], key_exprs: &[String]) -> Value {
    json!({
        "id": id,
        "permission": "allow",
        "flows": [flow],
        "messages": messages,
        "key_exprs": key_exprs,
    })
}

/// zenoh's `access_control` object for `topics` with these intersections and channel
/// simulators; default deny, so a node whose certificate CN is none of these (or a link
/// without a certificate) may do nothing.
///
/// | CN | may publish (put) | may also |
/// |---|---|---|
/// | `sensor-<i>` | i's `y-raw`, `features-raw` (with channels) or `y`, `features` (without) | query i's `layout`, `handshake`; token `alive/sensor/<i>` |
/// | `controller-<i>` | i's `command`, `ack` | serve and reply on i's `handshake`; query i's `layout`; token `alive/controller/<i>` |
/// | `channel-<c>` | `y`, `features` of every intersection | token `alive/channel/<c>` |
/// | `world` | every `status`, `detections`, `spat`, `world/tick` | serve and reply on every `layout`; token `alive/world/*` |
///
/// Every one of them may receive anything of the scope (egress), subscribe within it and
/// watch liveliness; reading is not what this guards (TLS keeps outsiders out).
pub fn acl_policy(topics: &Topics, intersections: &[u32], channels: &[u32]) -> Value {
    let prefix = topics.prefix();
    let everything = vec![format!("{prefix}/**")];
    let key = |i: u32, s: Stream| topics.intersection(IntersectionId(i), s);
    let mut rules = vec![
        rule("receive", "egress", &ALL_MESSAGES, &everything),
        rule(
            "subscribe",
            "ingress",
            &[
                "declare_subscriber",
                "declare_liveliness_subscriber",
                "liveliness_query",
            ],
            &everything,
        ),
    ];
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    let mut everyone = Vec::new();
    let mut node = |name: String, node_rules: Vec<Value>| {
        subjects.push(json!({ "id": name, "cert_common_names": [name] }));
        let ids: Vec<Value> = node_rules.iter().map(|r| r["id"].clone()).collect();
        policies.push(json!({ "id": name, "rules": ids, "subjects": [name] }));
        everyone.push(name);
        node_rules
    };
    let (sensor_y, sensor_features) = if channels.is_empty() {
        (Stream::Y, Stream::Features)
    } else {
        (Stream::YRaw, Stream::FeaturesRaw)
    };
    for &i in intersections {
        let name = common_name(Role::Sensor, i);
        let r = vec![
            rule(
                &format!("{name}/put"),
                "ingress",
                &["put"],
                &[key(i, sensor_y), key(i, sensor_features)],
            ),
            rule(
                &format!("{name}/query"),
                "ingress",
                &["query"],
                &[key(i, Stream::Layout), key(i, Stream::Handshake)],
            ),
            rule(
                &format!("{name}/token"),
                "ingress",
                &["liveliness_token"],
                &[topics.alive(Role::Sensor, i)],
            ),
        ];
        rules.extend(node(name, r));
        let name = common_name(Role::Controller, i);
        let r = vec![
            rule(
                &format!("{name}/put"),
                "ingress",
                &["put"],
                &[key(i, Stream::Command), key(i, Stream::Ack)],
            ),
            rule(
                &format!("{name}/serve"),
                "ingress",
                &["declare_queryable", "reply"],
                &[key(i, Stream::Handshake)],
            ),
            rule(
                &format!("{name}/query"),
                "ingress",
                &["query"],
                &[key(i, Stream::Layout)],
            ),
            rule(
                &format!("{name}/token"),
                "ingress",
                &["liveliness_token"],
                &[topics.alive(Role::Controller, i)],
            ),
        ];
        rules.extend(node(name, r));
    }
    for &c in channels {
        let name = common_name(Role::Channel, c);
        let relayed: Vec<String> = intersections
            .iter()
            .flat_map(|&i| [key(i, Stream::Y), key(i, Stream::Features)])
            .collect();
        // The layouts: with no intersections configured, the channel asks the world how many
        // there are (intersection 0's layout) before it relays.
        let layouts: Vec<String> = intersections
            .iter()
            .map(|&i| key(i, Stream::Layout))
            .collect();
        let r = vec![
            rule(&format!("{name}/put"), "ingress", &["put"], &relayed),
            rule(&format!("{name}/query"), "ingress", &["query"], &layouts),
            rule(
                &format!("{name}/token"),
                "ingress",
                &["liveliness_token"],
                &[topics.alive(Role::Channel, c)],
            ),
        ];
        rules.extend(node(name, r));
    }
    let name = common_name(Role::World, 0);
    let r = vec![
        rule(
            "world/put",
            "ingress",
            &["put"],
            &[
                topics.every_intersection(Stream::Status),
                topics.every_intersection(Stream::Detections),
                topics.every_intersection(Stream::Spat),
                topics.world_tick(),
            ],
        ),
        rule(
            "world/serve",
            "ingress",
            &["declare_queryable", "reply"],
            &[topics.every_intersection(Stream::Layout)],
        ),
        rule(
            "world/token",
            "ingress",
            &["liveliness_token"],
            &[topics.alive_role(Role::World)],
        ),
    ];
    rules.extend(node(name, r));
    policies.push(json!({
        "id": "everyone",
        "rules": ["receive", "subscribe"],
        "subjects": everyone,
    }));
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

/// File name of the CA certificate in a certificate directory.
pub const CA_CERT_FILE: &str = "ca.pem";
/// File name of the CA key in a certificate directory (keep it off the nodes).
pub const CA_KEY_FILE: &str = "ca.key";

/// A certificate authority that signs node certificates.
pub struct CertAuthority {
    issuer: rcgen::Issuer<'static, rcgen::KeyPair>,
    cert_pem: String,
    key_pem: String,
}

/// One node's certificate and key, PEM.
#[derive(Debug, Clone)]
pub struct NodeCert {
    /// The CN.
    pub name: String,
    /// The certificate (PEM).
    pub cert_pem: String,
    /// The private key (PEM, PKCS#8).
    pub key_pem: String,
}

fn cert_err(name: &str) -> impl FnOnce(rcgen::Error) -> TlsError + '_ {
    move |source| TlsError::Cert {
        name: name.to_owned(),
        source,
    }
}

fn write_file(path: &Path, text: &str, private: bool) -> Result<(), TlsError> {
    let err = |source| TlsError::Write {
        path: path.to_owned(),
        source,
    };
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create(true).truncate(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        // Certificates 0644 (less what the umask takes away), keys 0600.
        options.mode(if private { 0o600 } else { 0o644 });
    }
    #[cfg(not(unix))]
    let _ = private;
    let mut file = options.open(path).map_err(err)?;
    #[cfg(unix)]
    if private {
        // `mode` applies only to a file this call created: tighten one that existed before
        // the key goes in.
        use std::os::unix::fs::PermissionsExt;
        file.set_permissions(std::fs::Permissions::from_mode(0o600))
            .map_err(err)?;
    }
    std::io::Write::write_all(&mut file, text.as_bytes()).map_err(err)?;
    Ok(())
}

impl CertAuthority {
    /// A new CA (ECDSA P-256, ten years) named `name`.
    pub fn new(name: &str) -> Result<Self, TlsError> {
        let key = rcgen::KeyPair::generate().map_err(cert_err("CA"))?;
        let mut params = rcgen::CertificateParams::default();
        params
            .distinguished_name
            .push(rcgen::DnType::CommonName, name);
        params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
        params.key_usages = vec![
            rcgen::KeyUsagePurpose::KeyCertSign,
            rcgen::KeyUsagePurpose::CrlSign,
            rcgen::KeyUsagePurpose::DigitalSignature,
        ];
        params.not_after = rcgen::date_time_ymd(2036, 1, 1);
        let cert = params.self_signed(&key).map_err(cert_err("CA"))?;
        let cert_pem = cert.pem();
        let key_pem = key.serialize_pem();
        Ok(Self {
            issuer: rcgen::Issuer::new(params, key),
            cert_pem,
            key_pem,
        })
    }

    /// A CA loaded from `<dir>/ca.pem` and `<dir>/ca.key` (as [`Self::write`] left them).
    pub fn load(dir: &Path) -> Result<Self, TlsError> {
        let cert_path = dir.join(CA_CERT_FILE);
        let key_path = dir.join(CA_KEY_FILE);
        let cert_pem = check_pem("ca", &cert_path, "CERTIFICATE")?;
        let key_pem = check_pem("ca_key", &key_path, "PRIVATE KEY")?;
        let key = rcgen::KeyPair::from_pem(&key_pem).map_err(cert_err("CA"))?;
        let issuer = rcgen::Issuer::from_ca_cert_pem(&cert_pem, key).map_err(cert_err("CA"))?;
        Ok(Self {
            issuer,
            cert_pem,
            key_pem,
        })
    }

    /// The CA certificate, PEM.
    pub fn cert_pem(&self) -> &str {
        &self.cert_pem
    }

    /// Writes `ca.pem` (0644) and `ca.key` (0600) into `dir`.
    pub fn write(&self, dir: &Path) -> Result<(), TlsError> {
        self.write_certificate(dir)?;
        write_file(&dir.join(CA_KEY_FILE), &self.key_pem, true)
    }

    /// Writes only `ca.pem` (0644) into `dir`: what the nodes need to check each other. A CA
    /// that signs once, in memory (`fuzzylight run --tls`), never puts its key on disk.
    pub fn write_certificate(&self, dir: &Path) -> Result<(), TlsError> {
        write_file(&dir.join(CA_CERT_FILE), &self.cert_pem, false)
    }

    /// A certificate with CN `name`, valid for TLS client and server use, with `hosts` (DNS
    /// names or IP addresses) as subject alternative names: the names a router is reached by.
    pub fn issue(&self, name: &str, hosts: &[String]) -> Result<NodeCert, TlsError> {
        let key = rcgen::KeyPair::generate().map_err(cert_err(name))?;
        let mut params = rcgen::CertificateParams::default();
        params
            .distinguished_name
            .push(rcgen::DnType::CommonName, name);
        for host in hosts {
            let san = match host.parse::<IpAddr>() {
                Ok(ip) => rcgen::SanType::IpAddress(ip),
                Err(_) => rcgen::SanType::DnsName(host.clone().try_into().map_err(cert_err(name))?),
            };
            params.subject_alt_names.push(san);
        }
        params.key_usages = vec![rcgen::KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![
            rcgen::ExtendedKeyUsagePurpose::ServerAuth,
            rcgen::ExtendedKeyUsagePurpose::ClientAuth,
        ];
        params.not_after = rcgen::date_time_ymd(2036, 1, 1);
        let cert = params
            .signed_by(&key, &self.issuer)
            .map_err(cert_err(name))?;
        Ok(NodeCert {
            name: name.to_owned(),
            cert_pem: cert.pem(),
            key_pem: key.serialize_pem(),
        })
    }

    /// Issues `name` and writes `<dir>/<name>.pem` (0644) and `<dir>/<name>.key` (0600).
    pub fn write_node(&self, dir: &Path, name: &str, hosts: &[String]) -> Result<(), TlsError> {
        let node = self.issue(name, hosts)?;
        write_file(&dir.join(format!("{name}.pem")), &node.cert_pem, false)?;
        write_file(&dir.join(format!("{name}.key")), &node.key_pem, true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        crate::testing::scratch_dir(&format!("tls-{name}"))
    }

    #[test]
    fn generated_policy_is_accepted_by_zenoh_and_names_each_node() {
        let topics = Topics::new("city-1").unwrap();
        let acl = acl_policy(&topics, &[0, 3], &[0]);
        let mut c = zenoh::Config::default();
        c.insert_json5("access_control", &acl.to_string()).unwrap();
        let names: Vec<&str> = acl["subjects"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["id"].as_str().unwrap())
            .collect();
        assert_eq!(
            names,
            [
                "sensor-0",
                "controller-0",
                "sensor-3",
                "controller-3",
                "channel-0",
                "world"
            ]
        );
        // With a channel, sensor 3 may put only its raw streams.
        let rules = acl["rules"].as_array().unwrap();
        let sensor3 = rules.iter().find(|r| r["id"] == "sensor-3/put").unwrap();
        assert_eq!(
            sensor3["key_exprs"],
            json!([
                "fuzzylight/city-1/i/3/y-raw",
                "fuzzylight/city-1/i/3/features-raw"
            ])
        );
        // The world publishes every signal's SPaT.
        let world = rules.iter().find(|r| r["id"] == "world/put").unwrap();
        assert!(
            world["key_exprs"]
                .as_array()
                .unwrap()
                .contains(&json!("fuzzylight/city-1/i/*/spat")),
            "{world}"
        );
        let direct = acl_policy(&topics, &[3], &[]);
        let rules = direct["rules"].as_array().unwrap();
        let sensor3 = rules.iter().find(|r| r["id"] == "sensor-3/put").unwrap();
        assert_eq!(
            sensor3["key_exprs"],
            json!(["fuzzylight/city-1/i/3/y", "fuzzylight/city-1/i/3/features"])
        );
    }

    #[test]
    fn missing_or_wrong_files_are_errors_naming_them() {
        let dir = tmp("files");
        let ca = CertAuthority::new("test CA").unwrap();
        ca.write(&dir).unwrap();
        ca.write_node(&dir, "sensor-1", &[]).unwrap();
        let good = TlsConfig::from_dir(&dir, "sensor-1");
        assert_eq!(good.zenoh_settings().unwrap().len(), 7);

        let missing = TlsConfig {
            cert: Some(dir.join("nope.pem")),
            ..good.clone()
        };
        let err = missing.zenoh_settings().unwrap_err().to_string();
        assert!(
            err.contains("zenoh.tls.cert") && err.contains("nope.pem"),
            "{err}"
        );

        // A certificate given as the key.
        let swapped = TlsConfig {
            key: good.cert.clone(),
            ..good.clone()
        };
        let err = swapped.zenoh_settings().unwrap_err().to_string();
        assert!(
            err.contains("zenoh.tls.key") && err.contains("PRIVATE KEY"),
            "{err}"
        );

        // A private key others may read is refused, like a pre-shared key (issue 18).
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let key = good.key.clone().unwrap();
            std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
            let err = good.zenoh_settings().unwrap_err().to_string();
            assert!(
                err.contains("zenoh.tls.key") && err.contains("644") && err.contains("chmod 600"),
                "{err}"
            );
            std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
            good.zenoh_settings().unwrap();
        }

        let anonymous = TlsConfig {
            cert: None,
            key: None,
            ..good.clone()
        };
        assert!(matches!(
            anonymous.zenoh_settings(),
            Err(TlsError::MissingIdentity("cert"))
        ));
        let anonymous = TlsConfig {
            mtls: false,
            ..anonymous
        };
        assert_eq!(anonymous.zenoh_settings().unwrap().len(), 3);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_written_ca_loads_back_and_signs_private_keys() {
        let dir = tmp("ca");
        CertAuthority::new("test CA").unwrap().write(&dir).unwrap();
        let ca = CertAuthority::load(&dir).unwrap();
        ca.write_node(&dir, "world", &["localhost".into(), "127.0.0.1".into()])
            .unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode =
                |f: &str| std::fs::metadata(dir.join(f)).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode("ca.key"), 0o600);
            assert_eq!(mode("world.key"), 0o600);
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn access_control_needs_exactly_one_source() {
        assert!(AccessControl::default().to_json5().is_err());
        let both = AccessControl {
            file: Some("/x".into()),
            scope: Some("s".into()),
            ..AccessControl::default()
        };
        assert!(both.to_json5().is_err());
        let no_ids = AccessControl {
            scope: Some("s".into()),
            ..AccessControl::default()
        };
        assert!(no_ids.to_json5().is_err());
        let missing = AccessControl {
            file: Some("/nonexistent/acl.json5".into()),
            ..AccessControl::default()
        };
        let err = missing.to_json5().unwrap_err().to_string();
        assert!(err.contains("/nonexistent/acl.json5"), "{err}");
    }
}
