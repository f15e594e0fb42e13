//! Every shader the crate compiles (the WGSL files under shaders/, shared includes in
//! front) must parse and validate with naga, with no adapter needed; a broken shader must
//! fail with naga's diagnostic.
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
    // As the crate compiles them: shared includes in front.
    let sources = fmgpu::gpu::layout::shader_sources();
    for s in &sources {
        if let Err(diag) = validate(s.source, s.name) {
            panic!("{} does not validate:\n{diag}", s.name);
        }
    }
    // Every kernel under shaders/ is compiled in, and every file under shaders/shared/ is
    // included by one of them; a file left out would otherwise pass silently.
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let wgsl_in = |dir: &Path| -> Vec<std::path::PathBuf> {
        let mut out: Vec<_> = std::fs::read_dir(dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .map(|e| e.expect("readable entry").path())
            .filter(|p| p.extension().is_some_and(|e| e == "wgsl"))
            .collect();
        out.sort();
        out
    };
    let kernels = wgsl_in(&dir);
    assert_eq!(kernels.len(), 6, "{kernels:?}");
    for path in &kernels {
        let name = path.file_name().unwrap_or_default().to_string_lossy();
        let text = std::fs::read_to_string(path).expect("readable shader");
        assert!(
            sources
                .iter()
                .any(|s| s.name == name && s.source.ends_with(&text)),
            "{name} is not compiled in as written"
        );
    }
    let shared = wgsl_in(&dir.join("shared"));
    assert!(!shared.is_empty());
    for path in &shared {
        let text = std::fs::read_to_string(path).expect("readable shader");
        assert!(
            sources.iter().any(|s| s.source.starts_with(&text)),
            "{} is included by no shader",
            path.display()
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
