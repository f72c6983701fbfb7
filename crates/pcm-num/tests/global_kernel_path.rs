//! The process-wide kernel switch: `set_kernel_path` and `PCM_NUM_FORCE_FALLBACK`.
//!
//! In its own test binary (own process), and the environment variable in a child process of
//! it, because the setting is global: a test flipping it beside the comparison tests would
//! change their paths under them.

use pcm_num::{kernel_path, set_kernel_path, with_kernel_path, KernelPath};
use std::process::Command;

/// The path `Auto` gives on this CPU.
fn best() -> &'static str {
    with_kernel_path(KernelPath::Auto, kernel_path)
}

#[test]
fn set_kernel_path_applies_to_all_threads_without_an_override() {
    let before = kernel_path();
    set_kernel_path(KernelPath::Fallback);
    assert_eq!(kernel_path(), "fallback");
    assert_eq!(std::thread::spawn(kernel_path).join().unwrap(), "fallback");
    // A thread override still wins.
    assert_eq!(best(), with_kernel_path(KernelPath::Auto, kernel_path));
    set_kernel_path(KernelPath::Auto);
    assert_eq!(kernel_path(), best());
    assert_eq!(std::thread::spawn(kernel_path).join().unwrap(), best());
    // Leave the setting as found (it came from the environment, or was the default).
    set_kernel_path(if before == "fallback" {
        KernelPath::Fallback
    } else {
        KernelPath::Auto
    });
}

/// Runs this test binary's `env_child` test in a child process with the given environment.
fn child(force: Option<&str>, expect: &str) {
    let mut cmd = Command::new(std::env::current_exe().unwrap());
    cmd.args(["--exact", "env_child", "--test-threads=1", "--nocapture"])
        .env("PCM_NUM_TEST_EXPECT_PATH", expect);
    match force {
        Some(v) => cmd.env("PCM_NUM_FORCE_FALLBACK", v),
        None => cmd.env_remove("PCM_NUM_FORCE_FALLBACK"),
    };
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "child (PCM_NUM_FORCE_FALLBACK={force:?}) failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    // The child did run the test (not zero tests through a mistyped filter).
    assert!(String::from_utf8_lossy(&out.stdout).contains("1 passed"));
}

#[test]
fn force_fallback_environment_variable() {
    child(Some("1"), "fallback");
    child(Some("0"), best());
    child(Some(""), best());
    child(None, best());
}

/// The child side of [`force_fallback_environment_variable`]: checks the path the
/// environment gave, then that `set_kernel_path` overrides it (a no-op when run directly).
#[test]
fn env_child() {
    let Ok(expect) = std::env::var("PCM_NUM_TEST_EXPECT_PATH") else {
        return;
    };
    assert_eq!(kernel_path(), expect);
    let mut x = [0.5f32; 33];
    pcm_num::sigmoid_inplace(&mut x);
    assert_eq!(kernel_path(), expect);
    set_kernel_path(KernelPath::Auto);
    assert_eq!(kernel_path(), best());
}
