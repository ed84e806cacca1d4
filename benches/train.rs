//! Trainer speed (`cargo bench --bench train [-- --json]`): `forage-train bench --e2e`, the
//! forward of a batch of 64 and the train step of a batch of 128 for each model, and one PPO
//! update end to end. A plain program: it builds the release `forage-train` and runs it.

use std::process::Command;

fn main() {
    let json = std::env::args().any(|a| a == "--json");
    let train = escargot::CargoBuild::new()
        .bin("forage-train")
        .release()
        .run()
        .expect("building forage-train");
    let mut cmd = Command::new(train.path());
    cmd.args(["bench", "--e2e"]);
    if json {
        cmd.arg("--json");
    }
    let status = cmd.status().expect("running forage-train bench");
    assert!(status.success(), "forage-train bench failed: {status}");
}
