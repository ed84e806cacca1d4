//! The binaries as real processes: built once per test binary, killed when dropped.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The release binary `name` (`forage-sim`, `forage-train`), built if needed.
pub fn binary(name: &str) -> PathBuf {
    escargot::CargoBuild::new()
        .bin(name)
        .current_release()
        .run()
        .unwrap_or_else(|e| panic!("building {name}: {e}"))
        .path()
        .to_path_buf()
}

/// A child process, killed when dropped; the log it writes (if named) is removed with it
/// unless the test is failing, so a passing run leaves nothing in the temporary folder and a
/// failing one keeps the server's own account of what went wrong.
pub struct Killed(pub Child, Option<PathBuf>);

impl Killed {
    /// `child`, nothing to remove after it.
    pub fn new(child: Child) -> Self {
        Self(child, None)
    }

    /// `child`, whose `log` is removed with it when the test passes.
    pub fn logging_to(child: Child, log: PathBuf) -> Self {
        Self(child, Some(log))
    }
}

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
        if let Some(log) = &self.1 {
            if !std::thread::panicking() {
                let _ = std::fs::remove_file(log);
            }
        }
    }
}

/// Where a server of `run` writes its messages.
pub fn server_log(run: &str) -> PathBuf {
    std::env::temp_dir().join(format!("{run}.log"))
}

/// `forage-sim --envs envs --seed seed --run run --quiet extra...`, its stderr in
/// [`server_log`] (removed with the server when the test passes).
pub fn serve_with(run: &str, envs: usize, seed: u64, extra: &[&str]) -> Killed {
    let log = server_log(run);
    Killed::logging_to(
        Command::new(binary("forage-sim"))
            .args(["--envs", &envs.to_string(), "--seed", &seed.to_string()])
            .args(["--run", run, "--quiet"])
            .args(extra)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .expect("starting forage-sim"),
        log,
    )
}

/// Waits (up to `limit`) until the file at `path` holds `needle`; the time it took.
pub fn wait_for_text(path: &std::path::Path, needle: &str, limit: Duration) -> Option<Duration> {
    let start = Instant::now();
    while start.elapsed() < limit {
        let text = std::fs::read_to_string(path).unwrap_or_default();
        if text.contains(needle) {
            return Some(start.elapsed());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    None
}

/// Waits (up to `limit`) until the server's log holds `needle`; the time it took.
pub fn wait_for_log(run: &str, needle: &str, limit: Duration) -> Option<Duration> {
    wait_for_text(&server_log(run), needle, limit)
}

/// A client of `run`, waiting up to a minute for its server.
pub fn connect(run: &str) -> forage_ipc::Client {
    forage_ipc::ClientBuilder::new(run)
        .timeout(Duration::from_secs(60))
        .connect()
        .expect("connecting to the server")
}

/// A run name of this test process.
pub fn run_name(what: &str) -> String {
    format!("test-{what}-{}", std::process::id())
}

/// `forage-train inspect --json files...`: each checkpoint's settings, counters and weights'
/// fingerprint, one JSON object per file, in order; panics with the command's stderr where a
/// file does not load.
pub fn inspect(files: &[PathBuf]) -> Vec<serde_json::Value> {
    let output = Command::new(binary("forage-train"))
        .arg("inspect")
        .arg("--json")
        .args(files)
        .output()
        .expect("forage-train runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    let inspected: Vec<serde_json::Value> =
        serde_json::from_slice(&output.stdout).expect("inspect --json prints JSON");
    assert_eq!(inspected.len(), files.len(), "one object per file");
    inspected
}
