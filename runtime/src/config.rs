//! Layered configuration: the type's `Default`, then a TOML file, then environment variables,
//! then command-line overrides, each layer replacing the keys it names; the result is
//! deserialised into the node's typed config, so an unknown key or a wrong type is an error
//! that names the key and the layer it came from.
//!
//! Lookup order (later wins):
//! 1. `T::default()` — the one source of defaults;
//! 2. the TOML file given with `--config` (or the node's `*_CONFIG` variable);
//! 3. environment variables `<PREFIX>__<KEY>__<SUBKEY>=value` (e.g.
//!    `FUZZYLIGHT_SENSOR__ZENOH__MODE=client`), keys lower-cased;
//! 4. flags: `--set key.subkey=value` and the node's named flags, in order.
//!
//! A value is read as a TOML value (`1`, `true`, `["a", "b"]`, `"text"`), except where the
//! default at that key is a string: then the raw text is taken as is.

use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;
use toml::{Table, Value};

/// Why a configuration could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("reading config file {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The IO error.
        source: std::io::Error,
    },
    /// The file is not valid TOML.
    #[error("parsing config file {path}: {source}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The TOML error.
        source: Box<toml::de::Error>,
    },
    /// An override is not `key=value`.
    #[error("override {0:?} is not key=value")]
    BadOverride(String),
    /// An override names a key under a value that is not a table.
    #[error("override {key:?} ({origin}): {parent:?} is not a table")]
    NotATable {
        /// The dotted key.
        key: String,
        /// Where the override came from.
        origin: String,
        /// The part that is not a table.
        parent: String,
    },
    /// The merged configuration does not fit the typed config (unknown key, wrong type,
    /// bad value).
    #[error("invalid configuration at `{path}`: {message}")]
    Invalid {
        /// Dotted path of the offending key.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// The defaults could not be turned into TOML (a bug in the config type).
    #[error("config defaults are not representable as TOML: {0}")]
    Defaults(String),
    /// A line of an environment file is not `NAME=value`.
    #[error("environment file {path}, line {line}: not NAME=value")]
    EnvFile {
        /// The file.
        path: PathBuf,
        /// The line (from 1).
        line: usize,
    },
}

/// One override: a dotted key, its raw text, and where it came from (for error messages).
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    /// Dotted key, e.g. `zenoh.mode`.
    pub key: String,
    /// The value as typed.
    pub raw: String,
    /// `--set`, `--scope`, `env FOO`, ...
    pub origin: String,
}

impl Override {
    /// Parses `key=value`.
    pub fn parse(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let (key, raw) = text
            .split_once('=')
            .ok_or_else(|| ConfigError::BadOverride(text.to_owned()))?;
        let key = key.trim();
        if key.is_empty() || key.split('.').any(str::is_empty) {
            return Err(ConfigError::BadOverride(text.to_owned()));
        }
        Ok(Self {
            key: key.to_owned(),
            raw: raw.to_owned(),
            origin: origin.to_owned(),
        })
    }

    /// An override from a named flag.
    pub fn flag(key: &str, raw: impl Into<String>, flag: &str) -> Self {
        Self {
            key: key.to_owned(),
            raw: raw.into(),
            origin: flag.to_owned(),
        }
    }

    /// An override whose value is an array of strings (for repeatable flags).
    pub fn strings(key: &str, values: &[String], flag: &str) -> Self {
        let items: Vec<Value> = values.iter().map(|v| Value::String(v.clone())).collect();
        Self {
            key: key.to_owned(),
            raw: Value::Array(items).to_string(),
            origin: flag.to_owned(),
        }
    }
}

/// The overrides found in the environment under `prefix` (`<PREFIX>__A__B=v` → `a.b=v`).
pub fn env_overrides(
    prefix: &str,
    vars: impl IntoIterator<Item = (String, String)>,
) -> Vec<Override> {
    let marker = format!("{prefix}__");
    let mut out: Vec<Override> = vars
        .into_iter()
        .filter_map(|(name, raw)| {
            let rest = name.strip_prefix(&marker)?;
            let key = rest
                .split("__")
                .map(str::to_lowercase)
                .collect::<Vec<_>>()
                .join(".");
            Some(Override {
                key,
                raw,
                origin: format!("env {name}"),
            })
        })
        .collect();
    // Environment order is unspecified; sort so the result does not depend on it.
    out.sort_by(|a, b| a.key.cmp(&b.key));
    out
}

/// The node configs' variable prefixes (`<PREFIX>__KEY=value`, `<PREFIX>_CONFIG=file`): the
/// world, the sensor, the controller and the channel (each node crate's `ENV_PREFIX`).
pub const NODE_ENV_PREFIXES: [&str; 4] = [
    "FUZZYLIGHT_WORLD",
    "FUZZYLIGHT_SENSOR",
    "FUZZYLIGHT_CONTROLLER",
    "FUZZYLIGHT_CHANNEL",
];

/// The other `FUZZYLIGHT_*` variables something reads: the heartbeat file
/// ([`crate::notify::HEALTH_FILE_ENV`]), the configuration directory ([`CONFIG_DIR_ENV`]),
/// JSON logs, the datasets and conformance folders (tests
/// and benches), and the deploy scripts' binary, image and bench-report variables; plus
/// `FUZZYLIGHT_KEY_<id>` (a pre-shared key, [`crate::keys::key_var`]).
pub const OTHER_ENV_VARS: [&str; 10] = [
    crate::notify::HEALTH_FILE_ENV,
    CONFIG_DIR_ENV,
    "FUZZYLIGHT_LOG_JSON",
    "FUZZYLIGHT_DATASETS",
    "FUZZYLIGHT_CONFORMANCE",
    "FUZZYLIGHT_BIN",
    "FUZZYLIGHT_IMAGE",
    "FUZZYLIGHT_BENCH_REPORTS",
    // The event log test's Python interpreter and `.ci/run`'s venv for it.
    "FUZZYLIGHT_PYTHON",
    "FUZZYLIGHT_ATSPM_VENV",
];

/// The `FUZZYLIGHT_*` variables among `names` that nothing reads (a mistyped prefix such as
/// `FUZZYLIGHT_CONTROLER__STRATEGY` would otherwise be ignored in silence), each with the
/// known prefix or name it most likely meant, if one is close. Sorted by name.
pub fn unknown_env_vars(names: impl IntoIterator<Item = String>) -> Vec<(String, Option<String>)> {
    let mut out: Vec<(String, Option<String>)> = names
        .into_iter()
        .filter(|n| n.starts_with("FUZZYLIGHT_"))
        .filter(|n| !is_known_var(n))
        .map(|n| {
            let meant = meant_var(&n);
            (n, meant)
        })
        .collect();
    out.sort();
    out
}

fn is_known_var(name: &str) -> bool {
    let node = NODE_ENV_PREFIXES.iter().any(|p| {
        name.strip_prefix(p)
            .is_some_and(|rest| rest == "_CONFIG" || rest.starts_with("__"))
    });
    let key = name
        .strip_prefix("FUZZYLIGHT_KEY_")
        .is_some_and(|id| !id.is_empty() && id.bytes().all(|b| b.is_ascii_digit()));
    node || key || OTHER_ENV_VARS.contains(&name)
}

/// The known name `name` is closest to (at most 3 edits away): for `<X>__KEY`, the node
/// prefix nearest `<X>` with the same rest; else the nearest whole known name.
fn meant_var(name: &str) -> Option<String> {
    let (head, rest) = match name.find("__") {
        Some(i) => (&name[..i], &name[i..]),
        None => match name.strip_suffix("_CONFIG") {
            Some(head) => (head, "_CONFIG"),
            None => (name, ""),
        },
    };
    let mut candidates: Vec<(usize, String)> = Vec::new();
    if !rest.is_empty() {
        for p in NODE_ENV_PREFIXES {
            candidates.push((edit_distance(head, p), format!("{p}{rest}")));
        }
    }
    for v in OTHER_ENV_VARS {
        candidates.push((edit_distance(name, v), v.to_owned()));
    }
    candidates
        .into_iter()
        .filter(|(d, _)| *d <= 3)
        .min_by_key(|(d, _)| *d)
        .map(|(_, v)| v)
}

/// Levenshtein distance (names are short ASCII; bytes are compared).
fn edit_distance(a: &str, b: &str) -> usize {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, &ca) in a.iter().enumerate() {
        let mut cur = vec![i + 1; b.len() + 1];
        for (j, &cb) in b.iter().enumerate() {
            let cost = usize::from(ca != cb);
            cur[j + 1] = (prev[j] + cost).min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        prev = cur;
    }
    prev[b.len()]
}

/// Builds a config: defaults, then `file`, then `overrides` in order.
pub fn load_config<T>(file: Option<&Path>, overrides: &[Override]) -> Result<T, ConfigError>
where
    T: Default + Serialize + DeserializeOwned,
{
    let text = match file {
        Some(path) => Some(
            crate::files::read_text(path, crate::files::MAX_CONFIG_BYTES).map_err(|source| {
                ConfigError::Read {
                    path: path.to_owned(),
                    source,
                }
            })?,
        ),
        None => None,
    };
    config_from_text(text.as_deref().zip(file), overrides)
}

/// Builds a config: defaults, then `file` (its text and the path it came from, for errors),
/// then `overrides` in order. [`load_config`] once the file is read; fuzzed on its own.
pub fn config_from_text<T>(
    file: Option<(&str, &Path)>,
    overrides: &[Override],
) -> Result<T, ConfigError>
where
    T: Default + Serialize + DeserializeOwned,
{
    let mut value =
        Value::try_from(T::default()).map_err(|e| ConfigError::Defaults(e.to_string()))?;
    if let Some((text, path)) = file {
        let table: Table = toml::from_str(text).map_err(|source| ConfigError::Parse {
            path: path.to_owned(),
            source: Box::new(source),
        })?;
        merge(&mut value, Value::Table(table));
    }
    for o in overrides {
        apply(&mut value, o)?;
    }
    serde_path_to_error::deserialize(value).map_err(|e| ConfigError::Invalid {
        path: e.path().to_string(),
        message: e.inner().message().to_owned(),
    })
}

/// Where each set value of a layered config came from: dotted key → `file PATH`, `env NAME`,
/// `--set`, a flag's name (the last layer that set it). Keys nobody set are the defaults.
pub fn sources(file: Option<(&str, &Path)>, overrides: &[Override]) -> Vec<(String, String)> {
    let mut out: Vec<(String, String)> = Vec::new();
    if let Some((text, path)) = file
        && let Ok(table) = toml::from_str::<Table>(text)
    {
        let origin = format!("file {}", path.display());
        leaves(&Value::Table(table), "", &mut |key| {
            out.push((key, origin.clone()))
        });
    }
    for o in overrides {
        out.push((o.key.clone(), o.origin.clone()));
    }
    out
}

fn leaves(value: &Value, prefix: &str, f: &mut impl FnMut(String)) {
    match value {
        Value::Table(t) => {
            for (k, v) in t {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                leaves(v, &key, f);
            }
        }
        _ => f(prefix.to_owned()),
    }
}

/// The source of `key` in `sources` (the last entry naming it or a table above it), else
/// `default`.
fn source_of<'a>(sources: &'a [(String, String)], key: &str) -> &'a str {
    sources
        .iter()
        .rev()
        .find(|(k, _)| {
            k == key
                || key
                    .strip_prefix(k.as_str())
                    .is_some_and(|r| r.starts_with('.'))
                || k.strip_prefix(key).is_some_and(|r| r.starts_with('.'))
        })
        .map_or("default", |(_, origin)| origin.as_str())
}

/// The effective config as TOML with each value's source as a comment after it (`# default`,
/// `# file /etc/fuzzylight/controller-node.toml`, `# env FUZZYLIGHT_CONTROLLER__STRATEGY`,
/// `# --intersections`, `# --set`): what `--print-config` prints. It parses back to the same
/// config.
pub fn to_annotated_toml<T: Serialize>(config: &T, sources: &[(String, String)]) -> String {
    let value = match Value::try_from(config) {
        Ok(v) => v,
        Err(e) => return format!("# config not representable as TOML: {e}\n"),
    };
    let mut out = String::new();
    if let Value::Table(t) = &value {
        write_table(&mut out, t, "", sources);
    }
    out
}

fn toml_key(k: &str) -> String {
    if !k.is_empty()
        && k.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
    {
        k.to_owned()
    } else {
        Value::String(k.to_owned()).to_string()
    }
}

fn write_table(out: &mut String, t: &Table, prefix: &str, sources: &[(String, String)]) {
    use std::fmt::Write;
    let path = |k: &str| {
        if prefix.is_empty() {
            k.to_owned()
        } else {
            format!("{prefix}.{k}")
        }
    };
    for (k, v) in t.iter().filter(|(_, v)| !v.is_table()) {
        let _ = writeln!(
            out,
            "{} = {}  # {}",
            toml_key(k),
            v,
            source_of(sources, &path(k))
        );
    }
    for (k, v) in t {
        if let Value::Table(sub) = v {
            let key = path(k);
            let header: Vec<String> = key.split('.').map(toml_key).collect();
            let _ = writeln!(out, "\n[{}]", header.join("."));
            write_table(out, sub, &key, sources);
        }
    }
}

/// The configuration directory of an installed node (`/etc/fuzzylight`), or the variable
/// [`CONFIG_DIR_ENV`] when set.
pub fn config_dir() -> PathBuf {
    std::env::var_os(CONFIG_DIR_ENV)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/etc/fuzzylight"))
}

/// Names another configuration directory than `/etc/fuzzylight` (tests, staging roots).
pub const CONFIG_DIR_ENV: &str = "FUZZYLIGHT_CONFIG_DIR";

/// The file a node of `env_prefix` reads when neither `--config` nor `<PREFIX>_CONFIG` names
/// one: `<config dir>/<node>.toml`, the file its systemd unit names, if it exists; so a node
/// started by hand (`controller-node --print-config`) reads what the unit's node reads.
pub fn default_config_file(env_prefix: &str) -> Option<PathBuf> {
    let node = match env_prefix {
        "FUZZYLIGHT_WORLD" => "sim-world",
        "FUZZYLIGHT_SENSOR" => "sensor-node",
        "FUZZYLIGHT_CONTROLLER" => "controller-node",
        "FUZZYLIGHT_CHANNEL" => "channel-sim",
        _ => return None,
    };
    let path = config_dir().join(format!("{node}.toml"));
    path.is_file().then_some(path)
}

/// Reads a systemd `EnvironmentFile`: `NAME=value` lines, `#`/`;` comments, blank lines, a
/// value optionally in single or double quotes. A leading `-` on the path (as in the units)
/// makes a missing file empty instead of an error.
pub fn read_env_file(path: &Path) -> Result<Vec<(String, String)>, ConfigError> {
    let (path, optional) = match path.to_str().and_then(|p| p.strip_prefix('-')) {
        Some(rest) => (PathBuf::from(rest), true),
        None => (path.to_owned(), false),
    };
    let text = match crate::files::read_text(&path, crate::files::MAX_CONFIG_BYTES) {
        Ok(t) => t,
        Err(e) if optional && e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(source) => return Err(ConfigError::Read { path, source }),
    };
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with(';') {
            continue;
        }
        let Some((name, value)) = line.split_once('=') else {
            return Err(ConfigError::EnvFile {
                path: path.clone(),
                line: n + 1,
            });
        };
        let value = value.trim();
        let value = value
            .strip_prefix('"')
            .and_then(|v| v.strip_suffix('"'))
            .or_else(|| value.strip_prefix('\'').and_then(|v| v.strip_suffix('\'')))
            .unwrap_or(value);
        out.push((name.trim().to_owned(), value.to_owned()));
    }
    Ok(out)
}

/// The effective config as TOML (for `--print-config`).
pub fn to_toml<T: Serialize>(config: &T) -> String {
    toml::to_string_pretty(config)
        .unwrap_or_else(|e| format!("# config not representable as TOML: {e}\n"))
}

fn merge(base: &mut Value, top: Value) {
    match (base, top) {
        (Value::Table(b), Value::Table(t)) => {
            for (k, v) in t {
                match b.get_mut(&k) {
                    Some(existing) => merge(existing, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, t) => *b = t,
    }
}

fn apply(root: &mut Value, o: &Override) -> Result<(), ConfigError> {
    let parts: Vec<&str> = o.key.split('.').collect();
    let (last, parents) = parts
        .split_last()
        .ok_or_else(|| ConfigError::BadOverride(o.key.clone()))?;
    let mut node = root;
    for (depth, part) in parents.iter().enumerate() {
        let Value::Table(t) = node else {
            return Err(ConfigError::NotATable {
                key: o.key.clone(),
                origin: o.origin.clone(),
                parent: parts[..depth].join("."),
            });
        };
        node = t
            .entry(part.to_string())
            .or_insert_with(|| Value::Table(Table::new()));
    }
    let Value::Table(t) = node else {
        return Err(ConfigError::NotATable {
            key: o.key.clone(),
            origin: o.origin.clone(),
            parent: parents.join("."),
        });
    };
    let value = match t.get(*last) {
        // A string key takes the text as it is, unless it is written as a TOML string.
        Some(Value::String(_)) => match parse_value(&o.raw) {
            Value::String(s) if o.raw.trim_start().starts_with(['"', '\'']) => Value::String(s),
            _ => Value::String(o.raw.clone()),
        },
        _ => parse_value(&o.raw),
    };
    t.insert(last.to_string(), value);
    Ok(())
}

fn parse_value(raw: &str) -> Value {
    toml::from_str::<Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| Value::String(raw.to_owned()))
}

#[cfg(test)]
mod tests {
    use serde::Deserialize;

    use super::*;

    #[test]
    fn unknown_fuzzylight_variables_are_found_with_what_they_likely_meant() {
        let names = [
            "FUZZYLIGHT_CONTROLER__STRATEGY",
            "FUZZYLIGHT_CONTROLLER__STRATEGY",
            "FUZZYLIGHT_SENSOR_CONFIG",
            "FUZZYLIGHT_SENSR_CONFIG",
            "FUZZYLIGHT_KEY_12",
            "FUZZYLIGHT_KEY_x",
            "FUZZYLIGHT_LOG_JSON",
            "FUZZYLIGHT_LOGJSON",
            "FUZZYLIGHT_SOMETHING_ELSE_ENTIRELY",
            "PATH",
        ]
        .map(String::from);
        let unknown = unknown_env_vars(names);
        assert_eq!(
            unknown,
            vec![
                (
                    "FUZZYLIGHT_CONTROLER__STRATEGY".to_owned(),
                    Some("FUZZYLIGHT_CONTROLLER__STRATEGY".to_owned())
                ),
                ("FUZZYLIGHT_KEY_x".to_owned(), None),
                (
                    "FUZZYLIGHT_LOGJSON".to_owned(),
                    Some("FUZZYLIGHT_LOG_JSON".to_owned())
                ),
                (
                    "FUZZYLIGHT_SENSR_CONFIG".to_owned(),
                    Some("FUZZYLIGHT_SENSOR_CONFIG".to_owned())
                ),
                ("FUZZYLIGHT_SOMETHING_ELSE_ENTIRELY".to_owned(), None),
            ]
        );
        assert_eq!(edit_distance("kitten", "sitting"), 3);
    }

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Inner {
        mode: String,
        endpoints: Vec<String>,
    }

    impl Default for Inner {
        fn default() -> Self {
            Self {
                mode: "peer".into(),
                endpoints: vec![],
            }
        }
    }

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Cfg {
        scope: String,
        steps: u64,
        verbose: bool,
        inner: Inner,
    }

    impl Default for Cfg {
        fn default() -> Self {
            Self {
                scope: "default".into(),
                steps: 3600,
                verbose: false,
                inner: Inner::default(),
            }
        }
    }

    fn file(text: &str) -> tempfile_path::TempPath {
        tempfile_path::TempPath::with(text)
    }

    mod tempfile_path {
        //! A minimal temporary file for config tests.
        pub struct TempPath(pub std::path::PathBuf);
        impl TempPath {
            pub fn with(text: &str) -> Self {
                use std::sync::atomic::{AtomicU64, Ordering};
                static N: AtomicU64 = AtomicU64::new(0);
                let n = N.fetch_add(1, Ordering::Relaxed);
                let path =
                    std::env::temp_dir().join(format!("fl-cfg-{}-{n}.toml", std::process::id()));
                std::fs::write(&path, text).unwrap();
                Self(path)
            }
        }
        impl Drop for TempPath {
            fn drop(&mut self) {
                let _ = std::fs::remove_file(&self.0);
            }
        }
    }

    #[test]
    fn layers_apply_in_order() {
        let f = file("steps = 600\n[inner]\nmode = \"client\"\n");
        let env = env_overrides(
            "FL_TEST",
            [
                (
                    "FL_TEST__INNER__ENDPOINTS".to_owned(),
                    "[\"tcp/127.0.0.1:1\"]".to_owned(),
                ),
                ("OTHER".into(), "x".into()),
            ],
        );
        let mut overrides = env;
        overrides.push(Override::parse("steps=60", "--set").unwrap());
        overrides.push(Override::flag("scope", "7", "--scope"));
        let cfg: Cfg = load_config(Some(&f.0), &overrides).unwrap();
        assert_eq!(cfg.steps, 60);
        assert_eq!(cfg.scope, "7", "a string key keeps digits as text");
        assert_eq!(cfg.inner.mode, "client");
        assert_eq!(cfg.inner.endpoints, vec!["tcp/127.0.0.1:1".to_owned()]);
        assert!(!cfg.verbose);
    }

    #[test]
    fn unknown_keys_are_errors_that_name_the_key() {
        let f = file("[inner]\nmodee = \"client\"\n");
        let err = load_config::<Cfg>(Some(&f.0), &[]).unwrap_err().to_string();
        assert!(err.contains("inner") && err.contains("modee"), "{err}");
        let err =
            load_config::<Cfg>(None, &[Override::parse("nope=1", "--set").unwrap()]).unwrap_err();
        assert!(err.to_string().contains("nope"), "{err}");
    }

    #[test]
    fn wrong_types_and_bad_overrides_are_errors() {
        let err = load_config::<Cfg>(None, &[Override::parse("steps=many", "--set").unwrap()])
            .unwrap_err();
        assert!(err.to_string().contains("steps"), "{err}");
        assert!(Override::parse("novalue", "--set").is_err());
        assert!(Override::parse("a..b=1", "--set").is_err());
        let err = load_config::<Cfg>(None, &[Override::parse("steps.x=1", "--set").unwrap()])
            .unwrap_err();
        assert!(matches!(err, ConfigError::NotATable { .. }), "{err}");
        let f = file("steps = [");
        assert!(matches!(
            load_config::<Cfg>(Some(&f.0), &[]),
            Err(ConfigError::Parse { .. })
        ));
    }

    #[test]
    fn the_annotated_config_names_each_values_source_and_parses_back() {
        let text = "steps = 600\n[inner]\nmode = \"client\"\n";
        let path = Path::new("/etc/fuzzylight/x.toml");
        let overrides = [
            Override::parse("inner.endpoints=[\"a\"]", "env FL__INNER__ENDPOINTS").unwrap(),
            Override::flag("scope", "7", "--scope"),
        ];
        let cfg: Cfg = config_from_text(Some((text, path)), &overrides).unwrap();
        let printed = to_annotated_toml(&cfg, &sources(Some((text, path)), &overrides));
        for line in [
            "scope = \"7\"  # --scope",
            "steps = 600  # file /etc/fuzzylight/x.toml",
            "verbose = false  # default",
            "mode = \"client\"  # file /etc/fuzzylight/x.toml",
            "endpoints = [\"a\"]  # env FL__INNER__ENDPOINTS",
        ] {
            assert!(printed.lines().any(|l| l == line), "{line:?} in\n{printed}");
        }
        let f = file(&printed);
        assert_eq!(load_config::<Cfg>(Some(&f.0), &[]).unwrap(), cfg);
    }

    #[test]
    fn env_files_read_as_systemd_does() {
        let f = file("# comment\n\nA=1\nB=\"two words\"\n; other\nC='x'\n");
        assert_eq!(
            read_env_file(&f.0).unwrap(),
            vec![
                ("A".to_owned(), "1".to_owned()),
                ("B".to_owned(), "two words".to_owned()),
                ("C".to_owned(), "x".to_owned())
            ]
        );
        let missing = Path::new("/nonexistent/fuzzylight.env");
        assert!(matches!(
            read_env_file(missing),
            Err(ConfigError::Read { .. })
        ));
        assert!(
            read_env_file(Path::new("-/nonexistent/fuzzylight.env"))
                .unwrap()
                .is_empty()
        );
        let bad = file("A=1\nnot a setting\n");
        let err = read_env_file(&bad.0).unwrap_err().to_string();
        assert!(err.contains("line 2"), "{err}");
    }

    #[test]
    fn printed_config_parses_back_to_the_same() {
        let cfg: Cfg = load_config(
            None,
            &[Override::parse("inner.mode=router", "--set").unwrap()],
        )
        .unwrap();
        let f = file(&to_toml(&cfg));
        assert_eq!(load_config::<Cfg>(Some(&f.0), &[]).unwrap(), cfg);
    }
}
