//! Build script: the git commit for `quadctl --version` (QUAD_GIT_COMMIT).
//! Without git or outside a repository (a source tarball, `cargo install`
//! from a package) the version says so instead of failing the build.

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    let s = String::from_utf8(out.stdout).ok()?.trim().to_string();
    (out.status.success() && !s.is_empty()).then_some(s)
}

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=QUAD_GIT_COMMIT");
    let given = std::env::var("QUAD_GIT_COMMIT")
        .ok()
        .filter(|s| !s.is_empty());
    // Debug builds do not follow HEAD: a new commit would rebuild the whole
    // library each time (minutes on a 2-core machine). Release builds (the
    // package, `cargo run --release`) name the commit.
    if given.is_none() && std::env::var("PROFILE").as_deref() == Ok("debug") {
        println!("cargo:rustc-env=QUAD_GIT_COMMIT=none (debug build; release builds name it)");
        return;
    }
    let commit = given
        .or_else(|| git(&["rev-parse", "--short=12", "HEAD"]))
        .unwrap_or_else(|| "unknown (built without git)".to_string());
    // Rebuild when HEAD moves: HEAD itself, the branch it points at, packed refs.
    let mut watch = vec!["HEAD".to_string(), "packed-refs".to_string()];
    if let Some(r) = git(&["symbolic-ref", "-q", "HEAD"]) {
        watch.push(r);
    }
    for w in watch {
        if let Some(p) = git(&["rev-parse", "--path-format=absolute", "--git-path", &w]) {
            if std::path::Path::new(&p).exists() {
                println!("cargo:rerun-if-changed={p}");
            }
        }
    }
    println!("cargo:rustc-env=QUAD_GIT_COMMIT={commit}");
}
