//! `fmgpu info --json` names the adapter (llvmpipe on lavapipe) and the limits; with
//! `--backend cpu` it never touches wgpu.
mod common;

use std::process::Command;

fn info(args: &[&str]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_fmgpu"))
        .args(args)
        .output()
        .expect("runs fmgpu");
    assert!(
        out.status.success(),
        "fmgpu {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON on stdout")
}

#[test]
fn info_json_names_the_adapter() {
    let Some(gpu) = common::test_gpu() else {
        return;
    };
    let v = info(&["info", "--json", "--backend", "gpu"]);
    assert_eq!(v["backend"], "gpu");
    assert_eq!(v["adapter"]["name"], gpu.adapter().name.as_str());
    if gpu.adapter().device_type == "Cpu" {
        assert!(
            v["adapter"]["name"]
                .as_str()
                .unwrap_or("")
                .contains("llvmpipe"),
            "{v}"
        );
        assert_eq!(v["subgroup_max_size"], 8);
    }
    let limits = &v["limits"];
    for key in [
        "max_storage_buffer_binding_size",
        "max_buffer_size",
        "max_compute_workgroups_per_dimension",
    ] {
        assert!(limits[key].as_u64().unwrap_or(0) > 0, "{key} missing: {v}");
    }
    assert!(v["version"].as_str().is_some_and(|s| !s.is_empty()));
}

#[test]
fn info_on_the_cpu_backend() {
    let v = info(&["info", "--json", "--backend", "cpu"]);
    assert_eq!(v["backend"], "cpu");
    assert!(v["adapter"].is_null());
    assert_eq!(v["adapters_found"].as_array().map(|a| a.len()), Some(0));
}
