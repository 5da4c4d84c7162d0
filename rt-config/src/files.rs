//! Writing a file an operator names (a plot, a rendered view): the bytes go to a new sibling
//! file, created exclusively (a link planted there is never followed), synced, and renamed over
//! the name, so the name shows the old file or the whole new one, and a link at the name is
//! replaced, never written through.
//!
//! ```
//! let path = std::env::temp_dir().join(format!("eatr-files-doc-{}.txt", std::process::id()));
//! eatr_rt_config::files::write_output(&path, b"one").unwrap();
//! eatr_rt_config::files::write_output(&path, b"two").unwrap();
//! assert_eq!(std::fs::read(&path).unwrap(), b"two");
//! # std::fs::remove_file(&path).unwrap();
//! ```

use std::io::Write;
use std::path::{Path, PathBuf};

/// Writes `bytes` to `path` as the module docs say. Errors name the file.
pub fn write_output(path: &Path, bytes: &[u8]) -> Result<(), String> {
    let fail = |what: &str, e: std::io::Error| format!("cannot {what} {}: {e}", path.display());
    if path.is_dir() {
        return Err(format!(
            "{} is a directory: give a file name to write",
            path.display()
        ));
    }
    let name = path
        .file_name()
        .ok_or_else(|| format!("{} names no file", path.display()))?;
    let mut staging_name = std::ffi::OsString::from(".");
    staging_name.push(name);
    staging_name.push(format!(".{}.tmp", std::process::id()));
    let staging: PathBuf = path.with_file_name(staging_name);
    let written = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&staging)
        .and_then(|mut file| {
            file.write_all(bytes)?;
            file.sync_all()
        });
    if let Err(e) = written {
        let _ = std::fs::remove_file(&staging);
        return Err(fail("write", e));
    }
    std::fs::rename(&staging, path).map_err(|e| {
        let _ = std::fs::remove_file(&staging);
        fail("write", e)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_link_at_the_name_is_replaced_not_written_through() {
        let dir = std::env::temp_dir().join(format!("eatr-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let victim = dir.join("precious.txt");
        std::fs::write(&victim, "keep me").unwrap();
        let out = dir.join("plot.svg");
        std::os::unix::fs::symlink(&victim, &out).unwrap();
        write_output(&out, b"<svg/>").unwrap();
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "keep me");
        assert_eq!(std::fs::read(&out).unwrap(), b"<svg/>");
        assert!(!std::fs::symlink_metadata(&out)
            .unwrap()
            .file_type()
            .is_symlink());
        let err = write_output(&dir, b"x").unwrap_err();
        assert!(err.contains("is a directory"), "{err}");
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().flatten().collect();
        assert_eq!(names.len(), 2, "no staging file left behind");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
