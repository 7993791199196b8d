//! Generates the Rust code for sightline's own MAVLink messages from `crates/mavlink/definitions/sightline.xml`.
//!
//! Only the messages and enums defined in `sightline.xml` itself are generated: the dialect's
//! `<include>`s (ardupilotmega.xml and its includes) are stripped before running
//! mavlink-bindgen, because the standard messages come precompiled from the mavlink crate's
//! `dialect-ardupilotmega` feature. Generating all of ardupilotmega into this crate would put
//! 2.1 MB of generated code into sightline: measured +7 s CPU (~30 s wall on the shared machine)
//! on every incremental rebuild, against 0.1 s for this split (figures in `src/mav/mod.rs`). `src/mav/dialect.rs` joins both halves into one message enum.

use std::env;
use std::fs;
use std::path::PathBuf;

fn main() {
    let manifest_dir =
        PathBuf::from(env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    let xml_path = manifest_dir.join("definitions").join("sightline.xml");
    println!("cargo:rerun-if-changed={}", xml_path.display());
    println!("cargo:rerun-if-changed=build.rs");
    // The generated code carries `cfg(feature = "serde" | "arbitrary" | "ts-rs")` attributes meant
    // for the mavlink crate; declare them so rustc's check-cfg does not warn (they stay disabled).
    println!("cargo::rustc-check-cfg=cfg(feature, values(\"serde\", \"arbitrary\", \"ts-rs\"))");

    let xml = fs::read_to_string(&xml_path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", xml_path.display()));
    // Drop the include lines (and only those) so bindgen sees our own definitions alone.
    let own_only: String = xml
        .lines()
        .filter(|line| !line.trim_start().starts_with("<include>"))
        .map(|line| format!("{line}\n"))
        .collect();
    assert!(
        own_only.contains("LANDMARK_OBSERVATION"),
        "definitions/sightline.xml lost its LANDMARK_OBSERVATION message"
    );

    let out_dir = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let xml_dir = out_dir.join("xml");
    let gen_dir = out_dir.join("generated");
    fs::create_dir_all(&xml_dir).expect("create OUT_DIR/xml");
    fs::create_dir_all(&gen_dir).expect("create OUT_DIR/generated");
    let stripped = xml_dir.join("sightline.xml");
    fs::write(&stripped, own_only).expect("write stripped dialect XML");

    let bindings = mavlink_bindgen::generate(
        mavlink_bindgen::XmlDefinitions::Files(vec![stripped]),
        &gen_dir,
    )
    .unwrap_or_else(|e| panic!("mavlink-bindgen failed on {}: {e}", xml_path.display()));

    // The generated module starts with inner attributes (`#![allow(...)]`), which `include!`
    // cannot take; the same allowances are put on the enclosing module in src/mav/dialect.rs.
    for binding in &bindings.bindings {
        let code = fs::read_to_string(&binding.rust_module).expect("read generated module");
        let code = strip_inner_attributes(&code);
        fs::write(gen_dir.join("sightline_dialect.rs"), code).expect("write generated module");
    }
}

/// Removes every `#![...]` / `# ! [...]` inner attribute from generated code.
fn strip_inner_attributes(code: &str) -> String {
    let bytes = code.as_bytes();
    let mut out = String::with_capacity(code.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'#' {
            // Look past whitespace for `!` then `[`.
            let mut j = i + 1;
            while j < bytes.len() && bytes[j].is_ascii_whitespace() {
                j += 1;
            }
            if j < bytes.len() && bytes[j] == b'!' {
                let mut k = j + 1;
                while k < bytes.len() && bytes[k].is_ascii_whitespace() {
                    k += 1;
                }
                if k < bytes.len() && bytes[k] == b'[' {
                    let mut depth = 0usize;
                    let mut m = k;
                    while m < bytes.len() {
                        match bytes[m] {
                            b'[' => depth += 1,
                            b']' => {
                                depth -= 1;
                                if depth == 0 {
                                    break;
                                }
                            }
                            _ => {}
                        }
                        m += 1;
                    }
                    i = m + 1;
                    continue;
                }
            }
        }
        let ch = code[i..].chars().next().expect("index on a char boundary");
        out.push(ch);
        i += ch.len_utf8();
    }
    out
}
