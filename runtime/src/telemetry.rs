//! Tracing setup for the node binaries: stderr, plain text or JSON lines, filtered by
//! `RUST_LOG` (default `info`, with zenoh's own chatter at `warn`).

/// The filter used when `RUST_LOG` is unset.
pub const DEFAULT_FILTER: &str =
    "info,zenoh=warn,zenoh_transport=warn,zenoh_link_tcp=warn,zenoh_config=warn";

/// Installs the global subscriber once; later calls do nothing.
pub fn init_tracing(json: bool) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(DEFAULT_FILTER));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    if json {
        let _ = builder.json().try_init();
    } else {
        let _ = builder.try_init();
    }
}
