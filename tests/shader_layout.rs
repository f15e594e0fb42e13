//! The Rust twins of the WGSL structs and constants the host shares with each shader,
//! checked against naga's reflection of the shaders as the crate compiles them (shared
//! includes in front): struct sizes, each field's offset, extent and scalar type, and
//! constant values. No adapter needed, so layout drift fails on any machine.
use fmgpu::gpu::layout::{constant_twins, shader_sources, struct_twins, ConstTwin, StructTwin};
use naga::proc::Layouter;
use naga::{AddressSpace, Expression, Handle, Literal, Module, ScalarKind, Type, TypeInner};

/// A shader parsed and laid out by naga.
struct Reflected {
    module: Module,
    layouter: Layouter,
}

fn reflect(name: &str, source: &str) -> Reflected {
    let module = naga::front::wgsl::parse_str(source)
        .unwrap_or_else(|e| panic!("{name}:\n{}", e.emit_to_string_with_path(source, name)));
    let mut layouter = Layouter::default();
    layouter
        .update(module.to_ctx())
        .unwrap_or_else(|e| panic!("{name}: layout: {e}"));
    Reflected { module, layouter }
}

fn source_of(shader: &str) -> &'static str {
    shader_sources()
        .into_iter()
        .find(|s| s.name == shader)
        .unwrap_or_else(|| panic!("a twin names shader {shader}, which the crate does not compile"))
        .source
}

/// The scalar kind a Rust field's type is made of (`u32`, `i32`, `f32`, or arrays of them).
fn rust_kind(ty: &str) -> Option<ScalarKind> {
    let elem = match ty.strip_prefix('[') {
        Some(array) => array.split(';').next().unwrap_or(""),
        None => ty,
    };
    match elem.trim() {
        "u32" => Some(ScalarKind::Uint),
        "i32" => Some(ScalarKind::Sint),
        "f32" => Some(ScalarKind::Float),
        _ => None,
    }
}

/// The scalar kind of a WGSL type (scalars, vectors and arrays of them).
fn wgsl_kind(module: &Module, ty: Handle<Type>) -> Option<ScalarKind> {
    match &module.types[ty].inner {
        TypeInner::Scalar(s) => Some(s.kind),
        TypeInner::Vector { scalar, .. } => Some(scalar.kind),
        TypeInner::Array { base, .. } => wgsl_kind(module, *base),
        _ => None,
    }
}

/// Every disagreement between `twin` and the WGSL struct of its name.
fn struct_mismatches(r: &Reflected, twin: &StructTwin) -> Vec<String> {
    let what = format!("{} {}", twin.shader, twin.name);
    let found = r
        .module
        .types
        .iter()
        .find(|(_, t)| t.name.as_deref() == Some(twin.name));
    let Some((_, ty)) = found else {
        return vec![format!("{what}: no such struct in the shader")];
    };
    let TypeInner::Struct { members, span } = &ty.inner else {
        return vec![format!("{what}: not a struct in the shader")];
    };
    let mut errors = Vec::new();
    if *span as usize != twin.size {
        errors.push(format!(
            "{what}: WGSL size {span} bytes, Rust size {}",
            twin.size
        ));
    }
    // The Rust fields, padding included, must cover the struct byte for byte.
    let mut at = 0;
    for f in &twin.fields {
        if f.offset != at {
            errors.push(format!(
                "{what}.{}: at byte {}, expected {at} (a field missing from the twin list?)",
                f.rust, f.offset
            ));
        }
        at = f.offset + f.size;
    }
    if at != twin.size {
        errors.push(format!(
            "{what}: the listed fields end at byte {at}, the struct at {}",
            twin.size
        ));
    }
    for f in &twin.fields {
        let end = f.offset + f.size;
        let inside: Vec<_> = members
            .iter()
            .filter(|m| (f.offset..end).contains(&(m.offset as usize)))
            .collect();
        let names: Vec<&str> = inside
            .iter()
            .map(|m| m.name.as_deref().unwrap_or(""))
            .collect();
        if f.wgsl.is_empty() {
            if let Some(n) = names.iter().find(|n| !n.starts_with('_')) {
                errors.push(format!(
                    "{what}.{}: Rust padding (bytes {}..{end}) holds WGSL member {n}",
                    f.rust, f.offset
                ));
            }
            continue;
        }
        if names != f.wgsl {
            errors.push(format!(
                "{what}.{}: bytes {}..{end} hold WGSL members {names:?}, expected {:?}",
                f.rust, f.offset, f.wgsl
            ));
            continue;
        }
        let (first, last) = (inside[0], inside[inside.len() - 1]);
        let wgsl_end = last.offset as usize + r.layouter[last.ty].size as usize;
        if first.offset as usize != f.offset || wgsl_end != end {
            errors.push(format!(
                "{what}.{}: WGSL bytes {}..{wgsl_end}, Rust bytes {}..{end}",
                f.rust, first.offset, f.offset
            ));
        }
        for m in &inside {
            let (w, rk) = (wgsl_kind(&r.module, m.ty), rust_kind(f.ty));
            if w.is_none() || w != rk {
                errors.push(format!(
                    "{what}.{}: WGSL member {} is {w:?}, the Rust field is {} ({rk:?})",
                    f.rust,
                    m.name.as_deref().unwrap_or("?"),
                    f.ty
                ));
            }
        }
    }
    errors
}

/// The structs a shader exchanges with the host: the types of its uniform and storage
/// variables, and the element types of its arrays there.
fn host_structs(module: &Module) -> Vec<String> {
    let mut out = Vec::new();
    for (_, g) in module.global_variables.iter() {
        if !matches!(
            g.space,
            AddressSpace::Uniform | AddressSpace::Storage { .. }
        ) {
            continue;
        }
        let mut ty = g.ty;
        while let TypeInner::Array { base, .. } = module.types[ty].inner {
            ty = base;
        }
        if let (TypeInner::Struct { .. }, Some(name)) =
            (&module.types[ty].inner, &module.types[ty].name)
        {
            out.push(name.clone());
        }
    }
    out.sort();
    out.dedup();
    out
}

fn literal_value(l: Literal) -> Option<f64> {
    Some(match l {
        Literal::U32(v) => v as f64,
        Literal::I32(v) => v as f64,
        Literal::F32(v) => v as f64,
        Literal::AbstractInt(v) => v as f64,
        Literal::AbstractFloat(v) => v,
        _ => return None,
    })
}

/// The value of WGSL `const NAME` (an evaluated literal).
fn constant_value(module: &Module, name: &str) -> Option<f64> {
    let (_, c) = module
        .constants
        .iter()
        .find(|(_, c)| c.name.as_deref() == Some(name))?;
    match module.global_expressions[c.init] {
        Expression::Literal(l) => literal_value(l),
        _ => None,
    }
}

/// The default of WGSL `override NAME`.
fn override_default(module: &Module, name: &str) -> Option<f64> {
    let (_, o) = module
        .overrides
        .iter()
        .find(|(_, o)| o.name.as_deref() == Some(name))?;
    match module.global_expressions[o.init?] {
        Expression::Literal(l) => literal_value(l),
        _ => None,
    }
}

fn constant_mismatch(r: &Reflected, c: &ConstTwin) -> Option<String> {
    match constant_value(&r.module, c.wgsl) {
        Some(v) if v == c.value => None,
        Some(v) => Some(format!(
            "{} const {} = {v}, but the host's {} = {}",
            c.shader, c.wgsl, c.rust, c.value
        )),
        None => Some(format!(
            "{}: no const {} with a literal value (the host's {} = {})",
            c.shader, c.wgsl, c.rust, c.value
        )),
    }
}

#[test]
fn every_struct_twin_matches_naga() {
    let twins = struct_twins();
    let mut errors = Vec::new();
    for shader in shader_sources() {
        let r = reflect(shader.name, shader.source);
        let mine: Vec<&StructTwin> = twins.iter().filter(|t| t.shader == shader.name).collect();
        for t in &mine {
            errors.extend(struct_mismatches(&r, t));
        }
        // Every struct the shader exchanges with the host has a twin.
        for name in host_structs(&r.module) {
            if !mine.iter().any(|t| t.name == name) {
                errors.push(format!(
                    "{}: struct {name} is bound but has no Rust twin",
                    shader.name
                ));
            }
        }
    }
    for t in &twins {
        source_of(t.shader);
    }
    assert!(errors.is_empty(), "layout drift:\n{}", errors.join("\n"));
    // Every kernel's shared structs are listed: dtw and dtw_bounds 3 each (the shared
    // include), dtw_path 3, features 2, class_stats 2, knn 1.
    assert_eq!(twins.len(), 14, "{twins:#?}");
}

#[test]
fn every_constant_twin_matches_naga() {
    let mut errors = Vec::new();
    for shader in shader_sources() {
        let r = reflect(shader.name, shader.source);
        for c in constant_twins().iter().filter(|c| c.shader == shader.name) {
            errors.extend(constant_mismatch(&r, c));
        }
    }
    assert!(errors.is_empty(), "constant drift:\n{}", errors.join("\n"));
    assert!(constant_twins().len() >= 17, "{:#?}", constant_twins());
}

#[test]
fn constants_shared_with_other_modules_match() {
    // Twins whose Rust side lives outside the GPU backend.
    let features = reflect("features.wgsl", source_of("features.wgsl"));
    assert_eq!(
        constant_value(&features.module, "SMALL_ANGLE"),
        Some(fmgpu::cpu::features::SMALL_ANGLE as f64)
    );
    let stats = reflect("class_stats.wgsl", source_of("class_stats.wgsl"));
    assert_eq!(
        override_default(&stats.module, "STATS_WG"),
        Some(fmgpu::engine::STATS_LANES as f64)
    );
}

/// The twins of `shader`'s struct `name`.
fn twin(shader: &str, name: &str) -> StructTwin {
    struct_twins()
        .into_iter()
        .find(|t| t.shader == shader && t.name == name)
        .unwrap_or_else(|| panic!("no twin {shader} {name}"))
}

#[test]
fn drift_on_either_side_is_caught() {
    let dtw = source_of("dtw.wgsl");
    let r = reflect("dtw.wgsl", dtw);
    let params = twin("dtw.wgsl", "DtwParams");
    assert_eq!(struct_mismatches(&r, &params), Vec::<String>::new());

    // Rust side: a field of the wrong signedness, a field left out of the list, a shifted
    // field.
    let mut t = params.clone();
    let band = t.fields.iter_mut().find(|f| f.rust == "band").unwrap();
    band.ty = "u32";
    let e = struct_mismatches(&r, &t);
    assert!(
        e.len() == 1 && e[0].contains("band") && e[0].contains("Sint"),
        "{e:?}"
    );
    let mut t = params.clone();
    t.fields.retain(|f| f.rust != "q0");
    let e = struct_mismatches(&r, &t);
    assert!(
        e.iter().any(|m| m.contains("missing from the twin list")),
        "{e:?}"
    );
    let mut t = twin("dtw.wgsl", "BlockInfo");
    t.fields[1].offset += 4;
    assert!(!struct_mismatches(&r, &t).is_empty());

    // WGSL side: two fields swapped, a padding member dropped (the struct shrinks), a
    // constant changed.
    let swapped = dtw.replacen(
        "    min_len: u32,        // shortest real reference of the block\n    max_len: u32,",
        "    max_len: u32,\n    min_len: u32,",
        1,
    );
    assert_ne!(swapped, dtw);
    let e = struct_mismatches(
        &reflect("swapped", &swapped),
        &twin("dtw.wgsl", "BlockInfo"),
    );
    assert!(e.iter().any(|m| m.contains("min_len")), "{e:?}");
    let shrunk = dtw.replacen(
        "    probe: u32,          // trip count of the probe loop (2)\n    _pad0: u32,\n",
        "    probe: u32,\n",
        1,
    );
    assert_ne!(shrunk, dtw);
    let e = struct_mismatches(&reflect("shrunk", &shrunk), &params);
    assert!(
        e.iter()
            .any(|m| m.contains("WGSL size 60 bytes, Rust size 64")),
        "{e:?}"
    );
    let changed = dtw.replacen(
        "const TILE_HEADER: u32 = 4u;",
        "const TILE_HEADER: u32 = 5u;",
        1,
    );
    assert_ne!(changed, dtw);
    let tile_header = constant_twins()
        .into_iter()
        .find(|c| c.shader == "dtw.wgsl" && c.wgsl == "TILE_HEADER")
        .unwrap();
    let e = constant_mismatch(&reflect("changed", &changed), &tile_header);
    assert!(e.is_some_and(|m| m.contains("= 5")));
}
