//! Shared-memory throughput (`cargo bench --bench ipc [-- --json]`): `forage-sim bench --ipc`
//! at N = 16, 64 and 256, in lock-step and split in two, each beside the in-process step.
//!
//! Two processes cannot live inside a criterion closure, so this target is a plain program:
//! it builds the release `forage-sim` and runs its benchmark, whose table (or JSON lines,
//! `shared/DESIGN.md` §6 `step` and `ipc`) is the output.

use std::process::Command;

fn main() {
    // `cargo bench` passes `--bench`; the rest is ours.
    let json = std::env::args().any(|a| a == "--json");
    let seconds = std::env::var("FORAGE_BENCH_SECONDS").unwrap_or_else(|_| "3".into());
    let sim = escargot::CargoBuild::new()
        .bin("forage-sim")
        .release()
        .run()
        .expect("building forage-sim");
    for split in ["1", "2"] {
        let mut cmd = Command::new(sim.path());
        cmd.args([
            "bench",
            "--ipc",
            "--envs",
            "16,64,256",
            "--seconds",
            &seconds,
        ])
        .args(["--split", split]);
        if json {
            cmd.arg("--json");
        }
        let status = cmd.status().expect("running forage-sim bench --ipc");
        assert!(status.success(), "forage-sim bench --ipc failed: {status}");
    }
}
