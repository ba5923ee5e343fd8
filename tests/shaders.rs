//! Every WGSL program parses and validates with naga (the naga wgpu 30.0.2 uses), and every file
//! in `shaders/` belongs to a program: a broken shader fails here, on any machine, without an
//! adapter.

use dynibl::gpu::shaders::PROGRAMS;
use std::collections::BTreeSet;

#[test]
fn every_program_validates() {
    for program in PROGRAMS {
        let source = program.source();
        let module = naga::front::wgsl::parse_str(&source).unwrap_or_else(|e| {
            panic!("{}: {}", program.name, e.emit_to_string(&source));
        });
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::empty(),
        )
        .validate(&module)
        .unwrap_or_else(|e| panic!("{}: {}", program.name, e.emit_to_string(&source)));
    }
}

#[test]
fn every_shader_file_is_in_a_program_and_embedded_verbatim() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let on_disk: BTreeSet<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.ends_with(".wgsl"))
        .collect();
    assert!(!on_disk.is_empty());
    let mut used = BTreeSet::new();
    for program in PROGRAMS {
        for (name, text) in program.files {
            let disk = std::fs::read_to_string(dir.join(name)).unwrap();
            assert_eq!(&disk, text, "{name} is stale: rebuild");
            used.insert(name.to_string());
        }
    }
    let unused: Vec<_> = on_disk.difference(&used).collect();
    assert!(
        unused.is_empty(),
        "shaders in no program (never validated): {unused:?}"
    );
}
