//! Shared helpers of the tests that run the `fmgpu` binary (on the CPU backend): the
//! command, the bundled dataset's paths, a fresh work folder, and the output as text.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// `fmgpu --backend cpu ARGS...`, not yet run.
pub fn fmgpu_cmd(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_fmgpu"));
    c.args(["--backend", "cpu"]).args(args);
    c
}

pub fn fmgpu(args: &[&str]) -> Output {
    fmgpu_cmd(args).output().expect("run fmgpu")
}

/// A path inside the bundled `datasets_mini`.
pub fn mini_path(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("datasets_mini")
        .join(rel)
}

/// [`mini_path`] as an argument.
pub fn mini(rel: &str) -> String {
    mini_path(rel).to_string_lossy().into_owned()
}

/// An empty folder of this test process, `fmgpu-GROUP-NAME-PID` in the temp folder.
pub fn temp_dir(group: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fmgpu-{group}-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Standard output then standard error.
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

pub fn code(o: &Output) -> Option<i32> {
    o.status.code()
}
