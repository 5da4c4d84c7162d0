//! Where eatr keeps what it creates or fetches once (initialised weights, the pretrained
//! encoders, the Python readers of `tools/fetch-python-tools.sh`), looked up the same way as
//! the fetch scripts do.

use std::path::{Path, PathBuf};

/// `configured`, else `$EATR_CACHE_DIR`, else `$XDG_CACHE_HOME/eatr`, else `~/.cache/eatr`,
/// else `/tmp/eatr-cache`.
pub fn cache_dir(configured: Option<&Path>) -> PathBuf {
    if let Some(dir) = configured {
        return dir.to_path_buf();
    }
    if let Some(dir) = env("EATR_CACHE_DIR") {
        return dir;
    }
    if let Some(dir) = env("XDG_CACHE_HOME") {
        return dir.join("eatr");
    }
    if let Some(home) = env("HOME") {
        return home.join(".cache").join("eatr");
    }
    std::env::temp_dir().join("eatr-cache")
}

/// Where `tools/fetch-python-tools.sh` puts its packages (`mcap`, `pyarrow`):
/// `$EATR_PYTHON_DIR`, else `python/` in [`cache_dir`].
pub fn python_tools_dir() -> PathBuf {
    env("EATR_PYTHON_DIR").unwrap_or_else(|| cache_dir(None).join("python"))
}

/// A set, non-empty environment variable as a path.
fn env(name: &str) -> Option<PathBuf> {
    std::env::var_os(name)
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
}
