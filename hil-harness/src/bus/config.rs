//! One isolated iceoryx2 instance per run: the run id, its prefix and root path.

use std::sync::atomic::{AtomicU32, Ordering};

use iceoryx2::config::Config;
use iceoryx2::prelude::{FileName, FilePath, Path, SemanticString};

use super::monotonic_ns;

/// Environment variable through which `bench run` hands its run id to the roles.
pub const RUN_ID_ENV: &str = "HIL_RUN_ID";
/// Short root path for iceoryx2's files and sockets.
pub const DEFAULT_ROOT: &str = "/tmp/hil/";
pub const MAX_RUN_ID_LEN: usize = 20;
/// Limit for `root path + prefix` so that listener socket paths fit `sun_path`.
pub const MAX_ROOT_PLUS_PREFIX: usize = 62;

/// Why a run's bus configuration cannot be made.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("run id {run_id:?} is invalid: {reason}")]
    InvalidRunId { run_id: String, reason: &'static str },
    #[error("environment variable {RUN_ID_ENV} is not set")]
    NoRunId,
    #[error(
        "iceoryx2 root path {root:?} + prefix {prefix:?} is {len} characters, at most {MAX_ROOT_PLUS_PREFIX} fit a unix socket path"
    )]
    PathTooLong { root: String, prefix: String, len: usize },
    #[error("{what} {value:?} is not a valid iceoryx2 name")]
    InvalidName { what: &'static str, value: String },
}

/// An isolated iceoryx2 instance for one run (or one test).
#[derive(Debug, Clone)]
pub struct BusConfig {
    run_id: String,
    prefix: String,
    root: String,
    config: Config,
}

impl BusConfig {
    /// Config for `run_id` under [`DEFAULT_ROOT`].
    pub fn for_run(run_id: &str) -> Result<Self, ConfigError> {
        Self::for_run_in(run_id, DEFAULT_ROOT)
    }

    /// Config for `run_id` under another root path (absolute; a `/` is appended if missing).
    pub fn for_run_in(run_id: &str, root: &str) -> Result<Self, ConfigError> {
        let bad = |reason| ConfigError::InvalidRunId { run_id: run_id.to_owned(), reason };
        if run_id.is_empty() || run_id.len() > MAX_RUN_ID_LEN {
            return Err(bad("must have 1 to 20 characters"));
        }
        if !run_id.bytes().all(|b| b.is_ascii_alphanumeric()) {
            return Err(bad("only ASCII letters and digits are allowed"));
        }
        let prefix = format!("hil_{run_id}_");
        let mut root = root.to_owned();
        if !root.ends_with('/') {
            root.push('/');
        }
        if root.len() + prefix.len() > MAX_ROOT_PLUS_PREFIX {
            return Err(ConfigError::PathTooLong { len: root.len() + prefix.len(), root, prefix });
        }
        let mut config = Config::default();
        config.global.prefix = FileName::new(prefix.as_bytes())
            .map_err(|_| ConfigError::InvalidName { what: "prefix", value: prefix.clone() })?;
        config.global.set_root_path(
            &Path::new(root.as_bytes())
                .map_err(|_| ConfigError::InvalidName { what: "root path", value: root.clone() })?,
        );
        // A role that dies leaves its node behind; whoever creates or drops a node next
        // cleans it up (the iceoryx2 defaults, stated here because the bench relies on them).
        config.global.node.cleanup_dead_nodes_on_creation = true;
        config.global.node.cleanup_dead_nodes_on_destruction = true;
        config.global.service.cleanup_dead_nodes_on_open = true;
        Ok(Self { run_id: run_id.to_owned(), prefix, root, config })
    }

    /// Config for the run id in [`RUN_ID_ENV`] (set by `bench run` for its roles).
    pub fn from_env() -> Result<Self, ConfigError> {
        match std::env::var(RUN_ID_ENV) {
            Ok(id) => Self::for_run(&id),
            Err(_) => Err(ConfigError::NoRunId),
        }
    }

    /// A fresh run id: `tag` (≤ 8 letters/digits) + 48 bits from the OS CSPRNG, so another
    /// user cannot guess a run's prefix and pre-create its files.
    pub fn new_run_id(tag: &str) -> String {
        let tag: String = tag.chars().filter(char::is_ascii_alphanumeric).take(8).collect();
        let mut bits = [0u8; 6];
        if getrandom::fill(&mut bits).is_err() {
            // No entropy source at all (never seen on Linux): still unique within the host.
            static SEQ: AtomicU32 = AtomicU32::new(0);
            let v =
                monotonic_ns() ^ (u64::from(std::process::id()) << 32) ^ u64::from(SEQ.fetch_add(1, Ordering::Relaxed));
            bits.copy_from_slice(&v.to_le_bytes()[..6]);
        }
        let hex: String = bits.iter().map(|b| format!("{b:02x}")).collect();
        format!("{tag}{hex}")
    }

    /// Makes this run's config iceoryx2's process-wide one. iceoryx2 0.10 falls back to that
    /// where a dead node left no details (its clean-up, which node creation runs too) and,
    /// having none loaded, warns on stderr "No config file was loaded". Loaded from an
    /// unnamed file (O_TMPFILE: nothing left behind): quiet, and that clean-up looks under the
    /// run's root and prefix instead of iceoryx2's defaults. The first call in a process wins;
    /// false if it could not be done (only the warning is then left).
    pub fn make_process_wide(&self) -> bool {
        static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *DONE.get_or_init(|| match self.load_process_wide() {
            Ok(()) => true,
            Err(e) => {
                tracing::debug!(error = %e, "iceoryx2's process-wide config not set");
                false
            }
        })
    }

    fn load_process_wide(&self) -> Result<(), String> {
        use std::io::Write;
        use std::os::fd::AsRawFd;
        use std::os::unix::fs::OpenOptionsExt;
        let text = toml::to_string(&self.config).map_err(|e| e.to_string())?;
        let mut f = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .mode(0o600)
            .custom_flags(libc::O_TMPFILE)
            .open(std::env::temp_dir())
            .map_err(|e| format!("O_TMPFILE in {}: {e}", std::env::temp_dir().display()))?;
        f.write_all(text.as_bytes()).map_err(|e| e.to_string())?;
        let path = format!("/proc/self/fd/{}", f.as_raw_fd());
        let path = FilePath::new(path.as_bytes()).map_err(|e| format!("{path}: {e:?}"))?;
        Config::setup_global_config_from_file(&path).map_err(|e| format!("{e:?}"))?;
        Ok(())
    }

    pub fn run_id(&self) -> &str {
        &self.run_id
    }
    pub fn prefix(&self) -> &str {
        &self.prefix
    }
    pub fn root(&self) -> &str {
        &self.root
    }
    pub fn config(&self) -> &Config {
        &self.config
    }
}

/// A run id, checked as the bus will use it (1–20 ASCII letters or digits), so a bad one is a
/// usage error (exit 2) before anything is created. A clap value parser.
pub fn parse_run_id(s: &str) -> Result<String, ConfigError> {
    BusConfig::for_run(s).map(|_| s.to_owned())
}
