//! Gives the learner's binaries, tests and benches an rpath to libtorch, and compiles the one
//! C++ call tch does not bind (`cpp/matmul_precision.cpp`) against libtorch's headers.
//!
//! torch-sys links `libtorch_cpu.so` but emits no rpath, so without this every binary would need
//! `LD_LIBRARY_PATH`. `rustc-link-arg` from a build script applies only to this package's own
//! targets, which is exactly what links tch here.

use std::path::PathBuf;

fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=cpp/matmul_precision.cpp");
    println!("cargo:rerun-if-env-changed=LIBTORCH_CXX11_ABI");
    let Some(raw) = std::env::var_os("LIBTORCH") else {
        fail("LIBTORCH is not set (the workspace's .cargo/config.toml sets it to .libtorch)");
    };
    let raw = PathBuf::from(raw);
    let canonical = match raw.canonicalize() {
        Ok(path) => path,
        Err(_) => fail(&format!(
            "libtorch not found at {}: run `make setup` (scripts/setup-libtorch.sh)",
            raw.display()
        )),
    };
    if !canonical.join("lib").join("libtorch_cpu.so").is_file() {
        fail(&format!(
            "libtorch not found at {}: run `make setup` (scripts/setup-libtorch.sh)",
            canonical.display()
        ));
    }
    println!(
        "cargo:rustc-link-arg=-Wl,-rpath,{}",
        canonical.join("lib").display()
    );
    // The same ABI switch and default as torch-sys (PyPI wheels use the C++11 ABI).
    let abi = std::env::var("LIBTORCH_CXX11_ABI").unwrap_or_else(|_| "1".to_owned());
    cc::Build::new()
        .cpp(true)
        .file("cpp/matmul_precision.cpp")
        .include(canonical.join("include"))
        .flag("-std=c++20")
        .define("_GLIBCXX_USE_CXX11_ABI", abi.as_str())
        .warnings(false)
        .compile("mpcnav_matmul_precision");
}

fn fail(message: &str) -> ! {
    eprintln!("error: {message}");
    println!("cargo:warning={message}");
    std::process::exit(1);
}
