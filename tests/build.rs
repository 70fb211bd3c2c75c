//! `cfg(nef_data)` when `NEF_DATA` is set: the real-data tests run, else they show as ignored.

fn main() {
    println!("cargo::rustc-check-cfg=cfg(nef_data)");
    println!("cargo::rerun-if-env-changed=NEF_DATA");
    if std::env::var_os("NEF_DATA").is_some() {
        println!("cargo::rustc-cfg=nef_data");
    }
}
