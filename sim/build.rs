//! Builds the libsumo shim (`cpp/libsumo_shim.cpp`) against the eclipse-sumo
//! wheel and links `libsumocpp.so` with an rpath.
//!
//! The wheel is found in this order:
//! 1. `$SUMO_HOME` (`include/libsumo/libsumo.h` and `lib64/libsumocpp.so`,
//!    or `lib/`),
//! 2. the project virtualenv's `lib/python3*/site-packages/sumo`, where the
//!    virtualenv is `$DESTINE_VENV` if set (and then only that one), else the
//!    workspace's `.venv` (what `make setup` creates).
//!
//! Without a wheel (or with `DESTINE_NO_LIBSUMO=1`) nothing is compiled or
//! linked: a `cargo:warning` says how to get it, and the cfg
//! `destine_no_libsumo` turns the libsumo backend into a stub whose launch
//! answers the same. The build never fails with a link error for lack of
//! SUMO. While no wheel is found, the script watches the paths where one
//! would appear, so `make setup` followed by a build picks it up.
//!
//! The package's own tests and examples get the rpath from here; a binary of
//! another package links the shim through this crate and needs the rpath
//! too: this script exports it as `DEP_SUMOCPP_LIB64` (the `links` key), and
//! the workspace's root `build.rs` passes it on.

use std::env;
use std::path::{Path, PathBuf};

/// An eclipse-sumo installation with the C++ API.
struct Wheel {
    include: PathBuf,
    lib: PathBuf,
}

fn wheel_at(home: &Path) -> Option<Wheel> {
    let include = home.join("include");
    if !include.join("libsumo").join("libsumo.h").is_file() {
        return None;
    }
    ["lib64", "lib"]
        .iter()
        .map(|d| home.join(d))
        .find(|lib| lib.join("libsumocpp.so").is_file())
        .map(|lib| Wheel { include, lib })
}

/// `<venv>/lib/python3*/site-packages/sumo`, the first one with a wheel.
fn venv_wheel(venv: &Path) -> Option<Wheel> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(venv.join("lib"))
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("python3"))
        })
        .collect();
    dirs.sort();
    dirs.into_iter()
        .find_map(|d| wheel_at(&d.join("site-packages").join("sumo")))
}

fn main() {
    println!("cargo::rustc-check-cfg=cfg(destine_no_libsumo)");
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=cpp/libsumo_shim.h");
    println!("cargo:rerun-if-changed=cpp/libsumo_shim.cpp");
    for var in ["SUMO_HOME", "DESTINE_VENV", "DESTINE_NO_LIBSUMO"] {
        println!("cargo:rerun-if-env-changed={var}");
    }

    let manifest = PathBuf::from(env::var_os("CARGO_MANIFEST_DIR").unwrap_or_default());
    let workspace = manifest.parent().map(Path::to_path_buf).unwrap_or_default();
    let venv = env::var_os("DESTINE_VENV")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace.join(".venv"));
    let sumo_home = env::var_os("SUMO_HOME").map(PathBuf::from);

    if env::var_os("DESTINE_NO_LIBSUMO").is_some_and(|v| !v.is_empty() && v != "0") {
        stub("DESTINE_NO_LIBSUMO is set", "unset DESTINE_NO_LIBSUMO");
        return;
    }

    let found = sumo_home
        .as_deref()
        .and_then(wheel_at)
        .or_else(|| venv_wheel(&venv));
    let Some(wheel) = found else {
        let mut looked = Vec::new();
        if let Some(h) = &sumo_home {
            looked.push(format!("$SUMO_HOME={}", h.display()));
            watch(&h.join("include").join("libsumo").join("libsumo.h"));
        }
        looked.push(format!(
            "{}/lib/python3*/site-packages/sumo",
            venv.display()
        ));
        // `make setup` touches this stamp when the venv is complete.
        watch(&venv.join(".installed"));
        stub(
            &format!("no eclipse-sumo wheel found at {}", looked.join(" or ")),
            "run `make setup` (eclipse-sumo 1.28.0 into .venv) or set SUMO_HOME",
        );
        return;
    };

    watch(&wheel.include.join("libsumo").join("libsumo.h"));
    watch(&wheel.lib.join("libsumocpp.so"));

    cc::Build::new()
        .cpp(true)
        .std("c++17")
        .file(manifest.join("cpp").join("libsumo_shim.cpp"))
        .include(manifest.join("cpp"))
        .include(&wheel.include)
        .warnings(true)
        .extra_warnings(true)
        .compile("destine_libsumo_shim");

    let lib = wheel.lib.display();
    println!("cargo:rustc-link-search=native={lib}");
    println!("cargo:rustc-link-lib=dylib=sumocpp");
    println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    // For dependents' build scripts: DEP_SUMOCPP_LIB64.
    println!("cargo:lib64={lib}");
}

fn watch(path: &Path) {
    println!("cargo:rerun-if-changed={}", path.display());
}

/// Build without libsumo: the backend's launch explains why.
fn stub(why: &str, fix: &str) {
    println!("cargo:rustc-cfg=destine_no_libsumo");
    println!("cargo:rustc-env=DESTINE_LIBSUMO_MISSING={why}");
    println!(
        "cargo:warning=destine-sim: the libsumo backend is not built ({why}); {fix}, or use --backend traci"
    );
}
