//! The simulator and a client as two real processes over real shared memory.

mod common;

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use forage_ipc::{ClientBuilder, ConnectError, RecvError};
use forage_sim::render::{RenderConfig, Renderer};
use forage_sim::snapshot::Wanderer;
use forage_sim::{ArenaBatch, BatchConfig, StepBuffers};

fn sim_binary() -> std::path::PathBuf {
    escargot::CargoBuild::new()
        .package("forage-sim")
        .bin("forage-sim")
        .current_release()
        .run()
        .expect("building forage-sim")
        .path()
        .to_path_buf()
}

/// A server child, killed when dropped.
struct Server(Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn serve(run: &str, envs: usize, seed: u64) -> Server {
    Server(
        Command::new(sim_binary())
            .args(["--envs", &envs.to_string(), "--seed", &seed.to_string()])
            .args(["--run", run, "--quiet"])
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(std::env::temp_dir().join(format!("{run}.log"))).unwrap())
            .spawn()
            .expect("starting forage-sim"),
    )
}

fn connect(run: &str) -> forage_ipc::Client {
    ClientBuilder::new(run)
        .timeout(Duration::from_secs(60))
        .connect()
        .expect("connecting to the server")
}

fn run_name(what: &str) -> String {
    format!("test-{what}-{}", std::process::id())
}

#[test]
fn frames_over_ipc_equal_the_in_process_renderers() {
    let (n, seed) = (4, 7);
    let run = run_name("frames");
    let _server = serve(&run, n, seed);
    let mut client = connect(&run);
    assert_eq!(client.shape().arenas, n);

    let mut batch = ArenaBatch::new(BatchConfig {
        num_arenas: n,
        seed,
        ..BatchConfig::default()
    })
    .unwrap();
    let mut renderer = Renderer::new(RenderConfig::default(), &batch).unwrap();
    let mut frames = vec![0u8; n * renderer.frame_bytes()];
    let mut out = StepBuffers::new(n);
    let mut walker = Wanderer::new(n, 3);

    renderer.render(&batch, &mut frames).unwrap();
    assert!(
        client.recv().unwrap().frames() == frames,
        "first observation"
    );
    for step in 1..=30 {
        let actions = walker.actions().to_vec();
        client.send(&actions).unwrap();
        let got = client.recv().unwrap();
        batch.step(&actions, &mut out.as_outputs()).unwrap();
        renderer.render(&batch, &mut frames).unwrap();
        let view = got.view();
        assert_eq!(view.header.step, step);
        assert!(view.frames == frames, "step {step}: frames differ");
        assert_eq!(view.rewards, &out.rewards[..], "step {step}: rewards");
        assert_eq!(view.terminated, &out.terminated[..]);
        assert_eq!(view.condition, &out.condition[..]);
    }
}

#[test]
fn a_wrong_arena_count_or_version_is_refused_and_the_server_serves_on() {
    let run = run_name("refuse");
    let _server = serve(&run, 3, 0);
    let wrong_count = ClientBuilder::new(&run)
        .timeout(Duration::from_secs(60))
        .expected_arenas(5)
        .connect();
    assert!(
        matches!(
            wrong_count,
            Err(ConnectError::ArenaCount {
                server: 3,
                expected: 5
            })
        ),
        "{:?}",
        wrong_count.err()
    );
    let wrong_version = ClientBuilder::new(&run)
        .timeout(Duration::from_secs(10))
        .protocol_version(99)
        .connect();
    assert!(
        matches!(wrong_version, Err(ConnectError::Version { client: 99, .. })),
        "{:?}",
        wrong_version.err()
    );
    // Unharmed: a proper client is served.
    let mut client = connect(&run);
    client.recv().unwrap();
    client.send(&[[0.5, 0.0, 0.0]; 3]).unwrap();
    assert_eq!(client.recv().unwrap().step(), 1);
}

#[test]
fn a_killed_client_is_noticed_and_a_new_one_served() {
    let run = run_name("kill-client");
    let _server = serve(&run, 2, 0);
    // The first client is a separate process, killed mid-run.
    let mut first = Command::new(sim_binary())
        .args([
            "client",
            "--random",
            "--run",
            &run,
            "--connect-timeout",
            "60",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(3));
    first.kill().unwrap();
    first.wait().unwrap();
    // The server must take a new client within about a second.
    let start = Instant::now();
    let mut client = connect(&run);
    client.recv().unwrap();
    client.send(&[[0.0; 3]; 2]).unwrap();
    client.recv().unwrap();
    assert!(
        start.elapsed() < Duration::from_secs(5),
        "took {:?}",
        start.elapsed()
    );
}

#[test]
fn a_killed_server_is_noticed_and_a_restarted_one_serves() {
    let run = run_name("kill-server");
    let mut server = serve(&run, 2, 0);
    let mut client = connect(&run);
    client.recv().unwrap();
    server.0.kill().unwrap();
    server.0.wait().unwrap();
    client.send(&[[0.0; 3]; 2]).unwrap();
    let start = Instant::now();
    let err = client.recv().err().expect("the server is dead");
    assert!(matches!(err, RecvError::ServerGone { .. }), "{err:?}");
    assert!(
        start.elapsed() < Duration::from_secs(2),
        "{:?}",
        start.elapsed()
    );
    drop(client);
    // A restart after the crash needs no clean-up.
    let _again = serve(&run, 2, 0);
    let mut client = connect(&run);
    client.recv().unwrap();
}

#[test]
fn runs_with_different_names_do_not_see_each_other() {
    let (a, b) = (run_name("iso-a"), run_name("iso-b"));
    let _sa = serve(&a, 2, 0);
    let _sb = serve(&b, 3, 0);
    assert_eq!(connect(&a).shape().arenas, 2);
    assert_eq!(connect(&b).shape().arenas, 3);
    let nobody = ClientBuilder::new(&run_name("iso-none"))
        .timeout(Duration::from_millis(800))
        .connect();
    assert!(matches!(nobody, Err(ConnectError::NoServer { .. })));
}
