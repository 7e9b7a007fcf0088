//! Compiles `native/ops.cpp` (ATen operators tch does not bind, see that file) against the same
//! libtorch as torch-sys: its headers next to the library folder torch-sys reports
//! (`DEP_TCH_LIBTORCH_LIB`), or under `LIBTORCH`, with the C++ ABI of `LIBTORCH_CXX11_ABI`
//! (default 1, that of the pinned wheel, as in torch-sys).

use std::path::PathBuf;

fn main() {
    println!("cargo:rerun-if-changed=native/ops.cpp");
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    println!("cargo:rerun-if-env-changed=LIBTORCH_CXX11_ABI");
    let root = std::env::var_os("DEP_TCH_LIBTORCH_LIB")
        .map(|lib| PathBuf::from(lib).join(".."))
        .or_else(|| std::env::var_os("LIBTORCH").map(PathBuf::from));
    let Some(root) = root else {
        fail("neither torch-sys (DEP_TCH_LIBTORCH_LIB) nor LIBTORCH names libtorch".to_owned())
    };
    let include = root.join("include");
    if !include.join("ATen").join("ATen.h").exists() {
        fail(format!("{} has no ATen/ATen.h (libtorch's headers)", include.display()))
    }
    let abi = std::env::var("LIBTORCH_CXX11_ABI").unwrap_or_else(|_| "1".to_owned());
    cc::Build::new()
        .cpp(true)
        .pic(true)
        .warnings(false)
        // The untied bias's loops rely on the compiler's vectorisation in every profile.
        .opt_level(3)
        .include(&include)
        .flag("-std=c++20")
        .flag(format!("-D_GLIBCXX_USE_CXX11_ABI={abi}"))
        .flag("-DGLOG_USE_GLOG_EXPORT")
        .file("native/ops.cpp")
        .compile("rh_nets_ops");
}

fn fail(why: String) -> ! {
    eprintln!("rh-nets build: {why}; run scripts/setup-torch.sh");
    std::process::exit(1)
}
