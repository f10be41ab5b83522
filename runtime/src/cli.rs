//! The command-line arguments every node binary shares, and the step from them to a typed
//! config: `--config FILE`, repeatable `--set key=value`, `--print-config`, `--log-json`.

use std::path::PathBuf;

use clap::Args;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::config::{ConfigError, Override, env_overrides};

/// Arguments shared by the node binaries (flatten into the node's parser).
#[derive(Debug, Clone, Default, Args)]
pub struct CommonArgs {
    /// TOML config file (defaults apply to every key it leaves out; unknown keys are errors).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Override one config key, e.g. `--set zenoh.mode=client` (repeatable, applied last).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Print the effective configuration as TOML, each value with its source (default, the
    /// file, an environment variable, a flag), and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Read `NAME=value` lines from FILE as environment variables (as a systemd unit's
    /// `EnvironmentFile=`; a leading `-` ignores a missing file), under the process's own
    /// environment (repeatable, later files win): `--print-config` with the unit's env files
    /// shows what the unit's node runs with.
    #[arg(long = "env-file", value_name = "FILE")]
    pub env_files: Vec<PathBuf>,
    /// Log JSON lines (journald, containers) instead of plain text.
    #[arg(long, env = "FUZZYLIGHT_LOG_JSON")]
    pub log_json: bool,
    /// Exit 0 if the node running beside this one (same `FUZZYLIGHT_HEALTH_FILE`) is ready and
    /// its heartbeat is fresh, else 1 (a container healthcheck).
    #[arg(long)]
    pub healthcheck: bool,
    /// Print what `GET URL` answers (e.g. `http://controller-0:9464/metrics`) and exit 0 for
    /// 200, 1 otherwise: a scrape or probe from a container with no HTTP client of its own.
    #[arg(long, value_name = "URL")]
    pub scrape: Option<String>,
    /// Deployment scope (`scope`).
    #[arg(long)]
    pub scope: Option<String>,
    /// zenoh endpoint to connect to (repeatable; `zenoh.connect`).
    #[arg(long)]
    pub connect: Vec<String>,
}

impl CommonArgs {
    /// The effective config: defaults, then the file (`--config`, else the variable
    /// `<env_prefix>_CONFIG`), then `<env_prefix>__KEY` variables, then `--scope` and
    /// `--connect`, then `flags` (the node's own named flags), then `--set`.
    pub fn load<T>(&self, env_prefix: &str, flags: Vec<Override>) -> Result<T, ConfigError>
    where
        T: Default + Serialize + DeserializeOwned,
    {
        self.load_with_sources(env_prefix, flags).map(|(c, _)| c)
    }

    /// The environment the config is read under: the `--env-file` files in order, then the
    /// process's own variables (which win).
    pub fn environment(&self) -> Result<Vec<(String, String)>, ConfigError> {
        let mut vars: Vec<(String, String)> = Vec::new();
        for f in &self.env_files {
            vars.extend(crate::config::read_env_file(f)?);
        }
        vars.extend(std::env::vars());
        // The last setting of a name wins, as in the unit.
        let mut seen = std::collections::BTreeMap::new();
        for (name, value) in vars {
            seen.insert(name, value);
        }
        Ok(seen.into_iter().collect())
    }

    /// [`Self::load`], with where each set key came from ([`crate::config::sources`]). The
    /// file: `--config`, else `<env_prefix>_CONFIG`, else the installed node's file if it
    /// exists ([`crate::config::default_config_file`]).
    pub fn load_with_sources<T>(
        &self,
        env_prefix: &str,
        flags: Vec<Override>,
    ) -> Result<(T, Vec<(String, String)>), ConfigError>
    where
        T: Default + Serialize + DeserializeOwned,
    {
        let env = self.environment()?;
        let config_var = format!("{env_prefix}_CONFIG");
        let file = self
            .config
            .clone()
            .or_else(|| {
                env.iter()
                    .find(|(n, _)| *n == config_var)
                    .map(|(_, v)| PathBuf::from(v))
            })
            .or_else(|| crate::config::default_config_file(env_prefix));
        let mut overrides = env_overrides(env_prefix, env);
        overrides.extend(
            Flags::default()
                .value("scope", self.scope.as_ref(), "--scope")
                .strings("zenoh.connect", &self.connect, "--connect")
                .build(),
        );
        overrides.extend(flags);
        for s in &self.set {
            overrides.push(Override::parse(s, "--set")?);
        }
        let text = match &file {
            Some(path) => Some(
                crate::files::read_text(path, crate::files::MAX_CONFIG_BYTES).map_err(
                    |source| ConfigError::Read {
                        path: path.clone(),
                        source,
                    },
                )?,
            ),
            None => None,
        };
        let layered = text.as_deref().zip(file.as_deref());
        let config = crate::config::config_from_text(layered, &overrides)?;
        Ok((config, crate::config::sources(layered, &overrides)))
    }
}

/// Exit code for a configuration the node refuses (unknown key, bad value, bad flag).
pub const EXIT_BAD_CONFIG: u8 = 2;
/// Exit code for a failure while running.
pub const EXIT_FAILURE: u8 = 1;

/// The body of every node binary after argument parsing: `--healthcheck`, tracing, the layered
/// config (exit 2 when it is refused), `--print-config`, then `body` on a multi-threaded tokio
/// runtime with a SIGTERM/SIGINT [`Shutdown`](crate::Shutdown) (exit 1 with the whole error
/// chain on failure), with the systemd watchdog pings and STOPPING=1 on shutdown
/// ([`crate::notify`]; the node itself says READY when it serves).
pub fn run_node<T, F, Fut>(
    common: &CommonArgs,
    env_prefix: &str,
    flags: Vec<Override>,
    validate: impl FnOnce(&T) -> anyhow::Result<()>,
    body: F,
) -> std::process::ExitCode
where
    T: Default + Serialize + DeserializeOwned,
    F: FnOnce(T, crate::Shutdown) -> Fut,
    Fut: std::future::Future<Output = anyhow::Result<()>>,
{
    use std::process::ExitCode;
    if let Some(url) = &common.scrape {
        return match crate::http::get(url, std::time::Duration::from_secs(5)) {
            Ok((status, body)) => {
                print!("{body}");
                if status == 200 {
                    ExitCode::SUCCESS
                } else {
                    eprintln!("{url}: HTTP {status}");
                    ExitCode::from(EXIT_FAILURE)
                }
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(EXIT_FAILURE)
            }
        };
    }
    if common.healthcheck {
        return match crate::notify::check_health() {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("unhealthy: {e}");
                ExitCode::from(EXIT_FAILURE)
            }
        };
    }
    crate::telemetry::init_tracing(common.log_json);
    let names: Vec<String> = match common.environment() {
        Ok(env) => env.into_iter().map(|(n, _)| n).collect(),
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(EXIT_BAD_CONFIG);
        }
    };
    for (name, meant) in crate::config::unknown_env_vars(names) {
        match meant {
            Some(meant) => {
                tracing::warn!(variable = %name, did_you_mean = %meant, "unknown FUZZYLIGHT_ variable ignored")
            }
            None => tracing::warn!(variable = %name, "unknown FUZZYLIGHT_ variable ignored"),
        }
    }
    let (config, sources): (T, _) = match common.load_with_sources(env_prefix, flags) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(EXIT_BAD_CONFIG);
        }
    };
    if let Err(e) = validate(&config) {
        eprintln!("error: invalid configuration: {e:#}");
        return ExitCode::from(EXIT_BAD_CONFIG);
    }
    if common.print_config {
        print!("{}", crate::config::to_annotated_toml(&config, &sources));
        return ExitCode::SUCCESS;
    }
    let rt = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: starting the tokio runtime: {e}");
            return ExitCode::from(EXIT_FAILURE);
        }
    };
    let result = rt.block_on(async move {
        let shutdown = crate::Shutdown::on_signals()
            .map_err(|e| anyhow::anyhow!("installing signal handlers: {e}"))?;
        crate::notify::start_watchdog(&shutdown);
        let watch = shutdown.clone();
        let stopping = tokio::spawn(async move {
            watch.wait().await;
            crate::notify::stopping();
        });
        let result = body(config, shutdown).await;
        if !stopping.is_finished() {
            // The body ended by itself (episode over, or a failure).
            stopping.abort();
            crate::notify::stopping();
        }
        result
    });
    // zenoh's runtime threads must not outlive a failed run by long.
    // A stop must end the process within 2 s, even while zenoh still retries an unreachable
    // router on a worker thread.
    rt.shutdown_timeout(std::time::Duration::from_millis(500));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            if is_bad_input(&e) {
                ExitCode::from(EXIT_BAD_CONFIG)
            } else {
                ExitCode::from(EXIT_FAILURE)
            }
        }
    }
}

/// True when `e` comes from what the node was given rather than from running: a
/// [`BadInput`], a key file it cannot use ([`crate::keys::KeyLoadError`]), TLS files or
/// settings zenoh refuses ([`crate::tls::TlsError`], a [`crate::session::SessionError`] other
/// than failing to open), a config layer ([`ConfigError`]). Such a node exits 2.
pub fn is_bad_input(e: &anyhow::Error) -> bool {
    use crate::session::SessionError;
    e.chain().any(|c| {
        c.is::<BadInput>()
            || c.is::<crate::keys::KeyLoadError>()
            || c.is::<crate::tls::TlsError>()
            || c.is::<ConfigError>()
            || c.downcast_ref::<SessionError>()
                .is_some_and(|s| !matches!(s, SessionError::Open { .. }))
    })
}

/// A file or value the node was given that it cannot use (a missing roadnet, a truncated
/// flow): the node exits 2, as for a bad configuration, so a supervisor that restarts on
/// anything but 2 (the shipped systemd units) does not restart it into the same failure.
#[derive(Debug, thiserror::Error)]
#[error("{0:#}")]
pub struct BadInput(pub anyhow::Error);

/// Parses a node's command line; on `--help`/`--version` or a parse error, the exit code to
/// return (0 or 2).
pub fn parse_args<P: clap::Parser>(
    args: impl IntoIterator<Item = std::ffi::OsString>,
) -> Result<P, std::process::ExitCode> {
    P::try_parse_from(args).map_err(|e| {
        let _ = e.print();
        if e.use_stderr() {
            std::process::ExitCode::from(EXIT_BAD_CONFIG)
        } else {
            std::process::ExitCode::SUCCESS
        }
    })
}

/// A node binary's typed configuration: where its settings come from and what it checks.
pub trait NodeConfig: Default + Serialize + DeserializeOwned + Send + 'static {
    /// The environment prefix of its settings (`<PREFIX>__KEY=value`, `<PREFIX>_CONFIG`).
    const ENV_PREFIX: &'static str;
    /// Its zenoh session settings.
    fn zenoh(&self) -> &crate::ZenohConfig;
    /// Checks what the types cannot (a refusal exits 2).
    /// Its `[metrics]`: where `/metrics`, `/healthz` and `/readyz` are served.
    fn metrics(&self) -> &crate::http::MetricsConfig;
    fn validate(&self) -> anyhow::Result<()>;
}

/// A node binary's command line: the shared flags and its own named flags as overrides.
pub trait NodeCli: clap::Parser {
    /// The flags every node shares.
    fn common(&self) -> &CommonArgs;
    /// The node's own flags, as config overrides ([`Flags`]).
    fn flags(&self) -> Vec<Override>;
}

/// The whole of a node binary: parse `args` as `C`, load and check the config `T`
/// ([`run_node`]), open the zenoh session, `serve` on it until it ends or shutdown, close it.
pub fn node_main<C, T, F, Fut>(
    args: impl IntoIterator<Item = std::ffi::OsString>,
    serve: F,
) -> std::process::ExitCode
where
    C: NodeCli,
    T: NodeConfig,
    F: FnOnce(zenoh::Session, T, crate::Shutdown) -> Fut,
    Fut: std::future::Future<Output = anyhow::Result<()>>,
{
    let cli: C = match parse_args(args) {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    run_node(
        cli.common(),
        T::ENV_PREFIX,
        cli.flags(),
        T::validate,
        |config: T, shutdown| async move {
            // Health answers while the node waits for its router (`/readyz` says not ready).
            if let Some(addr) = config.metrics().listen {
                let token = config
                    .metrics()
                    .token()
                    .map_err(|e| anyhow::Error::new(BadInput(anyhow::Error::msg(e))))?;
                crate::http::serve(
                    "metrics.listen",
                    addr,
                    crate::http::guarded(crate::http::health_routes(), token),
                    shutdown.clone(),
                )
                .await
                .map_err(|e| anyhow::Error::new(BadInput(anyhow::Error::new(e))))?;
            }
            // A router that is not up yet (or never: `connect_timeout_ms = -1`) is waited for
            // aloud, and a stop while waiting ends the node at once.
            let Some(session) =
                crate::session::open_session_until(config.zenoh(), &shutdown).await?
            else {
                return Ok(());
            };
            let result = serve(session.clone(), config, shutdown).await;
            // Closing tells the router at once; one that is gone does not hold the stop up.
            let _ = tokio::time::timeout(std::time::Duration::from_secs(1), session.close()).await;
            result
        },
    )
}

/// A node's named flags as config overrides, in the order given (each names its flag in
/// errors): `Flags::default().value("scope", self.scope.as_ref(), "--scope")…`.
#[derive(Debug, Default)]
pub struct Flags(Vec<Override>);

impl Flags {
    /// `key = value` (written as TOML would read it back: a number, a bool or a bare word
    /// stay as they are, like `--set`) when the flag was given.
    pub fn value(mut self, key: &str, value: Option<impl std::fmt::Display>, flag: &str) -> Self {
        if let Some(v) = value {
            self.0.push(Override::flag(key, v.to_string(), flag));
        }
        self
    }

    /// A float, written so that it stays a float (`1.0`, not `1`).
    pub fn float(mut self, key: &str, value: Option<f64>, flag: &str) -> Self {
        if let Some(v) = value {
            self.0.push(Override::flag(key, format!("{v:?}"), flag));
        }
        self
    }

    /// A path, as a string.
    pub fn path(self, key: &str, value: Option<&std::path::Path>, flag: &str) -> Self {
        let value = value.map(|p| p.display().to_string());
        self.value(key, value, flag)
    }

    /// A list of ids (`[0,1]`) when any was given.
    pub fn ids(mut self, key: &str, ids: &[u32], flag: &str) -> Self {
        if !ids.is_empty() {
            let list: Vec<String> = ids.iter().map(u32::to_string).collect();
            self.0
                .push(Override::flag(key, format!("[{}]", list.join(",")), flag));
        }
        self
    }

    /// A list of strings when any was given.
    pub fn strings(mut self, key: &str, values: &[String], flag: &str) -> Self {
        if !values.is_empty() {
            self.0.push(Override::strings(key, values, flag));
        }
        self
    }

    /// The overrides.
    pub fn build(self) -> Vec<Override> {
        self.0
    }
}

/// Implements [`NodeConfig`] for a node's config type `$config` whose `zenoh` field holds its
/// session settings, whose `metrics` field its HTTP face and whose inherent `validate` checks it; `$prefix` is its environment
/// prefix.
#[macro_export]
macro_rules! impl_node_config {
    ($config:ty, $prefix:expr) => {
        impl $crate::cli::NodeConfig for $config {
            const ENV_PREFIX: &'static str = $prefix;

            fn zenoh(&self) -> &$crate::ZenohConfig {
                &self.zenoh
            }

            fn metrics(&self) -> &$crate::http::MetricsConfig {
                &self.metrics
            }

            fn validate(&self) -> anyhow::Result<()> {
                <$config>::validate(self)
            }
        }
    };
}
