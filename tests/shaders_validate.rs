//! Every WGSL file under shaders/ must parse and validate with naga, with no adapter
//! needed; a broken shader must fail with naga's diagnostic.
use std::path::Path;

fn validate(source: &str, path: &str) -> Result<(), String> {
    let module = naga::front::wgsl::parse_str(source)
        .map_err(|e| e.emit_to_string_with_path(source, path))?;
    let mut validator = naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::default(),
    );
    validator
        .validate(&module)
        .map_err(|e| e.emit_to_string_with_path(source, path))?;
    Ok(())
}

#[test]
fn every_shader_validates() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut names = Vec::new();
    for entry in std::fs::read_dir(&dir).expect("shaders/ exists") {
        let path = entry.expect("readable entry").path();
        if path.extension().is_some_and(|e| e == "wgsl") {
            let source = std::fs::read_to_string(&path).expect("readable shader");
            let shown = path.display().to_string();
            if let Err(diag) = validate(&source, &shown) {
                panic!("{shown} does not validate:\n{diag}");
            }
            names.push(
                path.file_name()
                    .unwrap_or_default()
                    .to_string_lossy()
                    .into_owned(),
            );
        }
    }
    names.sort();
    // The kernels the crate compiles in; a missing file would otherwise pass silently.
    for want in [
        "class_stats.wgsl",
        "dtw.wgsl",
        "dtw_bounds.wgsl",
        "dtw_path.wgsl",
        "features.wgsl",
        "knn.wgsl",
    ] {
        assert!(
            names.iter().any(|n| n == want),
            "{want} missing from {names:?}"
        );
    }
}

#[test]
fn a_type_error_fails_with_naga_diagnostic() {
    let broken = "@compute @workgroup_size(1)\nfn main() {\n    let x: u32 = 1.5;\n}\n";
    let err = validate(broken, "broken.wgsl").expect_err("a float literal is not a u32");
    assert!(
        err.contains("broken.wgsl"),
        "diagnostic names the file:\n{err}"
    );
    assert!(
        err.contains("let x: u32 = 1.5"),
        "diagnostic quotes the line:\n{err}"
    );
    assert!(
        err.contains("expected to be `u32`") && err.contains("AbstractFloat"),
        "diagnostic names both types:\n{err}"
    );
}

#[test]
fn an_unknown_identifier_fails_with_naga_diagnostic() {
    let broken = "@compute @workgroup_size(1)\nfn main() {\n    let y = undefined_thing + 1u;\n}\n";
    let err = validate(broken, "unknown.wgsl").expect_err("undefined identifier");
    assert!(
        err.contains("undefined_thing"),
        "diagnostic names the identifier:\n{err}"
    );
    assert!(
        err.contains("no definition in scope")
            || err.contains("unknown")
            || err.contains("not defined"),
        "{err}"
    );
}
