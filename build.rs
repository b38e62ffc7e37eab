//! The `destine` binary links destine-sim's libsumo shim, which needs
//! SUMO's `libsumocpp.so` at run time: pass on the rpath that
//! `sim/build.rs` exports (`DEP_SUMOCPP_LIB64`; absent when destine-sim was
//! built without the wheel).

fn main() {
    println!("cargo:rerun-if-env-changed=DEP_SUMOCPP_LIB64");
    if let Some(lib) = std::env::var_os("DEP_SUMOCPP_LIB64") {
        println!(
            "cargo:rustc-link-arg=-Wl,-rpath,{}",
            std::path::Path::new(&lib).display()
        );
    }
}
