//! Where tests and benchmarks find the project's shared recordings and models.
//!
//! The folder is `$PICKCELL_SHARED` when set, else `../shared` beside the workspace. Under CI
//! (`CI` set to anything but `false`/`0`) a missing folder is an error, so a CI run cannot pass
//! by skipping; elsewhere the caller is told to skip, and says so plainly.

use std::path::PathBuf;

/// The shared folder, or `None` (with a message on stderr) when it is missing outside CI.
///
/// # Panics
/// Under CI when the folder is missing: this is for tests and benchmarks, where a missing
/// data set must fail the run.
pub fn shared_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("PICKCELL_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("..")
                .join("..")
                .join("..")
                .join("shared")
        });
    if dir.join("data").is_dir() {
        return Some(dir);
    }
    let ci = std::env::var("CI")
        .map(|v| v != "false" && v != "0")
        .unwrap_or(false);
    if ci {
        panic!(
            "shared data folder {} is missing (set PICKCELL_SHARED); CI must not skip",
            dir.display()
        );
    }
    say_skipped(&format!(
        "shared data folder {} not found (set PICKCELL_SHARED to run these tests)",
        dir.display()
    ));
    None
}

/// Prints `SKIPPED: what` on the process's standard error directly, past the test harness's
/// output capture (which takes only `print!`/`eprint!`), so a plain `cargo test` shows it.
pub fn say_skipped(what: &str) {
    use std::io::Write;
    // Nothing useful can be done when stderr itself is gone.
    let _ = writeln!(std::io::stderr().lock(), "SKIPPED: {what}");
}

/// A path inside the shared folder, or `None` when the folder is missing (see [`shared_dir`]).
pub fn shared_path(relative: &str) -> Option<PathBuf> {
    shared_dir().map(|d| d.join(relative))
}
