//! What the test files that run the `lunar` binary share: running it in a folder, and a fresh
//! folder per test (named after the test file and the test, and this process, so parallel test
//! binaries never share one).

use std::path::{Path, PathBuf};
use std::process::Command;

/// Runs `lunar ARGS` in `dir`: whether it succeeded, and its stdout then stderr.
pub fn lunar(dir: &Path, args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_lunar")).args(args).current_dir(dir).output().unwrap();
    (out.status.success(), format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)))
}

/// An empty folder `lunar-<file>-<name>-<pid>` under the system's temporary folder.
pub fn scratch(file: &str, name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("lunar-{file}-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
